"""Session setup shared by every test module."""

from __future__ import annotations

import pytest

import wbik


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """Compile (or load from numba's cache) the compiled kernels once, up front.

    The first step after an install compiles wbik/_kernel.py for a few seconds; done here, no
    test's timing-dependent output (progress bars of long runs) depends on the test order.
    """
    wbik.warm_up()
