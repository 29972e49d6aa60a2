"""Plugin lookup through entry points: built-ins and third-party plugins take the same path."""

from __future__ import annotations

from functools import cache
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from btbench.errors import PluginError
from btbench.method import Method

METHODS_GROUP = "btbench.methods"
TASKS_GROUP = "btbench.tasks"


@cache
def _group(group: str) -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=group)}


def method_names() -> list[str]:
    return sorted(_group(METHODS_GROUP))


def task_names() -> list[str]:
    return sorted(_group(TASKS_GROUP))


def _load(group: str, kind: str, name: str) -> Any:
    found = _group(group)
    if name not in found:
        raise PluginError(f"unknown {kind} {name!r}; known {kind}s: {', '.join(sorted(found))}")
    try:
        return found[name].load()
    except Exception as exc:  # a broken plugin must not look like an unknown one
        raise PluginError(f"{kind} plugin {name!r} failed to load: {exc}") from exc


def method_class(name: str) -> type[Method]:
    cls = _load(METHODS_GROUP, "method", name)
    if not (isinstance(cls, type) and issubclass(cls, Method)):
        raise PluginError(f"method plugin {name!r} is not a btbench.method.Method subclass")
    return cls


@cache
def task(name: str) -> Any:
    """The task registered as `name` (factories are called once per process)."""
    return _load(TASKS_GROUP, "task", name)()
