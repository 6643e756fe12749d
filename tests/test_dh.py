"""Denavit-Hartenberg models (wbik.dh) against independent references.

References: the UR5 URDF shipped by example-robot-data, closed-form numpy DH matrices, and the
elementary rotations/translations that define each convention.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.dh import DEFAULT_LIMITS, DEFAULT_VELOCITY, LINK_MASS, dh_transform, model_from_dh
from wbik.exceptions import InvalidInputError

PI = math.pi

#: UR5 standard DH parameters as Universal Robots publishes them (a [m], alpha [rad], d [m]).
UR5_STANDARD = [
    {"a": 0.0, "alpha": PI / 2, "d": 0.089159, "theta": 0.0},
    {"a": -0.425, "alpha": 0.0, "d": 0.0, "theta": 0.0},
    {"a": -0.39225, "alpha": 0.0, "d": 0.0, "theta": 0.0},
    {"a": 0.0, "alpha": PI / 2, "d": 0.10915, "theta": 0.0},
    {"a": 0.0, "alpha": -PI / 2, "d": 0.09465, "theta": 0.0},
    {"a": 0.0, "alpha": 0.0, "d": 0.0823, "theta": 0.0},
]
#: The same arm in modified (Craig) form, shifted by hand: row i takes a_{i-1}, alpha_{i-1} of
#: the standard row i-1 (zero for i = 1) and keeps d_i, theta_i.
UR5_MODIFIED = [
    {"a": 0.0, "alpha": 0.0, "d": 0.089159, "theta": 0.0},
    {"a": 0.0, "alpha": PI / 2, "d": 0.0, "theta": 0.0},
    {"a": -0.425, "alpha": 0.0, "d": 0.0, "theta": 0.0},
    {"a": -0.39225, "alpha": 0.0, "d": 0.10915, "theta": 0.0},
    {"a": 0.0, "alpha": PI / 2, "d": 0.09465, "theta": 0.0},
    {"a": 0.0, "alpha": -PI / 2, "d": 0.0823, "theta": 0.0},
]
#: A non-trivial arm: offsets, a twisted prismatic row and a last row with a, alpha != 0.
MIXED = [
    {"a": 0.1, "alpha": -PI / 2, "d": 0.3, "theta": 0.2},
    {"a": 0.35, "alpha": 0.4, "d": -0.05, "theta": -PI / 2, "lower": -2.0, "upper": 1.5},
    {"a": 0.0, "alpha": PI / 2, "d": 0.2, "theta": 0.7, "type": "prismatic", "upper": 0.4},
    (0.05, -0.3, 0.12, 1.1),
    {"a": 0.08, "alpha": 0.9, "d": 0.06, "theta": -0.4, "velocity": 3.5},
]


# ---------------------------------------------------------------------- numpy references
def rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    T[1:3, 1:3] = [[c, -s], [s, c]]
    return T


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    T[0:2, 0:2] = [[c, -s], [s, c]]
    return T


def trans(x: float = 0.0, z: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[0, 3], T[2, 3] = x, z
    return T


def row_values(row) -> tuple[float, float, float, float, str]:
    if isinstance(row, dict):
        return row["a"], row["alpha"], row["d"], row["theta"], row.get("type", "revolute")
    return (*row, "revolute")


def numpy_fk(table, q, convention, base=None, tool=None) -> list[np.ndarray]:
    """World poses of DH frames 0..n and of the tool, as products of dh_transform matrices."""
    base = np.eye(4) if base is None else base
    tool = np.eye(4) if tool is None else tool
    poses = [np.asarray(base, dtype=float)]
    for row, qi in zip(table, q, strict=True):
        a, alpha, d, theta, kind = row_values(row)
        if kind == "revolute":
            theta = theta + qi
        else:
            d = d + qi
        poses.append(poses[-1] @ dh_transform(a, alpha, d, theta, convention))
    poses.append(poses[-1] @ np.asarray(tool, dtype=float))
    return poses


def random_rigid(rng: np.random.Generator) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = pin.exp3(rng.uniform(-2.0, 2.0, 3))
    T[:3, 3] = rng.uniform(-0.5, 0.5, 3)
    return T


def frame_pose(model: pin.Model, data: pin.Data, q: np.ndarray, frame: str) -> pin.SE3:
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId(frame)].copy()


# ---------------------------------------------------------------------- dh_transform itself
@pytest.mark.parametrize("convention", ["standard", "modified"])
def test_dh_transform_is_the_product_of_elementary_motions(convention):
    rng = np.random.default_rng(1)
    for _ in range(20):
        a, d = rng.uniform(-1, 1, 2)
        alpha, theta = rng.uniform(-PI, PI, 2)
        if convention == "standard":
            expected = rot_z(theta) @ trans(z=d) @ trans(x=a) @ rot_x(alpha)
        else:
            expected = rot_x(alpha) @ trans(x=a) @ rot_z(theta) @ trans(z=d)
        np.testing.assert_allclose(
            dh_transform(a, alpha, d, theta, convention), expected, rtol=0, atol=1e-15
        )


def test_dh_transform_rejects_unknown_convention():
    with pytest.raises(InvalidInputError, match="convention"):
        dh_transform(0.0, 0.0, 0.0, 0.0, "craig")


# ---------------------------------------------------------------------- FK vs numpy products
@pytest.mark.parametrize("convention", ["standard", "modified"])
@pytest.mark.parametrize("table", [UR5_STANDARD, MIXED], ids=["ur5", "mixed_prismatic"])
def test_fk_equals_product_of_dh_matrices(table, convention):
    rng = np.random.default_rng(2)
    base, tool = random_rigid(rng), random_rigid(rng)
    # The base as pin.SE3 and the tool as a 4x4 matrix: both forms are accepted.
    model = model_from_dh(table, convention=convention, base=pin.SE3(base), tool=tool)
    data = model.createData()
    assert model.nq == model.nv == len(table)
    for _ in range(50):
        q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
        pin.framesForwardKinematics(model, data, q)
        expected = numpy_fk(table, q, convention, base, tool)
        for i, pose in enumerate(expected[:-1]):
            got = data.oMf[model.getFrameId(f"link{i}")].homogeneous
            np.testing.assert_allclose(got, pose, rtol=0, atol=1e-12, err_msg=f"link{i}")
        got = data.oMf[model.getFrameId("tool")].homogeneous
        np.testing.assert_allclose(got, expected[-1], rtol=0, atol=1e-12, err_msg="tool")


@pytest.mark.parametrize("convention", ["standard", "modified"])
def test_joint_axes_are_the_dh_z_axes(convention):
    """Joint i moves about/along z of DH frame i-1 (standard) or of DH frame i (modified)."""
    model = model_from_dh(MIXED, convention=convention)
    data = model.createData()
    q = np.random.default_rng(3).uniform(model.lowerPositionLimit, model.upperPositionLimit)
    pin.framesForwardKinematics(model, data, q)
    frames = numpy_fk(MIXED, q, convention)
    for i in range(1, model.njoints):
        z_axis = frames[i - 1 if convention == "standard" else i][:3, 2]
        np.testing.assert_allclose(data.oMi[i].rotation[:, 2], z_axis, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------- UR5 against its URDF
def test_ur5_standard_dh_reproduces_the_urdf():
    """T_urdf_tool0(q) = B T_dh(q) C with B = oMf["base"] of the URDF, C fitted at q = 0.

    The ROS UR description defines frame ``base`` as DH frame 0 (``base_link`` turned by pi about
    z) and ``tool0`` as the DH flange frame, with the same joint zeros and signs as the DH table,
    so C must come out as the identity and the joint vectors need no mapping.
    """
    urdf = wbik.load_robot("ur5")
    dh = wbik.Robot.from_dh(UR5_STANDARD)
    um, ud = urdf.model, urdf.model.createData()
    dm, dd = dh.model, dh.model.createData()

    zero = np.zeros(6)
    B = frame_pose(um, ud, zero, "base")
    C = (B * frame_pose(dm, dd, zero, "tool")).actInv(frame_pose(um, ud, zero, "tool0"))
    # The URDF writes pi/2 as 1.57079632679, hence ~1e-11 rather than 1e-16.
    np.testing.assert_allclose(C.homogeneous, np.eye(4), rtol=0, atol=1e-9)
    np.testing.assert_allclose(B.rotation, rot_z(PI)[:3, :3], rtol=0, atol=1e-9)
    np.testing.assert_allclose(B.translation, 0.0, atol=1e-12)

    # Closed form at q = 0 (arm stretched along -x of the base): (a2 + a3, -(d4 + d6), d1 - d5).
    expected = [-0.425 - 0.39225, -(0.10915 + 0.0823), 0.089159 - 0.09465]
    np.testing.assert_allclose(frame_pose(dm, dd, zero, "tool").translation, expected, atol=1e-15)

    rng = np.random.default_rng(4)
    for _ in range(100):
        q = rng.uniform(-PI, PI, 6)
        T_urdf = frame_pose(um, ud, q, "tool0")
        T_dh = frame_pose(dm, dd, q, "tool")
        np.testing.assert_allclose(
            T_urdf.homogeneous, (B * T_dh * C).homogeneous, rtol=0, atol=1e-9, err_msg=f"q={q}"
        )
        # Same 6x6 frame Jacobian (local frame): joint velocities also map one to one.
        J_urdf = pin.computeFrameJacobian(um, ud, q, um.getFrameId("tool0"), pin.LOCAL)
        J_dh = pin.computeFrameJacobian(dm, dd, q, dm.getFrameId("tool"), pin.LOCAL)
        np.testing.assert_allclose(J_urdf, J_dh, rtol=0, atol=1e-9)


def test_ur5_base_transform_places_the_dh_arm_in_the_urdf_world():
    urdf = wbik.load_robot("ur5")
    um, ud = urdf.model, urdf.model.createData()
    B = frame_pose(um, ud, np.zeros(6), "base")
    dh = wbik.Robot.from_dh(UR5_STANDARD, base_transform=B.homogeneous)
    dm, dd = dh.model, dh.model.createData()
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = rng.uniform(-PI, PI, 6)
        np.testing.assert_allclose(
            frame_pose(dm, dd, q, "tool").homogeneous,
            frame_pose(um, ud, q, "tool0").homogeneous,
            rtol=0,
            atol=1e-9,
        )


def test_modified_table_is_the_same_arm():
    std = wbik.Robot.from_dh(UR5_STANDARD)
    mod = wbik.Robot.from_dh(UR5_MODIFIED, convention="modified")
    sm, sd = std.model, std.model.createData()
    mm, md = mod.model, mod.model.createData()
    zero = np.zeros(6)
    C = frame_pose(mm, md, zero, "tool").actInv(frame_pose(sm, sd, zero, "tool"))
    # The standard chain ends with Tx(a6) Rx(alpha6), which the modified table drops: zero here.
    np.testing.assert_allclose(C.homogeneous, np.eye(4), rtol=0, atol=1e-12)
    rng = np.random.default_rng(6)
    for _ in range(100):
        q = rng.uniform(-PI, PI, 6)
        np.testing.assert_allclose(
            frame_pose(sm, sd, q, "tool").homogeneous,
            (frame_pose(mm, md, q, "tool") * C).homogeneous,
            rtol=0,
            atol=1e-9,
        )


def shift_to_modified(table) -> tuple[list[dict], tuple[float, float]]:
    """Standard rows -> modified rows (a_{i-1}, alpha_{i-1}, d_i, theta_i), plus (a_n, alpha_n)."""
    keys = ("a", "alpha", "d", "theta")
    rows = [r if isinstance(r, dict) else dict(zip(keys, r, strict=True)) for r in table]
    shifted, prev = [], (0.0, 0.0)
    for row in rows:
        shifted.append({**row, "a": prev[0], "alpha": prev[1]})  # keeps type and limits
        prev = (row["a"], row["alpha"])
    return shifted, prev


def test_hand_written_modified_ur5_is_the_shifted_standard_table():
    assert shift_to_modified(UR5_STANDARD) == (UR5_MODIFIED, (0.0, 0.0))


def test_modified_table_with_nonzero_last_row_needs_that_row_as_tool():
    """Shifting a_i, alpha_i down one row leaves Tx(a_n) Rx(alpha_n) over: the tool transform."""
    mod_rows, (a_n, alpha_n) = shift_to_modified(MIXED)
    assert a_n != 0.0 and alpha_n != 0.0
    std = model_from_dh(MIXED)
    mod = model_from_dh(mod_rows, convention="modified", tool=trans(x=a_n) @ rot_x(alpha_n))
    sd, md = std.createData(), mod.createData()
    rng = np.random.default_rng(7)
    for _ in range(50):
        q = rng.uniform(std.lowerPositionLimit, std.upperPositionLimit)
        np.testing.assert_allclose(
            frame_pose(std, sd, q, "tool").homogeneous,
            frame_pose(mod, md, q, "tool").homogeneous,
            rtol=0,
            atol=1e-12,
        )


# ---------------------------------------------------------------------- model contents
def test_names_limits_and_inertias():
    model = model_from_dh(MIXED)
    assert list(model.names) == ["universe"] + [f"joint{i}" for i in range(1, 6)]
    kinds = [model.joints[i].shortname() for i in range(1, 6)]
    assert kinds == ["JointModelRZ", "JointModelRZ", "JointModelPZ", "JointModelRZ", "JointModelRZ"]
    lo, hi = DEFAULT_LIMITS["revolute"]
    p_lo, _ = DEFAULT_LIMITS["prismatic"]
    np.testing.assert_array_equal(model.lowerPositionLimit, [lo, -2.0, p_lo, lo, lo])
    np.testing.assert_array_equal(model.upperPositionLimit, [hi, 1.5, 0.4, hi, hi])
    np.testing.assert_array_equal(model.velocityLimit, [DEFAULT_VELOCITY] * 4 + [3.5])

    robot = wbik.Robot.from_dh(MIXED)
    np.testing.assert_array_equal(robot.limited_q, np.arange(5))
    np.testing.assert_array_equal(robot.lower, model.lowerPositionLimit)
    assert robot.frames == {"end_effectors": ["tool"]}
    assert robot.family == "arm"

    data = model.createData()
    q = pin.neutral(model)
    com = pin.centerOfMass(model, data, q)
    assert np.all(np.isfinite(com))
    assert math.isclose(data.mass[0], 5 * LINK_MASS)
    assert np.all(np.isfinite(pin.jacobianCenterOfMass(model, data, q)))


def test_tuple_rows_and_ndarray_table():
    table = np.array([row_values(r)[:4] for r in UR5_STANDARD])
    model = model_from_dh(table)
    ref = model_from_dh(UR5_STANDARD)
    q = np.linspace(-1, 1, 6)
    np.testing.assert_allclose(
        frame_pose(model, model.createData(), q, "tool").homogeneous,
        frame_pose(ref, ref.createData(), q, "tool").homogeneous,
        rtol=0,
        atol=0,
    )


# ---------------------------------------------------------------------- validation
def _table_with(row_index: int, **changes) -> list[dict]:
    table = [dict(r) for r in UR5_STANDARD]
    for key, value in changes.items():
        if value is ...:
            del table[row_index][key]
        else:
            table[row_index][key] = value
    return table


@pytest.mark.parametrize(
    ("table", "words"),
    [
        (_table_with(2, alpha=...), ["row 2", "joint3", "missing key 'alpha'"]),
        (_table_with(0, type="spherical"), ["row 0", "'type'", "spherical"]),
        (_table_with(4, d=float("nan")), ["row 4", "'d'", "finite"]),
        (_table_with(1, theta=float("inf")), ["row 1", "'theta'", "finite"]),
        (_table_with(3, lower=1.0, upper=1.0), ["row 3", "'lower'", "'upper'"]),
        (_table_with(5, lower=2.0, upper=-2.0), ["row 5", "'lower'"]),
        (_table_with(5, upper=float("nan")), ["row 5", "'upper'", "finite"]),
        (_table_with(1, velocity=0.0), ["row 1", "'velocity'", "positive"]),
        (_table_with(0, alfa=0.1), ["row 0", "unknown key", "alfa"]),
        (_table_with(2, a="long"), ["row 2", "'a'", "number"]),
        (_table_with(2, a=True), ["row 2", "'a'", "number"]),
        ([(0.0, 0.0, 0.1, 0.0), (0.1, 0.0, 0.0)], ["row 1", "(a, alpha, d, theta)"]),
        ([(0.0, 0.0, 0.1, 0.0), 0.5], ["row 1", "mapping"]),
        ([], ["empty"]),
        ({"a": 0.0}, ["sequence of rows"]),
    ],
)
def test_bad_tables_name_the_row_and_key(table, words):
    with pytest.raises(InvalidInputError) as info:
        model_from_dh(table)
    for word in words:
        assert word in str(info.value)


def test_bad_convention_and_transforms():
    with pytest.raises(InvalidInputError, match="convention 'distal'"):
        wbik.Robot.from_dh(UR5_STANDARD, convention="distal")
    with pytest.raises(InvalidInputError, match="tool transform must be 4x4"):
        model_from_dh(UR5_STANDARD, tool=np.eye(3))
    with pytest.raises(InvalidInputError, match="base transform is not a rigid"):
        model_from_dh(UR5_STANDARD, base=2.0 * np.eye(4))
    with pytest.raises(InvalidInputError, match="base transform is not a rigid"):
        model_from_dh(UR5_STANDARD, base=np.diag([1.0, 1.0, -1.0, 1.0]))  # a reflection
    with pytest.raises(InvalidInputError, match="non-finite"):
        model_from_dh(UR5_STANDARD, tool=np.full((4, 4), np.nan))
