"""Plugin lookup through entry points: built-ins and third-party plugins take the same path."""

from __future__ import annotations

from functools import cache
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from btbench.errors import BtbenchError, PluginError
from btbench.method import Method

METHODS_GROUP = "btbench.methods"
TASKS_GROUP = "btbench.tasks"
FAMILIES_GROUP = "btbench.task_families"  # name -> factory(variant); tasks "family:variant"


@cache
def _group(group: str) -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=group)}


def method_names() -> list[str]:
    return sorted(_group(METHODS_GROUP))


def task_names() -> list[str]:
    """Registered single tasks (a family's tasks are named `family:variant`, see `task`)."""
    return sorted(_group(TASKS_GROUP))


def family_names() -> list[str]:
    return sorted(_group(FAMILIES_GROUP))


def family(name: str) -> Any:
    """A task family's factory: `factory(variant)` gives a task, `factory.variants` lists them."""
    return _load(FAMILIES_GROUP, "task family", name)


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
    """The task registered as `name`, or variant `v` of family `f` for `f:v` (factories are
    called once per process)."""
    family_name, sep, variant = name.partition(":")
    if sep and name not in _group(TASKS_GROUP):
        if family_name not in _group(FAMILIES_GROUP):
            known = ", ".join(family_names()) or "none"
            raise PluginError(f"unknown task family {family_name!r} in {name!r}; known: {known}")
        factory = family(family_name)
        try:
            return factory(variant)
        except BtbenchError:
            raise
        except Exception as exc:  # a family's own error on a bad variant: one line
            raise PluginError(f"task {name!r}: {type(exc).__name__}: {exc}") from exc
    if name not in _group(TASKS_GROUP):
        families = [f"{f}:<variant>" for f in family_names()]
        known = ", ".join(task_names() + families)
        raise PluginError(f"unknown task {name!r}; known tasks: {known}")
    return _load(TASKS_GROUP, "task", name)()
