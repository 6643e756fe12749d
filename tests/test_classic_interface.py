"""The common interface: every method, one call shape, one result, no NaN; and the comparison.

References: Pinocchio's forward kinematics of each returned configuration (the reported errors
must equal the independent ones), the model's joint limits, and the JSON written by the
comparison command (its figures checked against each other).
"""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

import wbik
from wbik.classic import METHODS, ClassicIKResult, make_method, solve
from wbik.classic.compare import main
from wbik.exceptions import InvalidInputError

# The learned methods (approximate alone) have their own tests in test_classic_learned.py.
UR5_METHODS = [m for m in METHODS if m not in ("planar-2link", "learned", "learned+qp")]


def independent_errors(robot, frame, q, target: pin.SE3) -> tuple[float, float]:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    M = data.oMf[robot.frame_id(frame)]
    return (
        float(np.linalg.norm(M.translation - target.translation)),
        float(np.linalg.norm(pin.log3(target.rotation.T @ M.rotation))),
    )


@pytest.mark.parametrize("name", UR5_METHODS)
def test_every_method_has_the_same_interface(name):
    robot = wbik.load_robot("ur5")
    method = make_method(name, robot, "tool0")
    rng = np.random.default_rng(5)
    q_true = robot.random_configuration(rng)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q_true)
    target = pin.SE3(data.oMf[robot.frame_id("tool0")])
    q0 = np.clip(q_true + 0.1, robot.model.lowerPositionLimit, robot.model.upperPositionLimit)
    res = method.solve(target, q0)
    assert isinstance(res, ClassicIKResult) and res.method == method.name
    assert res.q.shape == (robot.nq,) and np.all(np.isfinite(res.q))
    ep, er = independent_errors(robot, "tool0", res.q, target)
    assert res.position_error == pytest.approx(ep, abs=1e-12)
    if res.mode == "pose":
        assert res.rotation_error == pytest.approx(er, abs=1e-12)
    assert res.success, res
    assert res.errors == (res.position_error, res.rotation_error)
    assert res.time > 0 and res.iterations >= 0 and res.within_limits
    assert res.history.ndim == 2 and res.history.shape[1] == 2
    # out of reach: reported, never NaN
    far = method.solve(pin.SE3(target.rotation, np.array([4.0, 0.0, 0.0])), q0)
    assert not far.success and np.all(np.isfinite(far.q))
    assert np.isfinite(far.position_error) and np.isfinite(far.rotation_error)


def test_restarts_and_the_solve_helper():
    robot = wbik.load_robot("ur5")
    rng = np.random.default_rng(0)
    data = robot.model.createData()
    targets = []
    for _ in range(10):
        pin.framesForwardKinematics(robot.model, data, robot.random_configuration(rng))
        targets.append(pin.SE3(data.oMf[robot.frame_id("tool0")]))
    single = [solve(robot, "tool0", T, method="pinv").success for T in targets]
    multi = [solve(robot, "tool0", T, method="pinv", restarts=5, seed=1) for T in targets]
    assert sum(r.success for r in multi) >= sum(single)
    assert max(r.info["attempts"] for r in multi) > 1 or all(single)
    with pytest.raises(InvalidInputError, match="unknown IK method"):
        make_method("simulated-annealing", robot)
    # The learned methods by name: the network trained as asked, then the QP warm-started.
    from wbik.classic.learned import LearnedIK, LearnedWarmStartIK

    learned = make_method("learned", robot, "tool0", samples=500, epochs=2)
    assert isinstance(learned, LearnedIK) and learned.net is not None
    both = make_method(
        "learned+qp", robot, "tool0", samples=500, epochs=2, tolerance=1e-6, restarts=10
    )
    assert isinstance(both, LearnedWarmStartIK) and both.learned.net is not None
    res = both.solve(targets[0], robot.q_ref)
    assert res.success and independent_errors(robot, "tool0", res.q, targets[0])[0] <= 1e-6
    with pytest.raises(InvalidInputError, match="restarts"):
        make_method("dls", robot, restarts=-1)


def test_compare_command_writes_consistent_json_and_a_plot(tmp_path, capsys):
    out, fig = tmp_path / "methods.json", tmp_path / "errors.png"
    code = main(
        [
            "--robots",
            "ur5",
            "--targets",
            "4",
            "--seed",
            "1",
            "--learned-samples",
            "500",
            "--learned-epochs",
            "3",
            "--json",
            str(out),
            "--plot",
            str(fig),
            "--quiet",
            "--methods",
            "closed-form",
            "pinv",
            "dls",
            "nlp",
            "learned",
            "learned+qp",
            "qp",
            "ccd (position)",
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "closed-form" in text and "warm start" in text
    report = json.loads(out.read_text())
    section = report["robots"][0]
    assert section["robot"] == "ur5" and section["targets"] == 4
    rows = section["methods"]
    assert set(rows) == {
        "closed-form",
        "pinv",
        "dls",
        "nlp",
        "learned",
        "learned+qp",
        "qp",
        "ccd (position)",
    }
    for label, s in rows.items():
        assert s["n"] == 4 and sum(s["statuses"].values()) == 4, label
        assert 0.0 <= s["success_rate"] <= 1.0
        assert 0 <= s["limit_violations"] <= 4
        assert s["time_p95_ms"] >= 0 and s["time_mean_ms"] > 0
        assert s["position_error_median"] <= s["position_error_p95"] + 1e-15
        assert s["stretch"]["status"] and s["beyond"]["status"]
    assert rows["closed-form"]["success_rate"] == 1.0
    assert rows["closed-form"]["stretch"]["status"] == "singular"  # UR5 at q = 0
    assert not rows["closed-form"]["beyond"]["success"]  # 1 cm beyond reach
    assert "learned" not in section["history_first_target"]  # not iterative
    assert section["history_first_target"]["dls"]
    assert fig.stat().st_size > 1000


def test_compare_reports_bad_robot_and_bad_counts(capsys):
    assert main(["--robots", "no_such_robot", "--quiet"]) == 2
    assert "unknown robot" in capsys.readouterr().err
    assert main(["--targets", "0", "--quiet"]) == 2
