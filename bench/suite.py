"""Suite files (TOML): tasks x configurations x seeds, expanded into cells (runs)."""

from __future__ import annotations

import itertools
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from btbench import registry
from btbench.errors import BtbenchError, SpecError

TIERS = ("smoke", "nightly", "paper")
_SUITE_KEYS = {"name", "description", "tasks", "seeds", "configuration", "tiers"}
ALGORITHMS = ("ppo", "sac")  # the learning backend's base algorithm; PPO is the paper's
# A configuration's own `ppo` / `sac` table is laid over the tier's (the learner's settings for
# this configuration only, as ML-Agents keeps one trainer configuration per behaviour).
_CONFIG_KEYS = {"name", "method", "params", "sweep", "given", "tasks", "algorithm", *ALGORITHMS}


@dataclass(frozen=True)
class Configuration:
    """A method with its parameters and given controllers (e.g. the paper's pi_A..pi_E)."""

    name: str
    method: str
    params: dict[str, Any] = field(default_factory=dict)
    given: tuple[str, ...] = ()
    algorithm: str | None = None  # learned tasks: "ppo" (default) or "sac"; exact tasks: None
    learner: dict[str, dict[str, Any]] = field(default_factory=dict)  # {"ppo": {...}} overrides

    def budget(self, tier_budget: dict[str, Any]) -> dict[str, Any]:
        """The tier's budget with this configuration's learner settings laid over it."""
        budget = dict(tier_budget)
        for algorithm, settings in self.learner.items():
            budget[algorithm] = _merged(budget.get(algorithm, {}), settings)
        return budget


def _merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """`over` laid over `base`, tables merged key by key (e.g. policy_kwargs)."""
    out = dict(base)
    for key, value in over.items():
        both = isinstance(value, dict) and isinstance(out.get(key), dict)
        out[key] = _merged(out[key], value) if both else value
    return out


@dataclass(frozen=True)
class Cell:
    """One run: a task, a configuration and a seed at a budget tier."""

    suite: str
    task: str
    configuration: Configuration
    seed: int
    tier: str
    budget: dict[str, Any]

    @property
    def path(self) -> Path:
        """Run folder relative to the sweep folder."""
        return Path(self.task) / slug(self.configuration.name) / f"seed-{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        c = self.configuration
        return {
            "suite": self.suite,
            "task": self.task,
            "configuration": c.name,
            "method": c.method,
            "params": c.params,
            "given": list(c.given),
            "algorithm": c.algorithm,
            "seed": self.seed,
            "tier": self.tier,
            "budget": self.budget,
        }


@dataclass(frozen=True)
class Suite:
    name: str
    description: str
    source: str
    cells_by_task: dict[str, list[Configuration]]
    seeds: tuple[int, ...]
    tiers: dict[str, dict[str, Any]]

    def cells(self, tier: str = "smoke") -> list[Cell]:
        if tier not in TIERS:
            raise SpecError(f"unknown tier {tier!r}; tiers: {', '.join(TIERS)}")
        budget = dict(self.tiers.get(tier, {}))
        seeds = budget.pop("seeds", self.seeds)  # a tier may run fewer (or more) seeds
        return [
            Cell(self.name, task, config, seed, tier, config.budget(budget))
            for task, configs in self.cells_by_task.items()
            for config in configs
            for seed in seeds
        ]


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", text).strip("_")


def builtin_suites() -> dict[str, Path]:
    folder = resources.files("btbench") / "suites"
    return {Path(p.name).stem: Path(str(p)) for p in folder.iterdir() if p.name.endswith(".toml")}


def resolve(name_or_path: str) -> Path:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise SpecError(f"suite file {name_or_path!r} does not exist")
        return path
    suites = builtin_suites()
    if name_or_path not in suites:
        raise SpecError(
            f"unknown suite {name_or_path!r}; built-in suites: {', '.join(sorted(suites))} "
            "(or give a path to a .toml file)"
        )
    return suites[name_or_path]


def load(name_or_path: str) -> Suite:
    path = resolve(name_or_path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"suite {path}: malformed TOML: {exc}") from exc
    return parse(data, source=str(path))


def parse(data: dict[str, Any], source: str = "<suite>") -> Suite:
    def fail(message: str) -> SpecError:
        return SpecError(f"suite {source}: {message}")

    unknown = sorted(set(data) - _SUITE_KEYS)
    if unknown:
        raise fail(f"unknown key {unknown[0]!r}; accepted: {sorted(_SUITE_KEYS)}")
    name = _typed(data, "name", str, fail)
    tasks = _typed(data, "tasks", list, fail)
    seeds = data.get("seeds", [0])
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise fail(f"'seeds' must be a non-empty list of integers, got {seeds!r}")
    tiers = data.get("tiers", {})
    if not isinstance(tiers, dict) or set(tiers) - set(TIERS):
        raise fail(f"'tiers' must be a table with keys among {list(TIERS)}")
    for tier, budget in tiers.items():
        tier_seeds = budget.get("seeds", [0])
        if not tier_seeds or not all(isinstance(s, int) for s in tier_seeds):
            raise fail(f"tiers.{tier}.seeds must be a non-empty list of integers")
    for task in tasks:
        try:
            registry.task(task)
        except BtbenchError as exc:
            raise fail(str(exc)) from None
    raw_configs = data.get("configuration")
    if not isinstance(raw_configs, list) or not raw_configs:
        raise fail("needs at least one [[configuration]] table")
    by_task: dict[str, list[Configuration]] = {task: [] for task in tasks}
    for raw in raw_configs:
        for task_name, config in _expand(raw, tasks, fail):
            if any(c.name == config.name for c in by_task[task_name]):
                raise fail(f"configuration name {config.name!r} is used twice")
            by_task[task_name].append(config)
    return Suite(
        name=name,
        description=data.get("description", ""),
        source=source,
        cells_by_task=by_task,
        seeds=tuple(seeds),
        tiers=tiers,
    )


def _typed(data: dict[str, Any], key: str, kind: type, fail: Any) -> Any:
    if key not in data:
        raise fail(f"missing key {key!r}")
    if not isinstance(data[key], kind):
        raise fail(f"{key!r} must be a {kind.__name__}, got {data[key]!r}")
    return data[key]


def _expand(raw: Any, tasks: list[str], fail: Any) -> list[tuple[str, Configuration]]:
    """One [[configuration]] table -> (task, configuration) pairs, with sweeps expanded."""
    if not isinstance(raw, dict):
        raise fail("each [[configuration]] must be a table")
    unknown = sorted(set(raw) - _CONFIG_KEYS)
    if unknown:
        raise fail(f"configuration: unknown key {unknown[0]!r}; accepted: {sorted(_CONFIG_KEYS)}")
    method_name = _typed(raw, "method", str, fail)
    name = raw.get("name", method_name)
    method = registry.method_class(method_name)
    params = raw.get("params", {})
    sweep = raw.get("sweep", {})
    if not isinstance(params, dict) or not isinstance(sweep, dict):
        raise fail(f"configuration {name!r}: 'params' and 'sweep' must be tables")
    if not all(isinstance(v, list) and v for v in sweep.values()):
        raise fail(f"configuration {name!r}: each sweep entry must be a non-empty list")
    given = tuple(raw.get("given", ()))
    config_tasks = raw.get("tasks", tasks)
    for task in config_tasks:
        if task not in tasks:
            raise fail(f"configuration {name!r} names task {task!r}, not in the suite's tasks")
    algorithm = raw.get("algorithm", ALGORITHMS[0])
    if algorithm not in ALGORITHMS:
        raise fail(
            f"configuration {name!r}: unknown algorithm {algorithm!r}; one of {list(ALGORITHMS)}"
        )
    learned = [t for t in config_tasks if registry.task(t).backend != "tabular"]
    learner = {a: raw[a] for a in ALGORITHMS if a in raw}
    if not all(isinstance(v, dict) for v in learner.values()):
        raise fail(f"configuration {name!r}: {' and '.join(learner)} must be a table")
    if ("algorithm" in raw or learner) and len(learned) < len(config_tasks):
        exact = next(t for t in config_tasks if t not in learned)
        raise fail(f"configuration {name!r}: task {exact!r} is solved exactly, no algorithm")
    points = [
        dict(zip(sweep, values, strict=True)) for values in itertools.product(*sweep.values())
    ]
    out: list[tuple[str, Configuration]] = []
    for point in points:
        merged = {**params, **point}
        label = name + "".join(f" {k}={v}" for k, v in point.items())
        try:
            instance = method(merged)  # validates names, types and ranges before anything runs
            if learned and instance.cooperative_weight() is not None and algorithm != "sac":
                raise SpecError(f"{method_name} blends Q critics: it needs algorithm = 'sac'")
            for task in config_tasks:
                registry.task(task).given(given)
        except BtbenchError as exc:
            raise fail(f"configuration {label!r}: {exc}") from None
        for task in config_tasks:
            on = algorithm if task in learned else None  # exact tasks have no algorithm
            out.append((task, Configuration(label, method_name, merged, given, on, learner)))
    return out
