"""Build wbik's API reference (HTML) from the docstrings with pdoc.

    python docs/build_api.py [OUT]      # default docs/api/ (not kept in git)

The flat public API (``wbik``) and the packages a user reaches into: scenario files, task-type
keys, QP backends, retargeting, classical methods, pictures, distribution. Docstrings are
numpy style. ``tests/test_api_reference.py`` builds it the same way, so it cannot rot.
"""

from __future__ import annotations

import sys
from pathlib import Path

#: The modules documented, the flat API first.
MODULES = (
    "wbik",
    "wbik.scenario",
    "wbik.tasks.keys",
    "wbik.qp",
    "wbik.retarget",
    "wbik.classic",
    "wbik.viz",
    "wbik.distributed",
)


def build(out: Path) -> Path:
    """Write the reference into ``out`` (made if needed); returns ``out / "index.html"``."""
    import pdoc
    import pdoc.render

    pdoc.render.configure(docformat="numpy", show_source=False, search=True)
    pdoc.pdoc(*MODULES, output_directory=out)
    return out / "index.html"


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent / "api"
    print(f"API reference: {build(out)}")
