"""The live viewer (wbik.view / wbik view) in a real headless Chromium: the page connects, the
robot's meshes are drawn, and dragging a target's gizmo with the mouse in the page moves the
target, which the solution then follows."""

from __future__ import annotations

import re
import shutil
import socket
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.cli import main

pytest.importorskip("viser", reason="viser (the viz extra) is not installed")
sync_api = pytest.importorskip(
    "playwright.sync_api", reason="playwright (the test extra) is not installed"
)

from wbik.viz.live import LiveViewer  # noqa: E402

CHROMIUM = next(
    (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)),
    None,
)
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no Chromium browser on PATH (Debian: apt-get install -y chromium); .ci/run installs it",
)
# Software WebGL (SwiftShader) and no network: what a headless machine has.
FLAGS = [
    "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run",
]  # fmt: skip
W, H = 1000, 700


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait(condition, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def _look_at(eye: np.ndarray, target: np.ndarray) -> tuple[float, ...]:
    """wxyz of a camera at ``eye`` looking at ``target``, world z up, in viser's (OpenCV's)
    convention: x right, y down, z forward."""
    z = np.asarray(target, dtype=float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    qx, qy, qz, qw = pin.Quaternion(R).coeffs()
    return (qw, qx, qy, qz)


def _drag(page, camera, grab, shift) -> None:
    """A real mouse drag from the world point ``grab`` by ``shift`` (m), in 12 moves."""
    a, b = _project(camera, grab), _project(camera, grab + shift)
    page.mouse.move(*a)
    page.mouse.down()
    for k in range(1, 13):
        page.mouse.move(a[0] + (b[0] - a[0]) * k / 12, a[1] + (b[1] - a[1]) * k / 12)
        time.sleep(0.05)
    page.mouse.up()


def _project(camera, point: np.ndarray) -> tuple[float, float]:
    """Pixel of a world point in the page: viser's camera pose is OpenCV's (z forward, y
    down), ``fov`` vertical [rad], the canvas fills the viewport."""
    R = pin.Quaternion(camera.wxyz[0], *camera.wxyz[1:]).toRotationMatrix()
    pc = R.T @ (np.asarray(point, dtype=float) - np.asarray(camera.position, dtype=float))
    f = (H / 2) / np.tan(camera.fov / 2)
    return W / 2 + f * pc[0] / pc[2], H / 2 + f * pc[1] / pc[2]


@needs_chromium
def test_the_page_connects_draws_the_robot_and_a_dragged_target_moves_the_solution():
    scenario = wbik.load_stack("panda_obstacle")
    viewer = LiveViewer(
        scenario.make_solver("daqp"), scenario.configuration(), dt=scenario.dt,
        scenario=scenario, port=_free_port(), playing=False,
    )  # fmt: skip
    try:
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            page = browser.new_page(viewport={"width": W, "height": H})
            page.goto(viewer.url)
            # The page connects (viser's client over its websocket) and shows the panel.
            _wait(lambda: viewer.server.get_clients(), 60, "the page to connect")
            client = next(iter(viewer.server.get_clients().values()))
            page.get_by_text("Levels").first.wait_for(timeout=30_000)
            for _ in range(3):
                viewer.step()
            page.get_by_text("closed_form").first.wait_for(timeout=30_000)

            # The robot's meshes are drawn: a render of the page with the robot differs from
            # one without it over a good part of the picture.
            hand = scenario.tasks["hand"]
            centre = np.asarray(hand.target.translation)
            eye = centre + [0.45, -0.55, 0.3]
            pose = dict(position=tuple(eye), wxyz=_look_at(eye, centre - [0.0, 0.0, 0.2]))
            with_robot = client.get_render(240, 320, **pose, transport_format="png")
            viewer.robot_visible = False
            without = client.get_render(240, 320, **pose, transport_format="png")
            viewer.robot_visible = True
            diff = np.abs(with_robot[..., :3].astype(int) - without[..., :3].astype(int))
            changed = diff.max(axis=-1) > 8
            assert changed.mean() > 0.05, (
                f"the robot covers {100 * changed.mean():.2f} % of the render"
            )

            # Drag the hand target's x arrow 12 cm along its axis with the mouse.
            eye = centre + [0.25, -0.6, 0.35]
            client.camera.wxyz = _look_at(eye, centre)
            client.camera.position = tuple(eye)
            time.sleep(1.0)
            gizmo = viewer.gizmos["hand"]
            assert gizmo.task is hand and list(viewer.gizmos) == ["hand"]
            axis = hand.target.rotation[:, 0]
            before = hand.target.translation.copy()
            _drag(page, client.camera, before + 0.75 * gizmo.size * axis, 0.12 * axis)
            _wait(lambda: viewer.pending, 10, "the gizmo's update from the page")
            viewer.step()
            moved = hand.target.translation - before
            assert gizmo.dragged
            assert 0.06 < moved @ axis < 0.2, moved
            assert np.linalg.norm(moved - (moved @ axis) * axis) < 1e-4, (
                "moved off its axis"
            )  # float32 in the page

            # Again while the viewer steps on its own thread and draws every frame: the drag
            # is not drawn over (the gizmo the user holds keeps the page's pose) nor lost.
            viewer.start()
            viewer.play()
            time.sleep(0.5)
            before = hand.target.translation.copy()
            _drag(page, client.camera, before + 0.75 * gizmo.size * axis, 0.12 * axis)
            _wait(lambda: (hand.target.translation - before) @ axis > 0.06, 10, "the drag")
            time.sleep(0.3)
            viewer.stop()
            moved = hand.target.translation - before
            assert 0.06 < moved @ axis < 0.2, moved
            assert viewer.steps > 20  # it was stepping all along
            browser.close()

        # The solution follows the dragged target (and the scenario's line no longer moves
        # it): the hand reaches it.
        dragged = hand.target.translation.copy()
        for _ in range(150):
            viewer.step()
        reached = viewer.configuration.frame_pose(hand.frame).translation
        assert np.linalg.norm(hand.target.translation - dragged) == 0.0
        assert np.linalg.norm(reached - dragged) < 2e-3, reached - dragged
    finally:
        viewer.close()


def test_wbik_view_serves_steps_and_exits(capsys):
    port = _free_port()
    assert main(["view", "ur5_reach", "--port", str(port), "--duration", "0.5"]) == 0
    assert f"http://localhost:{port}" in capsys.readouterr().out


def test_view_refuses_bad_input_before_serving(capsys):
    assert main(["view", "no_such_scenario"]) == 2
    assert "no scenario file 'no_such_scenario'" in capsys.readouterr().err
    assert main(["view", "ur5_reach", "--duration", "-1"]) == 2
    assert "--duration must be finite and > 0" in capsys.readouterr().err
    scenario = wbik.load_stack("ur5_reach")
    with pytest.raises(wbik.InvalidInputError, match="expected a wbik.Solver"):
        LiveViewer(scenario.stack, scenario.configuration())
    with pytest.raises(wbik.InvalidInputError, match="dt"):
        LiveViewer(scenario.make_solver(), scenario.configuration(), dt=0.0)


def test_controls_step_pause_and_reset_the_motion():
    scenario = wbik.load_stack("ur5_reach")
    with LiveViewer(
        scenario.make_solver("daqp"),
        scenario.configuration(),
        dt=scenario.dt,
        scenario=scenario,
        port=_free_port(),
        playing=False,
    ) as viewer:
        q0 = viewer.configuration.q.copy()
        viewer.run(duration=0.2)  # paused: no step
        assert viewer.steps == 0
        first = viewer.step()
        # The same step as the scenario's own run from the same start.
        ref = wbik.load_stack("ur5_reach")
        ref.set_targets(ref.dt)
        expected = ref.make_solver("daqp").step(ref.configuration(), ref.dt)
        assert np.array_equal(first.velocity, expected.velocity)
        viewer.play()
        viewer.run(duration=0.3)
        assert viewer.steps > 5
        viewer.reset()
        assert viewer.steps == 0 and np.array_equal(viewer.configuration.q, q0)
        again = viewer.step()
        assert np.array_equal(again.velocity, first.velocity)
        # While a thread steps, another thread's step() is refused (the solver is entered by
        # one thread only) and reset() is queued for the stepping thread.
        viewer.start()
        _wait(lambda: viewer.steps > 2, 10, "the viewer's thread to step")
        with pytest.raises(wbik.WbikError, match="another thread"):
            viewer.step()
        viewer.reset()
        _wait(lambda: viewer.pending == 0, 10, "the reset to be taken")
        viewer.stop()
        assert viewer.steps < 100  # started over from 0 while it ran


def test_the_readme_viewer_block_runs_as_written(capsys):
    readme = Path(__file__).resolve().parents[1] / "README.md"
    code = next(
        b for b in re.findall(r"```python\n(.*?)```", readme.read_text(), re.S) if "wbik.view(" in b
    )
    namespace: dict = {}
    exec(compile(code, "README.md (viewer block)", "exec"), namespace)
    viewer = namespace["viewer"]
    assert viewer.steps > 50  # 2 s of real time at dt = 0.01, less what the machine lost
    assert viewer.last is not None and viewer.last.status == "ok"
    assert "open http://localhost:" in capsys.readouterr().out


@pytest.mark.parametrize("name", wbik.scenario_names())
def test_every_shipped_scenario_opens_and_steps_as_it_runs(name):
    """The viewer opens every shipped scenario, puts a gizmo on each soft-level target, and
    its steps are the scenario's own (the same solver, the same targets over time)."""
    scenario = wbik.load_stack(name)
    ref = wbik.load_stack(name)
    ref_solver, ref_conf = ref.make_solver(), ref.configuration()
    with LiveViewer(
        scenario.make_solver(), scenario.configuration(), dt=scenario.dt, scenario=scenario,
        port=_free_port(), playing=False,
    ) as viewer:  # fmt: skip
        soft = {t.name for level in scenario.stack.levels[1:] for t in level}
        assert set(viewer.gizmos) <= soft and viewer.gizmos
        for k in range(3):
            got = viewer.step()
            ref.set_targets((k + 1) * ref.dt)
            want = ref_solver.step(ref_conf, ref.dt)
            ref_conf.integrate_inplace(want.velocity, ref.dt)
            assert got.velocity.tobytes() == want.velocity.tobytes(), k
