"""Value-function heatmaps of grid runs, like the paper's Figure 1 (b-d) and Figure 2 (a-b).

Everything is drawn from a run's `values.parquet` (row, col, layer, region, value columns), so a
report needs only stored results. Names from those results are drawn as plain text (`escape.mpl`).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from btbench import safe_write  # noqa: E402
from btbench.escape import mpl  # noqa: E402

GRID_COLUMNS = {"row", "col", "layer"}
# The columns of `values.parquet` every figure reads, with their kinds (see `report_input`).
VALUE_COLUMNS = {"region": "any", "v_config": "number", "v_star": "number"}
# A damaged table must not ask for a giant picture: at most this many cells a side, and layers.
MAX_CANVAS, MAX_LAYERS = 256, 16


def is_grid(values: pd.DataFrame) -> bool:
    """Whether `values` holds grid states: integer row, col and layer, within those bounds."""
    if not set(values.columns) >= GRID_COLUMNS or values.empty:
        return False
    cells = values[sorted(GRID_COLUMNS)]
    if not all(pd.api.types.is_integer_dtype(cells[c]) for c in cells):
        return False
    bounds = {"row": MAX_CANVAS, "col": MAX_CANVAS, "layer": MAX_LAYERS}
    return all(cells[c].min() >= 0 and cells[c].max() < top for c, top in bounds.items())


def _canvas(values: pd.DataFrame) -> tuple[int, int]:
    return int(values["row"].max()) + 2, int(values["col"].max()) + 2


def draw(
    ax: plt.Axes,
    values: pd.DataFrame,
    column: str = "v_config",
    regions: list[str] | None = None,
    layer: int | None = None,
    title: str = "",
) -> None:
    """One panel: `column` of the states of `regions` (all if None) in `layer`, numbers written."""
    shape = _canvas(values)
    open_cells = np.zeros(shape, dtype=bool)
    open_cells[values["row"], values["col"]] = True
    shown = values
    if layer is not None:
        shown = shown[shown["layer"] == layer]
    if regions is not None:
        shown = shown[shown["region"].isin(regions)]
    grid = np.full(shape, np.nan)
    grid[shown["row"], shown["col"]] = shown[column]
    finite = np.where(np.isfinite(grid), grid, np.nan)
    background = np.where(open_cells, 0.85, 0.0)
    ax.imshow(background, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    ax.imshow(np.ma.masked_invalid(finite), cmap="viridis", interpolation="nearest")
    for (r, c), v in zip(shown[["row", "col"]].itertuples(index=False), shown[column], strict=True):
        text = "-inf" if np.isneginf(v) else f"{v:.0f}" if float(v).is_integer() else f"{v:.1f}"
        ax.text(c, r, text, ha="center", va="center", fontsize=5, color="white")
    _finish(ax, values, title)


def _finish(ax: plt.Axes, values: pd.DataFrame, title: str) -> None:
    """Targets marked in red, a title, no ticks."""
    if "mark" in values:
        marks = values[values["mark"] != ""].drop_duplicates(["row", "col"])
        for r, c, m in marks[["row", "col", "mark"]].itertuples(index=False):
            ax.text(c, r, mpl(m), ha="center", va="center", fontsize=9, weight="bold", color="red")
    ax.set_title(mpl(title), fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])


def task_heatmaps(runs: dict[str, pd.DataFrame], title: str, path: Path) -> Path:
    """V* and each configuration's V_config side by side, one row of panels per layer."""
    first = next(iter(runs.values()))
    layers = sorted(first["layer"].unique())
    columns = [("V*", first, "v_star")] + [(name, v, "v_config") for name, v in runs.items()]
    fig, axes = plt.subplots(
        len(layers), len(columns), figsize=(2.6 * len(columns), 2.9 * len(layers)), squeeze=False
    )
    for i, layer in enumerate(layers):
        for j, (name, values, column) in enumerate(columns):
            label = name if len(layers) == 1 else f"{name}, layer {layer}"
            draw(axes[i, j], values, column, layer=layer, title=label)
    fig.suptitle(mpl(title), fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def region_map(ax: plt.Axes, values: pd.DataFrame, title: str) -> None:
    """The map: each open cell coloured by its region, targets marked (Figure 1 (a))."""
    names = sorted(values["region"].unique())
    coded = values.assign(code=values["region"].map({n: i for i, n in enumerate(names)}))
    coded = coded.sort_values("layer").drop_duplicates(["row", "col"])
    shape = _canvas(values)
    grid = np.full(shape, np.nan)
    grid[coded["row"], coded["col"]] = coded["code"]
    ax.imshow(np.zeros(shape), cmap="gray", vmin=0, vmax=1)
    ax.imshow(np.ma.masked_invalid(grid), cmap="Pastel1", interpolation="nearest")
    _finish(ax, values, title)


def figure1(local_a: pd.DataFrame, local_b: pd.DataFrame, path: Path) -> Path:
    """Figure 1: (a) map, (b) Go to room 2 (local), (c) Go to A, (d) Go to B."""
    fig, axes = plt.subplots(1, 4, figsize=(12, 3.6))
    region_map(axes[0], local_a, "(a) map")
    draw(axes[1], local_a, regions=["go to room 2"], title="(b) go to room 2 (local)")
    draw(axes[2], local_a, regions=["go to A"], title="(c) go to A")
    draw(axes[3], local_b, regions=["go to B"], title="(d) go to B")
    fig.tight_layout()
    return _save(fig, path)


def figure2(chained_a: pd.DataFrame, chained_b: pd.DataFrame, path: Path) -> Path:
    """Figure 2: go to room 2 with the boundary values of go to A (a) and of go to B (b)."""
    fig, axes = plt.subplots(1, 2, figsize=(6.5, 3.6))
    draw(axes[0], chained_a, regions=["go to room 2", "go to A"], title="(a) boundary from A")
    draw(axes[1], chained_b, regions=["go to room 2", "go to B"], title="(b) boundary from B")
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: plt.Figure, path: Path) -> Path:
    return safe_write.save_figure(fig, path, dpi=150)
