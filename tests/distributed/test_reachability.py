"""Capability maps: the same on Ray as here, every "reached" true (an independent IK answer
checked by Pinocchio), the orientation set uniform, the files and the query right."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from _wbik_helpers import cached_robot

import wbik
from wbik.reachability import ReachabilityMap, orientations, reachability_map

SMALL = dict(voxel=0.25, orientations_per_voxel=6, restarts=2, seed=4)


@pytest.fixture(scope="module")
def panda_map() -> ReachabilityMap:
    return reachability_map("panda", **SMALL)


def test_ray_map_equals_the_serial_map(ray_cluster, panda_map):
    seen = []
    on_ray = reachability_map(
        "panda", workers=2, progress=lambda d, t: seen.append((d, t)), **SMALL
    )
    np.testing.assert_array_equal(on_ray.reached, panda_map.reached)
    np.testing.assert_array_equal(on_ray.share, panda_map.share)
    assert seen[-1][0] == seen[-1][1] == panda_map.settings["voxels_solved"]


def test_every_reached_cell_is_reachable_and_far_cells_are_not(panda_map):
    robot = cached_robot("panda")
    frame = panda_map.frame
    fid = robot.frame_id(frame)
    data = robot.model.createData()
    centres = panda_map.centres()
    task = wbik.FrameTask(frame)
    stack = wbik.Stack(levels=[[task]])
    cells = np.argwhere(panda_map.reached)
    assert 20 <= len(cells) < panda_map.reached.size
    rng = np.random.default_rng(0)
    for i, j, k, o in cells[rng.choice(len(cells), 25, replace=False)]:
        x, y, z, w = panda_map.orientations[o]
        goal = pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), centres[i, j, k])
        task.set_target(goal)
        res = wbik.solve_ik(robot, stack, tolerance=1e-5, restarts=50, rng=rng)
        assert res.success
        pin.framesForwardKinematics(robot.model, data, res.q)
        assert np.abs(pin.log6(goal.actInv(data.oMf[fid])).vector).max() <= 1e-5
        assert robot.within_limits(res.q, tol=1e-9)
    # Beyond the sum of the link lengths from the first joint: nothing.
    origin = np.array(panda_map.settings["chain_origin"])
    far = np.linalg.norm(centres - origin, axis=-1) > panda_map.settings["reach_bound"]
    assert far.any() and not panda_map.reached[far].any()
    # The Panda reaches about 0.85 m from its shoulder: nothing at 1 m, most at 0.5 m.
    dist = np.linalg.norm(centres - origin, axis=-1)
    assert panda_map.share[dist > 1.0].max() == 0.0
    assert panda_map.share[(dist > 0.3) & (dist < 0.6)].mean() > 0.5


def test_self_collision_only_removes_answers():
    free = reachability_map("panda", collision=True, **SMALL)
    plain = reachability_map("panda", **SMALL)
    assert not (free.reached & ~plain.reached).any()  # the same seeds: a subset
    assert free.reached.sum() < plain.reached.sum()


def test_orientations_are_unit_and_uniform():
    q = orientations(512)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    # Uniform on the 3-sphere: E[q q^T] = I / 4.
    np.testing.assert_allclose(q.T @ q / len(q), np.eye(4) / 4, atol=0.01)

    # Evenly spread: the closest two of 32 are farther apart than in any of 200 random sets.
    def gap(q: np.ndarray) -> float:
        return float(np.arccos(np.clip(np.abs(q @ q.T) - 2 * np.eye(len(q)), -1, 1)).min())

    rng = np.random.default_rng(0)
    random_sets = rng.normal(size=(200, 32, 4))
    random_sets /= np.linalg.norm(random_sets, axis=2, keepdims=True)
    assert gap(orientations(32)) > max(gap(r) for r in random_sets)


def test_query_files_and_bad_input(panda_map, tmp_path):
    c = panda_map.centres()
    i, j, k = np.argwhere(panda_map.share > 0)[0]
    assert panda_map.reachability(c[i, j, k] + 0.4 * panda_map.voxel) == panda_map.share[i, j, k]
    np.testing.assert_array_equal(
        panda_map.reachability([c[i, j, k], [10.0, 0.0, 0.0]]), [panda_map.share[i, j, k], 0.0]
    )
    with pytest.raises(wbik.InvalidInputError, match="point"):
        panda_map.reachability([0.1, 0.2])
    back = ReachabilityMap.load(panda_map.save(tmp_path / "m.npz"))
    np.testing.assert_array_equal(back.reached, panda_map.reached)
    np.testing.assert_array_equal(back.share, panda_map.share)
    assert back.settings == panda_map.settings and back.frame == panda_map.frame
    import matplotlib.image

    png = matplotlib.image.imread(panda_map.plot(tmp_path / "m.png"))
    assert png.shape[0] > 300 and png[..., :3].std() > 0.05
    page = panda_map.html(tmp_path / "m.html").read_text()
    assert f"{int((panda_map.share > 0).sum())} voxels reached" in page
    with pytest.raises(wbik.InvalidInputError, match="planar base"):
        reachability_map("tiago")
    with pytest.raises(wbik.InvalidInputError, match="voxel must be"):
        reachability_map("panda", voxel=0.0)
    with pytest.raises(wbik.InvalidInputError, match="not a reachability map"):
        (tmp_path / "bad.npz").write_bytes(b"x")
        ReachabilityMap.load(tmp_path / "bad.npz")


def test_the_reachability_command(tmp_path, capsys):
    """`wbik reachability` writes the map, its slices and its page, and says what it found."""
    from wbik.cli import main

    out = tmp_path / "ur5.npz"
    assert main(["reachability", "ur5", "--voxel", "0.3", "--orientations", "4",
                 "--out", str(out)]) == 0  # fmt: skip
    text = capsys.readouterr().out
    grid = ReachabilityMap.load(out)
    assert grid.robot == "ur5" and grid.orientations.shape == (4, 4)
    assert out.with_suffix(".png").stat().st_size > 10_000
    assert "voxels reached" in out.with_suffix(".html").read_text()
    assert f"reached at all: {int((grid.share > 0).sum())} voxels" in text
    assert main(["reachability", "ur5", "--voxel", "0"]) == 2  # named, before any work
    assert "voxel must be in [0.005, 1] m" in capsys.readouterr().err
