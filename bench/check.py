"""Whether a sweep exercised its methods' rules: a smoke tier in which no learning region's
forward crossing was paid by the method's boundary rule cannot tell one chained method from
another (their results would be bit-identical), so it tests nothing about a plugin's rule."""

from __future__ import annotations

from pathlib import Path

from btbench import registry
from btbench.storage import complete_runs, read_manifest


def rule_gaps(sweep: Path) -> list[str]:
    """One line per finished learned run of a multi-region task whose boundary rule paid no
    forward crossing while a region learned (`boundary_rule_calls` in its manifest, per region
    left); runs of a single policy, which has no boundary, are not listed."""
    gaps = []
    for run in complete_runs(Path(sweep)):
        manifest = read_manifest(run) or {}
        config = manifest.get("config", {})
        if not config.get("algorithm"):  # a tabular run: solved exactly, nothing crosses
            continue
        if config.get("method") == "single" or registry.task(config["task"]).n_regions < 2:
            continue
        calls = manifest.get("boundary_rule_calls")
        where = f"{config['task']} / {config['configuration']} seed {config['seed']}"
        if calls is None:
            gaps.append(f"{where}: no boundary_rule_calls in its manifest (an older run)")
        elif not any(calls.values()):
            gaps.append(
                f"{where}: the boundary rule of {config['method']} paid no forward crossing "
                f"while a region learned ({', '.join(f'{k}: {v}' for k, v in calls.items())})"
            )
    return gaps
