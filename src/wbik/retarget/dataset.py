"""Whole datasets: one clip a task, in this process or on Ray, resumable.

A clip is done when its ``STEM_metrics.json`` exists: that file is written last, after the
trajectory, the CSV, the plot and the replay (each written whole, then renamed), so a run
stopped anywhere leaves either a finished clip or one that the next run does again.
"""

from __future__ import annotations

import os
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from wbik.distributed.engine import map_tasks
from wbik.exceptions import InvalidInputError, WbikError
from wbik.retarget.metrics import RetargetMetrics
from wbik.retarget.motion import load_motion
from wbik.retarget.outputs import write_outputs
from wbik.retarget.pipeline import Retargeter
from wbik.retarget.terrain import Terrain


@dataclass(frozen=True)
class ClipJob:
    """One clip to retarget: where it is, what it is called in the output, its terrain."""

    clip: Path
    #: Output name relative to the output folder, without suffix (``sub/walk``).
    stem: str
    #: The terrain URDF, or ``None`` for a flat floor.
    terrain: Path | None = None


@dataclass(frozen=True)
class RetargetOptions:
    """How every clip of a run is retargeted and written (``wbik retarget``'s options)."""

    out: Path
    mapping: str = "g1_mocap"
    fps: float | None = None
    #: Frames ``[start, stop)`` to keep (``stop`` None: to the end).
    window: tuple[int, int | None] | None = None
    every: int = 1
    substeps: int = 1
    qp: str = "proxqp"
    html: bool = True
    plot: bool = True


@dataclass
class ClipOutcome:
    """What became of one clip."""

    stem: str
    #: The metrics (read back from the output when the clip was done before).
    metrics: RetargetMetrics | None = None
    #: Frames whose hard constraints conflicted, with the constraints' names.
    conflicts: dict[int, list[str]] = field(default_factory=dict)
    written: dict[str, Path] = field(default_factory=dict)
    #: Why the clip failed (a bad file, say), or ``None``.
    error: str | None = None
    #: Done by an earlier run (its outputs were kept).
    skipped: bool = False
    seconds: float = 0.0
    scene: str = ""
    #: Why a clip finished before was done again (other options, a file that changed), or "".
    notice: str = ""


def done_marker(out: Path, stem: str) -> Path:
    """The file whose presence means ``stem`` is finished (written last)."""
    return out / f"{stem}_metrics.json"


def run_record(job: ClipJob, options: RetargetOptions) -> dict[str, object]:
    """What a clip's outputs were made from (the clip file, its size and time, the terrain and
    the options): a resumed run keeps outputs only when this is unchanged."""
    stat = job.clip.stat()
    return {
        "clip": str(job.clip.resolve()), "size": stat.st_size, "mtime_ns": stat.st_mtime_ns,
        "terrain": None if job.terrain is None else str(job.terrain.resolve()),
        "mapping": options.mapping, "fps": options.fps,
        "window": None if options.window is None else list(options.window),
        "every": options.every, "substeps": options.substeps, "qp": options.qp,
    }  # fmt: skip


#: Retargeters built in this process, by (mapping, terrain, qp, substeps), the last few: a
#: worker that runs many clips of one scene loads the robot and the terrain once.
_RETARGETERS: dict[tuple[str, str, str, int], Retargeter] = {}
_KEEP = 8


def retarget_clip(
    job: ClipJob, options: RetargetOptions, progress: Callable[[int, int], None] | None = None
) -> ClipOutcome:
    """Retarget one clip and write its outputs (what each Ray task runs); ``progress(frame,
    frames)`` as :meth:`Retargeter.run` calls it.

    An error in the clip itself (a file that does not read, a mapping that does not fit) is
    returned in ``error``, naming it, so that the other clips of the dataset go on.
    """
    t0 = time.perf_counter()
    outcome = ClipOutcome(job.stem)
    # A clip being done again is unfinished until its new outputs are all written.
    done_marker(options.out, job.stem).unlink(missing_ok=True)
    outcome.scene = f"terrain {job.terrain.name}" if job.terrain is not None else "flat floor"
    try:
        key = (options.mapping, str(job.terrain), options.qp, options.substeps)
        retargeter = _RETARGETERS.get(key)
        if retargeter is None:
            terrain = Terrain.from_urdf(job.terrain) if job.terrain is not None else Terrain()
            retargeter = Retargeter(
                options.mapping, terrain, qp=options.qp, substeps=options.substeps
            )
            if len(_RETARGETERS) >= _KEEP:
                del _RETARGETERS[next(iter(_RETARGETERS))]  # the oldest
            _RETARGETERS[key] = retargeter
        motion = load_motion(job.clip, skeleton=retargeter.mapping.skeleton, fps=options.fps)
        if options.window is not None:
            start, stop = options.window
            motion = motion.slice(start, stop if stop is not None else motion.frames)
        if options.every != 1:
            motion = motion.every(options.every)
        result = retargeter.run(motion, progress=progress)
        outcome.metrics = result.metrics()
        outcome.conflicts = dict(result.conflicts)
        outcome.written = write_outputs(
            result, options.out, job.stem, html=options.html, plot=options.plot,
            metrics=outcome.metrics, run=run_record(job, options),
        )  # fmt: skip
    except (WbikError, OSError, ValueError) as error:
        outcome.error = f"{job.clip}: {error}"
    except Exception:  # noqa: BLE001 - one clip's bug must not stop a dataset; named in full
        outcome.error = f"{job.clip}: {traceback.format_exc(limit=4)}"
    outcome.seconds = time.perf_counter() - t0
    return outcome


def retarget_dataset(
    jobs: Sequence[ClipJob],
    options: RetargetOptions,
    *,
    workers: int | None = None,
    address: str | None = None,
    resume: bool = True,
    progress: Callable[[int, int], None] | None = None,
    on_outcome: Callable[[ClipOutcome], None] | None = None,
    frame_progress: Callable[[str], Callable[[int, int], None]] | None = None,
) -> dict[str, ClipOutcome]:
    """Retarget ``jobs``, one task each; the outcomes by stem, in the jobs' order.

    With ``resume`` (default) a clip whose outputs are finished (:func:`done_marker`) from the
    same clip file and options (:func:`run_record`) is not done again; its metrics are read
    back. A finished clip made otherwise, or whose metrics do not read, is done again (its
    ``notice`` says why). ``workers`` or ``address`` run the clips on Ray
    (:mod:`wbik.distributed`; a worker that dies has its clip run again), largest file
    first so that no worker is left with a long clip at the end; otherwise they run here in
    order. ``progress(done, total)`` counts clips, skipped ones included;
    ``on_outcome`` is called as each clip finishes; here (not on Ray),
    ``frame_progress(stem)`` gives each clip's frame counter.
    """
    stems = [job.stem for job in jobs]
    if len(set(stems)) != len(stems):
        twice = sorted({s for s in stems if stems.count(s) > 1})
        raise WbikError(f"two clips would write the same outputs: {', '.join(twice)}")
    outcomes: dict[str, ClipOutcome] = {}
    todo: list[ClipJob] = []
    notices: dict[str, str] = {}
    for job in jobs:
        marker = done_marker(options.out, job.stem)
        if resume and marker.is_file():
            if RetargetMetrics.load_run(marker) != run_record(job, options):
                notices[job.stem] = "done again: made from another file or other options"
            else:
                try:
                    outcomes[job.stem] = ClipOutcome(
                        job.stem, metrics=RetargetMetrics.load_json(marker), skipped=True
                    )
                    continue
                except InvalidInputError as error:
                    notices[job.stem] = f"done again: {error}"
        todo.append(job)
    total, done = len(jobs), len(jobs) - len(todo)
    if progress is not None and done:
        progress(done, total)

    def finished(outcome: ClipOutcome) -> None:
        nonlocal done
        outcome.notice = notices.get(outcome.stem, "")
        outcomes[outcome.stem] = outcome
        done += 1
        if on_outcome is not None:
            on_outcome(outcome)
        if progress is not None:
            progress(done, total)

    if workers is not None or address is not None:
        todo.sort(key=lambda job: -os.path.getsize(job.clip))

        def lost(i: int, why: str) -> ClipOutcome:  # its worker died every time it ran it
            return ClipOutcome(todo[i].stem, error=f"{todo[i].clip}: {why}")

        map_tasks(
            retarget_clip, [(job, options) for job in todo], workers=workers, address=address,
            on_result=lambda _, outcome: finished(outcome), on_failure=lost,
        )  # fmt: skip
    else:
        for job in todo:
            frames = frame_progress(job.stem) if frame_progress is not None else None
            finished(retarget_clip(job, options, frames))
    return {stem: outcomes[stem] for stem in stems}
