"""Runner and executors: expand a suite into cells and run each into its own run folder.

Guarantees:
- a finished cell (a complete folder with the cell's fingerprint) is skipped, so a stopped
  sweep resumes where it stopped; a complete folder with another fingerprint is stale and stops
  the sweep before anything runs, unless it is asked to redo stale cells;
- cells run in worker processes, so a crash (even a segfault) fails that run only and a new
  worker takes over; a worker keeps what it loaded (imports, a task's probe states) for the next;
- the worker claims each cell with a lock file under `.claims/` (released by the OS when its
  process dies), so that several `btbench run` on one folder share the work and never run a
  cell twice;
- SIGINT or SIGTERM stops the sweep within seconds: the runs in flight stay `.partial` (redone
  by the next run), the finished ones are kept.
The `local` executor runs `workers` cells at once.
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib
import json
import multiprocessing
import os
import random
import signal
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from datetime import UTC, datetime
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from btbench import registry
from btbench.errors import SpecError
from btbench.safe_write import write_text
from btbench.storage import (
    COMPLETE,
    FAILED,
    RunWriter,
    git_sha,
    machine,
    manifest_fingerprint,
    read_manifest,
    versions,
)
from btbench.suite import Cell, Suite

SWEEP_FILE = "sweep.json"


CLAIMS = ".claims"  # lock files of the cells being run, one per cell
_GRACE = 2.0  # seconds an idle worker gets to exit at the end of a sweep


class StaleRunsError(SpecError):
    """Complete run folders made with other settings (another fingerprint) than the suite's."""


class SweepInterrupted(Exception):
    """SIGINT or SIGTERM stopped a sweep; finished runs are kept, the rest resume on a rerun."""

    def __init__(self, signum: int, finished: int, total: int, in_flight: int) -> None:
        self.signum, self.finished, self.total, self.in_flight = signum, finished, total, in_flight
        super().__init__(
            f"stopped by {signal.Signals(signum).name}: {finished} of {total} runs finished "
            f"({in_flight} in flight left unfinished); rerun the same command to resume"
        )


def _tabular(task: Any, method: Any, cell: Cell, folder: Path, save_models: bool) -> dict:
    from btbench.tabular.run import run

    return run(task, method, cell.configuration.given)


def _sb3(task: Any, method: Any, cell: Cell, folder: Path, save_models: bool) -> dict:
    import torch

    from btbench.sb3.run import run

    torch.set_num_threads(1)  # one core per run; runs go in parallel instead
    config = cell.configuration
    algorithm = config.algorithm or "ppo"
    return run(task, method, config.given, cell.budget, cell.seed, folder, algorithm, save_models)


# Imported by the sweep's process before it forks the runs (so each run does not import them
# again); a tabular suite never loads torch.
_PRELOAD = {"tabular": ["btbench.tabular.run"], "sb3": ["torch", "btbench.sb3.run"]}
BACKENDS: dict[str, Callable[[Any, Any, Cell, Path, bool], dict[str, Any]]] = {
    "tabular": _tabular,
    "sb3": _sb3,
}


@dataclass(frozen=True)
class CellResult:
    cell: Cell
    status: str  # complete | failed | skipped (already complete) | claimed (by another process)
    seconds: float
    error: str = ""


def _manifest(cell: Cell) -> dict[str, Any]:
    return {
        "config": cell.to_dict(),
        "fingerprint": cell.fingerprint,
        "seed": cell.seed,
        "versions": versions(),
        "git_sha": git_sha(),
        "machine": machine() | {"pid": os.getpid()},
    }


def execute(cell: Cell, run_dir: Path, save_models: bool = False) -> CellResult:
    """Run one cell into `run_dir`; failures are recorded in its manifest, never raised."""
    started = datetime.now(UTC).isoformat()
    t0 = time.perf_counter()
    writer = RunWriter(run_dir, _manifest(cell))

    def timings() -> dict[str, Any]:
        return {
            "started": started,
            "finished": datetime.now(UTC).isoformat(),
            "seconds": time.perf_counter() - t0,
        }

    try:
        random.seed(cell.seed)
        np.random.seed(cell.seed)  # noqa: NPY002  plugins may use the legacy global RNG
        task = registry.task(cell.task)
        method = registry.method_class(cell.configuration.method)(cell.configuration.params)
        backend = BACKENDS.get(task.backend)
        if backend is None:
            raise SpecError(f"task {cell.task!r} needs backend {task.backend!r}, not available")
        for name, frame in backend(task, method, cell, writer.partial, save_models).items():
            writer.table(name, frame)
        writer.finish(timings=timings())
        return CellResult(cell, COMPLETE, time.perf_counter() - t0)
    except Exception as exc:
        error = f"{type(exc).__name__}: {exc}"
        writer.fail(error, timings=timings(), traceback=traceback.format_exc())
        return CellResult(cell, FAILED, time.perf_counter() - t0, error)


def state(run_dir: Path, cell: Cell) -> str:
    """`done` (complete, the cell's fingerprint), `stale` (complete, another fingerprint),
    `failed` or `todo` (absent, unfinished or unreadable)."""
    manifest = read_manifest(run_dir)
    if not isinstance(manifest, dict) or manifest.get("status") not in (COMPLETE, FAILED):
        return "todo"
    if manifest["status"] == FAILED:
        return FAILED
    try:
        same = manifest_fingerprint(manifest) == cell.fingerprint
    except (KeyError, TypeError, AttributeError):  # a manifest without its config
        same = False
    return "done" if same else "stale"


class Claim:
    """An exclusive, non-blocking lock on one cell of a sweep folder (flock: the OS drops it
    when the holding process dies, so a killed sweep never leaves a cell locked)."""

    def __init__(self, out: Path, cell: Cell) -> None:
        key = hashlib.sha256(str(cell.path).encode()).hexdigest()[:20]
        self.path = out / CLAIMS / f"{key}.lock"
        self.fd: int | None = None

    def acquire(self) -> bool:
        self.path.parent.mkdir(exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        self.fd = fd
        return True

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the last descriptor releases the lock
            self.fd = None


def check_out(out: Path) -> Path:
    """`out` must be a folder or creatable as one; nothing is created here."""
    out = Path(out)
    for part in [out, *out.parents]:
        if part.exists():
            if not part.is_dir():
                raise SpecError(f"--out {str(out)!r}: {str(part)!r} is not a folder")
            if not os.access(part, os.W_OK | os.X_OK):
                raise SpecError(f"--out {str(out)!r}: {str(part)!r} is not writable")
            break
    return out


def run_suite(
    suite: Suite,
    out: Path,
    tier: str = "smoke",
    workers: int | None = None,
    progress: bool = True,
    rerun_stale: bool = False,
    save_models: bool = False,
) -> list[CellResult]:
    """Run every unfinished cell of `suite` at `tier` into the sweep folder `out`."""
    if workers is not None and workers < 1:
        raise SpecError(f"--workers must be at least 1, got {workers}")
    cells = suite.cells(tier)
    out = check_out(out)
    states = [state(out / c.path, c) for c in cells]
    stale = [c for c, s in zip(cells, states, strict=True) if s == "stale"]
    if stale and not rerun_stale:
        shown = ", ".join(str(out / c.path) for c in stale[:3])
        more = f" and {len(stale) - 3} more" if len(stale) > 3 else ""
        raise StaleRunsError(
            f"{len(stale)} finished run folders were made with other settings than this "
            f"suite at tier {tier!r} (another fingerprint): {shown}{more}; rerun with "
            "--rerun-stale to redo them, or choose another --out"
        )
    try:
        out.mkdir(parents=True, exist_ok=True)
        _write_sweep(out, suite, tier, cells)
    except OSError as exc:
        raise SpecError(f"--out {str(out)!r}: cannot write there ({exc.strerror})") from None
    done = [s == "done" for s in states]
    results = [CellResult(c, "skipped", 0.0) for c, d in zip(cells, done, strict=True) if d]
    todo = deque(c for c, d in zip(cells, done, strict=True) if not d)
    workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
    bar = tqdm(
        total=len(cells),
        initial=len(results),
        desc=f"{suite.name} [{tier}]",
        unit="run",
        disable=not progress,
    )
    for backend in {registry.task(c.task).backend for c in todo}:
        for module in _PRELOAD.get(backend, []):
            importlib.import_module(module)
    git_sha()  # once, cached: the runs are forks of this process and run its code
    with bar, _stop_signals() as stop:
        _Scheduler(out, workers, (save_models, rerun_stale), results, bar).run(todo, stop)
    return results


def _write_sweep(out: Path, suite: Suite, tier: str, cells: list[Cell]) -> None:
    info = {
        "suite": suite.name,
        "source": suite.source,
        "tier": tier,
        "configurations": list(dict.fromkeys(c.configuration.name for c in cells)),
        "cells": [{"path": c.path.as_posix(), "fingerprint": c.fingerprint} for c in cells],
    }
    write_text(out / SWEEP_FILE, json.dumps(info, indent=2))


@dataclass
class _Job:
    cell: Cell
    started: float


class _Worker:
    """A process that runs the cells it is sent, one at a time, until it is sent None; what it
    loaded for one run (imports, a task's probe states) serves the next."""

    def __init__(self, context: Any, out: Path, options: tuple[bool, bool], started: str) -> None:
        self.conn, child = context.Pipe()
        args = (child, out, options, started)
        self.process = context.Process(target=_serve, args=args)
        self.process.start()
        child.close()
        self.job: _Job | None = None

    def send(self, job: _Job) -> None:
        self.job = job
        self.conn.send(job.cell)


def _serve(conn: Any, out: Path, options: tuple[bool, bool], started: str) -> None:
    """A worker's loop: claim each cell sent, run it unless another process holds it or has
    finished it since the sweep started, release it, answer (status, error)."""
    save_models, rerun_stale = options
    # The sweep's process stops the sweep (and kills its workers): a SIGINT or SIGTERM sent to
    # the whole process group must not end a run as if it had crashed.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    while (cell := conn.recv()) is not None:
        claim = Claim(out, cell)
        if not claim.acquire():
            conn.send(("claimed", ""))
            continue
        try:
            result = _elsewhere(out / cell.path, cell, started, rerun_stale)
            result = result or execute(cell, out / cell.path, save_models)
        finally:
            claim.release()  # after the run folder is published
        conn.send((result.status, result.error))


class _Scheduler:
    """Sends claimed cells to up to `workers` worker processes until all ended or a signal came
    (then stops the workers, leaving their runs `.partial`, and raises SweepInterrupted). A
    worker that dies fails its run only, and a new one takes its place."""

    def __init__(
        self, out: Path, workers: int, options: tuple[bool, bool], results: list, bar: tqdm
    ) -> None:
        self.out, self.workers, self.options = out, workers, options  # save_models, rerun_stale
        self.results, self.bar = results, bar
        self.started = datetime.now(UTC).isoformat()
        self.context = multiprocessing.get_context("fork")  # the sweep's plugins, no re-import
        self.pool: list[_Worker] = []

    def run(self, todo: deque[Cell], stop: dict[str, int | None]) -> None:
        try:
            while todo or any(w.job for w in self.pool):
                self._dispatch(todo)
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
        busy = sum(w.job is not None for w in self.pool)
        _stop_all(self.pool)
        finished = sum(r.status in (COMPLETE, "skipped") for r in self.results)
        raise SweepInterrupted(signum, finished, self.bar.total, busy)

    def _record(self, result: CellResult) -> None:
        self.results.append(result)
        self.bar.update()

    def _collect(self, worker: _Worker) -> None:
        answer = _answer(worker, self.out)
        if answer is None:
            return
        status, error = answer
        if status == "crashed":
            status = FAILED
            self.pool.remove(worker)
        job, worker.job = worker.job, None
        self._record(CellResult(job.cell, status, _seconds(job), error))

    def _dispatch(self, todo: deque[Cell]) -> None:
        """Send the next cells to idle workers, started as needed."""
        while todo:
            idle = next((w for w in self.pool if w.job is None), None)
            if idle is None:
                if len(self.pool) >= self.workers:
                    return
                idle = _Worker(self.context, self.out, self.options, self.started)
                self.pool.append(idle)
            idle.send(_Job(todo.popleft(), time.perf_counter()))


def _seconds(job: _Job) -> float:
    return time.perf_counter() - job.started


def _elsewhere(run_dir: Path, cell: Cell, since: str, rerun_stale: bool) -> CellResult | None:
    """The result another process wrote for `cell` after `since`, if any (a stale folder that
    appeared since the sweep looked is refused as at its start)."""
    now = state(run_dir, cell)
    if now == "done":
        return CellResult(cell, "skipped", 0.0)
    if now == "stale" and not rerun_stale:
        error = "StaleRun: another process wrote this folder with other settings; --rerun-stale"
        return CellResult(cell, FAILED, 0.0, error)
    manifest = read_manifest(run_dir) or {}
    if now == FAILED and str(manifest.get("timings", {}).get("finished", "")) >= since:
        return CellResult(cell, FAILED, 0.0, f"{manifest.get('error')} (in another process)")
    return None


def _answer(worker: _Worker, out: Path) -> tuple[str, str] | None:
    """(status, error) of the worker's run once it ended, `crashed` if the worker died; None
    while it runs."""
    if worker.conn.poll():
        try:
            return worker.conn.recv()
        except EOFError:  # died: its end of the pipe closed
            worker.process.join()
    elif worker.process.is_alive():
        return None
    return "crashed", _crashed(worker, out)


def _crashed(worker: _Worker, out: Path) -> str:
    """Record the run of a worker that died without a result as failed; the error."""
    assert worker.job is not None
    code = worker.process.exitcode or 0
    how = f"signal {signal.Signals(-code).name}" if code < 0 else f"exit status {code}"
    error = f"RunCrashed: the run's process died ({how})"
    cell = worker.job.cell
    claim = Claim(out, cell)
    if claim.acquire():  # else another process has taken the cell up since: its folder now
        try:
            if state(out / cell.path, cell) != "done":  # it may have died after publishing
                RunWriter.reopen(out / cell.path, _manifest(cell)).fail(error)
        finally:
            claim.release()
    return error


def _stop_all(pool: list[_Worker]) -> None:
    for worker in pool:
        worker.process.kill()  # workers ignore SIGTERM; their runs stay `.partial`
    for worker in pool:
        worker.process.join()
    pool.clear()


@contextmanager
def _stop_signals() -> Iterator[dict[str, int | None]]:
    """SIGINT and SIGTERM set a flag that the scheduler reads between its waits."""
    stop: dict[str, int | None] = {"signal": None}

    def handler(signum: int, frame: Any) -> None:
        stop["signal"] = signum

    try:
        previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread: signals stay as they are
        previous = {}
    try:
        yield stop
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
