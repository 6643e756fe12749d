"""``wbik retarget`` and ``wbik data fetch``: the command-line side of :mod:`wbik.retarget`."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from wbik._progress import ProgressBar
from wbik.exceptions import InvalidInputError

if TYPE_CHECKING:
    from wbik.retarget.dataset import ClipJob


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
    p.add_argument("--redo", action="store_true",
                   help="retarget clips again whose outputs are finished (by default a re-run "
                   "skips them: resumable)")  # fmt: skip
    p.add_argument("--workers", type=int, metavar="N",
                   help="retarget N clips at a time on Ray (a local cluster; the distributed "
                   "extra)")  # fmt: skip
    p.add_argument("--address", help="a running Ray cluster to retarget the clips on")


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


def clip_jobs(items: list[str], terrain: str, out: str | Path | None = None) -> list[ClipJob]:
    """The clips that ``wbik retarget``'s arguments name, each with its output name (relative
    to the folder given, so that clips of one name in two subfolders stay apart) and terrain,
    as absolute paths (workers on other machines are given them). In a folder, files under
    ``out`` (the outputs of a run) and hidden ones are left out."""
    from wbik.retarget.data import clips as find_clips
    from wbik.retarget.data import terrain_beside
    from wbik.retarget.dataset import ClipJob

    jobs: list[ClipJob] = []
    for item in items:
        path = Path(item).resolve()
        if path.is_dir():
            skip = None if out is None else Path(out).resolve()
            found = [
                clip for clip in find_clips(path)
                if not any(part.startswith(".") for part in clip.relative_to(path).parts)
                and (skip is None or not clip.resolve().is_relative_to(skip))
            ]  # fmt: skip
            if not found:
                raise InvalidInputError(f"{path}: no .npy, .npz or .bvh file in it")
            pairs = [(clip, clip.relative_to(path).with_suffix("").as_posix()) for clip in found]
        elif path.is_file():
            pairs = [(path, path.stem)]
        else:
            raise InvalidInputError(f"no such clip or folder: {path}")
        for clip, stem in pairs:
            if terrain == "none":
                urdf = None
            elif terrain == "auto":
                urdf = terrain_beside(clip)
            else:
                urdf = Path(terrain).resolve()
                if not urdf.is_file():
                    raise InvalidInputError(f"--terrain: no such file: {urdf}")
            jobs.append(ClipJob(clip, stem, urdf))
    return jobs


def retarget_command(args: argparse.Namespace) -> int:
    from wbik.retarget.dataset import ClipOutcome, RetargetOptions, retarget_dataset
    from wbik.retarget.mapping import load_mapping
    from wbik.retarget.metrics import dataset_table, format_table

    jobs = clip_jobs(args.clips, args.terrain, args.out)
    if args.every < 1:
        raise InvalidInputError(f"--every: expected a positive integer, got {args.every}")
    load_mapping(args.mapping)  # a bad mapping fails here, before any clip
    mapping = Path(args.mapping)
    options = RetargetOptions(
        out=Path(args.out).resolve(),
        mapping=str(mapping.resolve()) if mapping.suffix == ".toml" else args.mapping, fps=args.fps, window=_frames(args.frames),
        every=args.every, substeps=args.substeps, qp=args.qp, html=not args.no_html,
        plot=not args.no_plot,
    )  # fmt: skip
    distributed = args.workers is not None or args.address is not None
    bar = ProgressBar("retarget", unit="clips") if distributed or len(jobs) > 1 else None

    def report(outcome: ClipOutcome) -> None:
        say = print if bar is None else bar.message
        if outcome.error is not None:
            say(f"{outcome.stem}: FAILED: {outcome.error}")
            return
        if outcome.notice:
            say(f"{outcome.stem}: {outcome.notice}")
        m = outcome.metrics
        assert m is not None  # a clip that did not fail has its metrics
        lines = [f"{outcome.stem}: {m.frames} frames, {outcome.scene}, "
                 f"{m.frames_per_second:.1f} frames/s"]  # fmt: skip
        for frame, names in list(outcome.conflicts.items())[:5]:
            lines.append(f"  frame {frame}: hard constraints in conflict: {'; '.join(names)}")
        if len(outcome.conflicts) > 5:
            lines.append(f"  ... and {len(outcome.conflicts) - 5} more frames with conflicts")
        lines.append("  wrote " + ", ".join(str(p) for p in outcome.written.values()))
        say("\n".join(lines))

    def frames_bar(stem: str) -> ProgressBar:
        return ProgressBar(f"retarget {stem}", unit="frames")

    outcomes = retarget_dataset(
        jobs, options, workers=args.workers, address=args.address, resume=not args.redo,
        progress=bar, on_outcome=report, frame_progress=None if bar is not None else frames_bar,
    )  # fmt: skip
    if bar is not None:
        bar.close()
    skipped = [o.stem for o in outcomes.values() if o.skipped]
    if skipped:
        print(f"{len(skipped)} clip(s) finished before, kept (--redo to do them again): "
              + ", ".join(skipped[:5]) + (" ..." if len(skipped) > 5 else ""))  # fmt: skip
    rows = {o.stem: o.metrics for o in outcomes.values() if o.metrics is not None}
    failed = [o.stem for o in outcomes.values() if o.error is not None]
    if len(rows) == 1 and not failed:
        print(format_table(rows))
    elif rows or failed:
        print(dataset_table(rows, failed))
    return 1 if failed else 0


def data_command(args: argparse.Namespace) -> int:
    from wbik.retarget.data import fetch_demo_data

    folder = fetch_demo_data(args.dest, args.wheel)
    n = len(list(folder.rglob("*.npy")))
    print(f"{n} climbing clips (holosoma-retargeting, Apache-2.0; see {folder / 'NOTICE'}) in")
    print(f"  {folder}")
    print(f"retarget them onto G1 with:  wbik retarget {folder}")
    return 0
