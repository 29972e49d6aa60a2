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
from btbench.storage import btbench_version, fingerprint

TIERS = ("smoke", "nightly", "paper")
_SUITE_KEYS = {
    "name",
    "description",
    "tasks",
    "seeds",
    "calibration_seeds",
    "report_seeds",
    "contrasts",
    "configuration",
    "tiers",
}
# Tiers whose runs are results (they run `report_seeds` unless they set their own seeds).
_REPORTING_TIERS = ("nightly", "paper")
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
        return Path(slug(self.task)) / slug(self.configuration.name) / f"seed-{self.seed}"

    @property
    def fingerprint(self) -> str:
        """Everything that defines the run, hashed (a folder with another one is stale)."""
        return fingerprint(self.to_dict(), btbench_version())

    def to_dict(self) -> dict[str, Any]:
        c = self.configuration
        out = {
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
        revision = getattr(registry.task(self.task), "revision", 0)
        if revision:  # a task's reward revision (EnvTask.revision); absent at 0, as before it
            out["task_revision"] = revision
        return out


@dataclass(frozen=True)
class Suite:
    name: str
    description: str
    source: str
    cells_by_task: dict[str, list[Configuration]]
    seeds: tuple[int, ...]
    tiers: dict[str, dict[str, Any]]
    # Seeds used while tuning (scene design, settings): never results. Reporting tiers run
    # `report_seeds` (none: `seeds`).
    calibration_seeds: tuple[int, ...] = ()
    report_seeds: tuple[int, ...] = ()
    contrasts: tuple[tuple[str, str], ...] = ()  # (A, B) configuration names, A - B

    @property
    def learned(self) -> bool:
        """Whether any task is learned (and so needs a tier budget)."""
        return any(registry.task(t).backend != "tabular" for t in self.cells_by_task)

    def purpose(self, tier: str) -> str:
        """What the tier is for, as the suite says (`purpose` in its table; printed at the top
        of a report of it), or ""."""
        return self.tiers.get(tier, {}).get("purpose", "")

    def cells(self, tier: str = "smoke") -> list[Cell]:
        if tier not in TIERS:
            raise SpecError(f"unknown tier {tier!r}; tiers: {', '.join(TIERS)}")
        if self.learned and tier not in self.tiers:
            defined = ", ".join(self.tiers) or "none"
            raise SpecError(
                f"suite {self.source}: no [tiers.{tier}] budget, which its learned tasks need "
                f"(tiers defined: {defined})"
            )
        budget = dict(self.tiers.get(tier, {}))
        budget.pop("purpose", None)
        default = self.report_seeds if tier in _REPORTING_TIERS and self.report_seeds else None
        seeds = budget.pop("seeds", default or self.seeds)  # a tier may set its own seeds
        return [
            Cell(self.name, task, config, seed, tier, config.budget(budget))
            for task, configs in self.cells_by_task.items()
            for config in configs
            for seed in seeds
        ]


def slug(text: str) -> str:
    """A portable folder name: letters, digits and `.+-_` only (no colon, no separator), never
    starting or ending with a dot. Distinct names may share a slug: `parse` rejects such suites."""
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", text).strip("._")


_RESERVED = {"CON", "PRN", "AUX", "NUL", *(f"{d}{i}" for d in ("COM", "LPT") for i in range(10))}
# Names the sweep and report folders use themselves (a task or configuration folder so named
# would be read as one of them).
_OURS = {"figures", "manifest.json", "sweep.json", "report.md", "report.csv", "claims"}
_MAX_FOLDER = 120


def _folder_problem(text: str) -> str | None:
    """Why `text` cannot name a folder of its own, or None."""
    name = slug(text)
    if not name:
        return "maps to an empty folder name"
    if name.split(".")[0].upper() in _RESERVED or name.endswith("."):
        return f"maps to folder {name!r}, which Windows cannot hold"
    if name.lower() in _OURS or name.lower().endswith((".partial", ".tmp", ".lock")):
        return f"maps to folder {name!r}, a name btbench's own files use"
    if len(name) > _MAX_FOLDER:
        return f"maps to a folder name of {len(name)} characters (at most {_MAX_FOLDER})"
    return None


def _check_folders(kind: str, names: list[str], fail: Any) -> None:
    """Every name gets a folder of its own: portable, and distinct from the others' even on a
    case-insensitive file system (otherwise runs would overwrite each other)."""
    seen: dict[str, str] = {}
    for name in names:
        problem = _folder_problem(name)
        if problem:
            raise fail(f"{kind} {name!r} {problem}")
        key = slug(name).lower()
        if key in seen and seen[key] != name:
            raise fail(
                f"{kind}s {seen[key]!r} and {name!r} map to the same folder {slug(name)!r}; "
                "rename one"
            )
        seen[key] = name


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
        data = tomllib.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise SpecError(f"suite {path}: not a UTF-8 text file ({exc.reason})") from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"suite {path}: malformed TOML: {exc}") from None
    except RecursionError:
        raise SpecError(f"suite {path}: malformed TOML: nested too deeply") from None
    except OSError as exc:
        raise SpecError(f"suite {path}: cannot be read ({exc.strerror})") from None
    return parse(data, source=str(path))


def parse(data: dict[str, Any], source: str = "<suite>") -> Suite:
    """Check a whole suite document and build it; every failure is one SpecError naming the
    file, the configuration and the key (docs/DESIGN.md, "Trust": nothing runs before this)."""

    def fail(message: str) -> SpecError:
        return SpecError(f"suite {source}: {message}")

    if not isinstance(data, dict):
        raise fail("a suite must be a TOML table")
    unknown = sorted(set(data) - _SUITE_KEYS)
    if unknown:
        raise fail(f"unknown key {unknown[0]!r}; accepted: {sorted(_SUITE_KEYS)}")
    name = _typed(data, "name", str, fail)
    _check_folders("suite name", [name], fail)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise fail(f"'description' must be a string, got {description!r}")
    tasks = _strings(_typed(data, "tasks", list, fail), "tasks", fail)
    if not tasks:
        raise fail("'tasks' must name at least one task")
    for task in tasks:
        try:
            registry.task(task)
        except BtbenchError as exc:
            raise fail(str(exc)) from None
    _check_folders("task", list(dict.fromkeys(tasks)), fail)
    seeds = _seeds(data.get("seeds", [0]), "seeds", fail)
    calibration = (
        _seeds(data["calibration_seeds"], "calibration_seeds", fail)
        if ("calibration_seeds" in data)
        else ()
    )
    report = _seeds(data["report_seeds"], "report_seeds", fail) if "report_seeds" in data else ()
    if set(calibration) & set(report):
        both = sorted(set(calibration) & set(report))
        raise fail(f"seeds {both} are both calibration_seeds and report_seeds")
    tiers = data.get("tiers", {})
    if not isinstance(tiers, dict) or set(tiers) - set(TIERS):
        raise fail(f"'tiers' must be a table with keys among {list(TIERS)}, got {tiers!r}")
    for tier, budget in tiers.items():
        if not isinstance(budget, dict):
            raise fail(f"tiers.{tier} must be a table, got {budget!r}")
        if "seeds" in budget:
            _seeds(budget["seeds"], f"tiers.{tier}.seeds", fail)
        if not isinstance(budget.get("purpose", ""), str):
            raise fail(f"tiers.{tier}.purpose must be a string, got {budget['purpose']!r}")
    raw_configs = data.get("configuration")
    if not isinstance(raw_configs, list) or not raw_configs:
        raise fail("needs at least one [[configuration]] table")
    by_task: dict[str, list[Configuration]] = {task: [] for task in tasks}
    for raw in raw_configs:
        for task_name, config in _expand(raw, tasks, fail):
            if any(c.name == config.name for c in by_task[task_name]):
                raise fail(f"configuration name {config.name!r} is used twice")
            by_task[task_name].append(config)
    for configs in by_task.values():
        _check_folders("configuration", [c.name for c in configs], fail)
    _check_budgets(by_task, tiers, fail)
    for tier in _REPORTING_TIERS:
        overlap = set(tiers.get(tier, {}).get("seeds", ())) & set(calibration)
        if overlap:
            raise fail(
                f"tiers.{tier}.seeds runs calibration seeds {sorted(overlap)}: a result must "
                "not be a seed that was tuned on"
            )
    return Suite(
        name=name,
        description=description,
        source=source,
        cells_by_task=by_task,
        seeds=seeds,
        tiers=tiers,
        calibration_seeds=calibration,
        report_seeds=report,
        contrasts=_contrasts(data.get("contrasts", []), by_task, fail),
    )


def _contrasts(raw: Any, by_task: dict[str, list[Configuration]], fail: Any) -> tuple:
    """A suite's own contrasts: a list of [A, B] configuration names (A - B)."""
    names = {c.name for configs in by_task.values() for c in configs}
    if not isinstance(raw, list):
        raise fail(f"'contrasts' must be a list of [A, B] configuration names, got {raw!r}")
    out = []
    for pair in raw:
        ok = isinstance(pair, list) and len(pair) == 2 and all(isinstance(n, str) for n in pair)
        if not ok or pair[0] == pair[1]:
            raise fail(
                f"contrasts: each entry must be [A, B], two configuration names, got {pair!r}"
            )
        for name in pair:
            if name not in names:
                raise fail(f"contrasts: {name!r} is not a configuration of this suite")
        out.append((pair[0], pair[1]))
    return tuple(out)


def _strings(values: list[Any], key: str, fail: Any) -> list[str]:
    if not all(isinstance(v, str) for v in values):
        bad = next(v for v in values if not isinstance(v, str))
        raise fail(f"{key!r} must be a list of strings, got {bad!r} in it")
    if len(set(values)) < len(values):
        twice = next(v for v in values if values.count(v) > 1)
        raise fail(f"{key!r} names {twice!r} twice")
    return values


def _seeds(seeds: Any, key: str, fail: Any) -> tuple[int, ...]:
    """Seeds are unique non-negative integers below 2**32 (numpy's and SB3's range)."""
    ok = isinstance(seeds, list) and seeds
    ok = ok and all(isinstance(s, int) and not isinstance(s, bool) for s in seeds)
    if not ok or not all(0 <= s < 2**32 for s in seeds):
        raise fail(f"{key!r} must be a non-empty list of integers in [0, 2**32), got {seeds!r}")
    if len(set(seeds)) < len(seeds):
        twice = next(s for s in seeds if seeds.count(s) > 1)
        raise fail(f"{key!r} lists seed {twice} twice")
    return tuple(seeds)


def _check_budgets(
    by_task: dict[str, list[Configuration]], tiers: dict[str, Any], fail: Any
) -> None:
    """Every tier's budget, with each learned configuration's learner tables laid over it, is
    checked by the backend that will read it (keys known, values in range)."""
    learned = [
        config
        for task, configs in by_task.items()
        if registry.task(task).backend != "tabular"
        for config in configs
    ]
    if not learned:
        for tier, budget in tiers.items():
            extra = sorted(set(budget) - {"seeds", "purpose"})
            if extra:
                raise fail(
                    f"tiers.{tier}: key {extra[0]!r} is unused: every task is solved exactly "
                    "(a tier may set only 'seeds' and 'purpose')"
                )
        return
    from btbench.sb3.budget import check_budget

    for tier, raw in tiers.items():
        budget = {k: v for k, v in raw.items() if k not in ("seeds", "purpose")}
        try:
            check_budget(budget)  # the tier alone first: its tables must be tables to merge
        except BtbenchError as exc:
            raise fail(f"tiers.{tier}: {exc}") from None
        for config in learned:
            try:
                check_budget(config.budget(budget))
            except BtbenchError as exc:
                label = f", configuration {config.name!r}" if config.learner else ""
                raise fail(f"tiers.{tier}{label}: {exc}") from None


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
    if not isinstance(name, str) or not name.strip():
        raise fail(f"configuration 'name' must be a non-empty string, got {name!r}")

    def bad(key: str, message: str) -> SpecError:
        return fail(f"configuration {name!r}: {key!r} {message}")

    try:
        method = registry.method_class(method_name)
    except BtbenchError as exc:
        raise fail(f"configuration {name!r}: {exc}") from None
    params = raw.get("params", {})
    sweep = raw.get("sweep", {})
    for key, value in (("params", params), ("sweep", sweep)):
        if not isinstance(value, dict):
            raise bad(key, f"must be a table, got {value!r}")
    for key, values in sweep.items():
        if not isinstance(values, list) or not values:
            raise bad("sweep", f"entry {key!r} must be a non-empty list, got {values!r}")
        if key in params:
            raise bad("sweep", f"entry {key!r} is also fixed in 'params'")
    given = raw.get("given", [])
    if not isinstance(given, list):
        raise bad("given", f"must be a list of given controller names, got {given!r}")
    given = tuple(_strings(given, "given", fail))
    config_tasks = raw.get("tasks", tasks)
    if not isinstance(config_tasks, list) or not config_tasks:
        raise bad("tasks", f"must be a non-empty list of the suite's tasks, got {config_tasks!r}")
    _strings(config_tasks, "tasks", fail)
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
