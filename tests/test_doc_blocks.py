"""Every Python block of README.md and docs/*.md runs as written: the blocks that a dedicated
test runs (and checks what they say) are listed here with that test; every other file's
blocks run here, in order in one process of their own (as a reader would run them)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Files whose every Python block a dedicated test runs: file -> (blocks, the tests).
DEDICATED = {
    "README.md": (
        4,
        "test_readme.py (blocks 1, 2), distributed/test_docs.py (the batch block), "
        "test_viz_live.py (the viewer block)",
    ),
    "docs/dataset_scale.md": (2, "distributed/test_docs.py"),
    "docs/retargeting.md": (1, "test_readme.py::test_docs_retargeting_example_..."),
    "docs/smoothing.md": (1, "test_readme.py::test_docs_smoothing_example_..."),
    "docs/trust.md": (1, "test_readme.py::test_docs_trust_example_..."),
}


def _blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), re.S)


DOCS = sorted(
    str(p.relative_to(ROOT)) for p in [ROOT / "README.md", *(ROOT / "docs").glob("*.md")]
    if _blocks(p)
)  # fmt: skip


def test_the_dedicated_tests_still_cover_their_files():
    """A block added to a file of DEDICATED fails here until a test runs it."""
    for name, (count, tests) in DEDICATED.items():
        assert len(_blocks(ROOT / name)) == count, f"{name}: its blocks changed; see {tests}"


@pytest.mark.parametrize("name", [d for d in DOCS if d not in DEDICATED])
def test_the_blocks_of_a_doc_run(name, tmp_path):
    code = "\n".join(_blocks(ROOT / name))
    script = tmp_path / "blocks.py"
    script.write_text(code)
    done = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, f"{name}:\n{done.stderr[-3000:]}"
