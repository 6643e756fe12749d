"""The scene a clip was captured in: the ground and convex solids (boxes, steps, platforms).

A :class:`Terrain` gives the obstacles of the non-penetration rows (a floor half-space and one
convex obstacle per solid), the height of the surface under a point (contact detection) and
the solids themselves (metrics, replay). Solids come as vertex sets, from a URDF whose links'
collision meshes describe them (holosoma-retargeting's ``multi_boxes.urdf``: OBJ meshes with a
scale, read with coal's mesh loader) or given directly.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.spatial import ConvexHull

from wbik.collision import Obstacle
from wbik.exceptions import InvalidInputError


@dataclass(frozen=True)
class Solid:
    """A convex solid of the scene: its ``vertices`` (n, 3) [m, world]."""

    name: str
    vertices: np.ndarray

    @property
    def top(self) -> float:
        """Height [m] of its highest point."""
        return float(self.vertices[:, 2].max())


@dataclass(frozen=True)
class Terrain:
    """The ground (``floor`` height [m], or ``None`` for none) and convex ``solids``."""

    floor: float | None = 0.0
    solids: tuple[Solid, ...] = ()
    _footprints: list[np.ndarray] = field(default_factory=list, repr=False, compare=False)

    def __post_init__(self) -> None:
        prints = []
        for s in self.solids:
            V = np.asarray(s.vertices, dtype=float)
            if V.ndim != 2 or V.shape[1] != 3 or len(V) < 4 or not np.isfinite(V).all():
                raise InvalidInputError(f"terrain solid {s.name!r}: needs at least 4 finite points")
            prints.append(ConvexHull(V[:, :2]).equations)  # a x + b y + c <= 0 inside
        object.__setattr__(self, "_footprints", prints)

    def obstacles(self) -> list[Obstacle]:
        """The non-penetration obstacles: the floor half-space and each solid's convex hull."""
        out = [] if self.floor is None else [Obstacle.floor(self.floor, name="ground")]
        out += [Obstacle.convex(s.vertices, name=s.name) for s in self.solids]
        return out

    def surface_height(self, points: np.ndarray) -> np.ndarray:
        """Height [m] of the highest surface under each point (N, 2 or 3): the top of a solid
        whose footprint holds it, else the floor (``-inf`` without one)."""
        P = np.atleast_2d(np.asarray(points, dtype=float))[:, :2]
        h = np.full(len(P), -math.inf if self.floor is None else float(self.floor))
        for solid, eq in zip(self.solids, self._footprints, strict=True):
            inside = (P @ eq[:, :2].T + eq[:, 2] <= 1e-9).all(axis=1)
            h[inside] = np.maximum(h[inside], solid.top)
        return h

    @classmethod
    def from_urdf(cls, path: str | Path, floor: float | None = 0.0) -> Terrain:
        """The solids of a URDF: one per ``<collision>`` mesh or box of its links, placed by the
        collision ``origin`` (the links are taken at the world origin: a static scene)."""
        path = Path(path)
        try:
            root = ET.parse(path).getroot()
        except (ET.ParseError, OSError) as exc:
            raise InvalidInputError(f"{path}: not a readable URDF: {exc}") from None
        import coal

        solids = []
        for link in root.iter("link"):
            for k, col in enumerate(link.findall("collision")):
                M = _origin(col.find("origin"))
                geom = col.find("geometry")
                name = col.get("name") or f"{link.get('name')}_{k}"
                mesh = None if geom is None else geom.find("mesh")
                box = None if geom is None else geom.find("box")
                if mesh is not None:
                    file = path.parent / mesh.get("filename", "")
                    scale = np.array([float(x) for x in mesh.get("scale", "1 1 1").split()])
                    if not file.is_file():
                        raise InvalidInputError(f"{path}: link {link.get('name')}: no mesh {file}")
                    bvh = coal.MeshLoader().load(str(file), scale)
                    V = np.array([bvh.vertex(i) for i in range(bvh.num_vertices)])
                elif box is not None:
                    V = _CORNERS * np.array([float(x) for x in box.get("size", "").split()]) / 2
                else:
                    continue
                solids.append(Solid(name, V @ M.rotation.T + M.translation))
        if not solids:
            raise InvalidInputError(f"{path}: no collision mesh or box in any link")
        return cls(floor=floor, solids=tuple(solids))

    @classmethod
    def boxes(
        cls, boxes: Sequence[tuple[Sequence[float], pin.SE3]], floor: float | None = 0.0
    ) -> Terrain:
        """Boxes of edge lengths ``size`` [m] at ``pose`` (centre), and the floor."""
        solids = []
        for k, (size, pose) in enumerate(boxes):
            V = _CORNERS * np.asarray(size, dtype=float) / 2
            solids.append(Solid(f"box{k}", V @ pose.rotation.T + pose.translation))
        return cls(floor=floor, solids=tuple(solids))


#: The 8 corners of a box of half-size 1.
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)


def _origin(element: ET.Element | None) -> pin.SE3:
    if element is None:
        return pin.SE3.Identity()
    xyz = np.array([float(x) for x in element.get("xyz", "0 0 0").split()])
    rpy = np.array([float(x) for x in element.get("rpy", "0 0 0").split()])
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), xyz)
