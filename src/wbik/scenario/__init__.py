"""Declarative task stacks (scenarios): ``tasks/*.toml`` files, their loader and their runner.

A scenario file names a robot, its tasks, how the tasks are stacked in strict priority levels,
how their targets move over time, obstacles, a duration and a time step, and the success
criteria a run must meet. :func:`load_stack` turns it into the very Python objects a user
would write by hand (a :class:`~wbik.Stack` of :mod:`wbik.tasks` objects, a
:class:`~wbik.Solver` configuration, target trajectories); :meth:`Scenario.run` steps it and
returns a :class:`ScenarioResult` that checks the criteria. The file format is documented in
``docs/scenarios.md``; a short example::

    robot = "ur5"
    duration = 2.0              # s
    dt = 0.01                   # s
    hard = []
    levels = [["tool"], ["posture"]]

    [tasks.tool]
    type = "frame"
    frame = "tool0"
    target = { motion = "line", offset = [0.1, 0.0, -0.1], end_time = 1.5 }

    [tasks.posture]
    type = "posture"
    cost = 0.01

    [success]
    final_error = { tool = 1e-4 }

The package, one idea a module: :mod:`~wbik.scenario.reader` (TOML with line locations and
:class:`ScenarioError`), :mod:`~wbik.scenario.motions` (target motions, :class:`Target`),
:mod:`~wbik.scenario.loader` (:func:`load_stack`: robot, initial state, stack, limits,
solver settings, criteria), :mod:`~wbik.scenario.task_tables` (``[tasks.NAME]`` tables: the
task registry, see :meth:`wbik.Task.from_toml`), :mod:`~wbik.scenario.targets` (``target``
tables), :mod:`~wbik.scenario.runner` (:class:`Scenario` and its run, with the time
convention), :mod:`~wbik.scenario.results` (:class:`ScenarioResult`, criteria and checks),
:mod:`~wbik.scenario.writer` (:func:`save_stack`: a stack back to a file).
"""

from wbik.scenario.loader import INITIAL_UNIT_TOL, load_stack, resolve_scenario, scenario_names
from wbik.scenario.motions import Circle, Fixed, Line, Motion, Target, Waypoints
from wbik.scenario.reader import KeyPath, ScenarioError, format_key
from wbik.scenario.results import (
    POSITION_LIMIT_TOL,
    Check,
    Criteria,
    ScenarioResult,
    clearance,
    evaluate,
    min_clearance,
)
from wbik.scenario.runner import MAX_STEPS, VELOCITY_LIMIT_RTOL, BoxObstacle, Scenario
from wbik.scenario.writer import save_stack

__all__ = [
    "Check",
    "Circle",
    "Fixed",
    "Line",
    "BoxObstacle",
    "Scenario",
    "ScenarioError",
    "ScenarioResult",
    "Target",
    "Waypoints",
    "load_stack",
    "resolve_scenario",
    "save_stack",
    "scenario_names",
    # also importable from here, as from the single module this package replaced
    "Criteria",
    "INITIAL_UNIT_TOL",
    "KeyPath",
    "MAX_STEPS",
    "Motion",
    "POSITION_LIMIT_TOL",
    "VELOCITY_LIMIT_RTOL",
    "clearance",
    "evaluate",
    "format_key",
    "min_clearance",
]
