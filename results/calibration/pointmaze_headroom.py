"""How much a pointmaze layout's door choice is worth, from its geometry alone (no learning).

For each start cell of room 1 (its centre), the shortest path to the target through each door
of room 1 (room 1 and that door only, then the free maze), on a grid of SUBCELLS x SUBCELLS
sub-cells per 1 m cell with 16-neighbour moves (so paths are near-Euclidean). `nearest`: through
the door nearest to the start (the door a policy greedy for room 1's own progress takes);
`best`: through the better door. On `fig1-mix` the target is drawn on entering room 2, so a
door's worth is its expected path (A with MIX_A). The excess of nearest over best is the most a
look-ahead across the boundary (vf-chained, cooperative-critic) can save in path length.

    python results/calibration/pointmaze_headroom.py
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from btbench.tasks.pointmaze.env import LAYOUTS

SUBCELLS = 8
MIX_A = 0.3  # fig1-mix draws target A with this probability
MOVES = [
    (a, b)
    for a in range(-2, 3)
    for b in range(-2, 3)
    if (a, b) != (0, 0) and math.gcd(abs(a), abs(b)) == 1
]


def distances(sources: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """Metres from the nearest source sub-cell to every sub-cell, moving inside `allowed`."""
    out = np.full(allowed.shape, np.inf)
    queue = [(0.0, int(i), int(j)) for i, j in np.argwhere(sources)]
    for _, i, j in queue:
        out[i, j] = 0.0
    heapq.heapify(queue)
    height, width = allowed.shape
    while queue:
        metres, i, j = heapq.heappop(queue)
        if metres > out[i, j]:
            continue
        for a, b in MOVES:
            ii, jj = i + a, j + b
            mid = (i + int(np.sign(a)), j + int(np.sign(b)))  # a knight's move's first sub-cell
            if not (0 <= ii < height and 0 <= jj < width) or not (allowed[ii, jj] and allowed[mid]):
                continue
            step = metres + math.hypot(a, b) / SUBCELLS
            if step < out[ii, jj]:
                out[ii, jj] = step
                heapq.heappush(queue, (step, ii, jj))
    return out


def centre(i: int, j: int) -> tuple[int, int]:
    """The sub-cell at the centre of cell (i, j)."""
    return i * SUBCELLS + SUBCELLS // 2, j * SUBCELLS + SUBCELLS // 2


def centres(cells: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    mask = np.zeros(shape, bool)
    for i, j in np.atleast_2d(cells):
        mask[centre(i, j)] = True
    return mask


def door_cells(room: np.ndarray) -> list[tuple[int, int]]:
    """The doors out of room 1: cells of room 2 next to a cell of room 1."""
    return [
        (int(i), int(j))
        for i, j in np.argwhere(room == 2)
        if 1 in (room[i, j - 1], room[i, j + 1], room[i - 1, j], room[i + 1, j])
    ]


def per_start(name: str) -> dict[tuple[int, int], tuple[float, float]]:
    """Start cell of room 1 -> (nearest-door path, best path), metres."""
    maze = LAYOUTS[name].maze
    room = maze.room
    fine = np.ones((SUBCELLS, SUBCELLS), bool)
    free = np.kron(room > 0, fine)
    targets = {t: maze.cells(t) for t in LAYOUTS[name].targets()}
    weights = {"A": MIX_A, "B": 1 - MIX_A} if len(targets) == 2 else {t: 1.0 for t in targets}
    to_target = {t: distances(centres(c, free.shape), free) for t, c in targets.items()}
    doors = door_cells(room)
    legs, rests = [], []
    for i, j in doors:
        allowed = np.kron(room == 1, fine)
        allowed[i * SUBCELLS : (i + 1) * SUBCELLS, j * SUBCELLS : (j + 1) * SUBCELLS] = True
        legs.append(distances(centres((i, j), free.shape), allowed))
        rests.append(sum(w * to_target[t][centre(i, j)] for t, w in weights.items()))
    out = {}
    for i, j in maze.cells("1"):
        start = centre(i, j)
        to_door = np.array([leg[start] for leg in legs])
        total = to_door + np.array(rests)
        out[(int(i), int(j))] = (float(total[np.argmin(to_door)]), float(total.min()))
    return out


def headroom(name: str) -> dict[str, float]:
    doors = LAYOUTS[name].maze.exits[1]
    paths = np.array(list(per_start(name).values()))
    nearest, best = paths[:, 0], paths[:, 1]
    excess = nearest - best
    return {
        "doors": len(doors),
        "starts": len(best),
        "best m": best.mean(),
        "nearest m": nearest.mean(),
        "excess m": excess.mean(),
        "excess %": 100 * excess.mean() / best.mean(),
        "starts worse": int((excess > 1e-9).sum()),
        "max excess m": excess.max(),
    }


def main() -> None:
    print("layout    doors starts  best m  nearest m  excess m  excess %  starts worse  max m")
    for name in LAYOUTS:
        h = headroom(name)
        print(
            f"{name:<9} {h['doors']:>5} {h['starts']:>6} {h['best m']:>7.2f}"
            f" {h['nearest m']:>10.2f} {h['excess m']:>9.2f} {h['excess %']:>9.1f}"
            f" {h['starts worse']:>13} {h['max excess m']:>6.2f}"
        )


if __name__ == "__main__":
    main()
