"""One local Ray cluster of 2 CPUs for every test of this folder, started and stopped here."""

from __future__ import annotations

import logging

import pytest

ray = pytest.importorskip("ray", reason="Ray is the distributed extra (in the test extra)")


@pytest.fixture(scope="session")
def ray_cluster():
    """A local cluster (2 CPUs) open for the session; wbik's calls use it and leave it open."""
    ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    yield ray
    ray.shutdown()
