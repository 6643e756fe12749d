"""Retargeting: a round trip through the robot's own kinematics, the shipped real excerpt's
guarantees, the metrics against closed forms, a 180 degree start, and the outputs."""

from __future__ import annotations

import functools
import hashlib
import zipfile

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.retarget import (
    HumanMotion,
    Retargeter,
    Solid,
    Terrain,
    example_clip,
    fetch_demo_data,
    load_mapping,
    load_motion,
    write_outputs,
)
from wbik.retarget.contact import detect_contact
from wbik.retarget.data import DataFetchError, terrain_beside
from wbik.retarget.metrics import evaluate
from wbik.retarget.pipeline import heading_yaw, keypoint_targets


@functools.cache
def _excerpt():
    clip = example_clip()
    terrain = Terrain.from_urdf(terrain_beside(clip))
    return load_motion(clip), terrain


@functools.cache
def _excerpt_result():
    motion, terrain = _excerpt()
    result = Retargeter("g1_mocap", terrain).run(motion)
    return result, result.metrics()


def _human_from_robot(mapping, q: np.ndarray, robot) -> HumanMotion:
    """Keypoints a human would need for the mapping's targets to be the robot's own points at
    configurations ``q``: each mapped point, its offset removed, divided by the scale."""
    model, data = robot.model, robot.model.createData()
    names = list(mapping.skeleton.joints)
    P = np.zeros((len(q), len(names), 3))
    kps = {k.human: k for k in mapping.keypoints}
    for t, qt in enumerate(q):
        pin.framesForwardKinematics(model, data, qt)
        pts = {h: data.oMf[model.getFrameId(k.robot)].translation.copy() for h, k in kps.items()}
        left, right = pts[mapping.heading[0]], pts[mapping.heading[1]]
        yaw = float(heading_yaw(left[None], right[None])[0])
        c, s = np.cos(yaw), np.sin(yaw)
        for h, k in kps.items():
            o = k.offset
            turned = np.array([c * o[0] - s * o[1], s * o[0] + c * o[1], o[2]])
            P[t, names.index(h)] = (pts[h] - turned) / mapping.scale
        for j, n in enumerate(names):  # keypoints the mapping does not read: at the hips
            if n not in kps:
                P[t, j] = P[t, names.index(mapping.root)]
    return HumanMotion(P, tuple(names), 30.0, "robot round trip")


def test_round_trip_through_the_robots_own_kinematics():
    """Keypoints made by G1's forward kinematics from a known motion (arms and waist swing,
    feet on the floor) retarget back to that motion: the points within millimetres, the
    joints close, and every guarantee held."""
    mapping = load_mapping("g1_mocap")
    rt = Retargeter(mapping)
    robot = rt.robot
    T = 90
    q = np.tile(robot.q_ref, (T, 1))
    t = np.arange(T) / 30.0
    joints = ["left_shoulder_pitch_joint", "right_shoulder_pitch_joint", "left_elbow_joint",
              "right_elbow_joint", "waist_yaw_joint"]  # fmt: skip
    for k, name in enumerate(joints):
        iq = robot.model.joints[robot.model.getJointId(name)].idx_q
        q[:, iq] += 0.3 * np.sin(2 * np.pi * 0.5 * t + k)
    motion = _human_from_robot(mapping, q, robot)
    result = rt.run(motion)
    m = result.metrics()
    assert np.isfinite(result.q).all()
    assert m.tracking_by_level["level 1"] < 0.005, m.tracking_by_level
    assert m.tracking_error < 0.01
    # The joints: close where the points determine them (the level damping lags a moving
    # target by a few frames), after the first frames settle.
    err = np.array([pin.difference(robot.model, a, b) for a, b in zip(q, result.q)])
    assert np.median(np.abs(err[10:, robot.base_nv :])) < 0.02
    assert m.penetration_frames == 0 and m.self_collision_frames == 0
    assert m.position_limit_violations == 0 and m.velocity_limit_violations == 0
    assert m.sliding_mean < 1e-3 and m.flips == 0 and not result.conflicts


def test_the_real_excerpt_meets_the_hard_guarantees():
    """480 frames (4 s) of a real climbing capture (both feet step up onto a box): joint position and
    velocity limits held, no penetration of the ground or the boxes, no self-collision, the
    feet held while the human's are in contact, no flip, no NaN."""
    result, m = _excerpt_result()
    assert result.q.shape == (480, 36) and np.isfinite(result.q).all()
    assert m.position_limit_violations == 0 and m.velocity_limit_violations == 0
    assert m.penetration_frames == 0.0 and m.penetration_max < 0.01
    assert m.self_collision_frames == 0.0
    assert result.contact.any(axis=0).all()  # both feet have contact phases in the excerpt
    # The goal: at most 2 mm a frame on average while the human foot is planted (the
    # frames above 2 mm are a foot being re-planted after its human toe moved 3 cm).
    assert m.sliding_mean <= 0.002 and m.sliding_frames <= 0.05
    assert m.flips == 0
    assert set(result.status) <= {"ok", "recovering"}, set(result.status)
    # Smooth (issue #18's goal): under 1 % of frames take a joint from one velocity limit to the
    # opposite one, and the RMS joint acceleration is far below the undamped cascade's (4,316
    # rad/s^2 with 3,458 reversals: python benchmarks/smoothness.py --cases retarget_climb).
    model = result.robot.model
    v = np.array([pin.difference(model, a, b) for a, b in zip(result.q[:-1], result.q[1:])])
    v *= result.fps
    vmax = result.robot.velocity_limit * (1 - 1e-6)
    high, low = v >= vmax, v <= -vmax
    reversal = (high[1:] & low[:-1]) | (low[1:] & high[:-1])
    assert reversal.any(axis=1).mean() < 0.01
    assert m.jitter < 50.0


def test_penetration_and_sliding_metrics_match_their_closed_forms():
    """G1 standing at its reference posture lowered 3 cm: the sole spheres (radius 5 mm,
    centres 3 cm above the soles' level when standing) sink 3 cm into the floor; then the
    same posture slid 1 mm a frame in x while the toes are 'in contact'."""
    rt = Retargeter("g1_mocap")
    robot, mapping = rt.robot, rt.mapping
    T = 5
    q = np.tile(robot.q_ref, (T, 1))
    q[:, 2] -= 0.03
    q[:, 0] += 0.001 * np.arange(T)
    targets = {k.human: np.zeros((T, 3)) for k in mapping.keypoints}
    contact = np.ones((T, 2), dtype=bool)
    m = evaluate(robot, q, 30.0, targets, contact, mapping, Terrain())
    # The closed form: the lowest sole sphere's bottom (centre height minus radius).
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q[0])
    bottoms = [
        (data.oMf[g.parentFrame] * g.placement).translation[2] - g.geometry.radius
        for g in robot.collision_model.geometryObjects
        if "ankle_roll" in g.name
    ]
    assert m.penetration_frames == 1.0
    assert m.penetration_max == pytest.approx(-min(bottoms), abs=1e-9)
    assert m.penetration_max == pytest.approx(0.03, abs=1e-5)
    assert m.sliding_mean == pytest.approx(0.001, abs=1e-9)
    assert m.jitter == pytest.approx(0.0, abs=1e-9)  # the joints do not move


def test_a_clip_turned_half_a_turn_retargets_the_same():
    """The whole scene (keypoints and boxes) turned 180 deg about z: the start is no special
    case (GMR's issue #24), so the metrics are those of the unturned clip (to a millimetre of
    tracking: the two runs take different rounding paths through the QPs)."""
    motion, terrain = _excerpt()
    motion = motion.slice(0, 60)
    R = np.diag([-1.0, -1.0, 1.0])
    turned = HumanMotion(motion.positions @ R.T, motion.joint_names, motion.fps, "turned")
    solids = tuple(Solid(s.name, s.vertices @ R.T) for s in terrain.solids)
    a = Retargeter("g1_mocap", terrain).run(motion).metrics()
    b = Retargeter("g1_mocap", Terrain(terrain.floor, solids)).run(turned).metrics()
    assert b.tracking_error == pytest.approx(a.tracking_error, abs=1e-3)
    assert b.flips == 0 and b.penetration_frames == a.penetration_frames


def test_contact_detection_follows_speed_and_height():
    """A toe standing still on the floor, then moving fast, then still on a 0.3 m box."""
    terrain = Terrain.boxes([((1.0, 1.0, 0.3), pin.SE3(np.eye(3), np.array([2.0, 0.0, 0.15])))])
    T = 60
    toe = np.zeros((T, 3))
    toe[20:40, 0] = np.linspace(0.0, 2.0, 20)
    toe[20:40, 2] = 0.3 * np.sin(np.linspace(0.0, np.pi / 2, 20))
    toe[40:] = [2.0, 0.0, 0.31]
    c = detect_contact(toe, 30.0, terrain, load_mapping("g1_mocap").contact)
    assert c[:20].all() and not c[21:40].any() and c[41:].all()


def test_outputs_csv_npz_and_metrics(tmp_path):
    """The CSV is the LAFAN1 retargeted layout (root xyz, quaternion xyzw, joints), equal to
    the npz's q; the metrics JSON holds the table's numbers."""
    import json

    result, m = _excerpt_result()
    files = write_outputs(result, tmp_path, "clip", html=False, plot=False, metrics=m)
    csv = np.loadtxt(files["csv"], delimiter=",")
    assert csv.shape == (480, 7 + 29)
    np.testing.assert_allclose(csv, result.q, atol=5e-7)
    np.testing.assert_allclose(np.linalg.norm(csv[:, 3:7], axis=1), 1.0, atol=1e-5)
    with np.load(files["npz"]) as z:
        np.testing.assert_array_equal(z["q"], result.q)
        assert float(z["fps"]) == 120.0 and str(z["robot"]) == "g1"
        assert list(z["joint_names"]) == result.joint_names
    data = json.loads(files["json"].read_text())
    assert data["penetration_frames"] == m.penetration_frames
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind


def test_the_replay_page_carries_the_robot_the_human_and_the_terrain():
    from wbik.retarget.outputs import replay_html

    result, m = _excerpt_result()
    page = replay_html(result, m)
    assert page.startswith("<!DOCTYPE html>") and "wbik retarget" in page
    assert "contact precision" in page  # the metrics table in the page's summary


def test_fetch_extracts_only_the_clips_with_their_notice(tmp_path):
    """A wheel laid out as holosoma-retargeting's (made here): only the climbing clips and
    their terrain are extracted, with checksums and the licence notice."""
    wheel = tmp_path / "holosoma_retargeting-0.1.0-py3-none-any.whl"
    clip = np.zeros((3, 53, 3), dtype=np.float32)
    import io

    buf = io.BytesIO()
    np.save(buf, clip)
    with zipfile.ZipFile(wheel, "w") as z:
        z.writestr("holosoma_retargeting/demo_data/climb/seq_0/clip.npy", buf.getvalue())
        z.writestr("holosoma_retargeting/demo_data/climb/seq_0/boxes.urdf", "<robot/>")
        z.writestr("holosoma_retargeting/src/model.py", "import torch")
    out = fetch_demo_data(tmp_path / "data", wheel)
    files = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert files == ["NOTICE", "SHA256SUMS", "seq_0/boxes.urdf", "seq_0/clip.npy"]
    assert "Apache License, Version 2.0" in (out / "NOTICE").read_text()
    digest = hashlib.sha256((out / "seq_0/clip.npy").read_bytes()).hexdigest()
    assert f"{digest}  seq_0/clip.npy" in (out / "SHA256SUMS").read_text()
    np.testing.assert_array_equal(np.load(out / "seq_0/clip.npy"), clip)
    with pytest.raises(DataFetchError, match="not a wheel"):
        fetch_demo_data(tmp_path / "x", tmp_path / "data" / "holosoma" / "climb" / "NOTICE")


def test_the_gmr_style_baseline_runs_on_the_same_kinematics():
    """The baseline's MuJoCo model, compiled from the URDF Pinocchio loads, places every
    mapped point where Pinocchio does (1e-9 m) at random configurations."""
    pytest.importorskip("mink")
    from wbik.bench.peers.gmr_style import GMRStyleRetargeter, kinematics_agree

    peer = GMRStyleRetargeter(load_mapping("g1_mocap"))
    rng = np.random.default_rng(0)
    for _ in range(5):
        assert kinematics_agree(peer, peer.robot.random_configuration(rng)) < 1e-9


def test_the_cli_writes_every_output(tmp_path, capsys):
    from wbik.cli import main

    code = main(["retarget", str(example_clip()), "--out", str(tmp_path), "--frames", "0:20",
                 "--no-html"])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0
    assert "20 frames, terrain multi_boxes.urdf" in out and "penetration" in out
    stem = example_clip().stem
    for name in (f"{stem}.npz", f"{stem}.csv", f"{stem}_metrics.json", f"{stem}.png"):
        assert (tmp_path / name).is_file(), name
    assert main(["retarget", str(tmp_path / "missing.npz")]) == 2
    assert "no such clip or folder" in capsys.readouterr().err


def test_keypoint_targets_scale_and_turn_the_offsets():
    """Targets are the scaled keypoints plus the offsets turned by the heading: a subject
    facing +y (left hip at -x) gets a forward offset along +y."""
    mapping = load_mapping("g1_mocap")
    names = list(mapping.skeleton.joints)
    P = np.zeros((1, len(names), 3))
    P[0, names.index("LeftUpLeg")] = [-0.1, 0.0, 1.0]
    P[0, names.index("RightUpLeg")] = [0.1, 0.0, 1.0]
    motion = HumanMotion(P, tuple(names), 30.0)
    assert heading_yaw(P[:, names.index("LeftUpLeg")], P[:, names.index("RightUpLeg")])[0] == (
        pytest.approx(np.pi / 2)
    )
    t = keypoint_targets(motion, mapping, Terrain(floor=None), Retargeter(mapping).robot)
    kp = next(k for k in mapping.keypoints if k.human == "LeftFoot")
    expected = mapping.scale * P[0, names.index("LeftFoot")] + [-kp.offset[1], kp.offset[0],
                                                                kp.offset[2]]  # fmt: skip
    np.testing.assert_allclose(t["LeftFoot"][0], expected, atol=1e-12)
    assert wbik.retarget.load_mapping is load_mapping
