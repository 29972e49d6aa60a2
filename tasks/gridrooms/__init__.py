"""Grid-rooms tasks: the exact tabular cases of the paper (Figures 1-2, Lemmas 1-3).

- `gridrooms-fig1-a` / `-b`: Figure 1's map; room 1 -> room 2 through two doors, then Go to A
  (or B). From the lower door A is 11 steps away, from the upper door 2 (the paper's numbers).
- `gridrooms-fig1-mix`: the same, with the target drawn on entering room 2: A with 30%, B 70%.
- `gridrooms-chain3`: three regions; room 2 is two equally long corridors, so which door of
  room 1 is right depends only on where the target sits in room 3 (what CCP cannot see).
- `gridrooms-seven`: seven rooms in the spirit of Figure 7 (Lemma 3), with a given, deliberately
  poor wall-following controller available for room 4.
"""

from __future__ import annotations

from btbench.bt import BT, Action, Condition, Fallback, Node, Sequence
from btbench.task import GivenController, TabularTask
from btbench.tasks.gridrooms.grid import (
    AT_GOAL,
    LAYER,
    ROOM,
    Grid,
    Layer,
    build_grid,
    wall_follower,
)

# A backward crossing costs more than any path in these maps: the practical v_plus = -inf.
FAILURE_REWARD = -1000.0

FIG1_MAP = """
#############
#11111#22222#
#1111122A222#
#11111#22222#
#11111#22222#
#11111#22222#
#11111#22222#
#11111#22222#
#11111#22222#
#11111#22222#
#11111#22222#
#1111122B222#
#11111#22222#
#############
"""

CHAIN3_MAP = """
###################
#11111#######33333#
#1111122222233T333#
#11111#######33333#
#11111#######33333#
#11111#######33333#
#11111#######33333#
#11111#######33333#
#11111#######33333#
#11111#######33333#
#11111#######33333#
#11111222222333333#
#11111#######33333#
###################
"""

SEVEN_MAP = """
#######################
#11111#22222#444444444#
#11111#22222#444444444#
#111112222224444444444#
#11111#22222#444444444#
#11111#22222#444444444#
###3#############6#####
#33333#555556666666666#
#33333#55555#666666666#
#33333#55555#666666666#
#33333555555#666666666#
#33333#55555#666666666#
#################7#####
#77777777777777777G777#
#######################
"""


def _room_chain(names: list[str], last: Node) -> BT:
    """Sequence(Fallback(room >= 2, names[0]), ..., last): action k runs in room k + 1."""
    steps: list[Node] = [
        Fallback(
            Condition(f"in room >= {k + 2}", lambda x, k=k: x[:, ROOM] >= k + 2),
            Action(name),
        )
        for k, name in enumerate(names)
    ]
    return BT(Sequence(*steps, last))


def _at_goal() -> Condition:
    return Condition("at target", lambda x: x[:, AT_GOAL] == 1)


def _task(name: str, description: str, grid: Grid, bt: BT, **extra: object) -> TabularTask:
    return TabularTask(
        name=name,
        description=description,
        mdp=grid.mdp,
        bt=bt,
        features=grid.features,
        region_order=bt.actions,
        start=grid.uniform_start(1),
        failure_reward=FAILURE_REWARD,
        grid=grid.view,
        **extra,  # type: ignore[arg-type]
    )


def _fig1(target: str) -> TabularTask:
    grid = build_grid(FIG1_MAP, [Layer(f"target {target}", target)])
    bt = _room_chain(["go to room 2"], Fallback(_at_goal(), Action(f"go to {target}")))
    return _task(f"gridrooms-fig1-{target.lower()}", f"Figure 1 map, target {target}", grid, bt)


def fig1_a() -> TabularTask:
    return _fig1("A")


def fig1_b() -> TabularTask:
    return _fig1("B")


def fig1_mix(p_a: float = 0.3) -> TabularTask:
    layers = [Layer("room 1", ""), Layer("target A", "A", p_a), Layer("target B", "B", 1 - p_a)]
    grid = build_grid(FIG1_MAP, layers, split_room=2)
    target_is_a = Condition("target is A", lambda x: x[:, LAYER] == 1)
    last = Fallback(_at_goal(), Sequence(target_is_a, Action("go to A")), Action("go to B"))
    bt = _room_chain(["go to room 2"], last)
    description = f"Figure 1 map, target A with {p_a:.0%}, B with {1 - p_a:.0%}"
    return _task("gridrooms-fig1-mix", description, grid, bt)


def chain3() -> TabularTask:
    grid = build_grid(CHAIN3_MAP, [Layer("target T", "T")])
    bt = _room_chain(["go to room 2", "go to room 3"], Fallback(_at_goal(), Action("go to T")))
    description = "three regions; room 1's best door depends only on room 3"
    return _task("gridrooms-chain3", description, grid, bt)


def seven() -> TabularTask:
    grid = build_grid(SEVEN_MAP, [Layer("target G", "G")])
    names = [f"leave room {k}" for k in range(1, 7)]
    bt = _room_chain(names, Fallback(_at_goal(), Action("go to G")))
    follower = GivenController(
        action="leave room 4",
        policy=wall_follower(grid, 4),
        description="up to the wall, then clockwise along it, out by the first exit passed",
    )
    description = "seven rooms (Figure 7, Lemma 3); a wall follower can be given for room 4"
    return _task(
        "gridrooms-seven", description, grid, bt, given_controllers={"wall-follower": follower}
    )


__all__ = ["chain3", "fig1_a", "fig1_b", "fig1_mix", "seven"]
