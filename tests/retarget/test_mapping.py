"""Mapping files: the shipped G1 mapping, and errors that name the file, line and key."""

from __future__ import annotations

import pytest

from wbik.retarget import load_mapping, mapping_names
from wbik.retarget.mapping import mappings_dir
from wbik.scenario import ScenarioError


def test_the_shipped_g1_mapping_reads_and_scales_by_height():
    assert "g1_mocap" in mapping_names()
    m = load_mapping("g1_mocap")
    assert m.robot_name == "g1" and m.skeleton.name == "mocap"
    assert m.scale == pytest.approx(1.32 / 1.78)
    assert {k.level for k in m.keypoints} == {1, 2}
    assert [f.toe for f in m.feet] == ["LeftToeBase", "RightToeBase"]


def _broken(tmp_path, old: str, new: str, marker: str):
    """The shipped mapping with ``old`` replaced by ``new``, and the line of ``marker``."""
    text = (mappings_dir() / "g1_mocap.toml").read_text()
    assert old in text
    text = text.replace(old, new, 1)
    path = tmp_path / "broken.toml"
    path.write_text(text)
    return path, text[: text.index(marker)].count("\n") + 1


@pytest.mark.parametrize(
    ("old", "new", "marker", "key", "message"),
    [
        ("[keypoints.LeftLeg]", "[keypoints.LeftLegg]", "[keypoints.LeftLegg]",
         "keypoints.LeftLegg", "keypoint 'LeftLegg' is not in skeleton 'mocap' (did you mean 'LeftLeg'"),
        ('robot = "left_knee_link"', 'robot = "left_knee_lnk"', "left_knee_lnk",
         "keypoints.LeftLeg.robot",
         "'left_knee_lnk' is neither a frame of 'g1' nor a site (did you mean 'left_knee_link'"),
        ('robot = "left_toe"\nlevel = 1', 'robot = "left_toe"\nlevel = 0', "level = 0",
         "keypoints.LeftToeBase.level", "expected an integer >= 1, got integer 0"),
        ("speed = 0.3", "speed = 0.0", "speed = 0.0", "contact.speed",
         "expected a number > 0 (m/s), got 0"),
    ],
)  # fmt: skip
def test_a_bad_mapping_names_its_file_line_and_key(tmp_path, old, new, marker, key, message):
    path, line = _broken(tmp_path, old, new, marker)
    with pytest.raises(ScenarioError) as info:
        load_mapping(path)
    err = info.value
    assert err.path == str(path) and err.key == key, str(err)
    assert message in str(err)
    assert err.line == line, str(err)
    assert str(err).startswith(f"{path}, line {line}: {key}: ")


def test_keypoints_missing_from_the_motion_name_the_mapping_line_and_the_motion():
    m = load_mapping("g1_mocap")
    names = [n for n in m.skeleton.joints if n != "LeftHand"]
    with pytest.raises(ScenarioError, match=r"keypoints\.LeftHand: keypoint 'LeftHand' is not in "
                       r"lafan\.bvh"):  # fmt: skip
        m.check_motion(names, "lafan.bvh")


def test_the_lafan1_mapping_retargets_lafan1_named_keypoints():
    """g1_lafan reads LAFAN1's joint names: the shipped excerpt with its joints renamed the
    LAFAN1 way (and the fingers dropped) retargets with the hard guarantees held."""
    import numpy as np

    from wbik.retarget import HumanMotion, Retargeter, Terrain, example_clip, load_motion
    from wbik.retarget.data import terrain_beside

    mocap = load_motion(example_clip()).slice(0, 45)
    rename = {"LeftToeBase": "LeftToe", "RightToeBase": "RightToe", "Spine1": "Spine2"}
    lafan = ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RightUpLeg", "RightLeg",
             "RightFoot", "RightToeBase", "Spine", "Spine1", "Neck", "Head", "LeftShoulder",
             "LeftArm", "LeftForeArm", "LeftHand", "RightShoulder", "RightArm", "RightForeArm",
             "RightHand"]  # fmt: skip
    P = np.stack([mocap.joint(n) for n in lafan], axis=1)
    motion = HumanMotion(P, tuple(rename.get(n, n) for n in lafan), mocap.fps, "lafan-named")
    m = load_mapping("g1_lafan")
    assert m.skeleton.name == "lafan" and m.scale == pytest.approx(1.32 / 1.70)
    terrain = Terrain.from_urdf(terrain_beside(example_clip()))
    metrics = Retargeter(m, terrain).run(motion).metrics()
    assert metrics.penetration_frames == 0 and metrics.self_collision_frames == 0
    assert metrics.position_limit_violations == 0 and metrics.velocity_limit_violations == 0


def test_the_talos_mapping_retargets_the_excerpt_on_a_flat_floor():
    """talos_mocap: the first 2 s of the excerpt (standing, then a first step) onto TALOS on a
    flat floor, the hard guarantees held and the level-1 points within a few centimetres."""
    from wbik.retarget import Retargeter, Terrain, example_clip, load_motion

    m = load_mapping("talos_mocap")
    assert m.robot_name == "talos" and m.scale == pytest.approx(1.75 / 1.78)
    motion = load_motion(example_clip()).slice(0, 240)
    metrics = Retargeter(m, Terrain()).run(motion).metrics()
    assert metrics.penetration_frames == 0 and metrics.self_collision_frames == 0
    assert metrics.position_limit_violations == 0 and metrics.velocity_limit_violations == 0
    assert metrics.tracking_by_level["level 1"] < 0.05 and metrics.flips == 0
