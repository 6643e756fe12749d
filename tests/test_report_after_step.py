"""StepResult.errors_after(): each task's error after the step, at q + dq, against Pinocchio
measured by hand and against the next step's own report; measuring moves no state."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

import wbik


def _talos():
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    feet = [wbik.FrameTask(f, name=f) for f in ("left_sole_link", "right_sole_link")]
    hand = wbik.FrameTask("gripper_left_joint", name="hand")
    com = wbik.CoMTask(name="com")
    posture = wbik.PostureTask(cost=0.1, name="posture")
    for t in (*feet, hand, com):
        t.set_target_from_configuration(conf)
    goal = conf.frame_pose("gripper_left_joint")
    goal.translation += np.array([0.15, 0.05, 0.1])
    hand.set_target(goal)
    com.set_target(conf.com + [0.0, 0.0, -0.03])
    posture.set_target(robot.q_ref)
    return conf, wbik.Stack(hard=feet, levels=[[hand, com], [posture]]), hand, com


def test_errors_after_are_the_errors_at_q_plus_dq():
    conf, stack, hand, com = _talos()
    solver = wbik.Solver(stack, "daqp")
    result = solver.step(conf, 0.01)
    after = result.errors_after()
    # By hand, with Pinocchio at the integrated configuration.
    model = conf.robot.model
    q1 = pin.integrate(model, conf.q, result.dq)
    data = model.createData()
    pin.framesForwardKinematics(model, data, q1)
    oMf = data.oMf[model.getFrameId("gripper_left_joint")]
    assert np.isclose(
        after["hand"],
        np.linalg.norm(pin.log6(hand.target.actInv(oMf)).vector),
        rtol=1e-12,
        atol=1e-15,
    )
    c1 = pin.centerOfMass(model, data, q1)
    assert np.isclose(after["com"], np.linalg.norm(c1 - com.target), rtol=1e-12, atol=1e-15)
    # Before the step the hand was 19 cm off; after one step it is less, and it is what the
    # next step reports as its error before it.
    before = result.tasks["hand"].error
    assert after["hand"] < before
    conf.integrate_inplace(result.velocity, 0.01)
    nxt = solver.step(conf, 0.01)
    for name in ("hand", "com", "left_sole_link", "posture"):
        assert np.isclose(nxt.tasks[name].error, after[name], rtol=1e-9, atol=1e-13), name


def test_measuring_after_the_step_moves_no_state():
    """The same motion, bit for bit, whether errors_after() is called at every step or not
    (the collision task's exact distances put coal's warm starts back)."""
    runs = []
    for measure in (False, True):
        scenario = wbik.load_stack("panda_obstacle")
        solver, conf = scenario.make_solver("daqp"), scenario.configuration()
        out, shortfall = [], []
        for k in range(60):
            scenario.set_targets((k + 1) * scenario.dt)
            r = solver.step(conf, scenario.dt)
            if measure:
                shortfall.append(r.errors_after()["avoid"])
            out.append(r.velocity.copy())
            conf.integrate_inplace(r.velocity, scenario.dt)
        runs.append(np.array(out))
        if measure:
            assert max(shortfall) == 0.0  # 2 cm kept from the box at every step
    assert runs[0].tobytes() == runs[1].tobytes()
