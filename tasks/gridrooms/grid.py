"""Grid worlds of rooms and doors, built from ASCII maps into exact finite MDPs.

Map characters: '#' wall, a digit the room of an open cell (a door cell carries the number of the
room it opens into, so stepping into a door is entering that room), a letter a marked open cell
(a target) that belongs to the highest-numbered room next to it. Four moves; bumping into a wall
stays put; every step costs one time unit (reward -1, gamma = 1), so values are minus the number
of steps to the goal, as in the paper's Figures 1-2.

A map may split into layers at a room: states in rooms from `split_room` on carry which target
the episode has, drawn on first entering that room with the given probabilities and kept from
then on (also after stepping back). This is how the paper's 30% A / 70% B successor becomes part
of an exact MDP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from btbench.errors import SpecError
from btbench.tabular.mdp import FiniteMDP
from btbench.task import GridView

MOVES = np.array([(-1, 0), (1, 0), (0, -1), (0, 1)])  # up, down, left, right
STEP_REWARD = -1.0
# Features the BT predicates read: one row per state.
ROW, COL, ROOM, LAYER, AT_GOAL = range(5)


@dataclass(frozen=True)
class Layer:
    name: str
    goal: str  # the mark that ends episodes of this layer
    probability: float = 1.0


@dataclass(frozen=True)
class RoomMap:
    walls: np.ndarray  # (H, W) bool
    room: np.ndarray  # (H, W) int, 0 on walls
    marks: dict[str, tuple[int, int]]

    @classmethod
    def parse(cls, text: str) -> RoomMap:
        lines = [line for line in text.strip("\n").splitlines() if line.strip()]
        width = max(len(line) for line in lines)
        grid = np.array([list(line.ljust(width, "#")) for line in lines])
        walls = grid == "#"
        room = np.zeros(grid.shape, dtype=int)
        digits = np.char.isdigit(grid)
        room[digits] = grid[digits].astype(int)
        marks: dict[str, tuple[int, int]] = {}
        for r, c in zip(*np.nonzero(np.char.isalpha(grid)), strict=True):
            neighbours = [room[r + dr, c + dc] for dr, dc in MOVES]
            if max(neighbours) == 0:
                raise SpecError(f"mark {grid[r, c]!r} at {(r, c)} touches no room")
            room[r, c] = max(neighbours)
            marks[str(grid[r, c])] = (int(r), int(c))
        if (~walls & (room == 0)).any():
            raise SpecError("every open map cell must be a room digit or a mark")
        return cls(walls=walls, room=room, marks=marks)


@dataclass(frozen=True)
class Grid:
    """A grid task's MDP with the per-state features and drawing information."""

    mdp: FiniteMDP
    features: np.ndarray  # (S, 5): row, col, room, layer, at goal
    view: GridView
    index: dict[tuple[int, int, int], int]  # (row, col, layer) -> state

    def states_in_room(self, room: int) -> np.ndarray:
        return np.flatnonzero(self.features[:, ROOM] == room)

    def uniform_start(self, room: int) -> np.ndarray:
        start = np.zeros(self.mdp.n_states)
        states = self.states_in_room(room)
        states = states[self.features[states, LAYER] == 0]
        start[states] = 1.0 / len(states)
        return start


def build_grid(text: str, layers: list[Layer], split_room: int | None = None) -> Grid:
    """The MDP of a map; with `split_room`, layer 0 is shared and layers 1.. follow the split."""
    room_map = RoomMap.parse(text)
    if split_room is None and len(layers) != 1:
        raise SpecError("a map without a split has exactly one layer")
    if split_room is not None and not np.isclose(sum(x.probability for x in layers[1:]), 1.0):
        raise SpecError("the probabilities of the layers after the split must sum to 1")
    for layer in layers:
        if layer.goal and layer.goal not in room_map.marks:
            raise SpecError(f"goal mark {layer.goal!r} is not on the map")

    def layers_of(room: int) -> range:
        # Before the split a state may also carry a target, after stepping back through a door.
        if split_room is None:
            return range(1)
        return range(1, len(layers)) if room >= split_room else range(len(layers))

    open_cells = [tuple(int(x) for x in rc) for rc in np.argwhere(~room_map.walls)]
    index: dict[tuple[int, int, int], int] = {}
    for r, c in open_cells:
        for layer in layers_of(room_map.room[r, c]):
            index[(r, c, layer)] = len(index)
    n = len(index)
    features = np.zeros((n, 5), dtype=np.int64)
    for (r, c, layer), s in index.items():
        at_goal = room_map.marks.get(layers[layer].goal) == (r, c)
        features[s] = (r, c, room_map.room[r, c], layer, at_goal)
    terminal = features[:, AT_GOAL].astype(bool)

    p = np.zeros((len(MOVES), n, n))
    for (r, c, layer), s in index.items():
        if terminal[s]:
            p[:, s, s] = 1.0
            continue
        for a, (dr, dc) in enumerate(MOVES):
            r2, c2 = r + dr, c + dc
            if room_map.walls[r2, c2]:
                r2, c2 = r, c
            targets = layers_of(room_map.room[r2, c2])
            if layer in targets:
                p[a, s, index[(r2, c2, layer)]] = 1.0
            else:  # entering the split: the successor is drawn, and kept from then on
                for t in targets:
                    p[a, s, index[(r2, c2, t)]] += layers[t].probability
    reward = np.where(terminal[None, :, None], 0.0, STEP_REWARD) * np.ones_like(p)
    mdp = FiniteMDP(P=p, R=reward, gamma=1.0, terminal=terminal)
    labels = {rc: mark for mark, rc in room_map.marks.items()}
    view = GridView(
        walls=room_map.walls,
        cells=features[:, [ROW, COL]],
        layers=features[:, LAYER],
        layer_names=tuple(x.name for x in layers),
        labels=labels,
    )
    return Grid(mdp=mdp, features=features, view=view, index=index)


def wall_follower(grid: Grid, room: int) -> np.ndarray:
    """A deliberately poor controller for leaving `room`: up to the top wall, then clockwise
    along the walls, stepping through the first exit (a door into a higher room) it passes.

    It always gets out (it passes every cell next to the walls), but rarely by the best door.
    """
    feats = grid.features
    policy = np.zeros(grid.mdp.n_states, dtype=np.int64)
    up, down, left, right = range(4)
    inside = [s for s in grid.states_in_room(room) if not _is_door(grid, s)]
    rows, cols = feats[inside, ROW], feats[inside, COL]
    top, bottom, lo, hi = rows.min(), rows.max(), cols.min(), cols.max()
    for s in grid.states_in_room(room):
        r, c, layer = feats[s, ROW], feats[s, COL], feats[s, LAYER]
        exits = [
            a
            for a, (dr, dc) in enumerate(MOVES)
            if (s2 := grid.index.get((r + dr, c + dc, layer))) is not None
            and feats[s2, ROOM] > room
        ]
        if exits:
            policy[s] = exits[0]
        elif _is_door(grid, s):  # an entry door: step into the room
            policy[s] = down if r < top else up if r > bottom else right if c < lo else left
        elif r == top and c < hi:
            policy[s] = right
        elif c == hi and r < bottom:
            policy[s] = down
        elif r == bottom and c > lo:
            policy[s] = left
        else:
            policy[s] = up
    return policy


def _is_door(grid: Grid, s: int) -> bool:
    r, c = grid.features[s, ROW], grid.features[s, COL]
    walls = grid.view.walls
    return bool((walls[r - 1, c] and walls[r + 1, c]) or (walls[r, c - 1] and walls[r, c + 1]))
