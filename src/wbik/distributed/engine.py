"""Ray as wbik's engine: a cluster to run on, and one function mapped over many inputs.

Why Ray tasks (not actors): a task whose worker process dies is resubmitted by Ray itself
(``max_retries``), and each worker process keeps what it loaded (a robot is loaded once per
process, :func:`wbik.load_robot`'s cache), so chunks amortise set-up without any state of ours.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from wbik.exceptions import InvalidInputError, MissingDependencyError, WbikError

#: How often a task whose worker process died is run again before the run fails.
RETRIES = 3


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise MissingDependencyError(
            "workers= / address= run on Ray, which is not installed: "
            'pip install "wbik[distributed]"'
        ) from None
    return ray


@dataclass(frozen=True)
class Cluster:
    """The Ray cluster a run uses."""

    #: Tasks run at a time (one CPU each).
    workers: int
    #: CPUs of the whole cluster.
    cpus: int
    #: The address connected to; ``None`` for a local cluster.
    address: str | None
    #: Whether this call opened the session (started the local cluster, or connected to
    #: ``address``), and so closes it at the end.
    started: bool


def check_workers(workers: int | None) -> None:
    """Refuse a worker count that is not a positive integer, naming it."""
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise InvalidInputError(f"workers must be a positive integer, got {workers!r}")


@contextmanager
def cluster(workers: int | None = None, address: str | None = None) -> Iterator[Cluster]:
    """Connect to Ray for the length of a ``with`` block.

    Parameters
    ----------
    workers : int, optional
        Tasks to run at a time. A local cluster is started with this many CPUs (default: the
        machine's cores); on a cluster given by ``address``, at most this many tasks run at a
        time (default: all its CPUs).
    address : str, optional
        A running cluster's address (``"auto"``, ``"ray://host:10001"``, ``"host:6379"``).

    A Ray session already open in this process (``ray.init`` called by the user) is used as
    it is and left open (``address`` is then ignored); one this call opens (a local cluster it
    starts, or its connection to ``address``) is closed when the block ends. Workers on another
    machine read and write the paths they are given: a dataset needs a filesystem they share.
    """
    check_workers(workers)
    ray = _ray()
    started = False
    if not ray.is_initialized():
        if address is not None:
            ray.init(address=address, logging_level=logging.WARNING)
            started = True
        else:
            ray.init(
                num_cpus=workers or os.cpu_count() or 1,
                include_dashboard=False,
                logging_level=logging.WARNING,
            )
            started = True
    try:
        cpus = max(int(ray.cluster_resources().get("CPU", 1)), 1)
        yield Cluster(min(workers or cpus, cpus), cpus, address, started)
    finally:
        if started:
            ray.shutdown()


def map_tasks(
    fn: Callable[..., Any],
    inputs: Sequence[tuple[Any, ...]],
    *,
    workers: int | None = None,
    address: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    on_result: Callable[[int, Any], None] | None = None,
    on_failure: Callable[[int, str], Any] | None = None,
) -> list[Any]:
    """``[fn(*args) for args in inputs]``, one Ray task each, on :func:`cluster`'s cluster.

    ``fn`` must be importable by the workers (a module-level function of an installed
    package). At most ``workers`` tasks run at a time: on a cluster of that many CPUs, twice as
    many are in flight (a worker has its next input at hand when it finishes one), on a
    larger one no more than ``workers``. ``on_result(i, result)`` and ``progress(done, total)``
    are called here as results arrive, in completion order; the list returned is in input
    order. A task whose worker process dies is run again, up to :data:`RETRIES` times; when
    it has died every time, ``on_failure(i, why)`` gives its result, passed on to
    ``on_result`` as any other (without ``on_failure``,
    :class:`~wbik.WbikError` is raised). An exception raised by ``fn`` is raised here as
    itself, and the other tasks are cancelled.
    """
    ray = _ray()
    n = len(inputs)
    results: list[Any] = [None] * n
    if n == 0:
        return results
    with cluster(workers, address) as c:
        remote = ray.remote(num_cpus=1, max_retries=RETRIES)(fn)
        window = 2 * c.workers if c.workers >= c.cpus else c.workers
        pending: dict[Any, int] = {}
        submitted = done = 0
        try:
            while done < n:
                while submitted < n and len(pending) < window:
                    pending[remote.remote(*inputs[submitted])] = submitted
                    submitted += 1
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    i = pending.pop(ref)
                    try:
                        results[i] = ray.get(ref)
                    except ray.exceptions.RayTaskError as error:
                        raise error.as_instanceof_cause() from None
                    except ray.exceptions.RayError as error:
                        why = f"its worker died {RETRIES + 1} times on Ray: {error}"
                        if on_failure is None:
                            raise WbikError(f"task {i} of {n}: {why}") from None
                        results[i] = on_failure(i, why)
                    done += 1
                    if on_result is not None:
                        on_result(i, results[i])
                    if progress is not None:
                        progress(done, n)
        finally:
            for ref in pending:
                ray.cancel(ref)
    return results
