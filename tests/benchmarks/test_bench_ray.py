"""Ray executor overhead (opt-in): python -m pytest tests/benchmarks/test_bench_ray.py -m benchmark
--benchmark-enable -s. The same sweeps through the local executor and through a local Ray
instance of the same 2 CPUs, one after the other: the `gridrooms` suite (exact tasks, about a
second per cell) and the `pushbox` smoke tier (PPO, tens of seconds per cell). Prints the start
of the Ray instance, each sweep's wall time and the overhead per cell; the Ray sweeps run twice,
the second on warm workers (torch imported)."""

import logging
import time

import pytest

from btbench import runner, suite

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.benchmark


def _sweep(name: str, tier: str, out, executor: str) -> tuple[float, int]:
    loaded = suite.load(name)
    t0 = time.perf_counter()
    results = runner.run_suite(loaded, out, tier, workers=2, progress=False, executor=executor)
    assert all(r.status == "complete" for r in results)
    return time.perf_counter() - t0, len(results)


def test_ray_overhead_per_cell_against_the_local_executor(benchmark, tmp_path):
    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR)
    start = time.perf_counter() - t0
    print(f"\nray.init (local instance, 2 CPUs): {start:.1f} s")
    figures = {"ray_init_s": start}
    try:
        for name, tier in (("gridrooms", "smoke"), ("pushbox", "smoke")):
            local, cells = _sweep(name, tier, tmp_path / f"{name}-local", "local")
            cold, _ = _sweep(name, tier, tmp_path / f"{name}-ray-1", "ray")
            warm, _ = _sweep(name, tier, tmp_path / f"{name}-ray-2", "ray")
            for label, seconds in (("ray, first", cold), ("ray, warm", warm)):
                per_cell = (seconds - local) / cells
                print(
                    f"{name} [{tier}], {cells} cells: local {local:.1f} s, {label} "
                    f"{seconds:.1f} s: {per_cell:+.2f} s per cell"
                )
            figures |= {f"{name}_local_s": local, f"{name}_ray_s": cold, f"{name}_ray_warm_s": warm}
    finally:
        ray.shutdown()
    benchmark.extra_info.update(figures)
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    assert all(v > 0 for v in figures.values())
