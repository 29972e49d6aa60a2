"""Hand-over states of a given controller and its Monte Carlo returns from them, by a rollout
of its own (not the shared stream): the ground truth that a given controller's fitted value is
checked against (issue 22), where vf-chained reads it.

A given controller and the env are fixed, so the discounted return of the controller's region
episode from the state where the previous region hands over is a sample of its value there
(exact where the observation is the whole state). The region episode follows Table I: the
region's per-step reward, the task's success and failure rewards, the failure reward on a
backward crossing, and the local completion reward on a forward crossing out of it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from btbench.sb3.train import _rewards as region_rewards
from btbench.task import EnvTask

Act = Callable[[np.ndarray], np.ndarray]


def handover_returns(
    task: EnvTask, acts: dict[int, Act], region: int, seeds: list[int], gamma: float
) -> tuple[np.ndarray, np.ndarray]:
    """One task episode per seed, `acts[r]` acting in region r; at the episode's first forward
    crossing into `region`, its state and the discounted return of the region's episode that
    starts there. Episodes that never hand over, or whose region episode the time limit cuts
    (not a Monte Carlo return), give none. Returns (entry states, returns)."""
    n = len(seeds)
    core = task.make_batch(n)
    obs = core.reset(np.arange(n), list(seeds))
    rewards = region_rewards(task, monolithic=False)
    current = task.region_of(obs)
    phase = np.zeros(n, dtype=np.int64)  # 0 before the hand-over, 1 following it, 2 done
    entry = np.zeros_like(obs)
    ret, discount = np.zeros(n), np.ones(n)
    kept = np.zeros(n, dtype=bool)
    while (phase < 2).any():
        actions = np.zeros((n, *core.action_space.shape), dtype=np.float32)
        for r, act in acts.items():
            pick = (current == r) & (phase < 2)
            if pick.any():
                actions[pick] = act(obs[pick])
        next_obs, _, terminated, truncated, info = core.step(actions)
        nxt = task.region_of(next_obs)
        on = phase == 1
        if on.any():
            reward = rewards(region, {k: v[on] for k, v in info.items()}, None)
            crossed = ~terminated[on] & (nxt[on] != region)
            backward = crossed & (nxt[on] >= 0) & (nxt[on] < region)
            reward = reward + np.where(backward, task.backward_value, 0.0)
            reward = reward + np.where(crossed & ~backward, task.local_completion_reward, 0.0)
            ret[on] += discount[on] * reward
            discount[on] *= gamma
            ended = terminated[on] | crossed
            slots = np.flatnonzero(on)
            kept[slots[ended]] = True
            phase[slots[ended | truncated[on]]] = 2
        handed = (phase == 0) & ~terminated & (current >= 0) & (current < region)
        handed &= nxt == region
        handed &= ~truncated  # the task ends at this step: nothing follows the hand-over
        entry[handed] = next_obs[handed]
        phase[handed] = 1
        phase[(phase == 0) & (terminated | truncated)] = 2
        obs, current = next_obs, nxt
    return entry[kept], ret[kept]


def value_error(values: np.ndarray, returns: np.ndarray, bins: int = 10) -> dict[str, float]:
    """How far fitted values are from Monte Carlo returns, in units of the returns' range.

    A value is the expected return, and the return from a hand-over state is a rough function
    of it (a push that starts a little off fails), so besides the per-state error (`mae`,
    `p90`) this gives the error of the value as an expectation: `calibration`, the mean over
    the deciles of the fitted value of |mean V - mean G| (weighted by their states), and
    `bias`, |mean V - mean G|; `skill` is 1 - MSE(V, G) / Var(G), above 0 where the values
    tell states apart better than the best constant."""
    values, returns = np.asarray(values, dtype=np.float64), np.asarray(returns, dtype=np.float64)
    span = max(float(returns.max() - returns.min()), 1e-8) if len(returns) else 1e-8
    error = np.abs(values - returns) / span
    order = np.argsort(values, kind="stable")
    groups = np.array_split(order, min(bins, len(order)))
    calibration = sum(len(g) * abs(values[g].mean() - returns[g].mean()) for g in groups)
    return {
        "mae": float(error.mean()),
        "p90": float(np.quantile(error, 0.9)),
        "calibration": float(calibration / len(order) / span),
        "bias": float(abs(values.mean() - returns.mean()) / span),
        "skill": float(1.0 - np.mean((values - returns) ** 2) / max(returns.var(), 1e-12)),
        "range": span,
        "entries": len(returns),
    }
