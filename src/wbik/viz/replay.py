"""The HTML replay of a motion: one self-contained page, meshcat's three.js viewer **offline**.

The viewer's JavaScript bundle (shipped inside the ``meshcat`` Python package) is inlined and
every visual mesh of the robot is embedded as a binary triangle mesh (vertices and faces read
from Pinocchio's visual ``GeometryModel``, optionally simplified by vertex clustering: see
:mod:`wbik.viz.meshes`), so the page needs no server and no network. The page loops the
motion; meshcat's control panel (top right) pauses, scrubs and slows it.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from wbik.viz.commands import MeshcatCommands
from wbik.viz.extra import VizUnavailableError, require_module
from wbik.viz.meshes import box_mesh, floor_meshes, geometry_mesh, safe_name, sphere_mesh

if TYPE_CHECKING:  # pragma: no cover
    from wbik.robot import Robot
    from wbik.scenario import BoxObstacle, ScenarioResult

#: Colours (RGB) of the target markers, cycled.
MARKER_COLORS = (0xFF8C00, 0x32CD32, 0xFF1493, 0x1E90FF, 0xFFD700)


def _hex(rgba: Sequence[float] | np.ndarray) -> int:
    r, g, b = (int(round(255 * min(max(float(c), 0.0), 1.0))) for c in list(rgba)[:3])
    return (r << 16) | (g << 8) | b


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
    meshes: Sequence[tuple[str, np.ndarray, np.ndarray]] = (),
    clouds: Sequence[tuple[str, np.ndarray, np.ndarray, float]] = (),
    marker_radius: float = 0.02,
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
    meshes : list of (name, vertices (n, 3), faces (m, 3))
        Static scene meshes [m, world] (terrain), drawn semi-transparent blue.
    clouds : list of (name, points (n, 3), colors (n, 3), size)
        Static point clouds [m, world], RGB in [0, 1], points ``size`` [m] across.
    marker_radius : float
        Radius [m] of the marker spheres.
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
    cmd = MeshcatCommands()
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
            f"/meshcat/robot/{safe_name(model.names[jid])}/{safe_name(go.name)}",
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
        cmd.set_transform(f"/meshcat/robot/{safe_name(model.names[j])}", _pose(P[j][0], Q[j][0]))

    # Obstacles and target markers.
    for ob in obstacles:
        V, F = box_mesh(np.asarray(ob.size, dtype=float) / 2)
        cmd.set_mesh(f"/meshcat/obstacles/{safe_name(ob.name)}", V, F, 0xD62728, 0.5)
        cmd.set_transform(f"/meshcat/obstacles/{safe_name(ob.name)}", ob.placement.homogeneous)
    for name, V, F in meshes:
        V = np.asarray(V, dtype=float)
        cmd.set_mesh(f"/meshcat/scene/{safe_name(name)}", V, np.asarray(F), 0x4C8BC8, 0.6)
        extent_pts.append(V)
    for name, pts, colors, size in clouds:
        pts = np.asarray(pts, dtype=float)
        cmd.set_points(f"/meshcat/clouds/{safe_name(name)}", pts, np.asarray(colors), size)
        extent_pts.append(pts)
    tracks = {f"/meshcat/robot/{safe_name(model.names[j])}": (P[j], Q[j]) for j in joints}
    for k, (name, pts) in enumerate((markers or {}).items()):
        pts = np.asarray(pts, dtype=float)[picks]
        V, F = sphere_mesh(marker_radius, 8)
        path = f"/meshcat/targets/{safe_name(name)}"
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
    plate, strips = floor_meshes(np.round(centre[:2] * 2) / 2, half)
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
