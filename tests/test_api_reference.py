"""The API reference (docs/build_api.py, pdoc) builds from the docstrings without a warning of
its own, documents every public name, and shows every task's full constructor signature."""

from __future__ import annotations

import html
import importlib.util
import inspect
import re
import warnings
from pathlib import Path

import pytest

import wbik
from wbik.tasks.base import task_kinds

pytest.importorskip("pdoc", reason="pdoc (the test extra) is not installed")
ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("build_api", ROOT / "docs" / "build_api.py")
assert _spec is not None and _spec.loader is not None
build_api = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(build_api)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("api")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        build_api.build(out)
    ours = [w for w in caught if "pdoc" in w.filename or "wbik" in str(w.message)]
    assert not ours, [str(w.message) for w in ours]
    return out


def _text(page: str, anchor: str) -> str:
    """The plain text of a member's entry: from its anchor to its docstring."""
    i = page.index(f'id="{anchor}"')
    j = page.find('<div class="docstring">', i)
    return re.sub(
        r"\s+", " ", html.unescape(re.sub(r"<[^>]+>", "", page[i : j if j > 0 else i + 4000]))
    )


def test_every_documented_module_has_its_page(reference):
    for module in build_api.MODULES:
        page = reference / (module.replace(".", "/") + ".html")
        assert page.is_file(), module
    assert (reference / "index.html").is_file()


def test_every_public_name_is_documented_with_a_docstring(reference):
    page = (reference / "wbik.html").read_text()
    undocumented = []
    for name in wbik.__all__:
        obj = getattr(wbik, name)
        assert f'id="{name}"' in page, f"wbik.{name} is missing from the reference"
        if not (inspect.isclass(obj) or inspect.isfunction(obj)):
            continue
        if not inspect.getdoc(obj):
            undocumented.append(name)
        if inspect.isclass(obj):
            for member, value in vars(obj).items():
                if member.startswith("_") or not (
                    inspect.isfunction(value) or isinstance(value, property)
                ):
                    continue
                if not inspect.getdoc(getattr(obj, member)):
                    undocumented.append(f"{name}.{member}")
    assert not undocumented, f"public API without a docstring: {undocumented}"


def test_every_task_shows_its_full_signature(reference):
    page = (reference / "wbik.html").read_text()
    common = {"cost", "name"}
    for cls in task_kinds().values():
        if not cls.__module__.startswith("wbik."):
            continue
        params = [p for p in inspect.signature(cls.__init__).parameters if p != "self"]
        assert not any(
            p.kind is p.VAR_KEYWORD for p in inspect.signature(cls.__init__).parameters.values()
        ), f"{cls.__name__} hides arguments behind **kwargs"
        assert common <= set(params), (cls.__name__, params)
        entry = _text(page, f"{cls.__name__}.__init__")
        for p in params:
            assert re.search(rf"\b{p}\b", entry), f"{cls.__name__}: {p} not in its signature"
        # and each argument has an entry in the class docstring's Parameters section
        documented = _parameters_section(inspect.getdoc(cls) or "")
        missing = [p for p in params if p not in documented]
        assert not missing, f"{cls.__name__}: no Parameters entry for {missing}"


def _parameters_section(doc: str) -> set[str]:
    """The names a numpy-style docstring's ``Parameters`` section documents (an entry line is
    ``name : type`` or ``a, b, c``, flush left; its description is indented)."""
    lines = doc.split("\n")
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == "Parameters") + 2
    except StopIteration:
        return set()
    names: set[str] = set()
    for i in range(start, len(lines)):
        line = lines[i]
        if i + 1 < len(lines) and set(lines[i + 1].strip()) == {"-"}:
            break  # the next section's heading
        if line and not line.startswith(" "):
            names.update(n.strip() for n in line.split(" :")[0].split(","))
    return names
