"""Reading human motion: BVH forward kinematics against a closed form, and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from wbik.exceptions import InvalidInputError
from wbik.retarget import HumanMotion, MotionFileError, load_motion, load_skeleton
from wbik.retarget.motion import bridge_gaps

# A three-joint chain in centimetres, y up. Frame 0: at rest, the root 100 cm up. Frame 1: the
# root turned +90 deg about z, the knee +90 deg about x (one axis each, so the Euler order
# does not matter).
BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0.0 0.0 0.0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Knee
  {
    OFFSET 0.0 -10.0 0.0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Foot
    {
      OFFSET 0.0 -10.0 0.0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0.0 0.0 5.0
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0.0 100.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0
0.0 100.0 0.0 90.0 0.0 0.0 0.0 90.0 0.0 0.0 0.0 0.0
"""


def _yup_cm_to_zup_m(p: list[float]) -> np.ndarray:
    """The closed form of the conversion: +90 deg about x, centimetres to metres."""
    x, y, z = p
    return np.array([x, -z, y]) / 100.0


def test_bvh_parses_to_the_global_positions_of_its_closed_form(tmp_path):
    path = tmp_path / "chain.bvh"
    path.write_text(BVH)
    motion = load_motion(path)
    assert motion.joint_names == ("Hips", "Knee", "Foot")
    assert motion.fps == pytest.approx(30.0, rel=1e-5)
    # Frame 0: a vertical chain under the root.
    np.testing.assert_allclose(motion.positions[0, 0], _yup_cm_to_zup_m([0, 100, 0]), atol=1e-12)
    np.testing.assert_allclose(motion.positions[0, 1], _yup_cm_to_zup_m([0, 90, 0]), atol=1e-12)
    np.testing.assert_allclose(motion.positions[0, 2], _yup_cm_to_zup_m([0, 80, 0]), atol=1e-12)
    # Frame 1: Rz(90) (0, -10, 0) = (10, 0, 0); then Rz(90) Rx(90) (0, -10, 0) = (0, 0, -10).
    np.testing.assert_allclose(motion.positions[1, 1], _yup_cm_to_zup_m([10, 100, 0]), atol=1e-9)
    np.testing.assert_allclose(motion.positions[1, 2], _yup_cm_to_zup_m([10, 100, -10]), atol=1e-9)


def test_npz_round_trip_and_the_fields_it_needs(tmp_path):
    P = np.random.default_rng(0).normal(size=(5, 3, 3))
    path = tmp_path / "clip.npz"
    np.savez(path, positions=P, joint_names=np.array(["a", "b", "c"]), fps=np.float64(50.0))
    motion = load_motion(path)
    np.testing.assert_array_equal(motion.positions, P)
    assert motion.fps == 50.0 and motion.joint_names == ("a", "b", "c")
    np.savez(path, positions=P, fps=50.0)
    with pytest.raises(MotionFileError, match=r"clip\.npz: joint_names: missing"):
        load_motion(path)


@pytest.mark.parametrize(
    ("positions", "names", "fps", "match"),
    [
        (np.zeros((4, 2)), ["a", "b"], 30.0, r"positions: expected shape \(T, J, 3\)"),
        (np.zeros((0, 2, 3)), ["a", "b"], 30.0, "positions: the clip has no frames"),
        (np.zeros((4, 2, 3)), ["a", "b"], 0.0, "fps: expected a positive frame rate, got 0"),
        (np.zeros((4, 2, 3)), ["a"], 30.0, "joint_names: 1 names for 2 joints"),
        (np.zeros((4, 2, 3)), ["a", "a"], 30.0, r"joint_names: repeated names \['a'\]"),
    ],
)
def test_bad_npz_is_named_file_and_field(tmp_path, positions, names, fps, match):
    path = tmp_path / "bad.npz"
    np.savez(path, positions=positions, joint_names=np.array(names), fps=fps)
    with pytest.raises(MotionFileError, match=match) as info:
        load_motion(path)
    assert str(path) in str(info.value)


def test_npy_needs_a_skeleton_unless_it_is_the_53_joint_set(tmp_path):
    path = tmp_path / "clip.npy"
    np.save(path, np.zeros((3, 7, 3)))
    with pytest.raises(MotionFileError, match="pass skeleton= for its 7 joints"):
        load_motion(path)
    np.save(path, np.zeros((3, 53, 3)))
    motion = load_motion(path)
    assert motion.joint_names == load_skeleton("mocap").joints and motion.fps == 120.0
    with pytest.raises(
        InvalidInputError, match=r"unknown skeleton 'mocapp' \(did you mean 'mocap'\?\)"
    ):
        load_motion(path, skeleton="mocapp")


def test_short_nan_gaps_are_bridged_linearly_and_long_ones_rejected(tmp_path):
    T = 30
    P = np.zeros((T, 2, 3))
    P[:, 0, 0] = np.arange(T)  # x = frame number: a linear bridge restores it exactly
    P[10:14, 0] = np.nan
    filled, n = bridge_gaps(P, ["a", "b"], "clip")
    assert n == 4
    np.testing.assert_allclose(filled[:, 0, 0], np.arange(T))
    path = tmp_path / "gaps.npz"
    P[10:25, 1] = np.nan  # 15 frames of joint b
    np.savez(path, positions=P, joint_names=np.array(["a", "b"]), fps=30.0)
    with pytest.raises(MotionFileError, match=r"joint 'b' is missing in frames 10\.\.24"):
        load_motion(path)
    assert load_motion(path, max_gap=15).bridged == 4 + 15


def test_motion_checks_its_own_fields():
    with pytest.raises(MotionFileError, match="non-finite"):
        HumanMotion(np.full((2, 1, 3), np.nan), ("a",), 30.0)
    motion = HumanMotion(np.zeros((2, 1, 3)), ("a",), 30.0)
    with pytest.raises(InvalidInputError, match="no keypoint 'b'"):
        motion.joint("b")
