"""Session setup shared by every test module."""

from __future__ import annotations


def _hypothesis_profiles() -> None:
    """``ci`` (default: a CI-sized run, under a minute) and ``long`` (10,000 examples a test,
    for soaks): chosen with ``--hypothesis-profile=long`` or ``WBIK_HYPOTHESIS_PROFILE``."""
    import os

    from hypothesis import settings

    settings.register_profile("ci", max_examples=150, derandomize=True, print_blob=True)
    settings.register_profile("long", max_examples=10_000, print_blob=True)
    settings.load_profile(os.environ.get("WBIK_HYPOTHESIS_PROFILE", "ci"))


_hypothesis_profiles()
