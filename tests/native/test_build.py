"""The build's choice of Pinocchio's CMake prefix (cmake/cmeel_prefixes.py)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _load():
    spec = importlib.util.spec_from_file_location(
        "cmeel_prefixes", ROOT / "cmake" / "cmeel_prefixes.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_prefix_with_eigen_comes_first(tmp_path, monkeypatch, capsys):
    """pip's build environment (pin + cmeel-eigen) and the target venv (pin only, its path
    first on sys.path, as cmeel's .pth puts it): the complete prefix is listed first."""
    target = tmp_path / "venv" / "site-packages"
    build = tmp_path / "pip-build-env" / "site-packages"
    for site, eigen in ((target, False), (build, True)):
        (site / "cmeel.prefix/lib/cmake/pinocchio").mkdir(parents=True)
        if eigen:
            (site / "cmeel.prefix/share/eigen3/cmake").mkdir(parents=True)
    module = _load()
    monkeypatch.setattr(
        sys, "path", [str(target / "cmeel.prefix/lib/python3.11/site-packages"), str(build)]
    )
    assert [p.resolve() for p in module.ordered()] == [
        (build / "cmeel.prefix").resolve(),
        (target / "cmeel.prefix").resolve(),
    ]
    monkeypatch.setattr(sys, "path", [str(tmp_path / "elsewhere")])
    assert module.ordered() == []  # no Pinocchio: CMake stops with its message
