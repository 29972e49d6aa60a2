"""Training plans and the training loop of the sb3 backend.

A method's rules decide the plan:
- `monolithic` (single): one PPO over the whole task on the global reward;
- otherwise one controller per region; with `trains_backwards` (vf-chained) the regions are
  trained one stage at a time from the last to the first (Lemma 3), the later ones frozen and
  the earlier ones played by local helpers that only deliver states; else all in one stage.
Every method trains on the same total, `steps` x regions env steps per seed (the budget's
`steps` are per region): single and local in one stage; vf-chained's stages share that total in
the proportions (n, n - 1, ..., 1) of the regions before each stage's learner (the paper's
order: Push (RL) first, in a stream over the whole task, then Move To (VF) on top), so a
comparison never credits one method with more experience than another (`stage_steps`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd
import torch as th
from tqdm import tqdm

from btbench.errors import BtbenchError, SpecError
from btbench.method import Method
from btbench.sb3.budget import Budget
from btbench.sb3.evaluate import by_region
from btbench.sb3.learners import GivenController, PPOController, SeedGroup
from btbench.sb3.sac import SACController
from btbench.sb3.snapshot import Snapshots
from btbench.sb3.stream import SharedStream, Transits
from btbench.suite import ALGORITHMS
from btbench.task import EnvTask

LEARN, HELPER, FROZEN = "learn", "helper", "frozen"


class TrainingDiverged(BtbenchError):
    """A learner's parameters or a batch became NaN / inf."""


@dataclass
class Stage:
    roles: dict[int, str]  # region -> learn | helper | frozen
    steps: int


def plan(method: Method, task: EnvTask, given: dict, budget: Budget) -> list[Stage]:
    n = task.n_regions
    chunk = budget.n_steps * budget.n_envs  # the stream runs whole chunks of this many steps
    chunks = -(-budget.steps * n // chunk)  # the total, `steps` per region, in whole chunks
    if method.monolithic:
        if given:
            raise SpecError("single learns one policy for the whole task: no given controllers")
        return [Stage({0: LEARN}, chunks * chunk)]
    if not method.trains_backwards:
        return [Stage(dict.fromkeys(range(n), LEARN), chunks * chunk)]
    shares = stage_steps(chunks, [k + 1 for k in reversed(range(n))])
    stages = []
    for k, share in zip(reversed(range(n)), shares, strict=True):
        roles = {j: FROZEN if j > k else LEARN if j == k else HELPER for j in range(n)}
        stages.append(Stage(roles, max(share, 1) * chunk))  # a tiny budget: one chunk at least
    return stages


def stage_steps(total: int, weights: list[int]) -> list[int]:
    """`total` split in proportion to `weights`, in whole units that add up to `total` (the
    remainder to the first stages)."""
    shares = [total * w // sum(weights) for w in weights]
    for i in range(total - sum(shares)):
        shares[i] += 1
    return shares


@dataclass
class Trained:
    controllers: dict[int, Any]  # region -> the member's controller (acts, values, saves)
    regions: Any  # obs -> region index
    curves: pd.DataFrame
    episodes: pd.DataFrame  # full-task episodes seen in training
    probes: pd.DataFrame  # value estimates on the probe states at each checkpoint
    seconds: float  # the group's training time (shared by its members)
    env_steps: dict[str, int] = field(default_factory=dict)  # per region trained in, and total
    resumed: list[int] = field(default_factory=list)  # env steps at which it resumed a snapshot
    # Forward crossings out of each region (by name), while it learned, whose reward the
    # method's boundary rule gave: 0 everywhere means the rule never reached a learner.
    boundary_rule_calls: dict[str, int] = field(default_factory=dict)
    # Boundary -> the member's transition controller (a method's `transition_steps`), and
    # the env steps they acted, per region entered ("into <region>").
    transits: dict[int, Any] = field(default_factory=dict)
    transit_steps: dict[str, int] = field(default_factory=dict)
    # How often the method's models learned from data: "exit_model.update" and
    # "transition_model.update" (none: the method has no such model).
    hook_calls: dict[str, int] = field(default_factory=dict)


@dataclass
class _Progress:
    """The training loop's state between chunks: what a snapshot saves (btbench.sb3.snapshot).
    `controllers` and `stream` are the current stage's (None between stages)."""

    region_steps: np.ndarray  # (members, regions) env steps taken in each region
    next_probe: int
    rule_calls: np.ndarray | None = None  # (members, regions) crossings the boundary rule paid
    # Per member, boundary (region left) -> the method's exit model (none: no exit models).
    exit_models: list[dict[int, Any]] = field(default_factory=list)
    # Per member, boundary -> the method's transition model; the current stage's transition
    # controllers and the trained ones; (members, regions) env steps they acted per region.
    transit_models: list[dict[int, Any]] = field(default_factory=list)
    transits: dict[int, Any] | None = None
    final_transits: dict[int, Any] = field(default_factory=dict)
    transit_steps: np.ndarray | None = None
    hook_calls: np.ndarray | None = None  # (members, 2) updates of exit / transition models
    stage: int = 0
    done_steps: int = 0
    controllers: dict[int, Any] | None = None
    stream: SharedStream | None = None
    final: dict[int, Any] = field(default_factory=dict)  # region -> its trained controllers
    curves: list[pd.DataFrame] = field(default_factory=list)
    episodes: list[pd.DataFrame] = field(default_factory=list)
    probes: list[tuple[int, int, np.ndarray]] = field(default_factory=list)
    diverged: dict[int, TrainingDiverged] = field(default_factory=dict)
    seconds: float = 0.0  # training time before this process resumed
    resumed: list[int] = field(default_factory=list)


def train(
    task: EnvTask,
    method: Method,
    given_names: tuple[str, ...],
    budget: Budget,
    seed: int,
    progress: bool = True,
    algorithm: str = "ppo",
) -> Trained:
    """Train one seed (a group of one); a diverged run raises TrainingDiverged."""
    (trained,) = train_group(task, method, given_names, budget, [seed], progress, algorithm)
    if isinstance(trained, Exception):
        raise trained
    return trained


def train_group(
    task: EnvTask,
    method: Method,
    given_names: tuple[str, ...],
    budget: Budget,
    seeds: list[int],
    progress: bool = True,
    algorithm: str = "ppo",
    snapshots: Snapshots | None = None,
) -> list[Trained | TrainingDiverged]:
    """Train the seeds of one configuration together (one stream, stacked learners); per seed,
    in order, what it learned or the TrainingDiverged that ended it (the others go on). With
    `snapshots`, training resumes from the group's last snapshot and saves new ones as it goes
    (btbench.sb3.snapshot)."""
    if algorithm not in ALGORITHMS:
        raise SpecError(f"unknown algorithm {algorithm!r}; one of {list(ALGORITHMS)}")
    eta = method.cooperative_weight()
    if eta is not None and algorithm != "sac":
        raise SpecError(f"{method.name} blends Q critics: it needs algorithm 'sac'")
    given = task.given(given_names)
    stages = plan(method, task, given, budget)
    _check_transitions(method, task, given)
    later_learned = [r for r in range(1, task.n_regions) if r not in given]
    if method.refines_next_values() and algorithm != "ppo" and later_learned:
        raise SpecError(
            f"{method.name}: refine_next fits V critics by policy evaluation; "
            f"it needs algorithm 'ppo' (region {task.region_order[later_learned[0]]!r} "
            f"learns on {algorithm})"
        )
    core = task.make_batch(1)
    spaces = (core.observation_space, core.action_space)
    ppo = budget.ppo | {"gamma": task.gamma}
    sac = budget.sac | {"gamma": task.gamma}

    def new(region: int, stage_index: int, transition: bool = False) -> Any:
        slot = task.n_regions + region if transition else region  # its own random stream
        members = [seed * 1000 + stage_index * 10 + slot for seed in seeds]
        if region in given:  # policy evaluation by a V critic, whatever the algorithm
            controller = given[region]
            return SeedGroup(lambda s: GivenController(controller, *spaces, ppo, s), members)
        if algorithm == "sac":
            return SACController(*spaces, sac, members)
        return SeedGroup(lambda s: PPOController(*spaces, ppo, s), members)

    regions = _single_region if method.monolithic else task.region_of
    probes_obs = task.probe_observations()
    total = sum(s.steps for s in stages)
    every = max(total // max(budget.checkpoints, 1), 1)
    chunk = budget.n_steps * budget.n_envs
    refs = {"task": task, "method": method}
    p = (snapshots.load(refs) if snapshots else None) or _Progress(
        region_steps=np.zeros((len(seeds), task.n_regions), dtype=np.int64),
        next_probe=every,
        rule_calls=np.zeros((len(seeds), task.n_regions), dtype=np.int64),
        exit_models=_exit_models(task, method, spaces[0], seeds),
        transit_models=_transit_models(task, method, spaces[0], seeds),
        transit_steps=np.zeros((len(seeds), task.n_regions), dtype=np.int64),
        hook_calls=np.zeros((len(seeds), 2), dtype=np.int64),
    )
    if p.done_steps:
        p.resumed.append(p.done_steps)
    t0 = time.perf_counter()
    where = f" (seeds {', '.join(map(str, seeds))})" if len(seeds) > 1 else ""
    bar = tqdm(
        total=total,
        initial=p.done_steps,
        desc=f"{task.name} {method.name}{where}",
        unit="step",
        disable=not progress,
        leave=False,
    )

    def snapshot() -> None:
        # Between stages every core can resume; within one only a core that says so.
        if p.stream is None or getattr(p.stream.core, "resumable", False):
            snapshots.save(replace(p, seconds=p.seconds + time.perf_counter() - t0), refs)

    for stage_index, stage in enumerate(stages):
        if stage_index < p.stage:
            continue
        if p.stream is None:  # the stage starts (not resumed from a snapshot)
            p.controllers = {
                r: p.final[r] if role == FROZEN else new(r, stage_index)
                for r, role in stage.roles.items()
            }
            if p.transit_models:
                p.transits = {b: new(b, stage_index, True) for b in range(task.n_regions - 1)}
            for controller in [*p.controllers.values(), *(p.transits or {}).values()]:
                controller.alive[list(p.diverged)] = False
            if eta is not None:
                _cooperate(task, method, p.controllers, eta)
            p.stream = SharedStream(
                task,
                p.controllers,
                regions,
                rewards=_rewards(task, method.monolithic),
                boundary_value=_boundary(
                    task, method, stage.roles, p.controllers, regions, p.rule_calls, p.exit_models
                ),
                n_envs=budget.n_envs,
                seeds=[seed * 7919 + stage_index for seed in seeds],
                handovers=bool(p.exit_models),
                transits=_transits(method, p.transits, p.transit_models),
            )
        controllers, stream, diverged = p.controllers, p.stream, p.diverged
        transits = p.transits or {}
        learning = {r for r, role in stage.roles.items() if role != FROZEN}
        evaluating = _refined(method, stage.roles, controllers)
        everyone = [*controllers.values(), *transits.values()]  # what a diverged seed stops
        while stream.steps < stage.steps and len(diverged) < len(seeds):
            batches = stream.collect(budget.n_steps)
            for r, batch in batches.items():  # a chunk's env steps, by the region taken in
                p.region_steps[:, r] += np.bincount(batch.members, minlength=len(seeds))
            for r, (obs, returns, members) in stream.take_entries().items():
                controllers[r].remember(obs, returns, members)
            if p.exit_models:
                handovers = stream.take_handovers()
                _update_exit_models(p.exit_models, handovers, learning, diverged, p.hook_calls)
            for b, runs in stream.take_runs().items():
                for m, member in enumerate(p.transit_models):
                    mine = [(states, ok) for states, ok, k in runs if k == m]
                    if m not in diverged and mine:
                        member[b].update(mine)
                        p.hook_calls[m, 1] += 1
            remaining = 1.0 - stream.steps / stage.steps
            for b, batch in stream.transit_batches.items():  # taken in region b + 1
                counts = np.bincount(batch.members, minlength=len(seeds))
                p.region_steps[:, b + 1] += counts
                p.transit_steps[:, b + 1] += counts
                check = _Divergence(task, b + 1, stream.steps, seeds, diverged, everyone)
                check.what = "the transition controller into"
                check.rows(batch)
                transits[b].train(batch, max(remaining, 0.0))
                check.parameters(transits[b])
            for r in sorted((learning | evaluating) & set(batches)):
                check = _Divergence(task, r, stream.steps, seeds, diverged, everyone)
                check.rows(batches[r])
                if r in learning:
                    controllers[r].train(batches[r], max(remaining, 0.0))
                else:
                    controllers[r].train_value(batches[r])
                check.parameters(controllers[r])
            p.done_steps += chunk
            bar.update(chunk)
            while p.done_steps >= p.next_probe:
                values = _values_all(controllers, regions, probes_obs, len(seeds))
                p.probes.append((p.done_steps, stage_index, values))
                p.next_probe += every
            if snapshots and snapshots.due():
                snapshot()
        for r, role in stage.roles.items():
            if role == LEARN:
                p.final[r] = controllers[r]
        p.final_transits = transits
        offset = p.done_steps - stream.steps
        p.curves.append(_region_curve(stream, task, method, stage_index, offset))
        p.episodes.append(_episode_curve(stream, stage_index, offset))
        p.stage, p.controllers, p.stream, p.transits = stage_index + 1, None, None, None
    if snapshots:
        snapshot()  # trained: a run killed in its evaluation resumes there
    bar.close()
    seconds = p.seconds + time.perf_counter() - t0
    curves = pd.concat(p.curves, ignore_index=True)
    episodes = pd.concat(p.episodes, ignore_index=True)
    final, probes, diverged = p.final, p.probes, p.diverged
    out: list[Trained | TrainingDiverged] = []
    for m in range(len(seeds)):
        if m in diverged:
            out.append(diverged[m])
            continue
        rows = [{"step": s, "stage": g, "values": v[m]} for s, g, v in probes]
        out.append(
            Trained(
                controllers={r: c.member(m) for r, c in final.items()},
                regions=regions,
                curves=_member(curves, m),
                episodes=_member(episodes, m),
                probes=pd.DataFrame(rows, columns=["step", "stage", "values"]),
                seconds=seconds,
                env_steps=_env_steps(task, method, p.region_steps[m]),
                resumed=list(p.resumed),
                boundary_rule_calls=_rule_calls(task, method, p.rule_calls[m]),
                transits={b: c.member(m) for b, c in p.final_transits.items()},
                transit_steps=_transit_steps(task, p.transit_models, p.transit_steps[m]),
                hook_calls=_hook_calls(p, m),
            )
        )
    return out


def _transits(method: Method, controllers: dict | None, models: list) -> Transits | None:
    return Transits(controllers, models, method.transition_steps()) if controllers else None


def _check_transitions(method: Method, task: EnvTask, given: dict) -> None:
    """Transition controllers need every region learned at once, from the first."""
    if method.transition_steps() <= 0:
        return
    if method.monolithic or method.trains_backwards or method.cooperative_weight() is not None:
        raise SpecError(
            f"{method.name}: transition controllers go with regions that all learn at once "
            "(not monolithic, trains_backwards or a cooperative objective)"
        )
    if type(method).exit_model is not Method.exit_model:
        raise SpecError(f"{method.name}: transition controllers with exit models are not supported")
    if given:
        raise SpecError(
            f"{method.name}: transition controllers with given controllers are not supported "
            f"(given: {', '.join(task.region_order[r] for r in sorted(given))})"
        )


def _transit_models(task: EnvTask, method: Method, space: Any, seeds: list[int]) -> list[dict]:
    """Per member, the method's transition model of each boundary (none: no transitions)."""
    if method.transition_steps() <= 0 or task.n_regions < 2:
        return []
    dim = int(np.prod(space.shape))
    models = [
        {b: method.transition_model(dim, seed * 1_000 + 500 + b) for b in range(task.n_regions - 1)}
        for seed in seeds
    ]
    for member in models:
        for b, model in member.items():
            if model is None:
                raise SpecError(
                    f"{method.name}: transition_steps > 0 but no transition_model for "
                    f"boundary {task.region_order[b]!r} -> {task.region_order[b + 1]!r}"
                )
    return models


def _transit_steps(task: EnvTask, models: list, by_region: np.ndarray) -> dict[str, int]:
    """A member's env steps acted by transition controllers, per region entered."""
    if not models:
        return {}
    names = task.region_order[1:]
    return {f"into {name}": int(n) for name, n in zip(names, by_region[1:], strict=False)}


def _exit_models(task: EnvTask, method: Method, space: Any, seeds: list[int]) -> list[dict]:
    """Per member, the method's exit model of each boundary (none if the method has none)."""
    if method.monolithic or task.n_regions < 2:
        return []
    dim = int(np.prod(space.shape))
    models = [
        {r: method.exit_model(dim, seed * 1_000 + r) for r in range(task.n_regions - 1)}
        for seed in seeds
    ]
    return models if any(m is not None for member in models for m in member.values()) else []


def _update_exit_models(models: list[dict], handovers: dict, learning, diverged, calls) -> None:
    """Each member's exit models learn from its own hand-overs at boundaries out of a region
    that learns in this stage (counted in `calls[:, 0]` where there were any)."""
    for r, (terminal, t_members, succeeded, s_members) in handovers.items():
        if r not in learning:
            continue
        for m, member in enumerate(models):
            if m not in diverged and member.get(r) is not None:
                mine = terminal[t_members == m], succeeded[s_members == m]
                member[r].update(*mine)
                calls[m, 0] += bool(len(mine[0]) or len(mine[1]))


def _hook_calls(p: _Progress, m: int) -> dict[str, int]:
    names = ("exit_model.update", "transition_model.update")
    models = (p.exit_models, p.transit_models)
    counts = zip(names, p.hook_calls[m], models, strict=True)
    return {name: int(n) for name, n, has in counts if has}


def _rule_calls(task: EnvTask, method: Method, by_region: np.ndarray) -> dict[str, int]:
    """A member's forward crossings paid by the boundary rule, per region left (none for a
    single policy, which has no boundary)."""
    if method.monolithic:
        return {}
    return {name: int(n) for name, n in zip(task.region_order, by_region, strict=False)}


def _env_steps(task: EnvTask, method: Method, by_region: np.ndarray) -> dict[str, int]:
    """A member's env steps per region they were taken in (single: one "whole task"), and
    their total."""
    names = ["whole task"] if method.monolithic else list(task.region_order)
    steps = {name: int(n) for name, n in zip(names, by_region, strict=False)}
    return steps | {"total": sum(steps.values())}


class _Divergence:
    """NaN / inf checks of one region's update, per member: a member whose rows or parameters
    are not finite ends with TrainingDiverged (naming its seed) and stops acting and learning."""

    def __init__(self, task, region, step, seeds, diverged, controllers) -> None:
        self.task, self.region, self.step, self.seeds = task, region, step, seeds
        self.diverged, self.controllers = diverged, controllers
        self.what = "region"  # what learned: a region's controller or a transition's

    def rows(self, batch: Any) -> None:
        bad = ~np.isfinite(batch.targets)
        for m in np.unique(batch.members[bad]):
            self._end(int(m))

    def parameters(self, controller: Any) -> None:
        for m in np.flatnonzero(~controller.finite() & controller.alive):
            self._end(int(m))

    def _end(self, m: int) -> None:
        if m in self.diverged:
            return
        self.diverged[m] = TrainingDiverged(
            f"NaN or inf in training of {self.task.name} {self.what} "
            f"{self.task.region_order[self.region]!r} at step {self.step} (seed {self.seeds[m]})"
        )
        for controller in self.controllers:
            controller.alive[m] = False


def _values_all(controllers: dict, regions: Any, obs: np.ndarray, k: int) -> np.ndarray:
    """(K, N): each member's composed value estimate (V_config) of the same N states."""
    out = np.zeros((k, len(obs)), dtype=np.float32)
    for pick, controller in by_region(controllers, regions(obs)):
        out[:, pick] = controller.values_all(obs[pick])
    return out


def _member(frame: pd.DataFrame, m: int) -> pd.DataFrame:
    return frame[frame["member"] == m].drop(columns="member").reset_index(drop=True)


def _cooperate(task: EnvTask, method: Method, controllers: dict, eta: float) -> None:
    """CCP: each region's actor objective blends in the next region's critic (frozen)."""
    within = method.blend_within()
    if np.isfinite(within) and task.boundary_distance is None:
        raise SpecError(f"task {task.name!r} defines no boundary distance for blend_within")
    for region in range(task.n_regions - 1):
        own, nxt = controllers[region], controllers[region + 1]
        if own.given or nxt.given:  # a given controller has no Q critic: that boundary is local
            continue
        if nxt.on_policy:
            raise SpecError(
                f"{method.name}: region {task.region_order[region + 1]!r} has no Q critic "
                "to blend (an on-policy learner)"
            )
        where = None
        if np.isfinite(within):

            def where(obs: th.Tensor, region: int = region) -> th.Tensor:
                return th.as_tensor(task.boundary_distance(region, obs.numpy()) < within)

        potential = None
        if task.region_potential is not None:

            def potential(obs: th.Tensor, region: int = region + 1) -> th.Tensor:
                flat = obs.reshape(-1, obs.shape[-1]).numpy()
                phi = th.as_tensor(task.potential(region, flat), dtype=obs.dtype)
                return phi.reshape(obs.shape[:-1])

        own.cooperate(nxt, eta, where, method.next_critic(), potential)


def _refined(method: Method, roles: dict, controllers: dict) -> set[int]:
    """The frozen regions whose value estimates keep learning (vf-chained `refine_next`)."""
    if not method.refines_next_values():
        return set()
    return {r for r, role in roles.items() if role == FROZEN}


def _single_region(obs: np.ndarray) -> np.ndarray:
    return np.zeros(len(obs), dtype=np.int64)


def _rewards(task: EnvTask, monolithic: bool):
    """Per-step reward of a region's restriction: Table I without the boundary terms."""
    names = task.region_order

    def rewards(region: int, info: dict, task_reward: np.ndarray) -> np.ndarray:
        if monolithic and task.training_reward is not None:
            return np.asarray(task.training_reward(info), dtype=np.float64).copy()
        if monolithic:
            return task_reward.astype(np.float64)
        reward = np.asarray(task.region_rewards[names[region]](info), dtype=np.float64).copy()
        reward += task.success_reward * info["is_success"] + task.failure_reward * info["failure"]
        return reward

    return rewards


def _boundary(
    task: EnvTask,
    method: Method,
    roles: dict,
    controllers: dict,
    regions: Any,
    calls: np.ndarray,
    exit_models: list[dict],
):
    """v_plus of a forward crossing out of each region, by the method's rule (local helpers
    always use the local completion reward), plus the bonus of the member's exit model of
    that boundary if the method has one; next values come from the region containing s',
    under the same member's controllers, with that region's shaping potential added back
    (EnvTask.region_potential). Each crossing the rule pays out of a region that
    learns in this stage is counted in `calls` (members, regions)."""

    def value(region: int, next_obs: np.ndarray, members: np.ndarray) -> np.ndarray:
        if roles.get(region) == HELPER:
            return np.full(len(next_obs), task.local_completion_reward)
        if roles.get(region) == LEARN:
            np.add.at(calls, (members, region), 1)

        def next_value() -> np.ndarray:
            # The next region's value of the unshaped reward: V + Phi (EnvTask.region_potential).
            out = np.zeros(len(next_obs))
            at = regions(next_obs)
            for pick, controller in by_region(controllers, at):
                out[pick] = controller.value(next_obs[pick], members[pick])
                out[pick] += task.potential(int(at[pick[0]]), next_obs[pick])
            return task.gamma * out

        v = method.boundary_value(task.local_completion_reward, next_value)
        v = np.broadcast_to(np.asarray(v, dtype=np.float64), (len(next_obs),)).copy()
        for m in np.unique(members) if exit_models else ():
            model = exit_models[m].get(region)
            if model is not None:
                pick = members == m
                v[pick] += np.asarray(model.bonus(next_obs[pick]), dtype=np.float64)
        return v

    return value


def _region_curve(stream, task, method, stage: int, offset: int) -> pd.DataFrame:
    names = ("single",) if method.monolithic else task.region_order
    rows = [
        {
            "member": m,
            "step": offset + s,
            "stage": stage,
            "region": names[r],
            "return": ret,
            "length": n,
        }
        for m, s, r, ret, n in stream.log.region_episodes
    ]
    columns = {"member": "int64", "step": "int64", "stage": "int64", "region": "object"}
    columns |= {"return": "float64", "length": "int64"}
    # Typed, so that a stage in which no region episode ended concatenates as numbers.
    return pd.DataFrame(rows, columns=list(columns)).astype(columns)


def _episode_curve(stream, stage: int, offset: int) -> pd.DataFrame:
    rows = [
        {
            "member": m,
            "step": offset + s,
            "stage": stage,
            "return": ret,
            "length": n,
            "success": ok,
            "failure": bad,
        }
        for m, s, ret, n, ok, bad in stream.log.task_episodes
    ]
    columns = {"member": "int64", "step": "int64", "stage": "int64", "return": "float64"}
    columns |= {"length": "int64", "success": "bool", "failure": "bool"}
    return pd.DataFrame(rows, columns=list(columns)).astype(columns)
