"""wbik.distributed's map over Ray: input order, a worker killed mid-task, errors raised as
themselves."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest

from wbik.distributed import cluster, map_tasks


def _square_or_die(x: int, marker: str, driver: int) -> tuple[int, int]:
    """x squared; the first worker to take x == 3 is killed (SIGKILL) on the spot."""
    if x == 3 and os.getpid() != driver and not os.path.exists(marker):
        Path(marker).write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return x * x, os.getpid()


def _always_die_on_2(x: int, driver: int) -> int:
    if x == 2 and os.getpid() != driver:
        os.kill(os.getpid(), signal.SIGKILL)
    return x


def _fail_on(x: int) -> int:
    if x == 2:
        raise KeyError(f"no item {x}")
    return x


def test_map_keeps_order_and_survives_a_killed_worker(ray_cluster, tmp_path):
    ray_cluster.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    marker = tmp_path / "killed"
    done = []
    out = map_tasks(
        _square_or_die, [(x, str(marker), os.getpid()) for x in range(8)], workers=2,
        progress=lambda d, t: done.append((d, t)),
    )  # fmt: skip
    assert [v for v, _ in out] == [x * x for x in range(8)]
    # x = 3 was answered by another process than the one killed taking it.
    assert marker.exists() and int(marker.read_text()) != out[3][1]
    assert done == [(k, 8) for k in range(1, 9)]


def test_a_task_error_is_raised_as_itself(ray_cluster):
    ray_cluster.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    with pytest.raises(KeyError, match="no item 2"):
        map_tasks(_fail_on, [(x,) for x in range(4)], workers=2)


def test_a_task_whose_worker_always_dies_fails_alone(ray_cluster):
    ray_cluster.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    out = map_tasks(
        _always_die_on_2, [(x, os.getpid()) for x in range(4)], workers=2,
        on_failure=lambda i, why: f"lost {i}: {why[:30]}",
    )  # fmt: skip
    assert out[:2] == [0, 1] and out[3] == 3
    assert out[2].startswith("lost 2: its worker died 4 times")


def test_an_open_session_is_used_and_left_open(ray_cluster):
    with cluster(workers=1) as c:
        assert (c.workers, c.cpus, c.started) == (1, 2, False)
    assert ray_cluster.is_initialized()
