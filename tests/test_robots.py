"""The robot registry (robots/*.toml), wbik.Configuration's kinematics, input checks, the CLI.

Every number is checked against an independent reference: Jacobians against central finite
differences taken on the configuration manifold (``pin.integrate``) with a fresh Pinocchio
``Data`` per perturbed configuration, never through ``wbik.Configuration``.
"""

from __future__ import annotations

import sys
import zlib

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.cli import main
from wbik.robot import Robot, robot_spec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

NAMES = wbik.robot_names()
FAMILIES = ("arm", "mobile_manipulator", "humanoid")

#: (nq, nv, base) of the registry robots, counted by hand from their URDFs and lock lists.
EXPECTED = {
    "ur5": (6, 6, "fixed"),
    "ur10": (6, 6, "fixed"),
    "panda": (7, 7, "fixed"),  # fingers locked
    "xarm7": (7, 7, "fixed"),
    "kinova": (9, 6, "fixed"),  # joints 1, 4, 6 continuous: (cos, sin) each
    "z1": (6, 6, "fixed"),  # gripper locked
    "so100": (5, 5, "fixed"),  # gripper locked
    "tiago": (14, 13, "planar"),  # 3 base + torso + 7 arm + 2 head
    "tiago_dual": (21, 20, "planar"),  # 3 base + torso + 2 x 7 arm + 2 head
    "pr2": (25, 20, "planar"),  # 3 base + torso + 2 head + 2 x 7 arm; 4 continuous rolls
    "b1_z1": (25, 24, "free_flyer"),  # 6 base + 12 legs + 6 arm
    "anymal_kinova": (25, 24, "free_flyer"),  # 6 base + 12 legs + 6 arm
    "talos": (39, 38, "free_flyer"),  # 32 joints
    "g1": (36, 35, "free_flyer"),  # 29 joints
    "romeo": (38, 37, "free_flyer"),  # 31 joints, fingers locked
    "icub": (39, 38, "free_flyer"),  # legs, torso, arms, neck
    "simple_humanoid": (36, 35, "free_flyer"),
}
FEET = {"b1_z1": 4, "anymal_kinova": 4}

FD_STEP = 1e-6
FD_TOL = 1e-6
N_CONFIGURATIONS = 20
REFERENCES = {
    "LOCAL": pin.LOCAL,
    "WORLD": pin.WORLD,
    "LOCAL_WORLD_ALIGNED": pin.LOCAL_WORLD_ALIGNED,
}


def _rng(name: str, salt: int = 0) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(name.encode()) + salt)


def _named_frames(robot: Robot) -> list[str]:
    seen: dict[str, None] = {}
    for frames in robot.frames.values():
        seen.update(dict.fromkeys(frames))
    return list(seen)


# ---------------------------------------------------------------------- registry
def test_registry_size_and_families():
    assert len(NAMES) >= 16
    families = {robot_spec(name)["family"] for name in NAMES}
    assert set(FAMILIES) <= families
    for name in NAMES:
        assert robot_spec(name)["family"] in FAMILIES, name
    assert set(EXPECTED) <= set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_robot_loads_with_sane_dimensions(name):
    robot = wbik.load_robot(name)
    spec = robot_spec(name)
    assert robot.name == name
    assert robot.family == spec["family"]
    assert robot.base == spec["base"]
    assert robot.model.nq == robot.nq and robot.model.nv == robot.nv
    assert robot.nq >= robot.nv >= 5
    # nq - nv: one per free-flyer quaternion or planar (cos, sin), one per continuous joint
    extra = sum(
        robot.model.joints[j].nq - robot.model.joints[j].nv for j in range(1, robot.model.njoints)
    )
    assert robot.nq - robot.nv == extra
    assert robot.base_nv == {"fixed": 0, "planar": 3, "free_flyer": 6}[robot.base]
    if name in EXPECTED:
        assert (robot.nq, robot.nv, robot.base) == EXPECTED[name]
    assert wbik.load_robot(name) is robot  # loaded once, then shared


@pytest.mark.parametrize("name", NAMES)
def test_reference_posture_strictly_inside_limits(name):
    robot = wbik.load_robot(name)
    q = robot.q_ref
    assert q.shape == (robot.nq,)
    assert np.all(np.isfinite(q))
    assert pin.isNormalized(robot.model, q, 1e-9)
    assert robot.within_limits(q)
    # not sitting on a limit either: at least ~1 degree (or 1 cm) inside every finite range
    lo = robot.model.lowerPositionLimit[robot.limited_q]
    hi = robot.model.upperPositionLimit[robot.limited_q]
    assert robot.limited_q.size > 0
    margin = np.minimum(q[robot.limited_q] - lo, hi - q[robot.limited_q])
    worst_q = robot.limited_q[int(np.argmin(margin))]
    worst = next(
        robot.model.names[j]
        for j in range(1, robot.model.njoints)
        if robot.model.joints[j].idx_q == worst_q
    )
    assert margin.min() > 0.017, f"{name}: q_ref is {margin.min():.4f} from a limit of {worst}"


@pytest.mark.parametrize("name", NAMES)
def test_named_frames_exist(name):
    robot = wbik.load_robot(name)
    assert robot.frames.get("end_effectors"), f"{name} names no end effector"
    assert robot.frames.get("base"), f"{name} names no base frame"
    for role, frames in robot.frames.items():
        for frame in frames:
            assert robot.model.existFrame(frame), (role, frame)
            fid = robot.frame_id(frame)
            assert robot.model.frames[fid].name == frame
    spec = robot_spec(name)
    assert robot.frames == {role: list(f) for role, f in spec["frames"].items()}
    if robot.family == "humanoid" or name in FEET:
        assert len(robot.frames["feet"]) == FEET.get(name, 2)


@pytest.mark.parametrize("name", [n for n in NAMES if "feet" in robot_spec(n).get("frames", {})])
def test_reference_posture_stands_on_the_ground(name):
    robot = wbik.load_robot(name)
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, robot.q_ref)
    z = np.array([data.oMf[robot.frame_id(f)].translation[2] for f in robot.frames["feet"]])
    # sole/contact frames at the ground; g1's feet are its ankle links, 3.5 cm above the soles
    expected = 0.035 if name == "g1" else 0.0
    np.testing.assert_allclose(z, expected, atol=1e-3)
    assert np.all(data.oMi[1].translation[2] > z + 0.2)  # the base stands above its feet
    if robot.family == "humanoid":  # flat soles
        for frame in robot.frames["feet"]:
            R = data.oMf[robot.frame_id(frame)].rotation
            assert R[2, 2] > np.cos(np.radians(0.5)), frame


@pytest.mark.parametrize("name", NAMES)
def test_velocity_limits_finite_and_positive_off_base(name):
    robot = wbik.load_robot(name)
    vmax = robot.velocity_limit
    assert vmax.shape == (robot.nv,)
    joints = vmax[robot.base_nv :]
    assert np.all(np.isfinite(joints)) and np.all(joints > 0), name
    spec = robot_spec(name)
    if robot.base == "planar":
        np.testing.assert_array_equal(vmax[:3], spec["base_velocity_limit"])
    elif robot.base == "free_flyer" and "base_velocity_limit" not in spec:
        assert np.all(np.isinf(vmax[:6]))


@pytest.mark.parametrize("name", NAMES)
def test_collision_model_loads(name):
    robot = wbik.load_robot(name)
    geom = robot.collision_model
    assert geom is robot.collision_model  # loaded once
    assert geom.ngeoms > 0
    for obj in geom.geometryObjects:
        assert 0 <= obj.parentJoint < robot.model.njoints
        assert 0 <= obj.parentFrame < robot.model.nframes
    data = robot.model.createData()
    gdata = geom.createData()
    pin.updateGeometryPlacements(robot.model, data, geom, gdata, robot.q_ref)


def test_locked_joint_named_like_a_link():
    # so100's joint "gripper" moves link "jaw" below link "gripper": locking it must work and
    # leave the link's frame reachable by its name.
    robot = wbik.load_robot("so100")
    assert "gripper" not in robot.joint_names
    assert robot.model.frames[robot.frame_id("gripper")].type == pin.BODY
    assert robot.model.existFrame("gripper_joint")


def test_duplicated_frame_name_resolves_to_the_link():
    # z1's "gripperStator" is both a fixed joint and the link it carries (same placement).
    robot = wbik.load_robot("z1")
    ids = [i for i, f in enumerate(robot.model.frames) if f.name == "gripperStator"]
    assert len(ids) == 2
    fid = robot.frame_id("gripperStator")
    assert robot.model.frames[fid].type == pin.BODY
    conf = wbik.Configuration(robot)
    for i in ids:
        assert conf.frame_pose("gripperStator").isApprox(conf.data.oMf[i], 1e-12)
    assert conf.frame_jacobian("gripperStator", pin.WORLD).shape == (6, robot.nv)


# ---------------------------------------------------------------------- Jacobians
def _finite_difference_jacobians(model, q, frame_ids, h=FD_STEP):
    """Central differences of frame placements and CoM over the tangent space at ``q``.

    Returns ``{reference: {fid: (6, nv)}}`` and the CoM Jacobian (3, nv). Each perturbed
    configuration gets its own fresh ``Data``.
    """

    def kinematics(qq):
        data = model.createData()
        pin.framesForwardKinematics(model, data, qq)
        com = pin.centerOfMass(model, data, qq, False)
        return [pin.SE3(data.oMf[f]) for f in frame_ids], com.copy()

    T0, _ = kinematics(q)
    T0_inv = [T.inverse() for T in T0]
    jac = {ref: {f: np.zeros((6, model.nv)) for f in frame_ids} for ref in REFERENCES}
    jcom = np.zeros((3, model.nv))
    for i in range(model.nv):
        dv = np.zeros(model.nv)
        dv[i] = h
        Tp, cp = kinematics(pin.integrate(model, q, dv))
        Tm, cm = kinematics(pin.integrate(model, q, -dv))
        jcom[:, i] = (cp - cm) / (2 * h)
        for k, f in enumerate(frame_ids):
            # LOCAL: body twist, T(q + h e_i) = T(q) exp(h J_i)
            jac["LOCAL"][f][:, i] = (
                pin.log6(T0_inv[k] * Tp[k]).vector - pin.log6(T0_inv[k] * Tm[k]).vector
            ) / (2 * h)
            # WORLD: spatial twist at the world origin, T(q + h e_i) = exp(h J_i) T(q)
            jac["WORLD"][f][:, i] = (
                pin.log6(Tp[k] * T0_inv[k]).vector - pin.log6(Tm[k] * T0_inv[k]).vector
            ) / (2 * h)
            # LOCAL_WORLD_ALIGNED: d(position)/dt and the world-axis rotation rate
            R0t = T0[k].rotation.T
            lin = (Tp[k].translation - Tm[k].translation) / (2 * h)
            ang = (pin.log3(Tp[k].rotation @ R0t) - pin.log3(Tm[k].rotation @ R0t)) / (2 * h)
            jac["LOCAL_WORLD_ALIGNED"][f][:, i] = np.concatenate([lin, ang])
    return jac, jcom


@pytest.mark.parametrize("name", NAMES)
def test_frame_and_com_jacobians_match_finite_differences(name):
    robot = wbik.load_robot(name)
    model = robot.model
    frames = _named_frames(robot)
    frame_ids = [robot.frame_id(f) for f in frames]
    rng = _rng(name)
    for trial in range(N_CONFIGURATIONS):
        q = robot.random_configuration(rng)
        assert robot.within_limits(q)
        conf = wbik.Configuration(robot, q)
        jac_fd, jcom_fd = _finite_difference_jacobians(model, q, frame_ids)
        ref_data = model.createData()
        pin.framesForwardKinematics(model, ref_data, q)
        for frame, fid in zip(frames, frame_ids, strict=True):
            assert conf.frame_pose(frame).isApprox(ref_data.oMf[fid], 1e-12), frame
            for ref_name, ref in REFERENCES.items():
                J = conf.frame_jacobian(frame, ref)
                assert J.shape == (6, robot.nv)
                err = np.abs(J - jac_fd[ref_name][fid]).max()
                assert err < FD_TOL, f"{name} q#{trial} {frame} {ref_name}: |J - J_fd| = {err:.2e}"
        pin.centerOfMass(model, ref_data, q, False)
        np.testing.assert_allclose(conf.com, ref_data.com[0], atol=1e-12)
        err = np.abs(conf.com_jacobian - jcom_fd).max()
        assert err < FD_TOL, f"{name} q#{trial} CoM: |J - J_fd| = {err:.2e}"


def test_jacobian_reference_names_and_relations():
    # lower-case names select the same conventions; LOCAL = X^-1 WORLD, LWA = rotated LOCAL
    robot = wbik.load_robot("talos")
    q = robot.random_configuration(_rng("talos", 1))
    conf = wbik.Configuration(robot, q)
    frame = robot.frame("end_effectors")
    T = conf.frame_pose(frame)
    J_local = conf.frame_jacobian(frame, pin.LOCAL)
    J_world = conf.frame_jacobian(frame, pin.WORLD)
    J_lwa = conf.frame_jacobian(frame, pin.LOCAL_WORLD_ALIGNED)
    np.testing.assert_array_equal(conf.frame_jacobian(frame, "local"), J_local)
    np.testing.assert_array_equal(conf.frame_jacobian(frame, "world"), J_world)
    np.testing.assert_array_equal(conf.frame_jacobian(frame, "local_world_aligned"), J_lwa)
    np.testing.assert_allclose(T.inverse().action @ J_world, J_local, atol=1e-12)
    R = np.kron(np.eye(2), T.rotation)
    np.testing.assert_allclose(R @ J_local, J_lwa, atol=1e-12)


# ---------------------------------------------------------------------- manifold
@pytest.mark.parametrize("name", ["talos", "tiago", "kinova", "pr2", "b1_z1"])
def test_integrate_difference_round_trip(name):
    robot = wbik.load_robot(name)
    rng = _rng(name, 2)
    for _ in range(10):
        q = robot.random_configuration(rng)
        conf = wbik.Configuration(robot, q)
        v = rng.uniform(-1.0, 1.0, robot.nv)
        dt = rng.uniform(0.01, 0.5)
        q2 = conf.integrate(v, dt)
        assert q2.shape == (robot.nq,)
        assert pin.isNormalized(robot.model, q2, 1e-12)
        np.testing.assert_allclose(conf.difference(q, q2), v * dt, rtol=0, atol=1e-12)
        np.testing.assert_allclose(conf.difference(q2, q), -v * dt, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(conf.q, q)  # integrate does not move the configuration
        conf.integrate_inplace(v, dt)
        np.testing.assert_allclose(conf.q, q2, rtol=0, atol=1e-15)


def test_integrate_wraps_continuous_and_planar_angles():
    # kinova joint_1 is continuous: a full turn comes back to the same (cos, sin)
    robot = wbik.load_robot("kinova")
    conf = wbik.Configuration(robot)
    v = np.zeros(robot.nv)
    v[0] = 2 * np.pi
    np.testing.assert_allclose(conf.integrate(v, 1.0), robot.q_ref, atol=1e-12)
    # tiago's planar base turning by theta: q[2:4] = (cos, sin) of theta
    tiago = wbik.load_robot("tiago")
    conf = wbik.Configuration(tiago)
    v = np.zeros(tiago.nv)
    v[2] = 1.0
    q = conf.integrate(v, 0.7)
    np.testing.assert_allclose(q[2:4], [np.cos(0.7), np.sin(0.7)], atol=1e-15)


# ---------------------------------------------------------------------- bad inputs
def _raises(match: str):
    return pytest.raises(wbik.InvalidInputError, match=match)


def test_error_type_is_a_value_error():
    assert issubclass(wbik.InvalidInputError, ValueError)


def test_unknown_robot_name():
    with _raises("no_such_robot"):
        wbik.load_robot("no_such_robot")
    with pytest.raises(ValueError, match="did you mean 'talos'"):
        wbik.load_robot("tallos")


def test_unknown_frame():
    robot = wbik.load_robot("ur5")
    conf = wbik.Configuration(robot)
    with _raises("no_such_frame"):
        conf.frame_jacobian("no_such_frame", pin.LOCAL)
    with _raises("no_such_frame"):
        conf.frame_pose("no_such_frame")
    with _raises("'tool1'.*did you mean 'tool0'"):
        conf.frame_pose("tool1")
    with _raises("reference"):
        conf.frame_jacobian("tool0", "sideways")


def test_bad_configurations():
    robot = wbik.load_robot("talos")
    conf = wbik.Configuration(robot)
    with _raises(r"q must have shape \(39,\)"):
        wbik.Configuration(robot, np.zeros(38))
    with _raises(r"q must have shape \(39,\), got \(3, 13\)"):
        conf.update(np.zeros((3, 13)))
    q = robot.q_ref.copy()
    q[10] = np.nan
    with _raises("q has non-finite entries at indices \\[10\\]"):
        conf.update(q)
    q = robot.q_ref.copy()
    q[12] = np.inf
    with _raises("non-finite"):
        wbik.Configuration(robot, q)
    q = robot.q_ref.copy()
    q[3:7] = [0.0, 0.0, 0.0, 2.0]
    with _raises("quaternion.*norm 2"):
        conf.update(q)
    with _raises("quaternion"):
        conf.difference(robot.q_ref, q)
    with _raises(r"v must have shape \(38,\)"):
        conf.integrate(np.zeros(39), 0.1)
    np.testing.assert_array_equal(conf.q, robot.q_ref)  # rejected inputs leave q untouched


def test_robot_file_with_unknown_frame(tmp_path, monkeypatch):
    from wbik import robot as robot_module

    text = (robot_module.robots_dir() / "ur5.toml").read_text()
    text = text.replace('end_effectors = ["tool0"]', 'end_effectors = ["nope"]')
    assert '"nope"' in text
    path = tmp_path / "ur5_bad_frame.toml"
    path.write_text(text.replace('name = "ur5"', 'name = "ur5_bad_frame"'))
    spec = tomllib.loads(path.read_text())
    urdf = robot_module.example_robot_data_dir() / spec["urdf"]
    with _raises("'nope'.*end_effectors"):
        Robot.from_urdf(urdf, frames=spec["frames"], name=spec["name"])
    with _raises("'nope'"):
        Robot.from_urdf(urdf, frames={"end_effectors": ["nope"]})
    # the same file dropped into a registry folder
    monkeypatch.setattr(robot_module, "robots_dir", lambda: tmp_path)
    with _raises("frame 'nope' \\(role 'end_effectors'\\)"):
        wbik.load_robot("ur5_bad_frame")


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (('lock_joints = ["nope_*"]\n', None), "nope_\\*"),
        (("colour = 'red'\n", None), "colour"),
        (("elbow_joint = 1.57", "elbow_jont = 1.57"), "elbow_jont"),
        (('base = "fixed"', 'base = "hovering"'), "hovering"),
    ],
)
def test_robot_file_errors_name_the_culprit(tmp_path, monkeypatch, edit, match):
    from wbik import robot as robot_module

    text = (robot_module.robots_dir() / "ur5.toml").read_text()
    old, new = edit
    # top-level keys go before the first table
    text = text.replace("[frames]", old + "[frames]", 1) if new is None else text.replace(old, new)
    (tmp_path / "ur5_edited.toml").write_text(text.replace('name = "ur5"', 'name = "ur5_edited"'))
    monkeypatch.setattr(robot_module, "robots_dir", lambda: tmp_path)
    with _raises(match):
        wbik.load_robot("ur5_edited")


# ---------------------------------------------------------------------- CLI
def test_cli_lists_the_registry(capsys):
    assert main(["robots"]) == 0
    out = capsys.readouterr().out
    for name in NAMES:
        assert name in out
    for family in FAMILIES:
        assert family in out
    assert f"{len(NAMES)} robots in" in out
    assert len(NAMES) >= 16


def test_cli_details_one_robot(capsys):
    assert main(["robots", "talos"]) == 0
    out = capsys.readouterr().out
    assert "39 / 38" in out
    assert "free_flyer" in out and "humanoid" in out
    assert "left_sole_link" in out


def test_cli_unknown_robot(capsys):
    rc = main(["robots", "no_such_robot"])
    assert rc != 0
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1
    assert "no_such_robot" in lines[0]
    assert captured.out == ""
