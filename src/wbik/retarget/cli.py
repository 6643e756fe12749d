"""``wbik retarget`` and ``wbik data fetch``: the command-line side of :mod:`wbik.retarget`."""

from __future__ import annotations

import argparse
from pathlib import Path

from wbik._progress import ProgressBar
from wbik.exceptions import InvalidInputError


def add_retarget_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("clips", nargs="+", help="motion files (.npy, .npz, .bvh) or folders of them")
    p.add_argument("--mapping", default="g1_mocap",
                   help="a shipped mapping name or a mapping .toml (default g1_mocap)")  # fmt: skip
    p.add_argument("--terrain", default="auto",
                   help="'auto' (the one URDF beside each clip, else a flat floor), 'none' (a "
                   "flat floor) or a URDF file")  # fmt: skip
    p.add_argument("--out", default="retargeted", help="output folder (default ./retargeted)")
    p.add_argument("--fps", type=float, help="frame rate of the clips (overrides the files')")
    p.add_argument("--frames", metavar="A:B", help="retarget frames A to B-1 only")
    p.add_argument("--every", type=int, default=1, metavar="N",
                   help="keep every N-th frame (e.g. 4: 120 to 30 frames/s)")  # fmt: skip
    p.add_argument("--substeps", type=int, default=1, help="cascade steps per frame (default 1)")
    p.add_argument("--qp", default="proxqp", help="QP backend (default proxqp)")
    p.add_argument("--no-html", action="store_true", help="skip the HTML replay")
    p.add_argument("--no-plot", action="store_true", help="skip the plot")
    p.add_argument("--skip-existing", action="store_true",
                   help="skip clips whose .npz is already in the output folder")  # fmt: skip


def add_data_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=["fetch"], help="fetch: download and extract the clips")
    p.add_argument("--dest", help="target folder (default $WBIK_DATA or ~/.cache/wbik)")
    p.add_argument("--wheel", help="a holosoma_retargeting wheel already downloaded")


def _frames(text: str | None) -> tuple[int, int | None] | None:
    if text is None:
        return None
    try:
        a, _, b = text.partition(":")
        return int(a or 0), (int(b) if b else None)
    except ValueError:
        raise InvalidInputError(f"--frames: expected A:B (frame numbers), got {text!r}") from None


def retarget_command(args: argparse.Namespace) -> int:
    from wbik.retarget.data import clips as find_clips
    from wbik.retarget.data import terrain_beside
    from wbik.retarget.mapping import load_mapping
    from wbik.retarget.metrics import format_table
    from wbik.retarget.motion import load_motion
    from wbik.retarget.outputs import write_outputs
    from wbik.retarget.pipeline import Retargeter
    from wbik.retarget.terrain import Terrain

    files: list[Path] = []
    for item in args.clips:
        path = Path(item)
        if path.is_dir():
            found = find_clips(path)
            if not found:
                raise InvalidInputError(f"{path}: no .npy, .npz or .bvh file in it")
            files += found
        elif path.is_file():
            files.append(path)
        else:
            raise InvalidInputError(f"no such clip or folder: {path}")
    window = _frames(args.frames)
    mapping = load_mapping(args.mapping)
    out = Path(args.out)
    retargeters: dict[str, Retargeter] = {}
    summary = {}
    for clip in files:
        stem = clip.stem
        if args.skip_existing and (out / f"{stem}.npz").is_file():
            print(f"{stem}: done before, skipped")
            continue
        motion = load_motion(clip, skeleton=mapping.skeleton, fps=args.fps)
        if window is not None:
            motion = motion.slice(window[0], window[1] if window[1] is not None else motion.frames)
        if args.every != 1:
            motion = motion.every(args.every)
        if args.terrain == "none":
            urdf = None
        elif args.terrain == "auto":
            urdf = terrain_beside(clip)
        else:
            urdf = Path(args.terrain)
        key = str(urdf)
        if key not in retargeters:
            terrain = Terrain.from_urdf(urdf) if urdf is not None else Terrain()
            retargeters[key] = Retargeter(mapping, terrain, qp=args.qp, substeps=args.substeps)
        bar = ProgressBar(f"retarget {stem}", unit="frames")
        result = retargeters[key].run(motion, progress=bar)
        bar.close()
        metrics = result.metrics()
        written = write_outputs(
            result, out, stem, html=not args.no_html, plot=not args.no_plot, metrics=metrics
        )
        scene = f"terrain {urdf.name}" if urdf is not None else "flat floor"
        print(f"{stem}: {motion.frames} frames, {scene}, {metrics.frames_per_second:.1f} frames/s")
        for frame, names in list(result.conflicts.items())[:5]:
            print(f"  frame {frame}: hard constraints in conflict: {'; '.join(names)}")
        if len(result.conflicts) > 5:
            print(f"  ... and {len(result.conflicts) - 5} more frames with conflicts")
        print("  wrote " + ", ".join(str(p) for p in written.values()))
        summary[stem] = metrics
    if summary:
        print(format_table(summary))
    return 0


def data_command(args: argparse.Namespace) -> int:
    from wbik.retarget.data import fetch_demo_data

    folder = fetch_demo_data(args.dest, args.wheel)
    n = len(list(folder.rglob("*.npy")))
    print(f"{n} climbing clips (holosoma-retargeting, Apache-2.0; see {folder / 'NOTICE'}) in")
    print(f"  {folder}")
    print(f"retarget them onto G1 with:  wbik retarget {folder}")
    return 0
