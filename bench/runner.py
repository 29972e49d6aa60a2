"""Runner and executors: expand a suite into cells and run each into its own run folder.

Finished cells are skipped, so a stopped sweep resumes where it stopped. The `local` executor
runs cells in a process pool (one process per cell at a time, `workers` at once).
"""

from __future__ import annotations

import json
import os
import random
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from btbench import registry
from btbench.errors import SpecError
from btbench.storage import COMPLETE, RunWriter, git_sha, is_complete, machine, versions
from btbench.suite import Cell, Suite

SWEEP_FILE = "sweep.json"


def _tabular(task: Any, method: Any, cell: Cell, folder: Path) -> dict[str, Any]:
    from btbench.tabular.run import run

    return run(task, method, cell.configuration.given)


def _sb3(task: Any, method: Any, cell: Cell, folder: Path) -> dict[str, Any]:
    import torch

    from btbench.sb3.run import run

    torch.set_num_threads(1)  # one core per run; runs go in parallel instead
    config = cell.configuration
    algorithm = config.algorithm or "ppo"
    return run(task, method, config.given, cell.budget, cell.seed, folder, algorithm)


# Imported lazily: a tabular suite never loads torch.
BACKENDS: dict[str, Callable[[Any, Any, Cell, Path], dict[str, Any]]] = {
    "tabular": _tabular,
    "sb3": _sb3,
}


@dataclass(frozen=True)
class CellResult:
    cell: Cell
    status: str  # complete | failed | skipped (already complete)
    seconds: float
    error: str = ""


def execute(cell: Cell, run_dir: Path) -> CellResult:
    """Run one cell into `run_dir`; failures are recorded in its manifest, never raised."""
    started = datetime.now(UTC).isoformat()
    t0 = time.perf_counter()
    writer = RunWriter(
        run_dir,
        {
            "config": cell.to_dict(),
            "seed": cell.seed,
            "versions": versions(),
            "git_sha": git_sha(),
            "machine": machine(),
        },
    )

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
        for name, frame in backend(task, method, cell, writer.partial).items():
            writer.table(name, frame)
        writer.finish(timings=timings())
        return CellResult(cell, COMPLETE, time.perf_counter() - t0)
    except Exception as exc:
        error = f"{type(exc).__name__}: {exc}"
        writer.fail(error, timings=timings(), traceback=traceback.format_exc())
        return CellResult(cell, "failed", time.perf_counter() - t0, error)


def _execute_in(out: Path, cell: Cell) -> CellResult:
    return execute(cell, out / cell.path)


def run_suite(
    suite: Suite,
    out: Path,
    tier: str = "smoke",
    workers: int | None = None,
    progress: bool = True,
) -> list[CellResult]:
    """Run every unfinished cell of `suite` at `tier` into the sweep folder `out`."""
    out = Path(out)
    cells = suite.cells(tier)
    out.mkdir(parents=True, exist_ok=True)
    order = list(dict.fromkeys(c.configuration.name for c in cells))
    info = {"suite": suite.name, "source": suite.source, "tier": tier, "configurations": order}
    (out / SWEEP_FILE).write_text(json.dumps(info, indent=2))
    results = [CellResult(c, "skipped", 0.0) for c in cells if is_complete(out / c.path)]
    todo = [c for c in cells if not is_complete(out / c.path)]
    workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
    bar = tqdm(
        total=len(cells),
        initial=len(results),
        desc=f"{suite.name} [{tier}]",
        unit="run",
        disable=not progress,
    )
    with bar:
        if workers == 1:
            for cell in todo:
                results.append(_execute_in(out, cell))
                bar.update()
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                futures = [pool.submit(_execute_in, out, cell) for cell in todo]
                for future in as_completed(futures):
                    results.append(future.result())
                    bar.update()
    return results
