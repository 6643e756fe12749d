"""Dataset retargeting: one task a clip on Ray equals the serial run, a re-run does only the
clips left unfinished, a bad clip fails alone."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import wbik.retarget as rt
from wbik.cli import main
from wbik.retarget.cli import clip_jobs
from wbik.retarget.dataset import RetargetOptions, done_marker, retarget_dataset

FRAMES = 24


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """Three short clips of the shipped excerpt in two subfolders (two share a name)."""
    root = tmp_path_factory.mktemp("clips")
    d = np.load(rt.example_clip())
    for k, rel in enumerate(["a/walk.npz", "a/step.npz", "b/walk.npz"]):
        (root / rel).parent.mkdir(exist_ok=True)
        part = slice(60 * k, 60 * k + FRAMES + 8 * k)  # lengths differ: 24, 32, 40
        np.savez(root / rel, positions=d["positions"][part], joint_names=d["joint_names"],
                 fps=d["fps"])  # fmt: skip
    return root


def _q(out: Path, stem: str) -> np.ndarray:
    return np.load(out / f"{stem}.npz")["q"]


def test_ray_dataset_equals_the_serial_run_and_resumes(ray_cluster, dataset, tmp_path):
    """Bit for bit with DAQP (exact, in C): ProxQP's vectorised code rounds by where its
    workspace lies in memory, so its trajectories agree between processes to rounding only
    (docs/dataset_scale.md)."""
    jobs = clip_jobs([str(dataset)], "auto")
    assert [j.stem for j in jobs] == ["a/step", "a/walk", "b/walk"]
    serial_out, ray_out = tmp_path / "serial", tmp_path / "ray"
    serial = retarget_dataset(jobs, RetargetOptions(serial_out, qp="daqp", html=False, plot=False))
    seen = []
    on_ray = retarget_dataset(
        jobs, RetargetOptions(ray_out, qp="daqp", html=False, plot=False), workers=2,
        progress=lambda d, t: seen.append((d, t)),
    )  # fmt: skip
    assert seen[-1] == (3, 3)
    for job in jobs:
        assert serial[job.stem].error is None and on_ray[job.stem].error is None
        np.testing.assert_array_equal(_q(ray_out, job.stem), _q(serial_out, job.stem))
        assert (
            _q(ray_out, job.stem).shape[0] == {"a/walk": 24, "a/step": 32, "b/walk": 40}[job.stem]
        )
        assert serial[job.stem].metrics.frames == _q(serial_out, job.stem).shape[0]
    # An interrupted run: one clip unfinished (no metrics file; a stale temporary file).
    done_marker(ray_out, "a/walk").unlink()
    (ray_out / "a" / ".walk.npz.tmp123.npz").write_bytes(b"half")
    ran = []
    again = retarget_dataset(
        jobs, RetargetOptions(ray_out, qp="daqp", html=False, plot=False), workers=2,
        on_outcome=lambda o: ran.append(o.stem),
    )  # fmt: skip
    assert ran == ["a/walk"]
    assert again["a/step"].skipped and again["b/walk"].skipped and not again["a/walk"].skipped
    np.testing.assert_array_equal(_q(ray_out, "a/walk"), _q(serial_out, "a/walk"))
    # The kept clips' metrics are read back, equal to the first run's.
    assert again["b/walk"].metrics.tracking_error == on_ray["b/walk"].metrics.tracking_error


def test_resume_redoes_what_changed_and_skips_outputs(dataset, tmp_path):
    """Serial: other options redo a finished clip (saying so), --redo redoes it, and files
    under the output folder or hidden are not clips."""
    dataset = Path(shutil.copytree(dataset, tmp_path / "clips"))
    out = dataset / "retargeted"  # inside the dataset folder
    (dataset / "a" / ".walk.npz.tmp99.npz").write_bytes(b"half")  # a hidden leftover
    jobs = clip_jobs([str(dataset)], "auto", out)
    assert [j.stem for j in jobs] == ["a/step", "a/walk", "b/walk"]
    first = retarget_dataset(jobs[:1], RetargetOptions(out, qp="daqp", html=False, plot=False))
    assert first["a/step"].metrics.frames == 32
    assert [j.stem for j in clip_jobs([str(dataset)], "auto", out)] == [j.stem for j in jobs]
    every2 = RetargetOptions(out, qp="daqp", every=2, html=False, plot=False)
    second = retarget_dataset(jobs[:1], every2)
    assert not second["a/step"].skipped and "other options" in second["a/step"].notice
    assert second["a/step"].metrics.frames == 16
    third = retarget_dataset(jobs[:1], every2)
    assert third["a/step"].skipped and third["a/step"].metrics.frames == 16
    q_before, marker = _q(out, "a/step"), done_marker(out, "a/step")
    marker_time = marker.stat().st_mtime_ns
    redo = retarget_dataset(jobs[:1], every2, resume=False)
    assert not redo["a/step"].skipped and marker.stat().st_mtime_ns > marker_time
    np.testing.assert_array_equal(_q(out, "a/step"), q_before)  # DAQP: the same bits again


def test_a_bad_clip_fails_alone(ray_cluster, dataset, tmp_path, capsys):
    bad = tmp_path / "in"
    bad.mkdir()
    (bad / "broken.npz").write_bytes(b"not a zip file")
    d = np.load(dataset / "a" / "walk.npz")
    np.savez(bad / "good.npz", **d)
    code = main(["retarget", str(bad), "--out", str(tmp_path / "out"), "--workers", "2",
                 "--no-html", "--no-plot"])  # fmt: skip
    text = capsys.readouterr().out
    assert code == 1
    assert "broken: FAILED" in text and "broken.npz" in text
    assert (tmp_path / "out" / "good_metrics.json").is_file()
    assert not (tmp_path / "out" / "broken_metrics.json").exists()
    assert "all clips" not in text and "good " in text
