"""Meshcat viewer commands (set an object, a transform, a property, an animation), encoded with
msgpack as meshcat's own server sends them, for a page to replay."""

from __future__ import annotations

from typing import Any

import numpy as np

from wbik.viz.extra import require_module

_EXT = {np.dtype(np.float32): (0x17, "Float32Array"), np.dtype(np.uint16): (0x14, "Uint16Array"),
        np.dtype(np.uint32): (0x16, "Uint32Array")}  # fmt: skip


class MeshcatCommands:
    """Meshcat viewer commands, msgpack-encoded, replayed by the page."""

    def __init__(self) -> None:
        self.umsgpack = require_module("umsgpack")
        self.blobs: list[bytes] = []
        self._uid = 0

    def uuid(self) -> str:
        self._uid += 1
        return f"00000000-0000-4000-8000-{self._uid:012x}"

    def array(self, x: np.ndarray, item_size: int) -> dict:
        code, name = _EXT[x.dtype]
        return {
            "itemSize": item_size,
            "type": name,
            "array": self.umsgpack.Ext(code, np.ascontiguousarray(x).tobytes()),
            "normalized": False,
        }

    def send(self, command: dict) -> None:
        self.blobs.append(self.umsgpack.packb(command))

    def set_mesh(
        self,
        path: str,
        V: np.ndarray,
        F: np.ndarray,
        color: int,
        opacity: float = 1.0,
        matrix: np.ndarray | None = None,
    ) -> None:
        geometry_id, material_id, object_id = self.uuid(), self.uuid(), self.uuid()
        index = F.astype(np.uint16 if len(V) < 65536 else np.uint32).ravel()
        geometry = {
            "uuid": geometry_id,
            "type": "BufferGeometry",
            "data": {
                "attributes": {"position": self.array(V.astype(np.float32).ravel(), 3)},
                "index": self.array(index, 1),
            },
        }
        material = {
            "uuid": material_id,
            "type": "MeshPhongMaterial",
            "color": int(color),
            "side": 2,
            "flatShading": True,
            "transparent": opacity < 1.0,
            "opacity": float(opacity),
        }
        M = np.eye(4) if matrix is None else matrix
        obj = {
            "metadata": {"version": 4.5, "type": "Object"},
            "geometries": [geometry],
            "materials": [material],
            "object": {
                "uuid": object_id,
                "type": "Mesh",
                "geometry": geometry_id,
                "material": material_id,
                "matrix": [float(x) for x in M.T.ravel()],
            },
        }
        self.send({"type": "set_object", "object": obj, "path": path})

    def set_points(self, path: str, P: np.ndarray, colors: np.ndarray, size: float) -> None:
        """A point cloud: points ``P`` (n, 3) [m], ``colors`` (n, 3) RGB in [0, 1], each
        drawn ``size`` [m] across (three.js ``Points``, as meshcat's own ``PointCloud``)."""
        geometry_id, material_id, object_id = self.uuid(), self.uuid(), self.uuid()
        geometry = {
            "uuid": geometry_id,
            "type": "BufferGeometry",
            "data": {
                "attributes": {
                    "position": self.array(P.astype(np.float32).ravel(), 3),
                    "color": self.array(colors.astype(np.float32).ravel(), 3),
                }
            },
        }
        material = {
            "uuid": material_id, "type": "PointsMaterial", "size": float(size),
            "vertexColors": True,
        }  # fmt: skip
        obj = {
            "metadata": {"version": 4.5, "type": "Object"},
            "geometries": [geometry],
            "materials": [material],
            "object": {
                "uuid": object_id, "type": "Points", "geometry": geometry_id,
                "material": material_id, "matrix": [float(x) for x in np.eye(4).ravel()],
            },
        }  # fmt: skip
        self.send({"type": "set_object", "object": obj, "path": path})

    def set_transform(self, path: str, M: np.ndarray) -> None:
        self.send(
            {"type": "set_transform", "path": path, "matrix": [float(x) for x in M.T.ravel()]}
        )

    def set_property(self, path: str, key: str, value: Any) -> None:
        self.send({"type": "set_property", "path": path, "property": key, "value": value})

    def set_animation(self, tracks: dict[str, tuple[np.ndarray, np.ndarray]], fps: float) -> None:
        """``tracks[path] = (positions (k, 3), quaternions (k, 4) xyzw)``, one key per frame."""
        animations = []
        for path, (P, Q) in tracks.items():
            times = np.arange(len(P), dtype=np.float32)
            animations.append(
                {
                    "path": path,
                    "clip": {
                        "fps": float(fps),
                        "name": "default",
                        "tracks": [
                            {
                                "name": ".position",
                                "type": "vector3",
                                "times": times.tolist(),
                                "values": P.astype(np.float32).ravel().tolist(),
                            },
                            {
                                "name": ".quaternion",
                                "type": "quaternion",
                                "times": times.tolist(),
                                "values": Q.astype(np.float32).ravel().tolist(),
                            },
                        ],  # fmt: skip
                    },
                }
            )
        self.send(
            {
                "type": "set_animation",
                "animations": animations,
                "options": {"play": True, "repetitions": 100000},
                "path": "",
            }
        )
