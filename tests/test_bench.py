"""``wbik bench``: complete and consistent figures, QP replay, the reach goal, missing names."""

from __future__ import annotations

import importlib.util
import json
import sys

import numpy as np
import pytest

from wbik.bench import peers as peers_mod
from wbik.bench.qplog import load_log, replay_records, save_log
from wbik.bench.reach import GOALS, run_reach
from wbik.cli import main
from wbik.qp.recording import QPRecorder, instrument
from wbik.scenario import load_stack
from wbik.solver import Solver

STEPS = 40


def _check_percentiles(t: dict) -> None:
    assert 0 < t["p50"] <= t["p95"] <= t["p99"] <= t["max"], t
    assert 0 < t["mean"] <= t["max"]


def test_bench_json_is_complete_and_consistent(tmp_path, capsys):
    out = tmp_path / "bench.json"
    argv = ["bench", "ur5_reach", "panda_circle", "--qp", "proxqp,daqp"]
    argv += ["--steps", str(STEPS), "--json", str(out), "--quiet"]
    assert main(argv) == 0
    table = capsys.readouterr().out
    assert "ur5_reach" in table and "daqp" in table and "p99 us" in table
    data = json.loads(out.read_text())
    assert data["backends"]["used"] == ["proxqp", "daqp"]
    assert data["backends"]["missing"] == {}
    runs = data["runs"]
    combos = {(r["scenario"], r["qp"], r["start"]) for r in runs}
    assert len(runs) == len(combos) == 2 * 2 * 2  # scenarios x backends x starts
    for r in runs:
        assert r["status"] == "ok" and r["error"] is None and r["steps"] == STEPS
        _check_percentiles(r["step_time_us"])
        _check_percentiles(r["qp_time_us"])
        assert r["qp_time_us"]["p50"] <= r["step_time_us"]["max"]
        # counts add up
        assert sum(r["statuses"].values()) == STEPS
        assert r["failures"]["steps"] == STEPS - r["statuses"]["ok"]
        assert sum(r["failures"]["causes"].values()) >= r["failures"]["steps"]
        q = r["qps"]
        assert q["calls"] == q["solved"] + q["failures"]
        assert sum(v["calls"] for v in q["per_level"].values()) == q["calls"]
        assert sum(v["failures"] for v in q["per_level"].values()) == q["failures"]
        assert q["per_step"] == pytest.approx(q["calls"] / STEPS)
        # shortcut off: the backend solved the first level at every step (a cold retry of an
        # answer that failed its certificate is one call more)
        assert q["per_level"]["1"]["calls"] >= STEPS
        # violations are non-negative and the maximum is the largest component
        hv = r["hard_violation"]
        parts = [hv["position_limit"], hv["velocity_limit"], hv["hard_tasks"]]
        assert min(parts) >= 0 and hv["max"] == max(parts)
        # per-level errors: the scenario's levels 1 (tracked task) and 2 (posture)
        assert set(r["levels"]) == {"1", "2"}
        for lev in r["levels"].values():
            assert 0 <= lev["final_error"] <= lev["max_error"] < np.inf
        assert r["levels"]["1"]["max_error"] < 1e-3  # the tracked frame follows its target
    # the same problem on two backends gives the same motion (a QP has one optimum)
    by = {(r["scenario"], r["qp"], r["start"]): r for r in runs}
    for sc in ("ur5_reach", "panda_circle"):
        a = by[(sc, "proxqp", "warm")]["levels"]["1"]["final_error"]
        b = by[(sc, "daqp", "cold")]["levels"]["1"]["final_error"]
        assert abs(a - b) <= 1e-6


def _recorded_run(qp: str, steps: int):
    scenario = load_stack("ur5_reach")
    options = {**scenario.solver_options, "shortcut": False}
    try:
        solver = Solver(scenario.stack, qp, polish=False, **options)
    except TypeError:  # a Solver without the polish option
        solver = Solver(scenario.stack, qp, **options)
    recorder = QPRecorder()
    instrument(solver, warm=True, recorder=recorder)
    conf = scenario.configuration()
    dqs = []
    for k in range(steps):
        recorder.step = k
        scenario.set_targets((k + 1) * scenario.dt)
        res = solver.step(conf, scenario.dt)
        conf.integrate_inplace(res.velocity, scenario.dt)
        dqs.append(res.dq.copy())
    return scenario, recorder, dqs


@pytest.mark.parametrize("qp", ["proxqp", "osqp"])
def test_replayed_qps_reproduce_the_steps(tmp_path, qp):
    steps = 25
    scenario, recorder, dqs = _recorded_run(qp, steps)
    run = {"scenario": "ur5_reach", "qp": qp, "start": "warm", "robot": "ur5"}
    meta, records = load_log(save_log(recorder, tmp_path, run))
    assert meta["count"] == len(records) == len(recorder.records) >= steps
    for saved, live in zip(records, recorder.records):
        for a, b in zip(saved.arrays, live.arrays):
            assert np.array_equal(a, b)
    replayed = replay_records(records, qp)
    nv = scenario.robot.nv
    level1 = {}
    for r, (x, _t) in zip(records, replayed):
        assert x is not None and r.x is not None
        assert np.abs(x - r.x).max() <= 1e-8
        if r.level == 1:
            level1[r.step] = (r, x)
    # ur5_reach: the arm's six joints leave the posture level no freedom, so each step's
    # displacement is the level-1 QP's solution, clipped to the joint bounds.
    assert sorted(level1) == list(range(steps))
    for k, dq in enumerate(dqs):
        r, x = level1[k]
        step = np.minimum(np.maximum(x[:nv], r.lb[:nv]), r.ub[:nv])
        assert np.abs(step - dq).max() <= 1e-8
        assert np.abs(dq).max() > 1e-6  # the arm moved: the comparison is not between zeros


def test_save_qps_and_replay_command(tmp_path, capsys):
    folder = tmp_path / "qps"
    argv = ["bench", "ur5_reach", "--qp", "osqp", "--start", "warm", "--steps", "15"]
    assert main([*argv, "--save-qps", str(folder), "--quiet"]) == 0
    files = sorted(folder.glob("*.npz"))
    assert [f.name for f in files] == ["ur5_reach__osqp__warm.npz"]
    out = tmp_path / "replay.json"
    assert main(["bench", "qps", str(folder), "--qp", "osqp,daqp", "--json", str(out)]) == 0
    assert "QPs from 1 file(s)" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["problems"] == 15
    osqp = data["results"]["osqp"]
    assert osqp["reproduction"]["problems"] == 15
    assert osqp["reproduction"]["max_abs_diff"] <= 1e-8
    for r in data["results"].values():
        assert r["solved"] <= r["problems"] and r["success"] <= r["solved"]
        assert r["max_primal_residual"] >= 0 and r["max_cost_gap"] >= 0
    assert data["results"]["daqp"]["success"] == 15


def test_reach_ur5_200_targets_are_solved():
    """The reach protocol's solve rate, with a budget (100 ms of CPU) that no machine speed
    decides: the goal within 5 ms is a benchmark figure (benchmarks/README.md), not a test."""
    result = run_reach(
        ["ur5"], targets=200, seed=0, starts=("mid", "random"), clock="cpu", budget_ms=100.0
    )
    mid, rand = result["results"]
    assert (mid["start"], rand["start"]) == ("mid", "random")
    assert mid["targets"] == 200
    assert mid["solve_rate"] >= GOALS["solve_rate"], mid
    assert rand["solve_rate"] >= 99.0, rand
    for r in (mid, rand):
        assert r["success_flag_mismatches"] == 0  # IKResult.success agrees with FK
        assert r["p50_ms"] <= r["p95_ms"] <= 100.0


def test_reach_without_rtb_says_so_and_times_the_batch(tmp_path, capsys, monkeypatch):
    """`wbik bench reach` where the toolbox is missing: named, skipped, the rest runs; the
    batch entry's throughput is in the same output (wbik alone: no peer needed)."""
    from wbik.bench.peers import rtb as rtb_peer

    monkeypatch.setattr(rtb_peer, "MODULE", "no_such_roboticstoolbox")
    out = tmp_path / "reach.json"
    argv = ["bench", "reach", "--robots", "ur5", "--targets", "10", "--starts", "random"]
    argv += ["--budget-ms", "100", "--batch", "panda", "--json", str(out)]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "roboticstoolbox-python) is not installed" in captured.err
    assert "is not installed: its ik_LM is skipped" in captured.out
    assert "converged solves per second per core" in captured.out
    data = json.loads(out.read_text())
    assert data["peers"]["rtb"]["status"] == "skipped"
    assert "pip install roboticstoolbox-python" in data["peers"]["rtb"]["reason"]
    (row,) = data["results"]
    assert "peers" not in row and row["limit_violations"] == 0 and row["solved"] >= 9
    batch = data["batch"]
    assert batch["robot"] == "panda" and batch["problems"] == 10
    assert batch["converged"] >= 9 and batch["success_flag_mismatches"] == 0
    assert batch["solves_per_cpu_s"] == pytest.approx(batch["converged"] / batch["cpu_s"])
    # and without either
    assert main(["bench", "reach", "--robots", "ur5", "--targets", "5", "--no-rtb"]
                + ["--batch", "none", "--quiet", "--json", str(out)]) == 0  # fmt: skip
    data = json.loads(out.read_text())
    assert "peers" not in data and "batch" not in data


def test_missing_backend_and_peer_are_reported_by_name(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(peers_mod.PEERS, "pink", ("no_such_pink_module", "pin-pink"))
    out = tmp_path / "bench.json"
    argv = ["bench", "ur5_reach", "--qp", "proxqp,nosuchqp,hpipm", "--start", "warm"]
    argv += ["--steps", "20", "--peers", "--json", str(out)]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "backend nosuchqp skipped" in err and "backend casadi:hpipm skipped" in err
    assert "pink skipped: no_such_pink_module is not installed" in err
    data = json.loads(out.read_text())
    missing = data["backends"]["missing"]
    assert set(missing) == {"nosuchqp", "casadi:hpipm"}
    assert "optimal-control" in missing["casadi:hpipm"]
    assert [(r["qp"], r["status"]) for r in data["runs"]] == [("proxqp", "ok")]
    entry = data["peers"][0]
    assert entry["peers"]["pink"]["status"] == "missing"
    placo = entry["peers"]["placo"]
    if importlib.util.find_spec("placo") is None:
        assert placo["status"] == "missing"
        return
    assert placo["status"] == "ok" and placo["failed_steps"] == 0
    assert placo["ratio_p50"] == pytest.approx(
        placo["step_time_us"]["p50"] / entry["wbik"]["step_time_us"]["p50"]
    )
    # the same stack reaches the same motion on both sides
    w1 = entry["wbik"]["levels"]["1"]["final_error"]
    assert abs(placo["levels"]["1"]["final_error"] - w1) <= 1e-6


def test_peer_not_expressible_is_reported():
    scenario = load_stack("talos_reach")
    with pytest.raises(peers_mod.NotExpressible, match="inequality task"):
        peers_mod.two_levels(scenario, "Pink")
    hard, weighted, how = peers_mod.two_levels(load_stack("ur5_reach"), "PlaCo")
    assert (hard, weighted) == (["tool"], ["posture"]) and "level 1 as hard" in how


def test_methods_without_classic_is_a_clean_error(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "wbik.classic.compare", None)
    assert main(["bench", "methods"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("wbik: error: ") and "wbik.classic" in err[0]
