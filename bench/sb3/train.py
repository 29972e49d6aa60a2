"""Training plans and the training loop of the sb3 backend.

A method's rules decide the plan:
- `monolithic` (single): one PPO over the whole task on the global reward;
- otherwise one controller per region; with `trains_backwards` (vf-chained) the regions are
  trained one stage at a time from the last to the first (Lemma 3), the later ones frozen and
  the earlier ones played by local helpers that only deliver states; else all in one stage.
A stage gets `steps` env steps per controller it trains, so single and local get steps x
regions, and vf-chained's first stage is exactly local's training (the paper's order: Push (RL)
from pi_A's training, then Move To (VF) on top), plus `steps` for each further stage.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import torch as th
from tqdm import tqdm

from btbench.errors import BtbenchError, SpecError
from btbench.method import Method
from btbench.sb3.budget import Budget
from btbench.sb3.cooperative import make_cooperative
from btbench.sb3.evaluate import ComposedPolicy
from btbench.sb3.learners import GivenController, PPOController
from btbench.sb3.sac import SACController
from btbench.sb3.stream import SharedStream
from btbench.suite import ALGORITHMS
from btbench.task import EnvTask

LEARN, HELPER, FROZEN = "learn", "helper", "frozen"
Controller = PPOController | SACController


class TrainingDiverged(BtbenchError):
    """A learner's parameters or a batch became NaN / inf."""


@dataclass
class Stage:
    roles: dict[int, str]  # region -> learn | helper | frozen
    steps: int


def plan(method: Method, task: EnvTask, given: dict, budget: Budget) -> list[Stage]:
    n = task.n_regions
    if method.monolithic:
        if given:
            raise SpecError("single learns one policy for the whole task: no given controllers")
        return [Stage({0: LEARN}, budget.steps * n)]
    if not method.trains_backwards:
        return [Stage(dict.fromkeys(range(n), LEARN), budget.steps * n)]
    stages = []
    for k in reversed(range(n)):
        roles = {j: FROZEN if j > k else LEARN if j == k else HELPER for j in range(n)}
        stages.append(Stage(roles, budget.steps * (k + 1)))
    return stages


@dataclass
class Trained:
    controllers: dict[int, Controller]
    regions: Any  # obs -> region index
    curves: pd.DataFrame
    episodes: pd.DataFrame  # full-task episodes seen in training
    probes: pd.DataFrame  # value estimates on the probe states at each checkpoint
    seconds: float


def train(
    task: EnvTask,
    method: Method,
    given_names: tuple[str, ...],
    budget: Budget,
    seed: int,
    progress: bool = True,
    algorithm: str = "ppo",
) -> Trained:
    if algorithm not in ALGORITHMS:
        raise SpecError(f"unknown algorithm {algorithm!r}; one of {list(ALGORITHMS)}")
    eta = method.cooperative_weight()
    if eta is not None and algorithm != "sac":
        raise SpecError(f"{method.name} blends Q critics: it needs algorithm 'sac'")
    th.manual_seed(seed)
    given = task.given(given_names)
    stages = plan(method, task, given, budget)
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

    def new(region: int, stage_index: int) -> Controller:
        controller_seed = seed * 1000 + stage_index * 10 + region
        if region in given:  # policy evaluation by a V critic, whatever the algorithm
            return GivenController(given[region], *spaces, ppo, controller_seed)
        if algorithm == "sac":
            return SACController(*spaces, sac, controller_seed)
        return PPOController(*spaces, ppo, controller_seed)

    regions = _single_region if method.monolithic else task.region_of
    final: dict[int, Controller] = {}
    probes_obs = task.probe_observations()
    total = sum(s.steps for s in stages)
    every = max(total // max(budget.checkpoints, 1), 1)
    curves, episodes, probes = [], [], []
    done_steps = 0
    next_probe = every
    t0 = time.perf_counter()
    bar = tqdm(
        total=total,
        desc=f"{task.name} {method.name}",
        unit="step",
        disable=not progress,
        leave=False,
    )
    for stage_index, stage in enumerate(stages):
        controllers = {
            r: final[r] if role == FROZEN else new(r, stage_index)
            for r, role in stage.roles.items()
        }
        learning = {r for r, role in stage.roles.items() if role != FROZEN}
        evaluating = _refined(method, stage.roles, controllers)
        if eta is not None:
            _cooperate(task, method, controllers, eta)
        composed = ComposedPolicy(controllers, regions)
        stream = SharedStream(
            task,
            controllers,
            regions,
            rewards=_rewards(task, method.monolithic),
            boundary_value=_boundary(task, method, stage.roles, composed),
            n_envs=budget.n_envs,
            seed=seed * 7919 + stage_index,
        )
        chunk = budget.n_steps * budget.n_envs
        while stream.steps < stage.steps:
            batches = stream.collect(budget.n_steps)
            remaining = 1.0 - stream.steps / stage.steps
            for r in learning & set(batches):
                _check_finite(batches[r].targets, task, r, stream.steps)
                controllers[r].train(batches[r], max(remaining, 0.0))
                _check_finite(_parameters(controllers[r]), task, r, stream.steps)
            for r in evaluating & set(batches):
                _check_finite(batches[r].targets, task, r, stream.steps)
                controllers[r].train_value(batches[r])
                _check_finite(_parameters(controllers[r]), task, r, stream.steps)
            done_steps += chunk
            bar.update(chunk)
            while done_steps >= next_probe:
                values = composed.value(probes_obs)
                probes.append({"step": done_steps, "stage": stage_index, "values": values})
                next_probe += every
        for r, role in stage.roles.items():
            if role == LEARN:
                final[r] = controllers[r]
        curves.append(_region_curve(stream, task, method, stage_index, done_steps - stream.steps))
        episodes.append(_episode_curve(stream, stage_index, done_steps - stream.steps))
    bar.close()
    return Trained(
        controllers=final,
        regions=regions,
        curves=pd.concat(curves, ignore_index=True),
        episodes=pd.concat(episodes, ignore_index=True),
        probes=pd.DataFrame(probes),
        seconds=time.perf_counter() - t0,
    )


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

        make_cooperative(own.model, nxt.policy.critic, eta, where)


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


def _boundary(task: EnvTask, method: Method, roles: dict, composed: ComposedPolicy):
    """v_plus of a forward crossing out of each region, by the method's rule (local helpers
    always use the local completion reward); next values come from the region containing s'."""

    def value(region: int, next_obs: np.ndarray) -> np.ndarray:
        if roles.get(region) == HELPER:
            return np.full(len(next_obs), task.local_completion_reward)

        def next_value() -> np.ndarray:
            return task.gamma * composed.value(next_obs)

        v = method.boundary_value(task.local_completion_reward, next_value)
        return np.broadcast_to(np.asarray(v, dtype=np.float64), (len(next_obs),)).copy()

    return value


def _parameters(controller: Controller) -> np.ndarray:
    return np.concatenate([p.detach().numpy().ravel() for p in controller.policy.parameters()])


def _check_finite(values: np.ndarray, task: EnvTask, region: int, step: int) -> None:
    if not np.isfinite(values).all():
        raise TrainingDiverged(
            f"NaN or inf in training of {task.name} region {task.region_order[region]!r} "
            f"at step {step}"
        )


def _region_curve(stream, task, method, stage: int, offset: int) -> pd.DataFrame:
    names = ("single",) if method.monolithic else task.region_order
    rows = [
        {"step": offset + s, "stage": stage, "region": names[r], "return": ret, "length": n}
        for s, r, ret, n in stream.log.region_episodes
    ]
    return pd.DataFrame(rows, columns=["step", "stage", "region", "return", "length"])


def _episode_curve(stream, stage: int, offset: int) -> pd.DataFrame:
    rows = [
        {
            "step": offset + s,
            "stage": stage,
            "return": ret,
            "length": n,
            "success": ok,
            "failure": bad,
        }
        for s, ret, n, ok, bad in stream.log.task_episodes
    ]
    return pd.DataFrame(rows, columns=["step", "stage", "return", "length", "success", "failure"])
