"""The support polygon's native rows (CoMPolygonTask, kind 6 of src/native/task_rows.cpp) against
the task's Python rows, and the hull's collinear corners."""

from __future__ import annotations

import numpy as np
import pytest
from _wbik_helpers import cached_robot

import wbik
from wbik.cascade.layout import RowLayout
from wbik.tasks.com_polygon_task import convex_hull_2d


def _native_and_python(robot, tasks, conf):
    """The rows ``(J, lo, hi)`` of one inequality level of ``tasks``, written natively and in
    Python (the reference), at ``conf``."""
    out = []
    for native in (True, False):
        layout = RowLayout([list(tasks)], robot.nv)
        if native:
            layout.use_native_rows(robot)
            assert layout.native_rows is not None
            assert all(layout.native_rows.index(t) is not None for t in tasks)
            assert not layout.python_tasks
        layout.fill(conf, 0.01, native=native)
        J, lo, hi, _w = layout.arrays
        out.append((J.copy(), lo.copy(), hi.copy()))
    return out


@pytest.mark.parametrize("name", ["talos", "g1"])
def test_native_polygon_rows_are_the_tasks(name):
    """Random configurations (the feet anywhere, so the hull takes every shape), a gain below 1,
    a two-sided band with one open entry: J, lo and hi equal the Python task's to 1e-12, the
    padding rows included (e = -1, J = 0)."""
    robot = cached_robot(name)
    feet = robot.frames["feet"]
    rng = np.random.default_rng(3)
    band = wbik.CoMPolygonTask(
        feet, foot_size=(0.22, 0.12), margin=0.015, gain=0.7,
        lower=np.r_[-0.3, -np.inf, np.full(6, -0.2)], upper=0.0, name="band",
    )  # fmt: skip
    plain = wbik.CoMPolygonTask(feet, margin=-0.01, name="plain")
    for task in (band, plain):
        task.bind(robot)
    for i in range(21):
        # first the reference posture: the soles side by side, their inner corners on the
        # hull's front and back edges (dropped on both sides: a rectangle, 4 rows)
        q = robot.q_ref if i == 0 else robot.random_configuration(rng)
        conf = wbik.Configuration(robot, q)
        if i == 0:
            assert len(plain.halfplanes(conf)[1]) == 4
        (Jn, lon, hin), (Jp, lop, hip) = _native_and_python(robot, [band, plain], conf)
        np.testing.assert_allclose(Jn, Jp, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(np.isinf(lon), np.isinf(lop))
        np.testing.assert_allclose(lon, lop, rtol=0, atol=1e-12)
        np.testing.assert_allclose(hin, hip, rtol=0, atol=1e-12)
        # the padding rows: all-zero Jacobians with the bound gain * (0 - (-1))
        k = len(plain.halfplanes(conf)[1])
        assert k < plain.dim
        np.testing.assert_array_equal(Jn[band.dim + k :], 0.0)
        np.testing.assert_allclose(hin[band.dim + k :], 1.0, atol=0)


def test_native_polygon_follows_its_settings():
    """A new sole size, margin or contact set (same count) reaches the native rows at once: the
    cached polygon is rebuilt, as the Python task rebuilds its own."""
    robot = cached_robot("talos")
    feet = robot.frames["feet"]
    task = wbik.CoMPolygonTask(feet)
    task.bind(robot)
    conf = wbik.Configuration(robot)
    layout = RowLayout([[task]], robot.nv)
    layout.use_native_rows(robot)
    ref = RowLayout([[task]], robot.nv)

    def rows(lay, native):
        lay.fill(conf, 0.01, native=native)
        return lay.arrays[0].copy(), lay.arrays[2].copy()

    before = rows(layout, True)
    for change in (
        lambda: setattr(task, "foot_size", (0.3, 0.2)),
        lambda: setattr(task, "margin", 0.05),
        lambda: task.set_contacts([feet[0], feet[0]]),
    ):
        change()
        J_native, hi_native = rows(layout, True)
        J_ref, hi_ref = rows(ref, False)
        np.testing.assert_allclose(J_native, J_ref, atol=1e-12)
        np.testing.assert_allclose(hi_native, hi_ref, atol=1e-12)
        assert np.abs(hi_native - before[1]).max() > 1e-3  # the change shows
        before = (J_native, hi_native)
    with pytest.raises(wbik.InvalidInputError, match="foot_size"):
        task.foot_size = (0.2, -0.1)
    with pytest.raises(ValueError, match="read-only"):
        task.foot_size[0] = 1.0


def test_hull_drops_collinear_corners():
    """Two soles side by side, aligned: the hull is the rectangle around both (4 corners), also
    when round-off moves the inner front and back corners off the line by 1e-16 m either way."""
    hl, hw = 0.1, 0.05
    soles = []
    for y in (0.1, -0.1):
        soles += [(hl, y + hw), (hl, y - hw), (-hl, y - hw), (-hl, y + hw)]
    pts = np.array(soles)
    expected = {(-0.1, -0.15), (0.1, -0.15), (0.1, 0.15), (-0.1, 0.15)}
    rng = np.random.default_rng(0)
    for _ in range(50):
        noisy = pts.copy()
        noisy += rng.choice([-1e-16, 0.0, 1e-16], size=pts.shape)
        V = convex_hull_2d(noisy)
        assert len(V) == 4
        assert {tuple(np.round(v, 12).tolist()) for v in V} == expected


def test_native_polygon_cache_is_the_tasks():
    """The native rows keep their polygon exactly as long as the Python task keeps its own: a
    contact motion under the recompute tolerance keeps both (the rows still equal, the cached
    polygon's), one over it, a new sole size or the task bound again makes both anew."""
    robot = cached_robot("talos")
    feet = robot.frames["feet"]
    task = wbik.CoMPolygonTask(feet, recompute_tolerance=0.05)
    task.bind(robot)
    native_layout = RowLayout([[task]], robot.nv)
    native_layout.use_native_rows(robot)
    python_layout = RowLayout([[task]], robot.nv)

    def same_rows(q):
        conf = wbik.Configuration(robot, q)
        native_layout.fill(conf, 0.01, native=True)
        python_layout.fill(conf, 0.01)
        for a, b in zip(native_layout.arrays[:3], python_layout.arrays[:3]):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
        return python_layout.arrays[2].copy()

    def offsets(q):  # the Python task's cached (or new) half-planes' offsets
        return task.halfplanes(wbik.Configuration(robot, q))[1].copy()

    q = robot.q_ref.copy()
    same_rows(q)
    h0 = offsets(q)
    q[0] += 0.01  # the base and both feet 1 cm forward: under the tolerance, the same polygon
    same_rows(q)  # (the native rows use the cached polygon too: they equal the task's)
    np.testing.assert_array_equal(offsets(q), h0)
    task.bind(robot)  # bound again: both forget it, and the polygon is 1 cm forward
    same_rows(q)
    assert np.abs(offsets(q) - h0).max() > 5e-3
    h1 = offsets(q)
    task.foot_size = (0.2000001, 0.1)  # a new sole, however small the change: anew on both
    same_rows(q)
    assert 0 < np.abs(offsets(q) - h1).max() < 1e-6
    q[0] += 0.06  # over the tolerance: anew on both
    same_rows(q)
    assert np.abs(offsets(q) - h1).max() > 0.05
