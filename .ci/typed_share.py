"""Share of the functions in wbik/ that are fully annotated.

A ``def`` (or ``async def``, methods and nested functions included) counts as typed when it
has a return annotation and every parameter except a leading ``self``/``cls`` (positional,
keyword-only, ``*args``, ``**kwargs``) carries an annotation.

    python .ci/typed_share.py [ROOT]        # ROOT defaults to src/wbik/ next to .ci/
    python .ci/typed_share.py --per-file    # also one line per module
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path


def _typed(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    a = fn.args
    params = [*a.posonlyargs, *a.args]
    if params and params[0].arg in ("self", "cls"):
        params = params[1:]
    params += a.kwonlyargs
    params += [p for p in (a.vararg, a.kwarg) if p is not None]
    return fn.returns is not None and all(p.annotation is not None for p in params)


def count(path: Path) -> tuple[int, int]:
    """(typed, total) ``def``s in one file."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    fns = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]
    return sum(map(_typed, fns)), len(fns)


def main(argv: list[str]) -> int:
    per_file = "--per-file" in argv
    args = [a for a in argv if a != "--per-file"]
    root = Path(args[0]) if args else Path(__file__).resolve().parent.parent / "src" / "wbik"
    typed = total = 0
    for path in sorted(root.rglob("*.py")):
        t, n = count(path)
        typed, total = typed + t, total + n
        if per_file and n:
            print(f"{t:4d}/{n:<4d} {path.relative_to(root.parent)}")
    print(f"typed functions: {typed}/{total} = {100.0 * typed / max(total, 1):.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
