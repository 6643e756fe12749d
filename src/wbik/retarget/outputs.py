"""Files of a retargeted clip: the motion (``.npz``, CSV), its metrics (JSON, a text table, a
plot over time) and an HTML replay of the robot beside the human keypoints and the terrain.

Every file is written to a temporary name beside it and renamed into place, so an
interrupted run never leaves a half-written file under the final name.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull

from wbik.atomic_files import atomic_write
from wbik.retarget.metrics import RetargetMetrics
from wbik.retarget.pipeline import RetargetResult

#: Frame rate [1/s] of the HTML replay at most (in real time: a 120 frames/s clip plays every
#: 4th frame, which keeps the page small).
REPLAY_FPS = 30.0


def write_plot(result: RetargetResult, metrics: RetargetMetrics, path: str | Path) -> Path:
    """Tracking error, the deepest scene distance, foot sliding and contacts over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(result.frames) / result.fps
    s = metrics.series
    fig, ax = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    ax[0].plot(t, 1000 * s["tracking"], lw=0.8)
    ax[0].set_ylabel("tracking error (mm)")
    ax[1].plot(t, 1000 * s["terrain_distance"], lw=0.8, label="robot to scene")
    ax[1].axhline(-10.0, color="r", lw=0.6, ls="--", label="-1 cm")
    ax[1].set_ylabel("signed distance (mm)")
    ax[1].legend(loc="upper right", fontsize=8)
    ax[2].plot(t, 1000 * s["sliding"], lw=0.8, label="toe sliding in contact")
    for side, colour in ((0, "tab:green"), (1, "tab:orange")):
        ax[2].fill_between(t, 0, np.where(result.contact[:, side], 0.2 * (side + 1), 0.0),
                           color=colour, alpha=0.3, step="mid",
                           label=("left", "right")[side] + " contact")  # fmt: skip
    ax[2].set_ylabel("mm / frame")
    ax[2].set_xlabel("time (s)")
    ax[2].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{Path(result.source).name or 'clip'} on {result.robot.name}")
    fig.tight_layout()
    out = atomic_write(Path(path), lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return out


def replay_html(result: RetargetResult, metrics: RetargetMetrics | None = None) -> str:
    """The HTML replay: the robot, the scaled human keypoints (small spheres) and the
    terrain; it loads nothing from outside itself."""
    from wbik.viz.replay import animation_html

    meshes = []
    for solid in result.terrain.solids:
        hull = ConvexHull(solid.vertices)
        meshes.append((solid.name, solid.vertices, hull.simplices))
    times = np.arange(result.frames) / result.fps
    info = metrics.table() if metrics is not None else ""
    return animation_html(
        result.robot,
        times,
        result.q,
        markers=result.targets,
        meshes=meshes,
        marker_radius=0.015,
        title=f"wbik retarget: {Path(result.source).name or 'clip'}",
        subtitle=f"{result.robot.name}, {result.frames} frames at {result.fps:g} fps",
        info=info,
        fps=min(result.fps, REPLAY_FPS),
    )


def write_outputs(
    result: RetargetResult,
    out_dir: str | Path,
    stem: str | None = None,
    *,
    html: bool = True,
    plot: bool = True,
    metrics: RetargetMetrics | None = None,
    run: dict[str, object] | None = None,
) -> dict[str, Path]:
    """Write ``STEM.npz``, ``STEM.csv``, ``STEM_metrics.txt``, when asked ``STEM.png`` and
    ``STEM.html``, and last ``STEM_metrics.json`` (with ``run`` in it, see
    :meth:`RetargetMetrics.save_json`) into ``out_dir``; returns them by kind."""
    out = Path(out_dir)
    stem = stem or Path(result.source).stem or "clip"
    metrics = metrics if metrics is not None else result.metrics()
    # The metrics JSON goes last: its presence marks the clip finished (a resumed dataset run
    # does again any clip without it).
    files = {
        "npz": atomic_write(out / f"{stem}.npz", result.save_npz),
        "csv": atomic_write(out / f"{stem}.csv", result.save_csv),
    }
    if plot:
        files["plot"] = write_plot(result, metrics, out / f"{stem}.png")
    if html:
        page = replay_html(result, metrics)
        files["html"] = atomic_write(
            out / f"{stem}.html", lambda p: p.write_text(page, encoding="utf-8")
        )
    files["table"] = atomic_write(
        out / f"{stem}_metrics.txt",
        lambda p: p.write_text(metrics.table() + "\n", encoding="utf-8"),
    )
    files["json"] = atomic_write(out / f"{stem}_metrics.json", lambda p: metrics.save_json(p, run))
    return files
