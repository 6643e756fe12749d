"""Solvers in threads: independent solvers step as they would one after another.

Reference, independent of what is tested: the same runs made one after another in the main
thread. Every run drives a hand frame towards a target out of reach (plus the posture), so the
joint velocity limits bind and levels go through their QPs; TALOS also holds both feet (hard).

ProxQP is not bitwise reproducible, even in one thread: its answers change in their last
bits with the heap layout (a fresh process, memory freed by earlier runs), and an answer its
tolerance leaves uncertified by polishing carries those bits into the trajectory. The thread
comparison therefore holds ProxQP runs bitwise up to the first step with such an answer.
"""

from __future__ import annotations

import io
import os
import sys
import threading
import time
import warnings

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.qp.base import QuietStdout

DT = 0.01
BACKENDS = [b for b in ("proxqp", "osqp", "daqp") if b in wbik.available_backends()]


def _problem(robot_name: str, qp: str, collision: bool = False, robot=None):
    """(solver, configuration): hand target out of reach at level 1, posture at level 2."""
    robot = wbik.load_robot(robot_name) if robot is None else robot
    conf = wbik.Configuration(robot)
    hard = []
    if robot.base == "free_flyer":
        hard = [wbik.FrameTask(f, name=f"foot {f}") for f in robot.frames["feet"]]
        for foot in hard:
            foot.set_target_from_configuration(conf)
    frame = robot.frame("end_effectors")
    T = conf.frame_pose(frame)
    if collision:
        sphere = wbik.Obstacle.sphere(0.1, T.translation + [0.3, 0.0, 0.0], name="ball")
        with warnings.catch_warnings():  # pairs already near at the reference posture
            warnings.simplefilter("ignore", wbik.collision.CollisionPairWarning)
            avoid = wbik.CollisionAvoidanceTask(obstacles=[sphere])
            avoid.bind(robot)
        hard.append(avoid)
    hand = wbik.FrameTask(frame, name="hand")
    hand.set_target(pin.SE3(T.rotation, T.translation + np.array([1.5, 0.5, 0.5])))
    posture = wbik.PostureTask(cost=1e-2)
    posture.set_target(robot.q_ref)
    stack = wbik.Stack(hard=hard, levels=[[hand], [posture]])
    return wbik.Solver(stack, qp=qp), conf


def _run(solver, conf, steps: int, out: list | None = None) -> list:
    """``steps`` steps integrated in place; per step (velocity, level infos)."""
    out = [] if out is None else out
    for _ in range(steps):
        res = solver.step(conf, DT)
        conf.integrate_inplace(res.velocity, DT)
        out.append((res.velocity.copy(), [(i.method, i.qp_status) for i in res.levels]))
    return out


# ---------------------------------------------------------------------- threads
def test_quiet_stdout_mutes_the_solving_threads_only(capfd):
    """Blocks overlapping across threads mute only their own threads; every other write (a
    print from another thread, a raw write on fd 1) arrives; the stream is restored after."""
    original = sys.stdout
    a_in, c_in, a_out, b_done = (threading.Event() for _ in range(4))

    def a():
        with QuietStdout():
            print("muted-a1")
            a_in.set()
            c_in.wait()
            print("muted-a2")
        a_out.set()

    def c():
        a_in.wait()
        with QuietStdout():
            with QuietStdout():  # nested in one thread
                print("muted-c1")
            c_in.set()
            a_out.wait()  # a has left: c's block still mutes c
            print("muted-c2")
            b_done.wait()

    def b():
        c_in.wait()
        for k in range(5):
            print(f"kept-{k}")
            os.write(1, f"raw-{k}\n".encode())
        b_done.set()

    threads = [threading.Thread(target=f) for f in (a, b, c)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert sys.stdout is original
    print("after")
    os.write(1, b"raw-after\n")
    out = capfd.readouterr().out
    assert "muted" not in out
    for k in range(5):
        assert f"kept-{k}\n" in out and f"raw-{k}\n" in out
    assert "after\n" in out and "raw-after\n" in out


def test_quiet_stdout_leaves_a_replaced_stream_alone():
    """Someone replacing sys.stdout during a block keeps their stream after it."""
    original, theirs = sys.stdout, io.StringIO()
    try:
        with QuietStdout():
            sys.stdout = theirs
        assert sys.stdout is theirs
    finally:
        sys.stdout = original


def test_lazy_geometry_loads_once_across_threads():
    """Threads asking a shared robot for its geometry at once get one model, loaded once."""
    calls = []

    def slow_loader(kind):
        calls.append(kind)
        time.sleep(0.05)  # long enough for every thread to arrive while it loads
        return pin.GeometryModel()

    ur5 = wbik.load_robot("ur5")
    robot = wbik.Robot(ur5.model, geometry_loader=slow_loader)
    got = []
    threads = [threading.Thread(target=lambda: got.append(robot.collision_model)) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert calls == [pin.COLLISION] and len(got) == 4 and all(g is got[0] for g in got)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("robot_name", ["ur5", "talos"])
def test_threads_step_as_sequential_runs(robot_name, backend, capfd):
    """Two solvers on two configurations of one robot, in two threads at once, give the steps
    of the same runs made one after another; the process's stdout still works after."""
    steps = 30
    reference = _run(*_problem(robot_name, backend), steps)
    assert sum(m == "qp" for _, infos in reference for m, _ in infos) >= steps  # QPs solved
    runs: list[list] = [[], []]
    problems = [_problem(robot_name, backend) for _ in runs]
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)  # interleave the threads finely
    try:
        threads = [
            threading.Thread(target=_run, args=(*p, steps, out)) for p, out in zip(problems, runs)
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join(120)
    finally:
        sys.setswitchinterval(interval)
    uncertified = next(
        (
            k
            for k, (_, infos) in enumerate(reference)
            if any(s.startswith("PROXQP") and "polished" not in s for _, s in infos)
        ),
        steps,
    )
    for run in runs:
        assert len(run) == steps
        differ = [k for k in range(steps) if not np.array_equal(run[k][0], reference[k][0])]
        if backend == "proxqp":  # bitwise up to its first uncertified answer (module notes)
            assert not differ or differ[0] >= uncertified, (differ[0], uncertified)
        else:
            assert not differ, differ[:3]
    print("print after the threads")
    os.write(1, b"raw write after the threads\n")
    out = capfd.readouterr().out
    assert "print after the threads\n" in out
    assert "raw write after the threads\n" in out
    assert "Polishing not needed" not in out  # osqp's C print dropped, on every thread
