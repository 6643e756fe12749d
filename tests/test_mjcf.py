"""MJCF loading (Robot.from_mjcf) against closed-form planar kinematics.

Pinocchio's MJCF parser names joints after the MJCF ``joint`` elements, gives each body a
``BODY`` frame with the body's name on its parent joint, and turns each ``site`` into an
``OP_FRAME`` with the site's name; a body without joints is welded to its parent (a
``FIXED_JOINT`` frame ``<body>_fixed`` plus its ``BODY`` frame).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

import wbik

L1, L2 = 0.3, 0.25

#: Two-link arm in the x-y plane, hinges about z; the shoulder range is in degrees (MJCF default).
PLANAR = f"""
<mujoco model="planar2">
  <worldbody>
    <body name="upper" pos="0 0 0">
      <joint name="shoulder" type="hinge" axis="0 0 1" limited="true" range="-90 120"/>
      <geom type="capsule" fromto="0 0 0 {L1} 0 0" size="0.02"/>
      <body name="lower" pos="{L1} 0 0">
        <joint name="elbow" type="hinge" axis="0 0 1"/>
        <geom type="capsule" fromto="0 0 0 {L2} 0 0" size="0.02"/>
        <site name="ee_site" pos="{L2} 0 0"/>
        <body name="hand" pos="{L2} 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

FLOATING = f"""
<mujoco model="floating2">
  <worldbody>
    <body name="torso" pos="0 0 1">
      <freejoint name="root"/>
      <geom type="box" size="0.1 0.1 0.1"/>
      <body name="upper">
        <joint name="shoulder" type="hinge" axis="0 0 1"/>
        <geom type="capsule" fromto="0 0 0 {L1} 0 0" size="0.02"/>
        <body name="lower" pos="{L1} 0 0">
          <joint name="elbow" type="hinge" axis="0 0 1"/>
          <geom type="capsule" fromto="0 0 0 {L2} 0 0" size="0.02"/>
          <site name="ee_site" pos="{L2} 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def planar_fk(q1: float, q2: float) -> tuple[np.ndarray, float]:
    """End-effector position [m] and heading [rad] of the two-link planar arm."""
    x = L1 * math.cos(q1) + L2 * math.cos(q1 + q2)
    y = L1 * math.sin(q1) + L2 * math.sin(q1 + q2)
    return np.array([x, y, 0.0]), q1 + q2


@pytest.fixture
def planar(tmp_path) -> wbik.Robot:
    path = tmp_path / "planar2.xml"
    path.write_text(PLANAR)
    return wbik.Robot.from_mjcf(path, frames={"end_effectors": ["ee_site"]})


def test_planar_names_and_base(planar):
    assert planar.base == "fixed"
    assert planar.name == "planar2"
    assert planar.nq == planar.nv == 2
    assert planar.joint_names == ["shoulder", "elbow"]
    frames = {f.name: f for f in planar.model.frames}
    assert frames["upper"].type == pin.FrameType.BODY
    assert frames["lower"].type == pin.FrameType.BODY
    assert frames["ee_site"].type == pin.FrameType.OP_FRAME
    assert frames["hand"].type == pin.FrameType.BODY
    assert frames["ee_site"].parentJoint == frames["hand"].parentJoint == planar.joint_id("elbow")


def test_planar_limits_come_in_radians(planar):
    # Only the shoulder has a range; the unlimited elbow is left out of the limited set.
    np.testing.assert_array_equal(planar.limited_q, [0])
    np.testing.assert_allclose(planar.lower, [-math.pi / 2], rtol=0, atol=1e-15)
    np.testing.assert_allclose(planar.upper, [2 * math.pi / 3], rtol=0, atol=1e-15)


@pytest.mark.parametrize("frame", ["ee_site", "hand"])
def test_planar_fk_matches_closed_form(planar, frame):
    model, data = planar.model, planar.model.createData()
    fid = planar.frame_id(frame)
    rng = np.random.default_rng(0)
    for _ in range(100):
        q = rng.uniform(-math.pi, math.pi, 2)
        pin.framesForwardKinematics(model, data, q)
        position, heading = planar_fk(*q)
        pose = data.oMf[fid]
        np.testing.assert_allclose(pose.translation, position, rtol=0, atol=1e-12)
        c, s = math.cos(heading), math.sin(heading)
        np.testing.assert_allclose(
            pose.rotation, [[c, -s, 0], [s, c, 0], [0, 0, 1]], rtol=0, atol=1e-12
        )


def test_planar_jacobian_matches_closed_form(planar):
    model, data = planar.model, planar.model.createData()
    fid = planar.frame_id("ee_site")
    q = np.array([0.4, -1.1])
    J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s12, c12 = math.sin(q.sum()), math.cos(q.sum())
    expected = [[-L1 * s1 - L2 * s12, -L2 * s12], [L1 * c1 + L2 * c12, L2 * c12]]
    np.testing.assert_allclose(J[:2], expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(J[5], [1.0, 1.0], rtol=0, atol=1e-15)


def test_freejoint_root_is_a_free_flyer(tmp_path):
    path = tmp_path / "floating2.xml"
    path.write_text(FLOATING)
    robot = wbik.Robot.from_mjcf(path)
    assert robot.base == "free_flyer"
    assert robot.joint_names == ["root", "shoulder", "elbow"]
    assert robot.model.joints[1].shortname() == "JointModelFreeFlyer"
    assert (robot.nq, robot.nv) == (7 + 2, 6 + 2)
    assert (robot.base_nq, robot.base_nv) == (7, 6)

    # The body's pos becomes the free joint's placement: neutral q puts the torso at z = 1, and
    # the arm hangs off it with the planar closed form.
    model, data = robot.model, robot.model.createData()
    q = pin.neutral(model)
    q[7:] = [0.7, -0.3]
    pin.framesForwardKinematics(model, data, q)
    position, _ = planar_fk(0.7, -0.3)
    np.testing.assert_allclose(
        data.oMf[robot.frame_id("ee_site")].translation,
        position + [0.0, 0.0, 1.0],
        rtol=0,
        atol=1e-12,
    )
