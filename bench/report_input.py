"""What a report reads from results folders, and what it refuses.

Results folders come from other people. `collect` finds every run folder under the roots (each
folder once, however the roots nest), checks its manifest and reads every table the report will
use; a run that cannot be read, failed, is unfinished, copies another run, or that the sweep
expects but is absent becomes a `Skipped` entry with the reason, never an exception. Runs that
share a configuration name but not an identity (fingerprint without the seed) get distinct row
labels, so that no row pools them. Only JSON and parquet are read: nothing is imported or
unpickled from a folder, and links inside it are not followed.
"""

from __future__ import annotations

import json
import os
import stat
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import pandas as pd

from btbench import registry
from btbench.method import non_default
from btbench.storage import COMPLETE, FAILED, MANIFEST, manifest_fingerprint

SWEEP = "sweep.json"
_OURS = {"figures", ".claims"}  # folders a sweep or report makes itself: no runs inside
MAX_JSON_BYTES = 16 * 2**20
# The manifest's config keys a report needs, with their types.
_CONFIG_TYPES = {"task": str, "configuration": str, "method": str, "seed": int, "tier": str}
# Column kinds of the tables a report reads (`Needs`): what a column must hold, and the test.
_KINDS = {
    "number": ("numbers", pd.api.types.is_numeric_dtype),
    "bool": ("booleans", pd.api.types.is_bool_dtype),
    "arrays": ("numeric arrays of one length", lambda column: _one_length(column)),
    "any": ("anything", lambda column: True),
}
# backend kind ("tabular" or "learned") -> table name -> column -> kind
Needs = dict[str, dict[str, dict[str, str]]]
# Tables that stand in for each other: a run needs one of the two. A committed reference keeps
# the per-layout value-function distances (`vf_distance`), not the raw probe values.
ALTERNATIVES = {"probes": "vf_distance", "vf_distance": "probes"}


@dataclass(frozen=True)
class Skipped:
    """A run folder left out of the report: its path shown relative to its root, and why."""

    path: str
    reason: str


@dataclass
class Collected:
    rows: list[dict[str, Any]] = field(default_factory=list)  # one per reported run
    tables: dict[str, dict[str, pd.DataFrame]] = field(default_factory=dict)  # by `_run_dir`
    skipped: list[Skipped] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # about the folders, not one run
    sweeps: list[dict[str, Any]] = field(default_factory=list)  # per root, {} if none
    renamed: dict[str, list[tuple[str, list[str]]]] = field(default_factory=dict)  # by task


class _Unreadable(Exception):
    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def collect(roots: list[Path], needs: Needs) -> Collected:
    """Every run folder under `roots`, in a stable order: the reported runs' rows (metrics,
    configuration keys, fingerprints) with their tables, and the skipped ones with reasons."""
    out = Collected()
    seen: set[str] = set()
    partials: set[str] = set()
    fingerprints: dict[str, str | None] = {}  # real path -> fingerprint of the run there
    first: dict[str, str] = {}  # fingerprint -> shown path of its first run folder
    for root in roots:
        sweep, problem = read_sweep(root)
        out.sweeps.append(sweep)
        note = f"{_shown(roots, root, root / SWEEP)} unreadable: {problem}; ignored"
        if problem and note not in out.notes:  # a root given twice is noted once
            out.notes.append(note)
        for folder, partial in _folders(root):
            real = os.path.realpath(folder)
            if real in seen:
                continue
            seen.add(real)
            shown = _shown(roots, root, folder)
            if isinstance(partial, str):
                out.skipped.append(Skipped(shown, partial))
                continue
            if partial:
                partials.add(real)
                out.skipped.append(Skipped(shown, "unfinished (.partial)"))
                continue
            try:
                row, tables = _read_run(folder, needs)
            except _Unreadable as exc:
                fingerprints[real] = None
                out.skipped.append(Skipped(shown, exc.reason))
                continue
            fingerprints[real] = row["fingerprint"]
            # What a row pools on (configuration identity and seed), not the stored field,
            # which a copy may carry edited.
            same = f"{row['configuration_fingerprint']} seed {row['seed']}"
            if same in first:
                out.skipped.append(Skipped(shown, f"duplicate of {first[same]}"))
                continue
            first[same] = shown
            row["_run_dir"] = os.path.abspath(folder)
            row["_shown"] = shown
            out.rows.append(row)
            out.tables[row["_run_dir"]] = tables
    listed: set[str] = set()
    for root, sweep in zip(roots, out.sweeps, strict=True):
        for cell in sweep.get("cells", []):
            path = root / cell["path"]
            reason = _missing(path, cell["fingerprint"], fingerprints, partials)
            if reason and os.path.realpath(path) not in listed:
                listed.add(os.path.realpath(path))  # a root given twice lists its cells once
                out.skipped.append(Skipped(_shown(roots, root, path), reason))
    out.renamed = _label(out.rows)
    return out


def _shown(roots: list[Path], root: Path, path: Path) -> str:
    """`path` relative to the root it was found under (prefixed by that root when a report
    joins several)."""
    rel = os.path.relpath(path, root)
    if rel == ".":
        return str(root)
    return rel if len(roots) == 1 else str(Path(root) / rel)


def _folders(root: Path):
    """Run folders at or below `root` (holding a manifest, or named `*.partial`), sorted; links
    to folders are not followed and run folders are not searched further. A folder that cannot
    be listed, or a link to a folder, is yielded with the reason as a string."""
    errors: list[OSError] = []
    for here, dirs, files in os.walk(root, onerror=errors.append):
        while errors:
            error = errors.pop()
            yield Path(error.filename or here), f"cannot be read: {error.strerror or error}"
        dirs.sort()
        for name in [d for d in dirs if os.path.islink(os.path.join(here, d))]:
            if name not in _OURS:
                yield Path(here) / name, "a symbolic link to a folder (not followed)"
        if Path(here).name.endswith(".partial"):
            dirs.clear()
            yield Path(here), True
        elif MANIFEST in files or MANIFEST in dirs:
            dirs.clear()
            yield Path(here), False


def _missing(path: Path, expected: str, found: dict[str, str | None], partials: set) -> str:
    """Why a cell the sweep expects is not reported, unless its folder is listed already."""
    real = os.path.realpath(path)
    if real in found:
        there = found[real]
        if there is None or there == expected:
            return ""
        return f"missing: expected by sweep.json (the folder holds run {there}, not {expected})"
    if os.path.realpath(f"{path}.partial") in partials:
        return ""
    return "missing: expected by sweep.json"


def _regular(path: Path) -> None:
    """Refuse anything but a regular file: a link is not followed, a FIFO would block."""
    try:
        info = os.lstat(path)
    except OSError as exc:
        raise _Unreadable(exc.strerror or str(exc)) from exc
    if stat.S_ISLNK(info.st_mode):
        raise _Unreadable("a symbolic link (not followed)")
    if not stat.S_ISREG(info.st_mode):
        raise _Unreadable("not a regular file")


def _read_json(path: Path) -> Any:
    _regular(path)
    if path.stat().st_size > MAX_JSON_BYTES:
        raise _Unreadable(f"larger than {MAX_JSON_BYTES // 2**20} MiB")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise _Unreadable(_short(exc)) from exc


def read_sweep(root: Path) -> tuple[dict[str, Any], str | None]:
    """A sweep folder's `sweep.json` (suite, tier, configuration order, expected cells), or {}
    and why not when it is there but unreadable or of unexpected shape ({} and None if absent)."""
    path = Path(root) / SWEEP
    if not os.path.lexists(path):
        return {}, None
    try:
        data = _read_json(path)
    except _Unreadable as exc:
        return {}, exc.reason
    if not isinstance(data, dict):
        return {}, "not a JSON object"
    for key in ("suite", "tier", "source", "purpose"):
        if key in data and not isinstance(data[key], str):
            return {}, f"{key} is not a string"
    order = data.get("configurations", [])
    if not (isinstance(order, list) and all(isinstance(name, str) for name in order)):
        return {}, "configurations is not a list of names"
    pairs = data.get("contrasts", [])
    if not (isinstance(pairs, list) and all(_is_pair(p) for p in pairs)):
        return {}, "contrasts is not a list of [A, B] configuration names"
    seeds = data.get("calibration_seeds", [])
    if not (isinstance(seeds, list) and all(type(s) is int for s in seeds)):
        return {}, "calibration_seeds is not a list of integers"
    cells = data.get("cells", [])
    if not (isinstance(cells, list) and all(_is_cell(c) for c in cells)):
        return {}, "cells is not a list of {path, fingerprint} with relative paths"
    return data, None


def _is_pair(pair: Any) -> bool:
    return isinstance(pair, list) and len(pair) == 2 and all(isinstance(n, str) for n in pair)


def _is_cell(cell: Any) -> bool:
    if not (isinstance(cell, dict) and isinstance(cell.get("fingerprint"), str)):
        return False
    path = cell.get("path")
    if not isinstance(path, str) or not path:
        return False
    return not PurePosixPath(path).is_absolute() and ".." not in PurePosixPath(path).parts


def _read_run(folder: Path, needs: Needs) -> tuple[dict[str, Any], dict[str, pd.DataFrame]]:
    """A finished run's report row and the tables the report reads, or `_Unreadable`."""
    try:
        manifest = _read_json(folder / MANIFEST)
    except _Unreadable as exc:
        raise _Unreadable(f"corrupt {MANIFEST}: {exc.reason}") from exc
    if not isinstance(manifest, dict):
        raise _Unreadable(f"{MANIFEST} is not a JSON object")
    status = manifest.get("status")
    if status == FAILED:
        raise _Unreadable(f"failed: {_short(manifest.get('error') or 'no error recorded')}")
    if status != COMPLETE:
        raise _Unreadable(f"unfinished (status {_short(status)!r})")
    config = _config(manifest)
    try:
        identity = manifest_fingerprint(manifest), manifest_fingerprint(manifest, seed=False)
    except (AttributeError, TypeError, ValueError, RecursionError) as exc:
        raise _Unreadable(f"{MANIFEST}: no fingerprint ({_short(exc)})") from exc
    try:
        task = registry.task(config["task"])
    except Exception as exc:  # a family factory may raise anything for a variant it lacks
        raise _Unreadable(f"task {config['task']!r} not available: {_short(exc)}") from exc
    kind = "tabular" if getattr(task, "backend", None) == "tabular" else "learned"
    tables = {}
    for name, columns in needs[kind].items():
        other = ALTERNATIVES.get(name)
        if other in needs[kind] and not os.path.lexists(folder / f"{name}.parquet"):
            continue  # its alternative must then be there (checked below)
        tables[name] = _read_table(folder, name, columns)
    for name, other in ALTERNATIVES.items():
        if name in needs[kind] and other in needs[kind] and not {name, other} & set(tables):
            raise _Unreadable(f"missing {name}.parquet (or {other}.parquet)")
    if tables["metrics"].empty:
        raise _Unreadable("metrics.parquet has no rows")
    metrics = {str(k): v for k, v in tables["metrics"].iloc[0].items() if _is_number(v)}
    timings = manifest.get("timings")
    seconds = timings.get("seconds") if isinstance(timings, dict) else None
    keys = {
        "task": config["task"],
        "configuration": config["configuration"],  # the row label, see `_label`
        "method": config["method"],
        "seed": config["seed"],
        "tier": config["tier"],
    }
    more = {
        "given": ",".join(config.get("given") or []),
        "algorithm": config.get("algorithm") or "ppo",  # older manifests have none: PPO
        "params": json.dumps(config.get("params") or {}, sort_keys=True),
        "seconds": seconds if isinstance(seconds, int | float) else None,
        "fingerprint": identity[0],
        "configuration_fingerprint": identity[1],
        "_name": config["configuration"],
        "_display": _display_name(config),
        "_kind": kind,
    }
    measured = {k: v for k, v in metrics.items() if k not in keys and k not in more}
    return keys | measured | more, tables


def _display_name(config: dict[str, Any]) -> str:
    """The configuration's name with every parameter that differs from its method's default
    and that the name does not show already (`NAME [refine_next=True]`), so rows that ran
    different settings never share a label."""
    name, params = config["configuration"], config.get("params") or {}
    try:
        extra = non_default(registry.method_class(config["method"]), params)
    except Exception:  # noqa: BLE001  a method not installed here: show every parameter
        extra = dict(params)
    shown = [f"{k}={v}" for k, v in sorted(extra.items()) if f"{k}=" not in name]
    return f"{name} [{', '.join(shown)}]" if shown else name


def _config(manifest: dict[str, Any]) -> dict[str, Any]:
    config = manifest.get("config")
    if config is None:
        raise _Unreadable(f"{MANIFEST} lacks config")
    if not isinstance(config, dict):
        raise _Unreadable(f"{MANIFEST}: config is not an object")
    for key, kind in _CONFIG_TYPES.items():
        if key not in config:
            raise _Unreadable(f"{MANIFEST} lacks config.{key}")
        if not isinstance(config[key], kind) or isinstance(config[key], bool):
            what = "an integer" if kind is int else "a string"
            raise _Unreadable(f"{MANIFEST}: config.{key} is not {what}")
    given = config.get("given") or []
    if not (isinstance(given, list) and all(isinstance(g, str) for g in given)):
        raise _Unreadable(f"{MANIFEST}: config.given is not a list of names")
    if not isinstance(config.get("params") or {}, dict):
        raise _Unreadable(f"{MANIFEST}: config.params is not an object")
    if not isinstance(config.get("algorithm") or "", str):
        raise _Unreadable(f"{MANIFEST}: config.algorithm is not a string")
    return config


def read_optional(folder: Path, name: str, columns: dict[str, str]) -> pd.DataFrame | None:
    """A table that a run may lack (`name`.parquet in a run folder `collect` accepted), checked
    as a needed one; None if it is absent or unreadable."""
    try:
        return _read_table(Path(folder), name, columns)
    except _Unreadable:
        return None


def _read_table(folder: Path, name: str, columns: dict[str, str]) -> pd.DataFrame:
    path = folder / f"{name}.parquet"
    if not os.path.lexists(path):
        raise _Unreadable(f"missing {name}.parquet")
    try:
        _regular(path)
        frame = pd.read_parquet(path)
    except _Unreadable as exc:
        raise _Unreadable(f"corrupt {name}.parquet: {exc.reason}") from exc
    except Exception as exc:  # pyarrow raises many kinds for a damaged file
        raise _Unreadable(f"corrupt {name}.parquet: {_short(exc)}") from exc
    for column, kind in columns.items():
        if column not in frame.columns:
            raise _Unreadable(f"{name}.parquet lacks column {column!r}")
        what, holds = _KINDS[kind]
        if not holds(frame[column]):
            raise _Unreadable(f"{name}.parquet: column {column!r} does not hold {what}")
    return frame


def _one_length(column: pd.Series) -> bool:
    """Whether every cell is a flat numeric array, all of one length (probe values)."""
    try:
        shapes = {np.asarray(cell, dtype=float).shape for cell in column}
    except (TypeError, ValueError):
        return False
    return len(shapes) <= 1 and all(len(shape) == 1 for shape in shapes)


def _short(value: object, limit: int = 300) -> str:
    text = " ".join(str(value).split()) or type(value).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _label(rows: list[dict[str, Any]]) -> dict[str, list[tuple[str, list[str]]]]:
    """Give runs that share a task and configuration name but not an identity distinct labels
    (`NAME [tier T]` when the tiers tell them apart, else `NAME [#<fingerprint>]`) in their
    "configuration" field; returns, per task, each such name with its labels."""
    tiers: dict[tuple[str, str], dict[str, str]] = defaultdict(dict)  # (task, name) -> group
    for row in rows:
        tiers[row["task"], row["_display"]][row["configuration_fingerprint"]] = row["tier"]
    labels: dict[tuple[str, str, str], str] = {}
    for (task, name), groups in tiers.items():
        by_tier = len(set(groups.values())) == len(groups)
        for group, tier in groups.items():
            if len(groups) == 1:
                labels[task, name, group] = name
            elif by_tier:
                labels[task, name, group] = f"{name} [tier {tier}]"
            else:
                labels[task, name, group] = f"{name} [#{group[:6]}]"
    # A made label may equal another configuration's name: then the whole fingerprint.
    used: dict[tuple[str, str], int] = defaultdict(int)
    for (task, _, _), label in labels.items():
        used[task, label] += 1
    for (task, name, group), label in labels.items():
        if label != name and used[task, label] > 1:
            labels[task, name, group] = f"{name} [#{group}]"
    renamed: dict[str, list[tuple[str, list[str]]]] = defaultdict(list)
    for (task, name), groups in tiers.items():
        if len(groups) > 1:
            renamed[task].append((name, sorted(labels[task, name, g] for g in groups)))
    for row in rows:
        key = row["task"], row["_display"], row["configuration_fingerprint"]
        row["configuration"] = labels[key]
    return dict(renamed)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float | np.number | np.bool_)
