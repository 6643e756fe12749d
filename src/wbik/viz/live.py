"""The live viewer: a solver stepping in real time, drawn in the browser with viser.

:class:`LiveViewer` serves a page (viser's three.js client, shipped inside the ``viser``
package: nothing is fetched from outside) that shows the robot as the stack is solved, a
draggable gizmo on every task target of the soft levels (dragging it sets the target; a
scenario's motion then no longer moves that one), the obstacles, the collision pairs that
have rows (a red segment between their witness points), and a panel with play / pause / step
/ reset and, as they change, each level's status and each task's error, the active limits and
the pairs. :func:`view` starts one from Python, ``wbik view SCENARIO`` from the shell.

Stepping and drawing happen on one thread (the caller's in :meth:`LiveViewer.run`, or the
one :meth:`LiveViewer.start` makes); the page's callbacks only leave requests (a new target,
play, step) that the next step takes, so a solver is never entered twice.
"""

from __future__ import annotations

import copy
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from wbik._checks import check_dt
from wbik.configuration import Configuration
from wbik.exceptions import InvalidInputError, WbikError
from wbik.report import StepResult
from wbik.solver import Solver
from wbik.tasks import (
    CoMTask,
    FrameTask,
    OrientationTask,
    PositionTask,
    RelativeFrameTask,
    TargetedTask,
    Task,
)
from wbik.tasks.collision_task import CollisionAvoidanceTask
from wbik.viz.extra import require_module
from wbik.viz.meshes import box_mesh, geometry_mesh, safe_name

if TYPE_CHECKING:  # pragma: no cover
    from wbik.scenario import Scenario

#: Gizmo colours are viser's; target markers and panels use these (RGB 0-255).
_OBSTACLE_RGB = (214, 39, 40)
_PAIR_RGB = (230, 20, 20)
#: Panel refresh period [s]: text is sent at most this often (the scene at ``fps``).
PANEL_PERIOD = 0.2


def _wxyz(R: np.ndarray) -> np.ndarray:
    x, y, z, w = pin.Quaternion(np.asarray(R, dtype=float)).coeffs()
    return np.array([w, x, y, z])


def _rotation(wxyz: Sequence[float]) -> np.ndarray:
    w, x, y, z = (float(c) for c in wxyz)
    return pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()


@dataclass
class Gizmo:
    """One draggable target of a :class:`LiveViewer`.

    Attributes
    ----------
    task : Task
    kind : str
        What dragging sets: ``"pose"`` (a frame task), ``"point"`` (position, CoM),
        ``"orientation"`` or ``"relative"`` (a relative frame task's pose in its root).
    handle : viser.TransformControlsHandle
        The gizmo in the page.
    size : float
        Its arrows' length [m].
    dragged : bool
        Whether the page moved it (its scenario motion no longer applies).
    """

    task: Task
    kind: str
    handle: Any
    size: float
    dragged: bool = False


class LiveViewer:
    """A solver stepping live in the browser (viser).

    Parameters
    ----------
    solver : Solver
        Its stack is solved at every step (the solver is used by this viewer only while it
        runs).
    configuration : Configuration
        Where the motion starts; it moves as the viewer steps (:meth:`reset` goes back).
    dt : float
        Step [s]; :meth:`run` steps in real time, one step per ``dt``.
    scenario : Scenario, optional
        Its targets move along their motions (:func:`view` passes it for ``wbik view``); a
        target dragged in the page leaves its motion. Its obstacles are drawn.
    host, port : str, int
        Where the page is served (default ``127.0.0.1:8080``, this machine only: give
        ``host="0.0.0.0"`` to serve other machines).
    playing : bool
        Whether :meth:`run` steps from the start (else it waits for the page's play button or
        :meth:`play`).
    fps : float
        Most scene updates a second sent to the page (steps in between are not drawn).
    mesh_cell : float
        Vertex-clustering cell [m] for robot meshes above 2,000 triangles (0: every triangle).

    Attributes
    ----------
    server : viser.ViserServer
        The page's server (its ``scene`` and ``gui`` can be added to).
    url : str
        The page's address.
    time : float
        Motion time [s] (steps times ``dt``).
    last : StepResult or None
        The last step's result.
    gizmos : dict of str to Gizmo
        The draggable targets, by task name.

    Raises
    ------
    VizUnavailableError
        viser is not installed (the ``viz`` extra).
    InvalidInputError
        ``solver`` is not a :class:`~wbik.Solver`, ``configuration`` not a
        :class:`~wbik.Configuration` of its robot, ``dt`` or ``fps`` not > 0.
    """

    def __init__(
        self,
        solver: Solver,
        configuration: Configuration,
        *,
        dt: float = 0.01,
        scenario: Scenario | None = None,
        host: str = "127.0.0.1",
        port: int = 8080,
        playing: bool = True,
        fps: float = 30.0,
        mesh_cell: float = 0.003,
    ) -> None:
        if not isinstance(solver, Solver):
            raise InvalidInputError(f"view: expected a wbik.Solver, got {type(solver).__name__}")
        if not isinstance(configuration, Configuration):
            raise InvalidInputError(
                f"view: expected a wbik.Configuration, got {type(configuration).__name__}"
            )
        self.dt = check_dt(dt, "view: dt")
        self.fps = check_dt(fps, "view: fps")
        viser = require_module("viser")
        self.solver = solver
        self.configuration = configuration
        self.robot = configuration.robot
        self.scenario = scenario
        self._q0 = configuration.q.copy()
        self.time = 0.0
        self.steps = 0
        self.last: StepResult | None = None
        self._lock = threading.Lock()
        self._requests: list[tuple[str, Any]] = []
        self._grabbed: set[int] = set()  # the gizmos the user is holding
        self._playing = bool(playing)
        self._stopping = threading.Event()  # run() returns at its next turn
        self._thread: threading.Thread | None = None
        self._panel_at = self._drawn_at = -np.inf
        #: The thread that steps while :meth:`run` runs (None: nobody is stepping).
        self._runner: int | None = None
        self.server = viser.ViserServer(host=host, port=int(port), verbose=False)
        host_name = "localhost" if host in ("0.0.0.0", "127.0.0.1") else host
        self.url = f"http://{host_name}:{self.server.get_port()}"
        try:
            self.server.scene.set_up_direction("+z")
            self._robot_nodes = self._add_robot(mesh_cell)
            self._add_obstacles()
            self.gizmos = {g.task.name: g for g in self._add_gizmos()}
            self._targets0 = {id(t): _copy_target(t) for t in solver.stack.tasks}
            self._add_panel()
            self._place_camera()
            self._draw(force_panel=True)
        except BaseException:
            self.server.stop()  # a viewer that failed to open leaves no port bound
            raise

    # ------------------------------------------------------------------ control
    def play(self) -> None:
        """Step in :meth:`run` (or the :meth:`start` thread)."""
        self._request("play", True)

    def pause(self) -> None:
        """Stop stepping until :meth:`play` (the page stays live)."""
        self._request("play", False)

    @property
    def playing(self) -> bool:
        """Whether :meth:`run` steps (the page's Play / Pause button toggles it)."""
        return self._playing

    @property
    def pending(self) -> int:
        """Requests from the page (or :meth:`play`, :meth:`set_target`, ...) that the next
        step takes."""
        with self._lock:
            return len(self._requests)

    @property
    def robot_visible(self) -> bool:
        """Whether the robot is drawn (set it to hide or show the robot's meshes)."""
        return all(node.visible for node in self._robot_nodes.values())

    @robot_visible.setter
    def robot_visible(self, visible: bool) -> None:
        for node in self._robot_nodes.values():
            node.visible = bool(visible)

    def set_target(self, task: str | Task, target: Any) -> None:
        """Set a task's target as dragging its gizmo would (it leaves its scenario motion);
        the next step takes it. A target the task refuses raises here, at once."""
        t = self._task(task)
        if not isinstance(t, TargetedTask):
            raise InvalidInputError(f"view: task {t.name!r} has no target to set")
        copy.copy(t).set_target(target)  # the task's own checks, on a copy
        self._request("target", (t, target))

    def step(self) -> StepResult:
        """One step: requests from the page applied, targets moved, the solver stepped, the
        configuration integrated, the page updated.

        Raises :class:`~wbik.WbikError` when called from another thread while :meth:`run` is
        stepping (the solver is never entered twice; the page's Step button queues one)."""
        if self._runner is not None and self._runner != threading.get_ident():
            raise WbikError(
                "view: step() called from another thread while run() is stepping: pause, or "
                "use the page's Step button"
            )
        self._take_requests()
        if self.scenario is not None:
            for target in self.scenario.targets:
                if not self._is_dragged(target.task):
                    target.apply(self.time + self.dt)
        result = self.solver.step(self.configuration, self.dt)
        self.configuration.integrate_inplace(result.velocity, self.dt)
        self.time += self.dt
        self.steps += 1
        self.last = result
        self._draw()
        return result

    def reset(self) -> None:
        """Back to the start: the first configuration and targets, motion time 0."""
        self._request("reset", None)
        if self._runner is None:  # nobody stepping: now, on this thread
            self._take_requests()
            self._draw(force_panel=True)

    def run(self, duration: float | None = None) -> None:
        """Step in real time (one step per ``dt`` while playing) until :meth:`stop` or
        :meth:`close`, or for ``duration`` seconds of wall time; Ctrl-C returns."""
        with self._lock:
            if self._runner is not None:
                raise WbikError("view: run() is already stepping on another thread")
            self._runner = threading.get_ident()
        end = None if duration is None else time.perf_counter() + float(duration)
        next_at = time.perf_counter()
        try:
            if threading.current_thread() is not self._thread:
                self._stopping.clear()  # a direct call (start() clears it for its thread)
            while not self._stopping.is_set() and (end is None or time.perf_counter() < end):
                self._take_requests()
                if self._playing:
                    self.step()
                    next_at += self.dt
                else:
                    next_at = time.perf_counter() + self.dt
                    self._draw()
                delay = next_at - time.perf_counter()
                if delay > 0:
                    self._stopping.wait(delay)
                else:
                    next_at = time.perf_counter()  # behind: do not try to catch up
        except KeyboardInterrupt:
            pass
        finally:
            self._runner = None

    def start(self) -> LiveViewer:
        """:meth:`run` on a background thread (returns at once); :meth:`stop` or :meth:`close`
        ends it."""
        if self._thread is None:
            self._stopping.clear()
            self._thread = threading.Thread(target=self.run, name="wbik-view", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """End :meth:`run` (and the :meth:`start` thread); the page stays served, and
        :meth:`step`, :meth:`run` or :meth:`start` go on from there."""
        self._stopping.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._thread = None

    def close(self) -> None:
        """Stop stepping and the server."""
        self.stop()
        self.server.stop()

    def __enter__(self) -> LiveViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ requests
    def _request(self, kind: str, value: Any) -> None:
        with self._lock:
            self._requests.append((kind, value))

    def _take_requests(self) -> None:
        with self._lock:
            requests, self._requests = self._requests, []
        for kind, value in requests:
            if kind == "play":
                self._playing = bool(value)
                self._play_button.label = "Pause" if self._playing else "Play"
            elif kind == "step":
                self.step()
            elif kind == "target":
                task, target = value
                task.set_target(target)  # checked by set_target
                for g in self.gizmos.values():
                    if g.task is task:
                        g.dragged = True
            elif kind == "gizmo":
                self._from_gizmo(value)
            elif kind == "reset":
                self._reset_now()

    def _reset_now(self) -> None:
        self.configuration.update(self._q0.copy())
        for task in self.solver.stack.tasks:
            saved = self._targets0.get(id(task))
            if saved is not None and isinstance(task, TargetedTask):
                task.set_target(saved)
        for g in self.gizmos.values():
            g.dragged = False
        self.solver.reset()
        for task in self.solver.stack.tasks:
            if isinstance(task, CollisionAvoidanceTask):
                task.reset()
        if self.scenario is not None:
            self.scenario.set_targets(0.0)
        self.time, self.steps, self.last = 0.0, 0, None

    def _task(self, task: str | Task) -> Task:
        if isinstance(task, Task):
            if not any(task is t for t in self.solver.stack.tasks):
                raise InvalidInputError(f"view: task {task.name!r} is not in the solver's stack")
            return task
        return self.solver.stack[task]

    def _is_dragged(self, task: Any) -> bool:
        return any(g.dragged and g.task is task for g in self.gizmos.values())

    # ------------------------------------------------------------------ the scene
    def _add_robot(self, mesh_cell: float) -> dict[int, Any]:
        """One node a joint, its visual meshes under it at their placement."""
        scene, model = self.server.scene, self.robot.model
        nodes: dict[int, Any] = {}
        cache: dict[tuple, tuple[np.ndarray, np.ndarray] | None] = {}
        for go in self.robot.visual_model.geometryObjects:
            key = (go.meshPath, tuple(np.round(go.meshScale, 9)), type(go.geometry).__name__)
            mesh = cache.get(key) if go.meshPath and key in cache else None
            if mesh is None:
                mesh = geometry_mesh(go.geometry, mesh_cell)
                if go.meshPath:
                    cache[key] = mesh
            if mesh is None or len(mesh[1]) == 0:
                continue
            jid = int(go.parentJoint)
            if jid not in nodes:
                nodes[jid] = scene.add_frame(
                    f"/robot/{safe_name(model.names[jid])}", show_axes=False
                )
            color = np.asarray(getattr(go, "meshColor", (0.8, 0.8, 0.8, 1.0)), dtype=float)
            opacity = float(color[3]) if color.size > 3 and 0 < color[3] < 1 else None
            M = go.placement
            scene.add_mesh_simple(
                f"/robot/{safe_name(model.names[jid])}/{safe_name(go.name)}",
                np.asarray(mesh[0], dtype=np.float32),
                np.asarray(mesh[1], dtype=np.uint32),
                color=tuple(int(round(255 * min(max(c, 0.0), 1.0))) for c in color[:3]),
                opacity=opacity,
                position=M.translation,
                wxyz=_wxyz(M.rotation),
            )
        return nodes

    def _add_obstacles(self) -> None:
        scene = self.server.scene
        self._obstacles: list[tuple[Any, Any]] = []
        seen: set[str] = set()
        for task in self.solver.stack.tasks:
            if not isinstance(task, CollisionAvoidanceTask):
                continue
            for ob in task.obstacles:
                if ob.name in seen:
                    continue
                seen.add(ob.name)
                mesh = geometry_mesh(ob.geometry)
                if mesh is None or not len(mesh[1]):
                    continue  # a half-space: drawn as the floor grid
                handle = scene.add_mesh_simple(
                    f"/obstacles/{safe_name(ob.name)}",
                    np.asarray(mesh[0], dtype=np.float32),
                    np.asarray(mesh[1], dtype=np.uint32),
                    color=_OBSTACLE_RGB,
                    opacity=0.5,
                )
                self._obstacles.append((ob, handle))
        if self.scenario is not None:
            for box in self.scenario.obstacles:
                if box.name in seen:
                    continue
                V, F = box_mesh(np.asarray(box.size, dtype=float) / 2)
                scene.add_mesh_simple(
                    f"/obstacles/{safe_name(box.name)}",
                    np.asarray(V, dtype=np.float32),
                    np.asarray(F, dtype=np.uint32),
                    color=_OBSTACLE_RGB,
                    opacity=0.5,
                    position=box.placement.translation,
                    wxyz=_wxyz(box.placement.rotation),
                )
        scene.add_grid("/floor", width=4.0, height=4.0, cell_size=0.25, section_size=1.0)
        self._pairs_handle: Any = None

    def _add_gizmos(self) -> list[Gizmo]:
        """A transform gizmo on each target of the soft levels (hard ones are contacts)."""
        gizmos: list[Gizmo] = []
        size = 0.15 if self.robot.family != "humanoid" else 0.2
        for level in self.solver.stack.levels[1:]:
            for task in level:
                kind = _gizmo_kind(task)
                if kind is None:
                    continue
                assert isinstance(task, TargetedTask)  # what _gizmo_kind accepts
                if task.target is None:
                    task.set_target_from_configuration(self.configuration)
                handle = self.server.scene.add_transform_controls(
                    f"/targets/{safe_name(task.name)}",
                    scale=size,
                    disable_rotations=kind == "point",
                    disable_axes=kind == "orientation",
                    disable_sliders=kind == "orientation",
                )
                gizmo = Gizmo(task, kind, handle, size)
                handle.on_update(lambda event, g=gizmo: self._on_drag(g, event))
                self.server.scene.add_label(
                    f"/targets/{safe_name(task.name)}/label", task.name, position=(0.0, 0.0, 0.04)
                )
                gizmos.append(gizmo)
        return gizmos

    def _on_drag(self, g: Gizmo, event: Any) -> None:
        """A pose from the page (viser's thread): copied now, taken by the next step. While
        the user holds the gizmo (from the "start" to the "end" phase) the viewer does not
        draw over it; a grab without a move sets nothing."""
        phase = getattr(event, "phase", "update")
        with self._lock:
            if phase == "start":
                self._grabbed.add(id(g))
            elif phase == "end":
                self._grabbed.discard(id(g))
        if phase == "start":
            return
        pose = (np.array(event.target.position, dtype=float), np.array(event.target.wxyz))
        self._request("gizmo", (g, pose))

    def _from_gizmo(self, value: tuple[Gizmo, Any]) -> None:
        g, (p, wxyz) = value
        R = _rotation(wxyz)
        task = g.task
        assert isinstance(task, TargetedTask)
        if g.kind == "point":
            task.set_target(p)
        elif g.kind == "orientation":
            task.set_target(R)
        elif g.kind == "relative":
            assert isinstance(task, RelativeFrameTask)
            root = self.configuration.frame_pose(task.root)
            task.set_target(root.actInv(pin.SE3(R, p)))
        else:
            task.set_target(pin.SE3(R, p))
        g.dragged = True

    def _gizmo_pose(self, g: Gizmo) -> tuple[np.ndarray, np.ndarray]:
        """Where a gizmo is drawn: its target in the world (an orientation target at its
        frame)."""
        target = getattr(g.task, "target", None)
        assert target is not None  # set when the gizmo was made
        conf = self.configuration
        if g.kind == "point":
            return np.asarray(target, dtype=float), np.array([1.0, 0.0, 0.0, 0.0])
        if g.kind == "orientation":
            assert isinstance(g.task, OrientationTask)
            return conf.frame_pose(g.task.frame).translation, _wxyz(np.asarray(target))
        if g.kind == "relative":
            assert isinstance(g.task, RelativeFrameTask)
            target = conf.frame_pose(g.task.root) * target
        return target.translation, _wxyz(target.rotation)

    def _place_camera(self) -> None:
        data = self.configuration.data
        pts = np.array([data.oMi[j].translation for j in range(self.robot.model.njoints)])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre = (lo + hi) / 2
        d = 1.2 * float(max(np.max(hi - lo), 0.5)) + 0.8
        self.server.initial_camera.look_at = tuple(centre)
        self.server.initial_camera.position = tuple(centre + d * np.array([0.8, -0.9, 0.5]))
        self.server.initial_camera.up = (0.0, 0.0, 1.0)

    # ------------------------------------------------------------------ the panel
    def _add_panel(self) -> None:
        gui = self.server.gui
        with gui.add_folder("Motion"):
            self._play_button = gui.add_button("Pause" if self._playing else "Play")
            step_button = gui.add_button("Step")
            reset_button = gui.add_button("Reset")
            self._show_pairs = gui.add_checkbox("Collision pairs", True)
            self._status = gui.add_markdown("")
        self._play_button.on_click(lambda _: self._request("play", not self._playing))
        step_button.on_click(lambda _: self._request("step", None))
        reset_button.on_click(lambda _: self._request("reset", None))
        with gui.add_folder("Levels"):
            self._levels = gui.add_markdown("")
        with gui.add_folder("Tasks"):
            self._tasks = gui.add_markdown("")
        with gui.add_folder("Limits and collisions"):
            self._limits = gui.add_markdown("")

    def _panel(self) -> None:
        r = self.last
        state = "playing" if self._playing else "paused"
        if r is None:
            self._status.content = f"t = {self.time:.2f} s, {state}: no step yet"
            self._levels.content = self._tasks.content = self._limits.content = ""
            return
        self._status.content = (
            f"t = {self.time:.2f} s, step {self.steps}, {state}  \n"
            f"status **{r.status}**, {1e3 * r.solve_time:.2f} ms"
            + ("".join(f"  \n{v}" for v in r.violated[:5]))
        )
        rows = [
            "| level | tasks | method | rank | sigma min | damping |",
            "|---|---|---|---|---|---|",
        ]
        for k, (info, level) in enumerate(zip(r.levels, self.solver.stack.levels)):
            names = ", ".join(t.name for t in level) or "-"
            sigma = "" if info.sigma_min is None else f"{info.sigma_min:.3g}"
            method = info.method + (f" ({info.qp_status})" if info.qp_status else "")
            rows.append(
                f"| {'hard' if k == 0 else k} | {names} | {method} | {info.rank} | {sigma} "
                f"| {info.damping:.2g} |"
            )
        self._levels.content = "\n".join(rows)
        trows = ["| task | level | error | residual | held |", "|---|---|---|---|---|"]
        for name, rep in r.tasks.items():
            trows.append(
                f"| {name} | {rep.level} | {rep.error:.3g} | {rep.residual:.2g} | "
                f"{'yes' if rep.held else '**no**'} |"
            )
        self._tasks.content = "\n".join(trows)
        lines = [f"active limits: {', '.join(r.active) if r.active else 'none'}"]
        for task in self.solver.stack.tasks:
            if isinstance(task, CollisionAvoidanceTask) and task.scene is not None:
                pairs = sorted(task.active_pairs, key=lambda pd: pd[1])[:8]
                lines.append(
                    f"{task.name}: {len(task.active_pairs)} pairs with rows"
                    + "".join(
                        f"  \n- {p.first_link} / {p.second_link}: {100 * d:.1f} cm"
                        for p, d in pairs
                    )
                )
        self._limits.content = "  \n".join(lines)

    # ------------------------------------------------------------------ drawing
    def _draw(self, force_panel: bool = False) -> None:
        now = time.perf_counter()
        if not force_panel and now - self._drawn_at < 1.0 / self.fps:
            return
        self._drawn_at = now
        data = self.configuration.data
        with self.server.atomic():
            for jid, node in self._robot_nodes.items():
                M = data.oMi[jid]
                node.position = M.translation
                node.wxyz = _wxyz(M.rotation)
            with self._lock:
                grabbed = set(self._grabbed)
            for g in self.gizmos.values():
                if id(g) in grabbed:
                    continue  # the user holds it: the page's pose is the one that counts
                p, q = self._gizmo_pose(g)
                g.handle.position = p
                g.handle.wxyz = q
            for ob, handle in self._obstacles:
                handle.position = ob.pose.translation
                handle.wxyz = _wxyz(ob.pose.rotation)
            self._draw_pairs()
        if force_panel or now - self._panel_at >= PANEL_PERIOD:
            self._panel_at = now
            self._panel()

    def _draw_pairs(self) -> None:
        segments = []
        if self._show_pairs.value and self.last is not None:
            for task in self.solver.stack.tasks:
                if isinstance(task, CollisionAvoidanceTask):
                    segments += [(p1, p2) for _, _, p1, p2 in task.witnesses(self.configuration)]
        if segments:
            pts = np.array(segments, dtype=np.float32)
            self._pairs_handle = self.server.scene.add_line_segments(
                "/collision/pairs", pts, _PAIR_RGB, thickness=3.0, thickness_units="screen"
            )
        elif self._pairs_handle is not None:
            self._pairs_handle.remove()
            self._pairs_handle = None


def view(
    solver: Solver,
    configuration: Configuration,
    *,
    block: bool = True,
    duration: float | None = None,
    **options: Any,
) -> LiveViewer:
    """Solve ``solver``'s stack live from ``configuration`` and draw it in the browser.

    Opens a :class:`LiveViewer` (``options``: its ``dt``, ``scenario``, ``host``, ``port``,
    ``playing``, ``fps``, ``mesh_cell``), prints its address, and with ``block=True`` (the
    default) steps in real time until Ctrl-C (or ``duration`` seconds), then closes it. With
    ``block=False`` it returns the open viewer at once: call :meth:`LiveViewer.run` or
    :meth:`LiveViewer.start`, and :meth:`LiveViewer.close` when done.

    Examples
    --------
    >>> solver = wbik.Solver(stack)
    >>> wbik.view(solver, wbik.Configuration(robot))  # then open http://localhost:8080
    """
    viewer = LiveViewer(solver, configuration, **options)
    print(f"wbik view: {viewer.url}  (Ctrl-C stops)", flush=True)
    if not block:
        return viewer
    try:
        viewer.run(duration)
    finally:
        viewer.close()
    return viewer


def _gizmo_kind(task: Task) -> str | None:
    """What a gizmo sets on ``task``, or None when it has no target one could drag."""
    if task.is_inequality:
        return None
    if isinstance(task, RelativeFrameTask):
        return "relative"
    if isinstance(task, PositionTask) or isinstance(task, CoMTask):
        return "point"
    if isinstance(task, OrientationTask):
        return "orientation"
    if isinstance(task, FrameTask):
        return "pose"
    return None


def _copy_target(task: Task) -> Any:
    target = getattr(task, "target", None)
    if isinstance(target, pin.SE3):
        return pin.SE3(target)
    return None if target is None else np.array(target, copy=True)
