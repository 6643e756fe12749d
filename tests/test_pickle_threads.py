"""Solvers in threads, and robots, configurations, stacks and solvers through pickle.

References, independent of what is tested:

* threads: the same runs made one after another in the main thread;
* copies (``pickle``, ``copy.deepcopy``, cloudpickle, a spawned ``multiprocessing`` worker):
  the original objects continuing from the state they were copied in. A copy's QP backends
  start cold (see the Solver notes), so for warm-started backends (OSQP, ProxQP) the original
  continues after its backends are reset; the stateless DAQP continues untouched.

Every run drives a hand frame towards a target out of reach (plus the posture), so the joint
velocity limits bind and levels go through their QPs; TALOS also holds both feet (hard) and,
in the collision case, a collision avoidance task (self-collision, and a sphere by the hand).

ProxQP is not bitwise reproducible, even in one thread: its answers change in their last
bits with the heap layout (a fresh process, memory freed by earlier runs), and an answer its
tolerance leaves uncertified by polishing carries those bits into the trajectory. The thread
comparison therefore holds ProxQP runs bitwise up to the first step with such an answer.
"""

from __future__ import annotations

import copy
import io
import multiprocessing as mp
import os
import pickle
import sys
import threading
import time
import warnings

import coal
import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.qp.base import QuietStdout

DT = 0.01
BACKENDS = [b for b in ("proxqp", "osqp", "daqp") if b in wbik.available_backends()]
# The stateless exact backend when installed: its copies continue bit for bit.
EXACT = "daqp" if "daqp" in BACKENDS else "osqp"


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
    # Undamped: every saturated step is a QP, which is what the threads must exercise.
    return wbik.Solver(stack, qp=qp, smoothing=False), conf


def _run(solver, conf, steps: int, out: list | None = None) -> list:
    """``steps`` steps integrated in place; per step (velocity, level infos)."""
    out = [] if out is None else out
    for _ in range(steps):
        res = solver.step(conf, DT)
        conf.integrate_inplace(res.velocity, DT)
        out.append((res.velocity.copy(), [(i.method, i.qp_status) for i in res.levels]))
    return out


def _velocities(run: list) -> np.ndarray:
    return np.array([v for v, _ in run])


def _reset_backends(solver) -> None:
    """What a copy of ``solver`` starts with: QP backends (and fallbacks) without warm starts."""
    solver.reset_warm_starts()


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


# ---------------------------------------------------------------------- pickling and copies
def _copies(obj):
    """(how, copy) through each available route."""
    out = [("pickle", pickle.loads(pickle.dumps(obj))), ("deepcopy", copy.deepcopy(obj))]
    try:
        import cloudpickle
    except ImportError:
        return out
    return [*out, ("cloudpickle", cloudpickle.loads(cloudpickle.dumps(obj)))]


@pytest.mark.parametrize("robot_name", ["ur5", "talos"])
def test_registry_robot_travels_as_its_name(robot_name):
    robot = wbik.load_robot(robot_name)
    blob = pickle.dumps(robot)
    assert len(blob) < 1000  # the recipe, not the model
    for how, other in _copies(robot):
        assert other is robot, how  # loaded once per process, shared
    assert copy.copy(robot) is robot


def test_urdf_robot_rebuilds_from_its_file():
    spec = wbik.robot.robot_spec("ur5")
    erd = wbik.robot.example_robot_data_dir()
    robot = wbik.Robot.from_urdf(
        erd / spec["urdf"], frames=spec["frames"], joint_values=spec["reference_posture"]["joints"]
    )
    first = pickle.loads(pickle.dumps(robot))
    assert first is not robot and pickle.loads(pickle.dumps(robot)) is first  # once per process
    assert first.model == robot.model
    assert np.array_equal(first.q_ref, robot.q_ref) and first.frames == robot.frames
    assert first.name == robot.name == "ur5_robot"
    assert first.collision_model.ngeoms == robot.collision_model.ngeoms > 0
    a, b = _problem("ur5", EXACT, robot=robot), _problem("ur5", EXACT, robot=first)
    assert np.array_equal(_velocities(_run(*a, 10)), _velocities(_run(*b, 10)))


def test_robot_from_a_bare_model_carries_the_model():
    """TALOS's model (infinite base velocity limits, which Pinocchio's own pickling cannot read
    back) in a Robot built from the model alone; a UR5 with a lambda geometry loader."""
    talos = wbik.load_robot("talos")
    bare = wbik.Robot(
        talos.model, name="bare", base="free_flyer", frames=talos.frames, q_ref=talos.q_ref
    )
    for how, other in _copies(bare) + [("second", pickle.loads(pickle.dumps(bare)))]:
        if how == "deepcopy":
            assert other is bare
            continue
        assert other is not bare and other.model == talos.model, how
        assert np.array_equal(other.velocity_limit, talos.velocity_limit)  # inf included
        assert np.isinf(other.model.velocityLimit[:6]).all()
        assert np.array_equal(other.q_ref, talos.q_ref) and other.frames == talos.frames
    ur5 = wbik.load_robot("ur5")
    for loader in (_box_geometry, lambda kind: _box_geometry(kind)):
        robot = wbik.Robot(ur5.model, frames=ur5.frames, geometry_loader=loader)
        blob = pickle.dumps(robot)
        other = pickle.loads(blob)
        # A module-level loader travels as itself; a lambda cannot: what it loads does.
        assert (other._geometry_loader is loader) == (loader is _box_geometry)
        assert ("wbik-box" in str(blob)) == (loader is not _box_geometry)
        for kind in (pin.COLLISION, pin.VISUAL):
            assert [g.name for g in other.geometry(kind).geometryObjects] == [f"wbik-box-{kind}"]


def _box_geometry(kind) -> pin.GeometryModel:
    """A one-box geometry model on the UR5's last joint (a picklable loader)."""
    gm = pin.GeometryModel()
    box = pin.GeometryObject(f"wbik-box-{kind}", 6, 0, pin.SE3.Identity(), coal.Box(0.1, 0.1, 0.1))
    gm.addGeometryObject(box)
    return gm


@pytest.mark.parametrize("robot_name", ["ur5", "talos"])
def test_configuration_copies_have_the_same_kinematics(robot_name):
    solver, conf = _problem(robot_name, EXACT)
    _run(solver, conf, 3)
    frame = conf.robot.frame("end_effectors")
    for how, other in _copies(conf):
        assert other.robot is conf.robot and other is not conf, how
        assert np.array_equal(other.q, conf.q)
        assert other.frame_pose(frame) == conf.frame_pose(frame)
        assert np.array_equal(other.frame_jacobian(frame), conf.frame_jacobian(frame))
        assert np.array_equal(other.com, conf.com)


# (robot, backend, collision); the copies of warm-started backends continue like the original
# once its backends are reset.
CASES = [
    ("ur5", EXACT, False),
    ("talos", EXACT, True),
    ("ur5", "osqp", False),
    ("talos", "osqp", False),
    ("ur5", "proxqp", False),
]


@pytest.mark.parametrize(("robot_name", "backend", "collision"), CASES)
def test_solver_and_configuration_copies_continue_identically(robot_name, backend, collision):
    if backend not in BACKENDS:
        pytest.skip(f"{backend} not installed")
    solver, conf = _problem(robot_name, backend, collision)
    _run(solver, conf, 5)
    copies = _copies((solver, conf))
    v_prev = solver.v_prev.copy()
    if backend != "daqp":
        _reset_backends(solver)
    reference = _velocities(_run(solver, conf, 20))
    for how, (s, c) in copies:
        assert all(t.robot is c.robot for t in s.stack.tasks), how  # one robot in one pickle
        assert np.array_equal(s.v_prev, v_prev), how
        assert np.array_equal(_velocities(_run(s, c, 20)), reference), how
    if collision:  # the scenario exercised the collision rows
        assert solver.stack.hard[-1].active_pairs


def test_every_task_kind_continues_identically():
    """Each task kind (native manipulability kernels, CoM polygon cache, relative frames, a
    joint task, damping) and the acceleration limits (which read ``v_prev``) survive a round
    trip: the copies continue exactly as the original."""
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    feet = [wbik.FrameTask(f) for f in robot.frames["feet"]]
    for foot in feet:
        foot.set_target_from_configuration(conf)
    left, right = robot.frames["end_effectors"][:2]
    hands = wbik.RelativeFrameTask(left, right)
    hands.set_target_from_configuration(conf)
    com = wbik.CoMTask(mask=[True, True, False])
    com.set_target(conf.com + [0.0, 0.05, 0.0])
    posture = wbik.PostureTask(cost=1e-2)
    posture.set_target(robot.q_ref)
    levels = [
        [wbik.CoMPolygonTask(robot.frames["feet"], foot_size=(0.2, 0.1), margin=0.02)],
        [wbik.ManipulabilityTask(left), wbik.ManipulabilityConstraint(right, 1e-6), hands],
        [com, wbik.JointTask({"arm_left_1_joint": 0.5})],
        [posture, wbik.DampingTask(cost=1e-3)],
    ]
    limits = [wbik.JointLimits(), wbik.VelocityLimits(), wbik.AccelerationLimits(20.0)]
    solver = wbik.Solver(wbik.Stack(hard=feet, levels=levels, limits=limits), qp=EXACT)
    _run(solver, conf, 5)
    copies = _copies((solver, conf))
    if EXACT != "daqp":
        _reset_backends(solver)
    reference = _run(solver, conf, 20)
    assert any(m == "qp" for _, infos in reference for m, _ in infos)
    for how, (s, c) in copies:
        assert np.array_equal(_velocities(_run(s, c, 20)), _velocities(reference)), how


def test_stack_copied_alone_steps_as_the_original():
    """A stack (with a stepped collision task) copied alone and solved by a new solver steps
    as the original stack under a new solver, from the same configuration."""
    solver, conf = _problem("talos", EXACT, collision=True)
    _run(solver, conf, 5)
    copies = _copies(solver.stack)
    reference = _velocities(_run(wbik.Solver(solver.stack, qp=EXACT), conf.copy(), 15))
    for how, stack in copies:
        assert stack.shape == solver.stack.shape, how
        got = _velocities(_run(wbik.Solver(stack, qp=EXACT), conf.copy(), 15))
        assert np.array_equal(got, reference), how


def test_solver_pickled_apart_from_its_configuration():
    """Pickled separately, a solver and its configuration meet again in the registry robot."""
    solver, conf = _problem("talos", EXACT, collision=True)
    _run(solver, conf, 5)
    s, c = pickle.loads(pickle.dumps(solver)), pickle.loads(pickle.dumps(conf))
    assert c.robot is conf.robot and all(t.robot is c.robot for t in s.stack.tasks)
    reference = _velocities(_run(solver, conf, 15))
    assert np.array_equal(_velocities(_run(s, c, 15)), reference)


def _continue_in_child(solver, conf, steps: int) -> list:
    return [v for v, _ in _run(solver, conf, steps)]


def test_spawned_worker_continues_the_run():
    """(solver, configuration) sent to a spawned process continue there as in the parent."""
    problems = [_problem("talos", EXACT, collision=True), _problem("ur5", "osqp")]
    for p in problems:
        _run(*p, 5)
    with mp.get_context("spawn").Pool(1) as pool:
        jobs = [pool.apply_async(_continue_in_child, (*p, 20)) for p in problems]
        children = [np.array(job.get(timeout=120)) for job in jobs]
    _reset_backends(problems[1][0])  # osqp starts cold in the child
    for (solver, conf), child in zip(problems, children):
        assert np.array_equal(child, _velocities(_run(solver, conf, 20)))
