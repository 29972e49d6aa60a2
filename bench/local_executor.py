"""The `local` executor: seed groups (or cells) run in up to `workers` worker processes on this
machine, forked from the sweep's process (so its imports and plugins come along) and reused
from group to group. Each worker runs the same job as a Ray task (`runner.run_claimed`). A
worker that dies, even by a segfault, fails its group's unpublished runs only, and a new one
takes its place; SIGINT or SIGTERM to the sweep kills the workers (their runs stay `.partial`)
and raises `SweepInterrupted`.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections import deque
from contextlib import suppress
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

from btbench.runner import CellResult, RunOptions, Tally, fail_unpublished, run_claimed
from btbench.suite import Cell

_GRACE = 2.0  # seconds an idle worker gets to exit at the end of a sweep


def run(
    options: RunOptions,
    groups: deque[list[Cell]],
    tally: Tally,
    stop: dict[str, int | None],
    workers: int | None,
) -> None:
    """Run `groups` in at most `workers` processes (default: one per CPU), recording each
    group's results as it ends."""
    workers = max(1, min(workers or os.cpu_count() or 1, len(groups) or 1))
    _Scheduler(options, workers, tally).run(groups, stop)


class _Worker:
    """A process that runs the groups it is sent, one at a time, until it is sent None; what it
    loaded for one run (imports, a task's probe states) serves the next."""

    def __init__(self, context: Any, options: RunOptions) -> None:
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_serve, args=(child, options))
        self.process.start()
        child.close()
        self.job: list[Cell] | None = None

    def send(self, cells: list[Cell]) -> None:
        self.job = cells
        self.conn.send(cells)


def _serve(conn: Any, options: RunOptions) -> None:
    """A worker's loop: run each group sent (`run_claimed`), answer its results."""
    # The sweep's process stops the sweep (and kills its workers): a SIGINT or SIGTERM sent to
    # the whole process group must not end a run as if it had crashed.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    while (cells := conn.recv()) is not None:
        conn.send(run_claimed(options, cells))


class _Scheduler:
    """Sends groups to up to `workers` worker processes until all ended or a signal came (then
    stops the workers, leaving their runs `.partial`, and raises SweepInterrupted). A worker
    that dies fails its group's unpublished runs only, and a new one takes its place."""

    def __init__(self, options: RunOptions, workers: int, tally: Tally) -> None:
        self.options, self.workers, self.tally = options, workers, tally
        self.context = multiprocessing.get_context("fork")  # the sweep's plugins, no re-import
        self.pool: list[_Worker] = []

    def run(self, groups: deque[list[Cell]], stop: dict[str, int | None]) -> None:
        try:
            while groups or any(w.job for w in self.pool):
                self._dispatch(groups)
                busy = [w for w in self.pool if w.job]
                wait([w.conn for w in busy] + [w.process.sentinel for w in busy], timeout=0.2)
                if stop["signal"] is not None:
                    self._stop(stop["signal"])
                for worker in busy:
                    self._collect(worker)
        finally:
            for worker in self.pool:
                with suppress(OSError):
                    worker.conn.send(None)
            for worker in self.pool:
                worker.process.join(_GRACE)
                if worker.process.is_alive():
                    worker.process.kill()

    def _stop(self, signum: int) -> None:
        for worker in [w for w in self.pool if w.job and w.conn.poll()]:
            self._collect(worker)  # answers already sent count as finished
        in_flight = sum(len(w.job) for w in self.pool if w.job)
        _stop_all(self.pool)
        raise self.tally.interrupted(signum, in_flight)

    def _collect(self, worker: _Worker) -> None:
        results = _answer(worker, self.options.out)
        if results is None:
            return
        if worker.process.exitcode is not None:  # it died: a new one takes its place
            self.pool.remove(worker)
        worker.job = None
        self.tally.record(results)

    def _dispatch(self, groups: deque[list[Cell]]) -> None:
        """Send the next groups to idle workers, started as needed."""
        while groups:
            idle = next((w for w in self.pool if w.job is None), None)
            if idle is None:
                if len(self.pool) >= self.workers:
                    return
                idle = _Worker(self.context, self.options)
                self.pool.append(idle)
            idle.send(groups.popleft())


def _answer(worker: _Worker, out: Path) -> list[CellResult] | None:
    """The results of the worker's group once it ended (if the worker died, its unpublished
    runs failed); None while it runs."""
    if worker.conn.poll():
        try:
            return worker.conn.recv()
        except EOFError:  # died: its end of the pipe closed
            worker.process.join()
    elif worker.process.is_alive():
        return None
    assert worker.job is not None
    code = worker.process.exitcode or 0
    how = f"signal {signal.Signals(-code).name}" if code < 0 else f"exit status {code}"
    return fail_unpublished(out, worker.job, f"RunCrashed: the run's process died ({how})")


def _stop_all(pool: list[_Worker]) -> None:
    for worker in pool:
        worker.process.kill()  # workers ignore SIGTERM; their runs stay `.partial`
    for worker in pool:
        worker.process.join()
    pool.clear()
