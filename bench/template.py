"""`btbench new-method NAME`: a working method plugin package to start from.

It writes a package whose method is vf-chained less a documented, validated toll per hand-over
(docs/methods.md, "A worked example"), its `pyproject.toml` registering the entry point, and a
test that runs the conformance checks (`btbench check-method`)."""

from __future__ import annotations

import re
from pathlib import Path

from btbench import safe_write
from btbench.errors import SpecError

NAME = re.compile(r"[a-z][a-z0-9]*(-[a-z0-9]+)*")

MODULE = '''"""`{name}`: vf-chained less a toll per hand-over (a template: change the rule)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from btbench.errors import ParameterError
from btbench.method import Method, NextValue, param


@dataclass(frozen=True)
class {cls}Params:
    toll: float = param(0.1, "subtracted from the next region's value at every hand-over")

    def __post_init__(self) -> None:
        if not np.isfinite(self.toll) or self.toll < 0:
            raise ParameterError(f"{name}: toll must be finite and >= 0, got {{self.toll}}")


class {cls}(Method):
    """vf-chained, less a toll per hand-over."""

    name = "{name}"
    Params = {cls}Params
    trains_backwards = True  # the rule reads the next regions' values: train them first

    def boundary_value(self, completion_reward: float, next_value: NextValue) -> np.ndarray:
        return next_value() - self.params.toll
'''

PYPROJECT = """[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"

[project]
name = "btbench-{name}"
version = "0.1.0"
description = "The {name} method for btbench"
requires-python = ">=3.11"
dependencies = ["btbench"]

[project.entry-points."btbench.methods"]
{name} = "{module}:{cls}"

[tool.setuptools]
py-modules = ["{module}"]
"""

TEST = '''"""The conformance checks of `{name}` (btbench check-method): run with pytest."""

from btbench.check import check_method


def test_{module}_conforms(tmp_path):
    assert [c.line() for c in check_method("{name}", tmp_path) if not c.passed] == []
'''

README = """# btbench-{name}

A method plugin for btbench (docs/methods.md of btbench says what each member means).

```bash
pip install -e .                 # registers the entry point
btbench check-method {name}      # the conformance checks, a line each
python -m pytest                 # the same, as a test
```
"""


def write(name: str, out: Path) -> list[Path]:
    """The package of method `name` under `out` (which must be absent or empty)."""
    if not NAME.fullmatch(name):
        raise SpecError(
            f"method name {name!r}: lower-case letters and digits in words joined by '-' "
            "(e.g. toll-chained)"
        )
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise SpecError(f"--out {str(out)!r} exists and is not an empty folder")
    module = name.replace("-", "_")
    cls = "".join(part.capitalize() for part in name.split("-"))
    fields = {"name": name, "module": module, "cls": cls}
    out.mkdir(parents=True, exist_ok=True)
    files = {
        f"{module}.py": MODULE,
        "pyproject.toml": PYPROJECT,
        f"test_{module}.py": TEST,
        "README.md": README,
    }
    return [safe_write.write_text(out / f, text.format(**fields)) for f, text in files.items()]
