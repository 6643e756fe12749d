"""Pictures: the HTML replay renders the robot in a real headless Chromium, offline; the plot
is a valid PNG with the expected axes."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import wbik

meshcat = pytest.importorskip("meshcat", reason="meshcat (the viz extra) is not installed")
matplotlib = pytest.importorskip("matplotlib", reason="matplotlib (the viz extra) is not installed")

from wbik import viz  # noqa: E402

CHROMIUM = next(
    (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)),
    None,
)
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no Chromium browser on PATH (Debian: apt-get install -y chromium); "
    "the HTML replay cannot be rendered",
)


@pytest.fixture(scope="module")
def talos_run():
    return wbik.load_stack("talos_reach").run(steps=150)


def _chromium(url: str, *extra: str) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        cmd = [
            CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
            "--no-first-run", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--enable-unsafe-swiftshader", f"--user-data-dir={profile}",
            "--host-resolver-rules=MAP * ~NOTFOUND",  # offline: no host resolves
            "--window-size=800,600", "--virtual-time-budget=5000", *extra, url,
        ]  # fmt: skip
        return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


def _screenshot(page: Path, out: Path) -> np.ndarray:
    proc = _chromium(page.as_uri(), f"--screenshot={out}")
    assert out.is_file(), proc.stderr[-2000:]
    import matplotlib.image

    return matplotlib.image.imread(out)[..., :3]


def _commands(page: str) -> list[dict]:
    import umsgpack

    blob = re.search(r"var wbikCommands = (\[.*?\]);\n", page, re.S).group(1)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in json.loads(blob)]


# ---------------------------------------------------------------------- the page itself
def test_replay_is_self_contained(talos_run, tmp_path):
    page = viz.replay_html(talos_run)
    assert page.startswith("<!DOCTYPE html>")
    # No external resource: every script is inline, nothing is linked.
    assert not re.search(r"<script[^>]+src=", page)
    assert not re.search(r"<link[^>]+href=", page)
    assert "MeshCat.Viewer" in page and "wbik: talos_reach" in page
    commands = _commands(page)
    robot = talos_run.scenario.robot
    meshes = [c for c in commands if c["type"] == "set_object" and "/robot/" in c["path"]]
    drawable = [g for g in robot.visual_model.geometryObjects if viz.geometry_mesh(g.geometry)]
    assert len(meshes) == len(drawable) >= 40  # every visual mesh of TALOS is embedded
    for c in meshes:
        attrs = c["object"]["geometries"][0]["data"]
        assert attrs["attributes"]["position"]["type"] == "Float32Array"
        assert len(attrs["index"]["array"].data) > 0
    anim = next(c for c in commands if c["type"] == "set_animation")
    assert len(anim["animations"]) >= robot.model.njoints - 2  # joints (+ target marker)
    assert any("/targets/hand" in a["path"] for a in anim["animations"])  # the moving target
    path = viz.write_replay(talos_run, tmp_path / "r.html")
    assert path.read_text(encoding="utf-8") == page or path.stat().st_size > 1_000_000


def test_geometry_mesh_primitives_and_clustering():
    robot = wbik.load_robot("tiago")
    kinds = {type(g.geometry).__name__ for g in robot.visual_model.geometryObjects}
    assert {"Box", "Cylinder", "Sphere"} <= kinds
    for g in robot.visual_model.geometryObjects:
        mesh = viz.geometry_mesh(g.geometry, cell=0.003)
        assert mesh is not None, g.name
        V, F = mesh
        assert V.shape[1] == 3 and F.shape[1] == 3 and F.max() < len(V)
    heavy = max(
        robot.visual_model.geometryObjects, key=lambda g: getattr(g.geometry, "num_tris", 0)
    )
    V0, F0 = viz.geometry_mesh(heavy.geometry)
    V1, F1 = viz.geometry_mesh(heavy.geometry, cell=0.005)
    assert len(F1) < len(F0)
    lo0, hi0 = V0.min(0), V0.max(0)  # simplification keeps the shape's extent
    np.testing.assert_allclose(V1.min(0), lo0, atol=0.006)
    np.testing.assert_allclose(V1.max(0), hi0, atol=0.006)


@needs_chromium
def test_replay_renders_the_robot_in_headless_chromium(talos_run, tmp_path):
    robot = talos_run.scenario.robot
    page = tmp_path / "talos.html"
    viz.write_replay(talos_run, page)
    # The same page without the robot: same scene, camera, floor and target marker.
    ghost = wbik.Robot(robot.model, name="ghost", base=robot.base,
                       geometry_loader=lambda kind: pin.GeometryModel())  # fmt: skip
    markers = {k: v for k, v in talos_run.targets.items() if k == "hand"}
    empty = tmp_path / "empty.html"
    empty.write_text(
        viz.animation_html(
            ghost, talos_run.times, talos_run.q, markers=markers, title="wbik: talos_reach"
        ),  # fmt: skip
        encoding="utf-8",
    )
    # The page loads and every command ran (the script marks the body at its end).
    dom = _chromium(page.as_uri(), "--dump-dom").stdout
    assert 'data-wbik="ready:' in dom, dom[-2000:]
    assert "<canvas" in dom
    with_robot = _screenshot(page, tmp_path / "with_robot.png")
    without = _screenshot(empty, tmp_path / "without_robot.png")
    assert with_robot.shape == without.shape == (600, 800, 3)
    # Not a blank canvas: the scene has a background gradient and a floor ...
    assert without.std() > 0.05
    # ... and the robot covers a substantial part of the picture.
    changed = np.abs(with_robot - without).max(axis=2) > 0.1
    fraction = changed.mean()
    assert fraction > 0.02, f"robot pixels: {fraction:.3%}"
    # Its pixels sit in the middle of the view, where the camera looks.
    ys, xs = np.nonzero(changed)
    assert 150 < xs.mean() < 650 and 100 < ys.mean() < 500


# ---------------------------------------------------------------------- the plot
def test_plot_has_the_expected_axes_and_is_a_png(talos_run, tmp_path):
    out = tmp_path / "plot.png"
    fig = viz.plot_result(talos_run, out)
    err_ax, time_ax = fig.axes[:2]
    assert err_ax.get_title() == "Task errors"
    assert err_ax.get_xlabel() == "time [s]" and err_ax.get_ylabel() == "error (task units)"
    assert err_ax.get_yscale() == "log"
    labels = [
        line.get_label() for line in err_ax.get_lines() if not line.get_label().startswith("_")
    ]
    tasks = talos_run.scenario.tasks
    assert labels == [
        f"{n} (level {talos_run.scenario.stack.level_of(t)})" for n, t in tasks.items()
    ]
    assert time_ax.get_title() == "Solve time per step"
    assert time_ax.get_ylabel() == "solve time [ms]" and time_ax.get_xlabel() == "time [s]"
    steps = time_ax.get_lines()[0]
    assert len(steps.get_xdata()) == talos_run.steps
    np.testing.assert_allclose(steps.get_ydata(), talos_run.solve_times * 1e3)
    assert "talos_reach" in fig._suptitle.get_text()

    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    import matplotlib.image

    img = matplotlib.image.imread(out)
    assert img.shape[:2] == (round(6.5 * 110), round(9 * 110))
    assert img[..., :3].std() > 0.05  # something was drawn
    assert viz.write_plot(talos_run, tmp_path / "again.png").stat().st_size > 10_000
