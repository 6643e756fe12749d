"""The ``wbik`` command: ``robots``, ``run``, ``demo``, exit codes and the progress bar."""

from __future__ import annotations

import importlib.util
import io
import json
import os
import shutil
import subprocess
import sys

import pytest

from wbik.cli import ProgressBar, main

HAVE_VIZ = all(importlib.util.find_spec(m) is not None for m in ("meshcat", "matplotlib"))
needs_viz = pytest.mark.skipif(
    not HAVE_VIZ, reason="meshcat and matplotlib (the viz extra) are not installed"
)

FAILING = """\
robot = "ur5"
duration = 0.2
levels = [["tool"]]

[tasks.tool]
type = "position"
frame = "tool0"
target = { offset = [3.0, 0.0, 0.0] }   # 3 m away: out of reach

[success]
final_error = { tool = 1e-3 }
"""


def test_robots_still_works(capsys):
    assert main(["robots"]) == 0
    out = capsys.readouterr().out
    assert "17 robots" in out and "talos" in out
    assert main(["robots", "ur5"]) == 0


def test_run_list(capsys):
    assert main(["run", "--list"]) == 0
    out = capsys.readouterr().out
    assert "talos_reach" in out and "ur5_reach" in out


def test_run_success_json(tmp_path, capsys):
    out_json = tmp_path / "run.json"
    assert main(["run", "ur5_reach", "--qp", "osqp", "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    assert "scenario ur5_reach" in out and "result: PASS" in out
    assert "step time: p50" in out and "constraint violations:" in out
    data = json.loads(out_json.read_text())
    assert data["passed"] and data["qp"] == "osqp" and data["steps"] == 200
    assert set(data["tasks"]) == {"tool", "posture"}
    assert {"final_error", "worst_error", "level"} <= set(data["tasks"]["tool"])


def test_run_failure_exit_1_with_one_line(tmp_path, capsys):
    path = tmp_path / "far.toml"
    path.write_text(FAILING)
    assert main(["run", str(path)]) == 1
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("wbik: scenario far failed with proxqp: ")
    assert "final error of tool" in err[0]
    assert "result: FAIL" in captured.out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "no_such_scenario"], "no scenario file 'no_such_scenario'"),
        (["run", "ur5_reach", "--qp", "nosuchqp"], "unknown or uninstalled QP backend"),
        (["run"], "needs a SCENARIO"),
        (["demo", "no_such_scenario"], "no scenario file"),
    ],
)
def test_errors_exit_2_with_one_line(argv, message, capsys):
    if argv[0] == "demo" and not HAVE_VIZ:
        message = "viz extra"
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("wbik: error: ") and message in err[0]


def test_bad_file_exit_2(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(FAILING.replace('frame = "tool0"', 'frame = "nope"'))
    assert main(["run", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert f"{path}, line 7: tasks.tool.frame: unknown frame 'nope'" in err[0]


def test_progress_bar():
    stream = io.StringIO()
    bar = ProgressBar("x", stream=stream, delay=0.0)
    for i in range(1, 11):
        bar(i, 10)
    bar.close()
    text = stream.getvalue()
    assert "x [" in text and "100% 10/10 steps" in text
    quiet = io.StringIO()
    bar = ProgressBar("x", stream=quiet, delay=60.0)  # runs shorter than the delay show nothing
    bar(10, 10)
    assert quiet.getvalue() == ""


@needs_viz
def test_run_writes_html_and_plot(tmp_path, capsys):
    html, png = tmp_path / "r.html", tmp_path / "r.png"
    argv = ["run", "ur5_reach", "--duration", "0.5", "--html", str(html), "--plot", str(png)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert f"wrote HTML replay: {html}" in out and f"wrote plot: {png}" in out
    assert html.stat().st_size > 100_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@needs_viz
def test_demo_command_end_to_end(tmp_path):
    """`wbik demo` as a user types it: the console script, in an empty working directory."""
    exe = shutil.which("wbik", path=os.path.dirname(sys.executable)) or shutil.which("wbik")
    cmd = [exe, "demo"] if exe else [sys.executable, "-m", "wbik.cli", "demo"]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    assert "scenario talos_reach: talos" in out and "qp proxqp" in out
    for column in ("task", "level", "final error", "worst error"):
        assert column in out
    assert "step time: p50" in out and "p99" in out and "constraint violations:" in out
    assert "result: PASS" in out
    html = tmp_path / "wbik-demo-talos_reach.html"
    png = tmp_path / "wbik-demo-talos_reach.png"
    assert html.is_file() and png.is_file()
    assert f"wrote HTML replay: {html.resolve()}" in out
    assert f"wrote plot: {png.resolve()}" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
