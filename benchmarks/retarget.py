"""Retargeting side by side: wbik's strict cascade and a GMR-style weighted baseline on mink.

Both retarget the same clips onto the same G1 (one URDF, compiled by Pinocchio and by MuJoCo),
with the same mapping, scale and targets, and both are scored by the same
:func:`wbik.retarget.metrics.evaluate` on their configurations::

    wbik data fetch                       # the five climbing clips (holosoma-retargeting)
    python benchmarks/retarget.py [CLIP_OR_DIR ...] [--frames N] [--json out.json]

``--every N`` keeps every N-th frame of each clip (4: the 30 frames/s holosoma-retargeting
reads these 120 frames/s clips at). ``--sweep`` instead runs wbik alone with the solver settings ``docs/retargeting.md`` compares
(level damping, substeps, the cascade's smoothing, an acceleration limit) and prints one row
each. Without a clip it runs every clip that ``wbik data fetch`` put in its default folder, or the
shipped excerpt when there is none. ``--frames N`` keeps the first N frames of each clip. The
baseline is :class:`wbik.bench.peers.gmr_style.GMRStyleRetargeter` (two weighted stages of at
most 10 iterations per frame, daqp, previous-frame seed, joint limits; no velocity limits, no
contact, no collision: as GMR). Frames per second are wall-clock on this machine, one core,
both in the same process.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

from wbik.bench.peers.gmr_style import GMRStyleRetargeter
from wbik.retarget import Retargeter, Terrain, example_clip, load_mapping, load_motion
from wbik.retarget.contact import detect_contact
from wbik.retarget.data import clips, default_data_dir, terrain_beside
from wbik.retarget.metrics import evaluate, format_table
from wbik.retarget.pipeline import keypoint_targets


def default_clips() -> list[Path]:
    fetched = default_data_dir() / "holosoma" / "climb"
    return clips(fetched) if fetched.is_dir() else [example_clip()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("clips", nargs="*", help="clips or folders (default: the fetched clips)")
    ap.add_argument("--frames", type=int, help="first N frames of each clip only")
    ap.add_argument("--mapping", default="g1_mocap")
    ap.add_argument("--json", help="write every metric of both sides here")
    ap.add_argument("--sweep", action="store_true", help="compare wbik's settings instead")
    ap.add_argument("--every", type=int, default=1, help="keep every N-th frame")
    args = ap.parse_args(argv)
    files: list[Path] = []
    for item in args.clips:
        files += clips(item) if Path(item).is_dir() else [Path(item)]
    files = files or default_clips()
    mapping = load_mapping(args.mapping)
    out: dict[str, dict[str, object]] = {}
    warnings.simplefilter("ignore")  # the self-pair notice of the URDF, once per retargeter
    if args.sweep:
        return sweep(files, mapping, args.frames, args.every)
    for clip in files:
        motion = load_motion(clip, skeleton=mapping.skeleton)
        if args.every > 1:
            motion = motion.every(args.every)
        if args.frames:
            motion = motion.slice(0, min(args.frames, motion.frames))
        urdf = terrain_beside(clip)
        terrain = Terrain.from_urdf(urdf) if urdf is not None else Terrain()
        ours = Retargeter(mapping, terrain)
        result = ours.run(motion)
        m_ours = result.metrics()
        peer = GMRStyleRetargeter(mapping, terrain)
        base = peer.run(motion)
        targets = keypoint_targets(motion, mapping, terrain, peer.robot)
        contact = np.stack([detect_contact(mapping.scale * motion.joint(f.toe), motion.fps,
                                           terrain, mapping.contact) for f in mapping.feet], 1)  # fmt: skip
        m_peer = evaluate(peer.robot, base.q, motion.fps, targets, contact, mapping, terrain,
                          ours.self_pairs, base.solve_time, 0, result.human)  # fmt: skip
        print(f"\n{clip.name}: {motion.frames} frames, "
              f"{'terrain ' + urdf.name if urdf else 'flat floor'}")  # fmt: skip
        print(format_table({"wbik (strict)": m_ours, "GMR-style (mink)": m_peer}))
        print(f"tracking by level: wbik {fmt_levels(m_ours.tracking_by_level)}; "
              f"GMR-style {fmt_levels(m_peer.tracking_by_level)}")  # fmt: skip
        out[clip.name] = {"wbik": m_ours.as_dict(), "gmr_style": m_peer.as_dict()}
        sys.stdout.flush()
    if len(out) > 1:
        frames = sum(v["wbik"]["frames"] for v in out.values())  # type: ignore[misc]
        print(f"\n{len(out)} clips, {frames} frames")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    return 0


#: The settings ``--sweep`` compares (keyword arguments of :class:`wbik.retarget.Retargeter`).
SWEEP: dict[str, dict[str, object]] = {
    "default (damping from the rate)": {},
    "damping 3e-2": {"damping": 3e-2},
    "damping 1e-1": {"damping": 1e-1},
    "damping 3e-1": {"damping": 3e-1},
    "damping 1e-2": {"damping": 1e-2},
    "damping 3e-3": {"damping": 3e-3},
    "damping 1e-12 (none)": {"damping": 1e-12},
    "2 steps a frame": {"substeps": 2},
    "Smoothing() on, damping 1e-12": {"smoothing": True, "damping": 1e-12},
    "acceleration 200 rad/s^2": {"acceleration": 200.0},
}


def sweep(files: list[Path], mapping: object, frames: int | None, every: int = 1) -> int:
    print(f"{'setting':34s} {'frames/s':>9s} {'track mm':>9s} {'L1 mm':>7s} {'jitter':>8s} "
          f"{'pen.':>7s} {'slide mm':>9s} {'conflicts':>9s}")  # fmt: skip
    for clip in files:
        motion = load_motion(clip, skeleton=mapping.skeleton)  # type: ignore[attr-defined]
        if every > 1:
            motion = motion.every(every)
        if frames:
            motion = motion.slice(0, min(frames, motion.frames))
        urdf = terrain_beside(clip)
        terrain = Terrain.from_urdf(urdf) if urdf is not None else Terrain()
        print(f"{clip.name}, {motion.frames} frames")
        for name, kwargs in SWEEP.items():
            m = Retargeter(mapping, terrain, **kwargs).run(motion).metrics()  # type: ignore[arg-type]
            print(f"{name:34s} {m.frames_per_second:9.1f} {1000 * m.tracking_error:9.1f} "
                  f"{1000 * m.tracking_by_level['level 1']:7.1f} {m.jitter:8.2f} "
                  f"{m.penetration_frames:7.2%} {1000 * m.sliding_mean:9.2f} "
                  f"{m.conflict_frames:9d}", flush=True)  # fmt: skip
    return 0


def fmt_levels(levels: dict[str, float]) -> str:
    return ", ".join(f"{k} {1000 * v:.1f} mm" for k, v in levels.items())


if __name__ == "__main__":
    sys.exit(main())
