"""The `ray` executor: each seed group (or cell) of a sweep is one Ray task of one CPU, on a Ray
cluster (`--address`) or on a local Ray instance; Ray is imported only here, only for it.

A task runs the same job as a local worker process (`runner.run_claimed`: claim each cell, skip
what another process finished, run the group, release), writing into the sweep folder itself:
on a cluster that folder must be storage every node shares, with working `flock`, and the claims
keep two drivers from running a cell twice. A task that raises or whose worker dies fails its
group's unpublished runs, never the sweep. SIGINT or SIGTERM to the driver cancels the tasks in
flight (their runs stay `.partial`) and raises `SweepInterrupted`, as the local executor does.
"""

from __future__ import annotations

import logging
import os
import socket
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from types import ModuleType
from typing import Any

from btbench.errors import SpecError
from btbench.runner import CellResult, RunOptions, Tally, fail_unpublished, run_claimed
from btbench.suite import Cell

# No worker output or Ray log lines on the driver's console: the progress bar stays readable.
_QUIET = {"log_to_driver": False, "logging_level": logging.ERROR}
_CONNECT = 5.0  # seconds to wait for the cluster at --address to answer


def require(address: str | None) -> ModuleType:
    """The `ray` module, or a one-line error: Ray not installed, or nothing answers at
    `address` (Ray itself would retry for minutes)."""
    try:
        import ray
    except ImportError:
        raise SpecError('--executor ray needs Ray: pip install -e ".[ray]"') from None
    host, _, port = (address or "").removeprefix("ray://").rpartition(":")
    if host and port.isdigit():  # not "auto" (Ray finds the cluster itself)
        try:
            socket.create_connection((host, int(port)), timeout=_CONNECT).close()
        except OSError as exc:
            raise SpecError(f"--address {address!r}: no Ray cluster answers ({exc})") from None
    return ray


@contextmanager
def session(address: str | None, workers: int | None) -> Iterator[None]:
    """Connected to the cluster at `address`, or to a new local Ray instance of `workers` CPUs
    (default: all), until the sweep ends; a driver already connected (a notebook, a test) is
    reused as it is. Enter it before the sweep's signal handlers: `ray.init` sets its own."""
    ray = require(address)
    if ray.is_initialized():
        yield
        return
    local = {"num_cpus": workers or os.cpu_count(), "include_dashboard": False}
    ray.init(address=address, **({} if address else local), **_QUIET)
    try:
        yield
    finally:
        ray.shutdown()


def _task(options: RunOptions, cells: list[Cell]) -> list[CellResult]:
    """A group's Ray task (module level, so Ray workers import it by name)."""
    # One core per task, tasks go in parallel instead: set here, before a run imports torch (a
    # runtime_env would start new workers, seconds each); the sb3 backends set torch's threads.
    os.environ["OMP_NUM_THREADS"] = "1"
    return run_claimed(options, cells)


def run(
    options: RunOptions,
    groups: deque[list[Cell]],
    tally: Tally,
    stop: dict[str, int | None],
    workers: int | None,
) -> None:
    """Run `groups` as Ray tasks (in a `session`), at most `workers` at once (default: the
    cluster's CPUs when the sweep starts), recording each group's results as its task ends."""
    import ray

    remote = ray.remote(num_cpus=1, max_retries=0)(_task)  # a dead worker fails its runs
    limit = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
    pending: dict[Any, list[Cell]] = {}
    while groups or pending:
        while groups and len(pending) < limit:
            cells = groups.popleft()
            pending[remote.remote(options, cells)] = cells
        ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.2)
        if stop["signal"] is not None:
            _stop(ray, pending, tally, stop["signal"], options)
        for ref in ready:
            tally.record(_results(ray, ref, pending.pop(ref), options))


def _results(ray: ModuleType, ref: Any, cells: list[Cell], options: RunOptions) -> list[CellResult]:
    """The group's results, or (the task raised, its worker or node died) its unpublished runs
    recorded as failed."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayError as exc:
        cause = getattr(exc, "cause", None) or exc  # RayTaskError: what the task raised
        first = (str(cause).strip().splitlines() or [""])[0]
        error = f"RunCrashed: the Ray task ended ({type(cause).__name__}: {first})"
        return fail_unpublished(options.out, cells, error)


def _stop(
    ray: ModuleType,
    pending: dict[Any, list[Cell]],
    tally: Tally,
    signum: int,
    options: RunOptions,
) -> None:
    ended, _ = ray.wait(list(pending), num_returns=len(pending), timeout=0)
    for ref in ended:  # results already in count as finished
        tally.record(_results(ray, ref, pending.pop(ref), options))
    for ref in pending:
        ray.cancel(ref, force=True)  # kills the workers: their runs stay `.partial`
    raise tally.interrupted(signum, sum(len(cells) for cells in pending.values()))
