"""Session setup shared by every test module."""

from __future__ import annotations

import pytest

import wbik


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """Compile (or load from numba's cache) the compiled kernels once, up front.

    The first step after an install compiles the numba kernels for a few seconds; done here, no
    test's timing-dependent output (progress bars of long runs) depends on the test order.
    """
    wbik.warm_up()


def _hypothesis_profiles() -> None:
    """``ci`` (default: a CI-sized run, under a minute) and ``long`` (10,000 examples a test,
    for soaks): chosen with ``--hypothesis-profile=long`` or ``WBIK_HYPOTHESIS_PROFILE``."""
    import os

    from hypothesis import settings

    settings.register_profile("ci", max_examples=150, derandomize=True, print_blob=True)
    settings.register_profile("long", max_examples=10_000, print_blob=True)
    settings.load_profile(os.environ.get("WBIK_HYPOTHESIS_PROFILE", "ci"))


_hypothesis_profiles()
