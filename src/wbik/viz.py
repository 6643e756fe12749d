"""Pictures of a motion: a self-contained HTML replay and matplotlib plots.

* :func:`replay_html` / :func:`write_replay` build one HTML file that replays a motion in
  meshcat's three.js viewer **offline**: the viewer's JavaScript bundle (shipped inside the
  ``meshcat`` Python package) is inlined, and every visual mesh of the robot is embedded as a
  binary triangle mesh (vertices and faces read from Pinocchio's visual ``GeometryModel``,
  optionally simplified by vertex clustering), so the page needs no server and no network.
  The page loops the motion; meshcat's control panel (top right) pauses, scrubs and slows it.
* :func:`plot_result` / :func:`write_plot` draw each task's error over time and each step's
  solve time (matplotlib, Agg: no display needed).

Both need the ``viz`` extra (``pip install "wbik[viz]"``: meshcat, matplotlib).
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from wbik.exceptions import WbikError

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from wbik.robot import Robot
    from wbik.scenario import BoxObstacle, ScenarioResult

__all__ = [
    "VizUnavailableError",
    "animation_html",
    "plot_result",
    "replay_html",
    "write_plot",
    "write_replay",
]

#: Colours (RGB) of the target markers, cycled.
MARKER_COLORS = (0xFF8C00, 0x32CD32, 0xFF1493, 0x1E90FF, 0xFFD700)


class VizUnavailableError(WbikError, ImportError):
    """A picture needs an optional package that is not installed (the ``viz`` extra)."""


def require_module(module: str) -> ModuleType:
    """``module``, imported, or :class:`VizUnavailableError` naming the viz extra."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise VizUnavailableError(
            f"{module} is not installed: pictures need the viz extra (pip install 'wbik[viz]')"
        ) from exc


# ====================================================================== meshes
def _box(half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x, y, z = half
    V = np.array([[sx * x, sy * y, sz * z] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    F = np.array(
        [
            [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
            [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
        ]
    )  # fmt: skip
    return V, F


def _cylinder(radius: float, half: float, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.column_stack([radius * np.cos(a), radius * np.sin(a)])
    V = np.vstack([np.column_stack([ring, np.full(n, -half)]),
                   np.column_stack([ring, np.full(n, half)]),
                   [[0, 0, -half], [0, 0, half]]])  # fmt: skip
    i = np.arange(n)
    j = (i + 1) % n
    bottom, top = np.full(n, 2 * n), np.full(n, 2 * n + 1)
    F = np.vstack([
        np.column_stack([i, j, n + j]), np.column_stack([i, n + j, n + i]),
        np.column_stack([bottom, j, i]), np.column_stack([top, n + i, n + j]),
    ])  # fmt: skip
    return V, F


def _sphere(radius: float, n: int = 16, half: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """UV sphere (a capsule when ``half`` > 0: hemispheres apart by 2 half along z)."""
    th = np.linspace(0, np.pi, n + 1)
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    V = radius * np.column_stack(
        [(np.sin(T) * np.cos(P)).ravel(), (np.sin(T) * np.sin(P)).ravel(), np.cos(T).ravel()]
    )
    V[:, 2] += np.where(V[:, 2] >= 0, half, -half)
    m = 2 * n
    F = []
    for r in range(n):
        for c in range(m):
            a, b = r * m + c, r * m + (c + 1) % m
            F += [[a, a + m, b + m], [a, b + m, b]]
    return V, np.array(F)


def _merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    verts, faces, n = [], [], 0
    for V, F in parts:
        verts.append(V)
        faces.append(F + n)
        n += len(V)
    return np.vstack(verts), np.vstack(faces)


_Mesh = tuple[np.ndarray, np.ndarray]


def _floor(centre: np.ndarray, half: float, pitch: float = 0.5) -> tuple[_Mesh, _Mesh]:
    """A floor at z = 0: a thin plate, and strips every ``pitch`` m (two meshes)."""
    V, F = _box(np.array([half, half, 0.004]))
    plate = (V + [centre[0], centre[1], -0.0045], F)
    strips = []
    for x in np.arange(-half, half + 1e-9, pitch):
        for hx, off in (([0.004, half, 0.0005], [x, 0.0]), ([half, 0.004, 0.0005], [0.0, x])):
            V, F = _box(np.array(hx))
            strips.append((V + [centre[0] + off[0], centre[1] + off[1], 0.0003], F))
    return plate, _merge(strips)


def _cluster(V: np.ndarray, F: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Simplify a mesh by vertex clustering on a grid of ``cell`` metres."""
    keys = np.floor(V / cell).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    W = np.zeros((counts.size, 3))
    np.add.at(W, inverse, V)
    W /= counts[:, None]
    G = inverse[F]
    G = G[(G[:, 0] != G[:, 1]) & (G[:, 1] != G[:, 2]) & (G[:, 0] != G[:, 2])]
    if G.size:
        _, first = np.unique(np.sort(G, axis=1), axis=0, return_index=True)
        G = G[np.sort(first)]
    return W, G


def geometry_mesh(geometry: Any, cell: float = 0.0) -> tuple[np.ndarray, np.ndarray] | None:
    """Triangles of a coal geometry: ``(vertices (n, 3) [m], faces (m, 3))``, or None.

    Meshes (``BVHModel*``, vertices already scaled by the URDF's mesh scale), boxes,
    cylinders, spheres and capsules are supported. ``cell`` > 0 simplifies meshes of more than
    2000 triangles by vertex clustering on a grid of that size [m].
    """
    kind = type(geometry).__name__
    if kind.startswith("BVHModel") or kind == "Convex" or hasattr(geometry, "tri_indices"):
        n = geometry.num_tris
        if n == 0:
            return None
        V = np.asarray(geometry.vertices(), dtype=float).reshape(-1, 3)
        F = np.empty((n, 3), dtype=np.int64)
        for i in range(n):
            t = geometry.tri_indices(i)
            F[i] = t[0], t[1], t[2]
        if cell > 0 and n > 2000:
            V, F = _cluster(V, F, cell)
        return V, F
    if kind == "Box":
        return _box(np.asarray(geometry.halfSide, dtype=float))
    if kind == "Cylinder":
        return _cylinder(float(geometry.radius), float(geometry.halfLength))
    if kind == "Sphere":
        return _sphere(float(geometry.radius))
    if kind == "Capsule":
        return _sphere(float(geometry.radius), half=float(geometry.halfLength))
    return None


# ====================================================================== meshcat commands
_EXT = {np.dtype(np.float32): (0x17, "Float32Array"), np.dtype(np.uint16): (0x14, "Uint16Array"),
        np.dtype(np.uint32): (0x16, "Uint32Array")}  # fmt: skip


class _Commands:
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


def _hex(rgba: Sequence[float] | np.ndarray) -> int:
    r, g, b = (int(round(255 * min(max(float(c), 0.0), 1.0))) for c in list(rgba)[:3])
    return (r << 16) | (g << 8) | b


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_-." else "_" for c in name)


def _meshcat_bundle() -> str:
    meshcat = require_module("meshcat")
    assert meshcat.__file__ is not None  # a package imported from its files
    path = Path(meshcat.__file__).resolve().parent / "viewer" / "dist" / "main.min.js"
    if not path.is_file():  # pragma: no cover - a broken meshcat install
        raise VizUnavailableError(f"meshcat's viewer bundle is missing: {path}")
    return path.read_text(encoding="utf-8")


_PAGE = """<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
  body {{ margin: 0; font-family: sans-serif; }}
  #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
  #wbik-info {{ position: absolute; left: 8px; top: 8px; max-width: 60vw; max-height: 90vh;
    overflow: auto; background: rgba(255, 255, 255, 0.82); border-radius: 4px;
    padding: 6px 10px; font-size: 11px; }}
  #wbik-info h1 {{ font-size: 14px; margin: 0 0 4px 0; }}
  #wbik-info pre {{ margin: 4px 0 0 0; }}
  #wbik-info summary {{ cursor: pointer; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="wbik-info"><h1>{title}</h1>{subtitle}<details><summary>summary</summary>
<pre>{info}</pre></details></div>
<script>
{bundle}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var wbikCommands = {commands};
function wbikDecode(b64) {{
  var bin = atob(b64), bytes = new Uint8Array(bin.length);
  for (var i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  return bytes;
}}
for (var k = 0; k < wbikCommands.length; k++) {{
  viewer.handle_command_bytearray(wbikDecode(wbikCommands[k]));
}}
document.title = {title_js};
document.body.dataset.wbik = "ready:" + wbikCommands.length;
</script>
</body>
</html>
"""


def animation_html(
    robot: Robot,
    times: Sequence[float] | np.ndarray,
    qs: np.ndarray,
    *,
    obstacles: Sequence[BoxObstacle] = (),
    markers: Mapping[str, np.ndarray] | None = None,
    title: str = "wbik replay",
    subtitle: str = "",
    info: str = "",
    fps: float = 30.0,
    mesh_cell: float = 0.003,
) -> str:
    """A self-contained HTML page replaying configurations ``qs`` of ``robot``.

    Parameters
    ----------
    robot : Robot
        Its ``visual_model`` is drawn (meshes embedded).
    times : array (N,)
        Sample times [s].
    qs : array (N, nq)
        Configurations at those times.
    obstacles : list of BoxObstacle
        Boxes drawn semi-transparent red.
    markers : dict of str to array (N, 3), optional
        Moving points (task targets) drawn as small spheres [m, world].
    title, subtitle, info : str
        Page title, a line under it and a collapsible plain-text block (e.g. a summary).
    fps : float
        Frame rate of the replay (samples are picked at this rate, real time).
    mesh_cell : float
        Vertex-clustering cell [m] for meshes above 2000 triangles (0: keep every triangle).

    Returns
    -------
    str
        The page; it loads nothing from outside itself.
    """
    times = np.asarray(times, dtype=float)
    qs = np.atleast_2d(np.asarray(qs, dtype=float))
    if qs.shape != (times.size, robot.nq):
        raise ValueError(f"qs must have shape ({times.size}, {robot.nq}), got {qs.shape}")
    bundle = _meshcat_bundle()
    cmd = _Commands()
    model = robot.model
    data = model.createData()

    # Frames of the replay: real time at ``fps``.
    duration = float(times[-1] - times[0]) if times.size > 1 else 0.0
    n_frames = max(int(np.floor(duration * fps)) + 1, 1)
    picks = np.searchsorted(times, times[0] + np.arange(n_frames) / fps, side="left")
    picks = np.clip(picks, 0, times.size - 1)
    if picks[-1] != times.size - 1:
        picks = np.append(picks, times.size - 1)

    # Geometry: one node per joint, the meshes below it at their placement.
    visual = robot.visual_model
    cache: dict[tuple, tuple[np.ndarray, np.ndarray] | None] = {}
    used_joints: set[int] = set()
    for go in visual.geometryObjects:
        key = (go.meshPath, tuple(np.round(go.meshScale, 9)), type(go.geometry).__name__)
        if not go.meshPath or key not in cache:
            mesh = geometry_mesh(go.geometry, mesh_cell)
            if go.meshPath:
                cache[key] = mesh
        else:
            mesh = cache[key]
        if mesh is None or len(mesh[1]) == 0:
            continue
        V, F = mesh
        jid = int(go.parentJoint)
        used_joints.add(jid)
        color = getattr(go, "meshColor", np.array([0.8, 0.8, 0.8, 1.0]))
        opacity = float(color[3]) if len(color) > 3 and 0 < color[3] <= 1 else 1.0
        cmd.set_mesh(
            f"/meshcat/robot/{_safe(model.names[jid])}/{_safe(go.name)}",
            V,
            F,
            _hex(color),
            opacity,
            go.placement.homogeneous,
        )

    # Joint poses per frame (and the scene's extent, for the camera).
    joints = sorted(used_joints)
    P = {j: np.zeros((len(picks), 3)) for j in joints}
    Q = {j: np.zeros((len(picks), 4)) for j in joints}
    extent_pts = []
    for f, i in enumerate(picks):
        pin.forwardKinematics(model, data, qs[i])
        for j in joints:
            M = data.oMi[j]
            P[j][f] = M.translation
            Q[j][f] = pin.Quaternion(M.rotation).coeffs()  # x, y, z, w
        extent_pts.append(np.array([data.oMi[j].translation for j in range(model.njoints)]))
    for j in joints:
        cmd.set_transform(f"/meshcat/robot/{_safe(model.names[j])}", _pose(P[j][0], Q[j][0]))

    # Obstacles and target markers.
    for ob in obstacles:
        V, F = _box(np.asarray(ob.size, dtype=float) / 2)
        cmd.set_mesh(f"/meshcat/obstacles/{_safe(ob.name)}", V, F, 0xD62728, 0.5)
        cmd.set_transform(f"/meshcat/obstacles/{_safe(ob.name)}", ob.placement.homogeneous)
    tracks = {f"/meshcat/robot/{_safe(model.names[j])}": (P[j], Q[j]) for j in joints}
    for k, (name, pts) in enumerate((markers or {}).items()):
        pts = np.asarray(pts, dtype=float)[picks]
        V, F = _sphere(0.02, 8)
        path = f"/meshcat/targets/{_safe(name)}"
        cmd.set_mesh(path, V, F, MARKER_COLORS[k % len(MARKER_COLORS)], 0.8)
        cmd.set_transform(path, _pose(pts[0], np.array([0, 0, 0, 1.0])))
        tracks[path] = (pts, np.tile([0.0, 0.0, 0.0, 1.0], (len(pts), 1)))
        extent_pts.append(pts)

    # Centre the scene at the origin (the orbit controls look there) and place the camera.
    pts = np.vstack(extent_pts + [ob.placement.translation[None] for ob in obstacles])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = (lo + hi) / 2
    size = float(max(np.max(hi - lo), 0.5))
    shift = np.eye(4)
    shift[:3, 3] = -centre
    cmd.set_transform("/meshcat", shift)
    cmd.set_property("/Grid", "visible", False)
    cmd.set_property("/Axes", "visible", False)
    half = 0.5 * np.ceil(max(hi[0] - lo[0], hi[1] - lo[1], 2.0) + 1.0)
    plate, strips = _floor(np.round(centre[:2] * 2) / 2, half)
    cmd.set_mesh("/meshcat/floor/plate", *plate, 0xD8D8D8, 1.0)
    cmd.set_mesh("/meshcat/floor/lines", *strips, 0x8C8C8C, 1.0)
    d = 1.1 * size + 0.8
    # The camera's parent is rotated to y-up: child (a, b, c) is world (a, -c, b).
    cmd.set_property("/Cameras/default/rotated/<object>", "position", [0.95 * d, 0.55 * d, 0.7 * d])
    if len(picks) > 1:
        cmd.set_animation(tracks, fps)

    commands = json.dumps([base64.b64encode(b).decode("ascii") for b in cmd.blobs])
    return _PAGE.format(
        title=html.escape(title),
        title_js=json.dumps(title),
        subtitle=f"<div>{html.escape(subtitle)}</div>" if subtitle else "",
        info=html.escape(info),
        bundle=bundle.replace("</script", "<\\/script"),
        commands=commands,
    )


def _pose(p: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = pin.Quaternion(quat_xyzw[3], *quat_xyzw[:3]).toRotationMatrix()
    M[:3, 3] = p
    return M


def replay_html(result: ScenarioResult, *, fps: float = 30.0, mesh_cell: float = 0.003) -> str:
    """The HTML replay of a scenario run (robot, obstacles, moving targets, summary).

    See :func:`animation_html` for the page and the parameters.
    """
    sc = result.scenario
    markers = {
        name: pts for name, pts in result.targets.items() if np.ptp(pts, axis=0).max() > 1e-9
    }
    status = "PASS" if result.passed else "FAIL"
    return animation_html(
        sc.robot,
        result.times,
        result.q,
        obstacles=sc.obstacles,
        markers=markers,
        title=f"wbik: {sc.name}",
        subtitle=f"{sc.description} ({sc.robot.name}, qp {result.qp}, {status})",
        info=result.summary(),
        fps=fps,
        mesh_cell=mesh_cell,
    )


def write_replay(result: ScenarioResult, path: str | Path, **kwargs: Any) -> Path:
    """Write :func:`replay_html` to ``path``; returns the path."""
    path = Path(path)
    path.write_text(replay_html(result, **kwargs), encoding="utf-8")
    return path


# ====================================================================== plots
def plot_result(result: ScenarioResult, path: str | Path | None = None) -> Figure:
    """Task errors over time (top) and per-step solve time (bottom) of a run.

    Parameters
    ----------
    result : ScenarioResult
    path : path-like, optional
        Also save the figure there (PNG by the suffix, 110 dpi).

    Returns
    -------
    matplotlib.figure.Figure
        Axes 0: title "Task errors", x "time [s]", y "error (task units)", log scale, one line
        per task labelled ``name (level k)``. Axes 1: title "Solve time per step", x
        "time [s]", y "solve time [ms]".
    """
    require_module("matplotlib")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    sc = result.scenario
    fig = Figure(figsize=(9, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax_err, ax_time = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    floor = 1e-16
    for name, err in result.errors.items():
        level = sc.stack.level_of(sc.tasks[name])
        ax_err.semilogy(result.times, np.maximum(err, floor), label=f"{name} (level {level})")
    for tol in {*sc.criteria.max_error.values(), *sc.criteria.final_error.values()}:
        ax_err.axhline(max(tol, floor), color="grey", lw=0.6, ls=":")
    ax_err.set_title("Task errors")
    ax_err.set_ylabel("error (task units)")
    ax_err.set_xlabel("time [s]")
    ax_err.grid(True, which="major", alpha=0.3)
    ax_err.legend(fontsize=8, ncols=2, loc="best")
    ms = result.solve_times * 1e3
    ax_time.plot(result.times[1:], ms, lw=0.8, color="tab:blue", label="step")
    p = result.step_time_percentiles()
    ax_time.axhline(p["p50"] * 1e3, color="tab:green", ls="--", lw=0.8,
                    label=f"p50 {p['p50'] * 1e3:.2f} ms")  # fmt: skip
    ax_time.axhline(p["p99"] * 1e3, color="tab:red", ls="--", lw=0.8,
                    label=f"p99 {p['p99'] * 1e3:.2f} ms")  # fmt: skip
    ax_time.set_title("Solve time per step")
    ax_time.set_ylabel("solve time [ms]")
    ax_time.set_xlabel("time [s]")
    ax_time.set_ylim(bottom=0)
    ax_time.grid(True, alpha=0.3)
    ax_time.legend(fontsize=8, loc="upper right")
    status = "PASS" if result.passed else "FAIL"
    fig.suptitle(f"{sc.name} ({sc.robot.name}, qp {result.qp}): {status}")
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def write_plot(result: ScenarioResult, path: str | Path) -> Path:
    """Save :func:`plot_result` to ``path``; returns the path."""
    path = Path(path)
    plot_result(result, path)
    return path
