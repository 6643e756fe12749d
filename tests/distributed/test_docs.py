"""The README's and docs/dataset_scale.md's Python blocks run as written and do what they say."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pinocchio as pin

ROOT = Path(__file__).resolve().parents[2]


def _blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), re.S)


def _check_answers(robot, frame, goals, result) -> None:
    """Each solved item puts the frame on its goal (Pinocchio), within the limits."""
    data = robot.model.createData()
    fid = robot.frame_id(frame)
    for i in np.flatnonzero(result.success):
        pin.framesForwardKinematics(robot.model, data, result.q[i])
        err = np.abs(pin.log6(pin.SE3(np.asarray(goals[i])).actInv(data.oMf[fid])).vector)
        assert err.max() <= 1e-5 and robot.within_limits(result.q[i], tol=1e-12)


def test_readme_batch_example(ray_cluster, capsys):
    code = next(b for b in _blocks(ROOT / "README.md") if "solve_ik_batch(" in b)
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    result = scope["result"]
    assert result.success.mean() >= 0.99 and not result.invalid
    _check_answers(scope["robot"], "panda_hand_tcp", scope["goals"], result)
    assert "solved, largest error" in capsys.readouterr().out


def test_docs_dataset_scale_examples(ray_cluster, capsys):
    batch, grid_code = _blocks(ROOT / "docs" / "dataset_scale.md")
    scope: dict = {}
    exec(compile(batch, "docs/dataset_scale.md", "exec"), scope)
    result = scope["result"]
    assert list(result.invalid) == [7] and "non-finite" in result.invalid[7]
    assert not result.success[7] and result.success.mean() >= 0.99
    _check_answers(scope["robot"], scope["frame"], scope["goals"], result)
    scope = {}
    exec(compile(grid_code, "docs/dataset_scale.md", "exec"), scope)
    grid = scope["grid"]
    idx = np.rint((np.array([0.4, 0.0, 0.5]) - grid.origin) / grid.voxel).astype(int)
    assert grid.reachability([0.4, 0.0, 0.5]) == grid.share[tuple(idx)] > 0
    assert "at (0.4, 0, 0.5)" in capsys.readouterr().out
