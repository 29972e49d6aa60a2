"""Runner and executors: expand a suite into cells and run each into its own run folder.

Guarantees:
- a finished cell (a complete folder with the cell's fingerprint) is skipped, so a stopped
  sweep resumes where it stopped; a complete folder with another fingerprint is stale and stops
  the sweep before anything runs, unless it is asked to redo stale cells;
- cells that differ only in seed run as one seed group (at most `seed_batch`, on backends with
  a group function: the learner trains them together), each seed into its own run folder; a
  seed's error fails that seed only; groups are formed from the cells still to do, so a stopped
  group resumes its unfinished seeds;
- groups run in worker processes, so a crash (even a segfault) fails the unpublished runs of
  that group only and a new worker takes over; a worker keeps what it loaded (imports, a task's
  probe states) for the next;
- the worker claims each cell with a lock file under `.claims/` (released by the OS when its
  process dies), so that several `btbench run` on one folder share the work and never run a
  cell twice;
- SIGINT or SIGTERM stops the sweep within seconds: the runs in flight stay `.partial` (redone
  by the next run), the finished ones are kept; an sb3 group snapshots its training every few
  minutes, so a rerun at the same commit resumes it from there (btbench.sb3.snapshot), even
  after a SIGKILL.
The `local` executor (`local_executor.py`) runs `workers` groups at once in worker processes;
the `ray` executor (`ray_executor.py`) runs each group as a Ray task, with the same guarantees.
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib
import json
import os
import random
import signal
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from btbench import registry
from btbench.errors import SpecError
from btbench.safe_write import write_text
from btbench.storage import (
    COMPLETE,
    FAILED,
    RunWriter,
    btbench_version,
    fingerprint,
    git_sha,
    machine,
    manifest_fingerprint,
    read_manifest,
    versions,
)
from btbench.suite import Cell, Suite

SWEEP_FILE = "sweep.json"


CLAIMS = ".claims"  # lock files of the cells being run, one per cell
SEED_BATCH = 10  # default seed group size: all seeds of a configuration, at most this many
EXECUTORS = ("local", "ray")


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


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)  # one core per run (or seed group); runs go in parallel instead


def _sb3(task: Any, method: Any, cell: Cell, folder: Path, save_models: bool) -> dict:
    (outcome,) = _sb3_group(task, method, [cell], [folder], save_models)  # a group of one
    if isinstance(outcome, Exception):
        raise outcome
    return outcome


def _sb3_group(
    task: Any, method: Any, cells: list[Cell], folders: list[Path], save_models: bool
) -> list[dict[str, Any] | Exception]:
    from btbench.sb3.run import run_group
    from btbench.sb3.snapshot import Snapshots

    _one_thread()
    config, seeds = cells[0].configuration, [c.seed for c in cells]
    algorithm = config.algorithm or "ppo"
    budget = cells[0].budget
    # The group's training snapshot, beside its seeds' folders: only this group, at this
    # commit, resumes from it (btbench.sb3.snapshot).
    group = fingerprint(cells[0].to_dict(), btbench_version(), seed=False)
    name = "seeds-" + "-".join(map(str, seeds))
    snapshots = Snapshots(
        Path(folders[0]).parent / ".snapshots" / f"{name}.pkl", f"{group} {name} {git_sha()}"
    )
    outcomes = run_group(
        task, method, config.given, budget, seeds, folders, algorithm, save_models, snapshots
    )
    snapshots.remove()
    return outcomes


# Imported by the sweep's process before it forks the runs (so each run does not import them
# again); a tabular suite never loads torch. torch._dynamo is what a run's first Adam optimizer
# imports (about 2 s, once per worker otherwise).
_PRELOAD = {
    "tabular": ["btbench.tabular.run"],
    "sb3": ["torch", "torch._dynamo", "btbench.sb3.run"],
}
BACKENDS: dict[str, Callable[[Any, Any, Cell, Path, bool], dict[str, Any]]] = {
    "tabular": _tabular,
    "sb3": _sb3,
}
# Backends that train a seed group together: one entry per seed, its tables or its exception.
GROUP_BACKENDS: dict[
    str, Callable[[Any, Any, list[Cell], list[Path], bool], list[dict[str, Any] | Exception]]
] = {"sb3": _sb3_group}


@dataclass(frozen=True)
class CellResult:
    cell: Cell
    status: str  # complete | failed | skipped (already complete) | claimed (by another process)
    seconds: float
    error: str = ""


def _manifest(cell: Cell, batch: list[int]) -> dict[str, Any]:
    return {
        "config": cell.to_dict(),
        "fingerprint": cell.fingerprint,
        "seed": cell.seed,
        "seed_batch": batch,  # the seeds trained with this one (not part of its identity)
        "versions": versions(),
        "git_sha": git_sha(),
        "machine": machine() | {"pid": os.getpid()},
    }


class _Run:
    """One run folder being written, with its clock: `end` publishes it complete with its
    tables, or failed with the exception that ended it (or that writing the tables raised)."""

    def __init__(self, cell: Cell, run_dir: Path, batch: list[int]) -> None:
        self.cell = cell
        self.started = datetime.now(UTC).isoformat()
        self.t0 = time.perf_counter()
        self.writer = RunWriter(run_dir, _manifest(cell, batch))

    def _timings(self) -> dict[str, Any]:
        return {
            "started": self.started,
            "finished": datetime.now(UTC).isoformat(),
            "seconds": time.perf_counter() - self.t0,
        }

    def end(self, outcome: dict[str, Any] | Exception) -> CellResult:
        if not isinstance(outcome, Exception):
            try:
                # Tables become files; anything else (env steps, resumptions) the manifest's.
                fields = {k: v for k, v in outcome.items() if not isinstance(v, pd.DataFrame)}
                for name, frame in outcome.items():
                    if name not in fields:
                        self.writer.table(name, frame)
                self.writer.finish(timings=self._timings(), **fields)
                return CellResult(self.cell, COMPLETE, time.perf_counter() - self.t0)
            except Exception as exc:
                outcome = exc
        error = f"{type(outcome).__name__}: {outcome}"
        trace = "".join(traceback.format_exception(outcome))
        self.writer.fail(error, timings=self._timings(), traceback=trace)
        return CellResult(self.cell, FAILED, time.perf_counter() - self.t0, error)


def _load(cell: Cell, backends: dict[str, Callable]) -> tuple[Any, Any, Callable]:
    """The cell's task, method and its backend's function among `backends`, with the global
    RNGs seeded."""
    random.seed(cell.seed)
    np.random.seed(cell.seed)  # noqa: NPY002  plugins may use the legacy global RNG
    task = registry.task(cell.task)
    method = registry.method_class(cell.configuration.method)(cell.configuration.params)
    backend = backends.get(task.backend)
    if backend is None:
        raise SpecError(f"task {cell.task!r} needs backend {task.backend!r}, not available")
    return task, method, backend


def execute(cell: Cell, run_dir: Path, save_models: bool = False) -> CellResult:
    """Run one cell into `run_dir`; failures are recorded in its manifest, never raised."""
    run = _Run(cell, run_dir, [cell.seed])
    try:
        task, method, backend = _load(cell, BACKENDS)
        outcome = backend(task, method, cell, run.writer.partial, save_models)
    except Exception as exc:
        outcome = exc
    return run.end(outcome)


def _batched(cell: Cell) -> bool:
    """Whether the cell's backend trains seed groups together."""
    return registry.task(cell.task).backend in GROUP_BACKENDS


def execute_group(
    cells: list[Cell], run_dirs: list[Path], save_models: bool = False
) -> list[CellResult]:
    """Run a seed group (cells that differ only in seed) into `run_dirs`, one folder and manifest
    per seed (its `seed_batch`: the group's seeds); a seed's exception fails that seed alone,
    one the whole group raised fails every seed. A group of one, or of a backend without a
    group function, runs cell by cell (`execute`)."""
    if len(cells) < 2 or not _batched(cells[0]):
        return [execute(c, d, save_models) for c, d in zip(cells, run_dirs, strict=True)]
    batch = [c.seed for c in cells]
    runs = [_Run(c, d, batch) for c, d in zip(cells, run_dirs, strict=True)]
    try:
        task, method, group = _load(cells[0], GROUP_BACKENDS)
        outcomes = list(group(task, method, cells, [r.writer.partial for r in runs], save_models))
        if len(outcomes) != len(runs):
            raise RuntimeError(f"the group gave {len(outcomes)} results for {len(runs)} seeds")
    except Exception as exc:
        outcomes = [exc] * len(runs)
    return [run.end(outcome) for run, outcome in zip(runs, outcomes, strict=True)]


def seed_groups(cells: list[Cell], size: int = SEED_BATCH) -> list[list[Cell]]:
    """`cells` as seed groups of at most `size`: cells of one task, configuration and tier with
    the same seedless fingerprint (they differ only in seed), in the order of their first cell.
    Cells of a backend without a group function stay alone."""
    if size < 1:
        raise SpecError(f"--seed-batch must be at least 1, got {size}")
    version = btbench_version()
    groups: list[list[Cell]] = []
    filling: dict[tuple[str, str, str, str], list[Cell]] = {}
    for cell in cells:
        key = (cell.task, cell.configuration.name, cell.tier)
        key += (fingerprint(cell.to_dict(), version, seed=False),)
        group = filling.get(key)
        if group is not None and len(group) < size and _batched(cell):
            group.append(cell)
        else:
            filling[key] = [cell]
            groups.append(filling[key])
    return groups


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
    seed_batch: int = SEED_BATCH,
    executor: str = "local",
    address: str | None = None,
) -> list[CellResult]:
    """Run every unfinished cell of `suite` at `tier` into the sweep folder `out`, in seed
    groups of at most `seed_batch`, on the `local` executor (`workers` processes) or on `ray`
    (a cluster at `address`, or a local Ray instance of `workers` CPUs)."""
    if workers is not None and workers < 1:
        raise SpecError(f"--workers must be at least 1, got {workers}")
    if seed_batch < 1:
        raise SpecError(f"--seed-batch must be at least 1, got {seed_batch}")
    if executor not in EXECUTORS:
        raise SpecError(f"unknown executor {executor!r}; executors: {', '.join(EXECUTORS)}")
    if address is not None and executor != "ray":
        raise SpecError(f"--address {address!r} needs --executor ray (it names a Ray cluster)")
    if executor == "ray":
        from btbench import ray_executor

        ray_executor.require(address)  # before anything is written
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
    todo = [c for c, d in zip(cells, done, strict=True) if not d]
    groups = deque(seed_groups(todo, seed_batch))  # of the cells to do: a group resumes
    options = RunOptions(out, datetime.now(UTC).isoformat(), save_models, rerun_stale)
    bar = tqdm(
        total=len(cells),
        initial=len(results),
        desc=f"{suite.name} [{tier}]",
        unit="run",
        disable=not progress,
    )
    tally = Tally(results, bar)
    if executor == "ray":
        connection = ray_executor.session(address, workers)
    else:
        from btbench import local_executor

        connection = nullcontext()
        _preload(todo)
    with connection, bar, _stop_signals() as stop:
        if executor == "ray":
            ray_executor.run(options, groups, tally, stop, workers)
        else:
            local_executor.run(options, groups, tally, stop, workers)
    return results


def _preload(cells: list[Cell]) -> None:
    for backend in {registry.task(c.task).backend for c in cells}:
        for module in _PRELOAD.get(backend, []):
            importlib.import_module(module)
    git_sha()  # once, cached: the runs are forks of this process and run its code


def _write_sweep(out: Path, suite: Suite, tier: str, cells: list[Cell]) -> None:
    info = {
        "suite": suite.name,
        "source": suite.source,
        "tier": tier,
        "configurations": list(dict.fromkeys(c.configuration.name for c in cells)),
        "cells": [{"path": c.path.as_posix(), "fingerprint": c.fingerprint} for c in cells],
        "contrasts": [list(pair) for pair in suite.contrasts],
        "calibration_seeds": list(suite.calibration_seeds),
        "purpose": suite.purpose(tier),
    }
    write_text(out / SWEEP_FILE, json.dumps(info, indent=2))


@dataclass(frozen=True)
class RunOptions:
    """How a worker (a process or a Ray task) runs the groups it is given."""

    out: Path  # the sweep folder
    since: str  # when the sweep started: a run another process ended since then is not redone
    save_models: bool
    rerun_stale: bool


@dataclass
class Tally:
    """The sweep's results so far and its progress bar (which counts runs, not groups)."""

    results: list[CellResult]
    bar: tqdm

    def record(self, results: list[CellResult]) -> None:
        self.results.extend(results)
        self.bar.update(len(results))

    def interrupted(self, signum: int, in_flight: int) -> SweepInterrupted:
        finished = sum(r.status in (COMPLETE, "skipped") for r in self.results)
        return SweepInterrupted(signum, finished, self.bar.total, in_flight)


def run_claimed(options: RunOptions, cells: list[Cell]) -> list[CellResult]:
    """A worker's job: claim every cell of a group, run (as one group) those it got that no
    other process has finished since the sweep started, release them once published; one
    result per cell, in order (`claimed`: another process holds it)."""
    claims = [Claim(options.out, c) for c in cells]
    try:
        found = [
            _elsewhere(options.out / c.path, c, options.since, options.rerun_stale)
            if claim.acquire()
            else CellResult(c, "claimed", 0.0)
            for c, claim in zip(cells, claims, strict=True)
        ]
        todo = [c for c, r in zip(cells, found, strict=True) if r is None]
        ran = iter(execute_group(todo, [options.out / c.path for c in todo], options.save_models))
        return [r or next(ran) for r in found]
    finally:
        for claim in claims:
            claim.release()  # after the run folders are published


def fail_unpublished(out: Path, cells: list[Cell], error: str) -> list[CellResult]:
    """Record as failed with `error` the runs of a group whose process died: those it
    published stay complete; a cell another process has taken up since is that one's."""
    batch = [c.seed for c in cells]
    results = []
    for cell in cells:
        claim = Claim(out, cell)
        if not claim.acquire():
            results.append(CellResult(cell, "claimed", 0.0))
            continue
        try:
            if state(out / cell.path, cell) == "done":  # it died after publishing this one
                results.append(CellResult(cell, COMPLETE, 0.0))
            else:
                RunWriter.reopen(out / cell.path, _manifest(cell, batch)).fail(error)
                results.append(CellResult(cell, FAILED, 0.0, error))
        finally:
            claim.release()
    return results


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
