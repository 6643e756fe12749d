"""Print the cmeel prefixes on this Python's path for CMAKE_PREFIX_PATH (';'-separated).

The `pin` wheel and its companions (cmeel-eigen, cmeel-urdfdom-headers) install their CMake
packages under `<site-packages>/cmeel.prefix`. In pip's isolated build environment the
target environment's prefix can be on sys.path too (cmeel's .pth adds it), and it may hold
Pinocchio without Eigen's CMake package (cmeel-eigen is a build requirement only): the prefix
that has both comes first, the others after it. Prints nothing when no prefix holds Pinocchio.
"""

from __future__ import annotations

import sys
from pathlib import Path


def prefixes() -> list[Path]:
    found: list[Path] = []
    for entry in sys.path:
        path = Path(entry)
        parts = path.parts
        if "cmeel.prefix" in parts:
            candidate = Path(*parts[: parts.index("cmeel.prefix") + 1])
        else:
            candidate = path / "cmeel.prefix"
        if candidate.is_dir() and candidate.resolve() not in [p.resolve() for p in found]:
            found.append(candidate)
    return found


def complete(prefix: Path) -> bool:
    return (prefix / "lib/cmake/pinocchio").is_dir() and (prefix / "share/eigen3/cmake").is_dir()


def ordered() -> list[Path]:
    """The prefixes with CMake packages, complete ones first; empty without Pinocchio."""
    found = [p for p in prefixes() if (p / "lib/cmake").is_dir()]
    if not any((p / "lib/cmake/pinocchio").is_dir() for p in found):
        return []
    return sorted(found, key=lambda p: not complete(p))


if __name__ == "__main__":
    print(";".join(str(p.resolve()) for p in ordered()))
