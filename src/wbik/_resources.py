"""Where wbik's shipped data (robots/*.toml, tasks/*.toml, retarget/) lives.

In a wheel the data sits inside the package (``wbik/robots``, ``wbik/tasks_data``,
``wbik/retarget_data``); in a source checkout or editable install it sits at the repository top
level (``robots/``, ``tasks/``, ``retarget/``), two levels above the package (``src/wbik``).
"""

from __future__ import annotations

from pathlib import Path

_PKG = Path(__file__).resolve().parent


def _data_dir(installed: str, source: str) -> Path:
    for candidate in (_PKG / installed, _PKG.parent.parent / source):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"wbik data folder '{source}' not found next to {_PKG}")


def robots_dir() -> Path:
    """Folder holding one TOML file per registry robot."""
    return _data_dir("robots", "robots")


def tasks_dir() -> Path:
    """Folder holding the declarative task stacks (scenarios)."""
    return _data_dir("tasks_data", "tasks")


def retarget_dir() -> Path:
    """Folder holding the retargeting data: ``skeletons/``, ``mappings/`` and the test clip."""
    return _data_dir("retarget_data", "retarget")


def example_robot_data_dir() -> Path:
    """The ``robots`` folder that the example-robot-data wheel installs (URDF, SRDF, meshes)."""
    import pinocchio  # lives inside <site-packages>/cmeel.prefix/lib/pythonX/site-packages

    for parent in Path(pinocchio.__file__).resolve().parents:
        candidate = parent / "share" / "example-robot-data" / "robots"
        if candidate.is_dir():
            return candidate
    import sysconfig

    candidate = (
        Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix/share/example-robot-data/robots"
    )
    if candidate.is_dir():
        return candidate
    raise FileNotFoundError(
        "example-robot-data is not installed: `pip install example-robot-data` "
        "(it ships the URDF, SRDF and mesh files wbik's robots use)"
    )
