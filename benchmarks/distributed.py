"""Dataset scale on Ray: batch IK, a capability map and dataset retargeting, 1 and 2 workers.

    python benchmarks/distributed.py [--part batch|reachability|retarget ...] [--json out.json]
        [--problems 200000] [--voxel 0.05] [--orientations 32] [--sample 300]

* **batch**: ``wbik.solve_ik_batch`` on Panda, reachable targets (forward kinematics of
  configurations drawn inside the limits), from ``q_ref`` with 20 restarts, 1e-5 per axis,
  limits enforced: in this process (one core), then on Ray with 1 and 2 workers, each twice on
  its cluster ("cold": the workers start; "warm": a second call, as in a session that keeps
  its cluster open). Each answer
  is checked again with Pinocchio's forward kinematics; the Ray answers must equal the
  serial ones bit for bit.
* **reachability**: the Panda capability map (``--voxel``, ``--orientations``) with 1 and 2
  workers (equal maps), then its accuracy on ``--sample`` voxels against a denser reference:
  the same orientations with 50 restarts of 200 iterations, and 4 times the orientations.
* **retarget**: the fetched climbing clips (``wbik data fetch``; ``WBIK_DATA``) cut in
  windows of 600 frames, one task each, with 1 and 2 workers (``--qp``, default proxqp),
  and how many windows came out the same bit for bit on 1 and 2 workers.

Parallel efficiency is ``T(1 worker) / (2 T(2 workers))``, each on a fresh local Ray cluster
(its start not counted, its workers' start counted). Ray's overhead per task is the wall
time the workers were not inside the tasks' work: ``(workers x wall - work) / tasks``.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

import wbik
from wbik.reachability import reach_chunk, reachability_map


def _fresh_ray(workers: int):
    import ray

    if ray.is_initialized():
        ray.shutdown()
    ray.init(num_cpus=workers, include_dashboard=False, logging_level=logging.WARNING)
    return ray


def _goals(robot, frame, n, seed=1):
    data = robot.model.createData()
    fid = robot.frame_id(frame)
    rng = np.random.default_rng(seed)
    out = np.empty((n, 4, 4))
    for i in range(n):
        pin.framesForwardKinematics(robot.model, data, robot.random_configuration(rng))
        out[i] = data.oMf[fid].homogeneous
    return out


def batch(problems: int) -> dict:
    robot = wbik.load_robot("panda")
    frame = robot.frame("end_effectors")
    stack = wbik.Stack(levels=[[wbik.FrameTask(frame)]])
    goals = _goals(robot, frame, problems)
    kw = dict(tolerance=1e-5, restarts=20)
    t = time.perf_counter()
    serial = wbik.solve_ik_batch(robot, stack, goals, rng=np.random.default_rng(3), **kw)
    runs = {"serial": (time.perf_counter() - t, serial)}
    for workers in (1, 2):
        ray = _fresh_ray(2)
        for when in ("cold", "warm"):  # the cluster's first call, then a second one
            t = time.perf_counter()
            out = wbik.solve_ik_batch(
                robot, stack, goals, rng=np.random.default_rng(3), workers=workers, **kw
            )
            runs[f"ray {workers} {when}"] = (time.perf_counter() - t, out)
            assert np.array_equal(out.q, serial.q), "Ray's answers differ from the serial ones"
        ray.shutdown()
    data = robot.model.createData()
    fid = robot.frame_id(frame)
    ok = np.zeros(problems, dtype=bool)
    for i in range(problems):
        pin.framesForwardKinematics(robot.model, data, serial.q[i])
        err = np.abs(pin.log6(pin.SE3(goals[i]).actInv(data.oMf[fid])).vector).max()
        ok[i] = err <= 1e-5 and robot.within_limits(serial.q[i], tol=1e-12)

    def tasks(workers: int) -> int:  # as solve_ik_batch chunks them
        chunk = min(max(-(-problems // (4 * workers)), 1000), 25_000)
        return -(-problems // chunk)

    out = {"problems": problems, "solved": float(ok.mean()),
           "flag_mismatches": int((ok != serial.success).sum())}  # fmt: skip
    for name, (wall, res) in runs.items():
        w = 1 if name == "serial" else int(name.split()[1])
        out[name] = {"wall_s": wall, "converged_per_s": float(ok.sum() / wall)}
        if name != "serial":
            out[name]["tasks"] = tasks(w)
            out[name]["overhead_per_task_ms"] = 1e3 * (w * wall - res.time.sum()) / tasks(w)
    for when in ("cold", "warm"):
        out[f"efficiency_1_to_2_{when}"] = runs[f"ray 1 {when}"][0] / (2 * runs[f"ray 2 {when}"][0])
    return out


def reachability(voxel: float, k: int, sample: int) -> dict:
    runs = {}
    for workers in (1, 2):
        ray = _fresh_ray(2)
        m = reachability_map("panda", voxel=voxel, orientations_per_voxel=k, workers=workers)
        ray.shutdown()
        runs[workers] = m
    a, b = runs[1], runs[2]
    assert np.array_equal(a.reached, b.reached), "the maps on 1 and 2 workers differ"
    robot = wbik.load_robot("panda")
    solved = a.settings["voxels_solved"]
    rng = np.random.default_rng(0)
    centres = a.centres().reshape(-1, 3)
    within = np.flatnonzero(
        np.linalg.norm(centres - a.settings["chain_origin"], axis=1) <= a.settings["reach_bound"]
    )
    pick = rng.choice(within, min(sample, within.size), replace=False)
    seeds = rng.integers(2**63, size=pick.size * 4 * k, dtype=np.uint64)
    dense = {"tolerance": 1e-5, "max_iterations": 200, "restarts": 50}
    ref = reach_chunk(robot, a.frame, centres[pick], a.orientations, seeds[: pick.size * k],
                      dense, False)  # fmt: skip
    mine = a.reached.reshape(-1, k)[pick]
    more = wbik.reachability.orientations(4 * k)
    ref4 = reach_chunk(robot, a.frame, centres[pick], more, seeds, dense, False)
    voxel_ref = ref.any(axis=1) | ref4.any(axis=1)
    voxel_mine = mine.any(axis=1)
    return {
        "voxel": voxel, "orientations": k, "grid": list(a.shape), "voxels_solved": solved,
        "problems": solved * k, "wall_s_1": a.seconds, "wall_s_2": b.seconds,
        "problems_per_s_2": solved * k / b.seconds,
        "efficiency_1_to_2": a.seconds / (2 * b.seconds),
        "sample_voxels": int(pick.size),
        "false_reachable_cells": float((mine & ~ref).mean()),
        "missed_cells": float((~mine & ref).mean()),
        "false_reachable_voxels": float((voxel_mine & ~voxel_ref).mean()),
        "missed_voxels": float((~voxel_mine & voxel_ref).mean()),
        "share_error_mean": float(np.abs(mine.mean(axis=1) - ref.mean(axis=1)).mean()),
    }  # fmt: skip


def retarget(qp: str, window: int = 600) -> dict:
    from wbik.retarget.data import clips, default_data_dir, terrain_beside
    from wbik.retarget.dataset import ClipJob, RetargetOptions, retarget_dataset

    folder = default_data_dir() / "holosoma" / "climb"
    files = clips(folder)
    if not files:
        return {"skipped": f"no clips in {folder}: run `wbik data fetch` first"}
    tmp = Path(tempfile.mkdtemp(prefix="wbik-dataset-"))
    jobs = []
    for clip in files:
        motion = np.load(clip)
        for start in range(0, motion.shape[0] - window // 2, window):
            part = tmp / "in" / f"{clip.stem}_{start}.npy"
            part.parent.mkdir(parents=True, exist_ok=True)
            np.save(part, motion[start : start + window])
            jobs.append(ClipJob(part, part.stem, terrain_beside(clip)))
    runs = {}
    for workers in (1, 2):
        ray = _fresh_ray(2)
        options = RetargetOptions(tmp / f"out{workers}", qp=qp, html=False, plot=False)
        t = time.perf_counter()
        outcomes = retarget_dataset(jobs, options, workers=workers, resume=False)
        runs[workers] = (time.perf_counter() - t, outcomes)
        ray.shutdown()
    diffs = []
    for job in jobs:
        q1 = np.load(tmp / "out1" / f"{job.stem}.npz")["q"]
        q2 = np.load(tmp / "out2" / f"{job.stem}.npz")["q"]
        diffs.append(float(np.abs(q1 - q2).max()))
    shutil.rmtree(tmp)
    frames = sum(o.metrics.frames for o in runs[1][1].values())
    work = {w: sum(o.seconds for o in outcomes.values()) for w, (_, outcomes) in runs.items()}
    return {
        "qp": qp, "clips": len(jobs), "frames": frames, "wall_s_1": runs[1][0], "wall_s_2": runs[2][0],
        "frames_per_s_2": frames / runs[2][0],
        "efficiency_1_to_2": runs[1][0] / (2 * runs[2][0]),
        "overhead_per_task_s_2": (2 * runs[2][0] - work[2]) / len(jobs),
        "clips_equal_bit_for_bit": sum(d == 0.0 for d in diffs),
        "max_difference_1_vs_2": max(diffs),
    }  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", nargs="+", default=["batch", "reachability", "retarget"],
                    choices=["batch", "reachability", "retarget"])  # fmt: skip
    ap.add_argument("--problems", type=int, default=200_000)
    ap.add_argument("--voxel", type=float, default=0.05)
    ap.add_argument("--orientations", type=int, default=32)
    ap.add_argument("--sample", type=int, default=300)
    ap.add_argument("--qp", default="proxqp", help="the retargeting's QP backend")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()
    out = {}
    if "batch" in args.part:
        out["batch"] = batch(args.problems)
        print(json.dumps(out["batch"], indent=1), flush=True)
    if "reachability" in args.part:
        out["reachability"] = reachability(args.voxel, args.orientations, args.sample)
        print(json.dumps(out["reachability"], indent=1), flush=True)
    if "retarget" in args.part:
        out["retarget"] = retarget(args.qp)
        print(json.dumps(out["retarget"], indent=1), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
