"""Session setup shared by every test module."""

from __future__ import annotations

import pytest

import wbik


@pytest.fixture(scope="session", autouse=True)
def compiled_kernel():
    """Compile (or load from numba's cache) the closed-form kernel once, up front.

    The first step after an install compiles wbik/_kernel.py for a few seconds; done here, no
    test's timing-dependent output (progress bars of long runs) depends on the test order.
    """
    robot = wbik.load_robot("ur5")
    posture = wbik.PostureTask()
    posture.set_target(robot.q_ref)
    wbik.Solver(wbik.Stack([[posture]])).step(wbik.Configuration(robot), 0.01)
