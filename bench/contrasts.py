"""Contrasts: the comparisons that matter on a task, A - B, paired by seed and by evaluation
layout (docs/DESIGN.md, "Metrics").

A task declares its contrasts as rules over methods (`EnvTask.contrasts`, e.g.
"vf-chained - local": every vf-chained configuration against the local one with the same given
controllers, algorithm and tier); "best METHOD" stands for that method's configuration with
the highest mean success over seeds (a sweep's best point, chosen on the same runs: a choice
that favours B). A suite adds contrasts by configuration name (`contrasts = [["A", "B"]]`).
Seed s of A is paired with seed s of B, and within a seed episode k with episode k, which
starts from the same layout under every configuration (btbench.sb3.evaluate), so the layouts'
difficulty cancels out of the difference.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from btbench import metrics

# What every learned task compares unless it declares otherwise.
DEFAULT_RULES = (
    "vf-chained - local",
    "vf-chained - best cooperative-critic",
    "vf-chained - tstar",
    "vf-chained - transition",
    "vf-chained - single",
)
# (column of the episodes table, shown name, scale)
METRICS = (("success", "success %", 100.0), ("accumulated_reward", "accumulated reward", 1.0))
BUDGET_TOLERANCE = 0.01  # totals further apart than this are flagged


@dataclass(frozen=True)
class Config:
    """What a contrast needs to know of one configuration's runs (rows of one label)."""

    label: str
    method: str
    given: tuple[str, ...]
    algorithm: str
    tier: str
    episodes: dict[int, pd.DataFrame]  # seed -> episodes table
    env_steps: float | None  # total env steps of one run (None: not recorded)

    def named(self, name: str) -> bool:
        """Whether this is the suite's configuration `name` (its label may add parameters)."""
        return self.label == name or self.label.startswith(f"{name} [")

    def mean_success(self) -> float:
        return float(np.mean([e["success"].mean() for e in self.episodes.values()]))


@dataclass(frozen=True)
class Row:
    a: str
    b: str
    metric: str
    mean_a: float
    mean_b: float
    contrast: metrics.Contrast | None  # None: no seed in common
    budget_gap: float | None  # relative difference of the total env steps (None: unknown)
    rule: str  # the rule or "suite" that asked for it

    @property
    def unequal(self) -> bool:
        """Whether the two trained on totals further apart than the tolerance."""
        return self.budget_gap is not None and self.budget_gap > BUDGET_TOLERANCE


def parse_rule(rule: str) -> tuple[str, str, bool]:
    """ "A - B" or "A - best B" -> (A, B, best)."""
    a, sep, b = (part.strip() for part in rule.partition(" - "))
    if not sep or not a or not b:
        raise ValueError(f"contrast rule {rule!r} is not of the form 'METHOD - METHOD'")
    best = b.startswith("best ")
    return a, b.removeprefix("best ").strip(), best


def pairs(
    configs: list[Config], rules: Iterable[str], named: Iterable[tuple[str, str]] = ()
) -> list[tuple[Config, Config, str]]:
    """(A, B, why) for each rule's matches (same given, algorithm and tier) and each named pair
    whose labels are both there."""
    out: list[tuple[Config, Config, str]] = []
    for rule in rules:
        a_method, b_method, best = parse_rule(rule)
        for a in (c for c in configs if c.method == a_method):
            rivals = [
                c
                for c in configs
                if c.method == b_method
                and c is not a
                and (c.given, c.algorithm, c.tier) == (a.given, a.algorithm, a.tier)
            ]
            if best and rivals:
                rivals = [max(rivals, key=Config.mean_success)]
            out += [(a, b, rule) for b in rivals]
    for a_name, b_name in named:
        for a in (c for c in configs if c.named(a_name)):
            for b in (c for c in configs if c.named(b_name)):
                if not any((x, y) == (a, b) for x, y, _ in out):
                    out.append((a, b, "suite"))
    return out


def paired_scores(a: Config, b: Config, column: str) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """(K, N) scores of the seeds both ran, on the evaluation layouts both ran, aligned by
    layout; the seeds."""
    seeds = sorted(set(a.episodes) & set(b.episodes))
    if not seeds:
        return np.empty((0, 0)), np.empty((0, 0)), []
    layouts = None
    for s in seeds:
        common = set(a.episodes[s]["seed"]) & set(b.episodes[s]["seed"])
        layouts = common if layouts is None else layouts & common
    order = sorted(layouts or ())

    def table(config: Config) -> np.ndarray:
        rows = []
        for s in seeds:
            episodes = config.episodes[s].drop_duplicates("seed").set_index("seed")
            rows.append(episodes.loc[order, column].to_numpy(dtype=float))
        return np.array(rows)

    return table(a), table(b), seeds


def rows(
    configs: list[Config], rules: Iterable[str], named: Iterable[tuple[str, str]] = ()
) -> list[Row]:
    out = []
    for a, b, why in pairs(configs, rules, named):
        gap = None
        if a.env_steps and b.env_steps:
            gap = abs(a.env_steps - b.env_steps) / max(a.env_steps, b.env_steps)
        for column, name, scale in METRICS:
            x, y, seeds = paired_scores(a, b, column)
            if x.size == 0:
                out.append(Row(a.label, b.label, name, np.nan, np.nan, None, gap, why))
                continue
            contrast = metrics.paired_contrast(x * scale, y * scale)
            out.append(
                Row(
                    a.label,
                    b.label,
                    name,
                    float(x.mean() * scale),
                    float(y.mean() * scale),
                    contrast,
                    gap,
                    why,
                )
            )
    return out
