"""Batch IK on Ray: the answers equal the serial ones bit for bit, whatever the workers, the
chunks or a worker killed mid-run."""

from __future__ import annotations

import functools
import os
import signal
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import cached_robot

import wbik


def _problem(n: int, seed: int = 2):
    robot = cached_robot("panda")
    frame = robot.frames["end_effectors"][0]
    data = robot.model.createData()
    rng = np.random.default_rng(seed)
    goals = []
    for _ in range(n):
        pin.framesForwardKinematics(robot.model, data, robot.random_configuration(rng))
        goals.append(data.oMf[robot.frame_id(frame)].homogeneous.copy())
    return robot, frame, np.array(goals)


def _stack(
    robot: wbik.Robot, frame: str, marker: str | None = None, driver: int | None = None
) -> wbik.Stack:
    """The batch's stack; with ``marker``, the first worker process (not ``driver``) to build
    it is killed (SIGKILL) as its chunk starts: a worker that dies mid-run."""
    if marker is not None and os.getpid() != driver and not os.path.exists(marker):
        Path(marker).write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return wbik.Stack(levels=[[wbik.FrameTask(frame)]])


def test_ray_batch_equals_the_serial_batch(ray_cluster):
    robot, frame, goals = _problem(3000)
    stack = _stack(robot, frame)
    kw = dict(tolerance=1e-5, restarts=20)
    serial = wbik.solve_ik_batch(robot, stack, goals, rng=np.random.default_rng(7), **kw)
    seen = []
    for workers, chunk in ((2, 250), (1, 1000)):
        out = wbik.solve_ik_batch(
            robot, stack, goals, rng=np.random.default_rng(7), workers=workers,
            chunk_size=chunk, progress=lambda d, t: seen.append((d, t)), **kw,
        )  # fmt: skip
        np.testing.assert_array_equal(out.q, serial.q)
        np.testing.assert_array_equal(out.success, serial.success)
        np.testing.assert_array_equal(out.errors, serial.errors)
        np.testing.assert_array_equal(out.iterations, serial.iterations)
    assert seen[-1] == (3000, 3000)
    # The answers are true: Pinocchio's forward kinematics puts the frame on its goal.
    data = robot.model.createData()
    fid = robot.frame_id(frame)
    assert serial.success.mean() >= 0.999
    for i in np.flatnonzero(serial.success)[::50]:
        pin.framesForwardKinematics(robot.model, data, serial.q[i])
        err = np.abs(pin.log6(pin.SE3(goals[i]).actInv(data.oMf[fid])).vector).max()
        assert err <= 1e-5 and err == pytest.approx(serial.errors[i, 0], rel=1e-6, abs=1e-12)


def test_a_killed_worker_changes_nothing(ray_cluster, tmp_path):
    """A worker killed (SIGKILL) as it starts a chunk: Ray runs the chunk again, and the
    output equals the serial run's bit for bit."""
    ray_cluster.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    robot, frame, goals = _problem(800, seed=5)
    marker = tmp_path / "killed"
    serial = wbik.solve_ik_batch(
        robot, _stack(robot, frame), goals, rng=np.random.default_rng(1), restarts=5
    )
    factory = functools.partial(_stack, frame=frame, marker=str(marker), driver=os.getpid())
    out = wbik.solve_ik_batch(
        robot, factory, goals, rng=np.random.default_rng(1), restarts=5, workers=2,
        chunk_size=100,
    )  # fmt: skip
    assert marker.exists() and int(marker.read_text()) != os.getpid()  # a worker died
    np.testing.assert_array_equal(out.q, serial.q)
    np.testing.assert_array_equal(out.success, serial.success)


def test_bad_items_are_reported_on_ray_too(ray_cluster):
    robot, frame, goals = _problem(40, seed=9)
    stack = _stack(robot, frame)
    goals[[4, 31], 1, 3] = np.nan
    kw = dict(rng=np.random.default_rng(2), restarts=10)
    serial = wbik.solve_ik_batch(robot, stack, goals, **kw)
    kw["rng"] = np.random.default_rng(2)
    out = wbik.solve_ik_batch(robot, stack, goals, workers=2, chunk_size=8, **kw)
    assert sorted(out.invalid) == [4, 31] and out.invalid == serial.invalid
    np.testing.assert_array_equal(out.q, serial.q)
    assert not out.success[[4, 31]].any() and out.success.sum() == 38


def test_bad_settings_and_no_ray(monkeypatch):
    robot, frame, goals = _problem(3)
    stack = _stack(robot, frame)
    with pytest.raises(wbik.InvalidInputError, match="workers must be a positive integer"):
        wbik.solve_ik_batch(robot, stack, goals, workers=0)
    with pytest.raises(wbik.InvalidInputError, match="chunk_size must be >= 1"):
        wbik.solve_ik_batch(robot, stack, goals, chunk_size=0)
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(wbik.MissingDependencyError, match=r"wbik\[distributed\]"):
        wbik.solve_ik_batch(robot, stack, goals, workers=2)
