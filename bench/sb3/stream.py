"""The paper's training protocol: one shared stream of full-task episodes in which each region's
controller acts while the BT ticks it, and learns only from those steps (Section V-C).

Each region's steps form episodes of its Restriction (Definition 2): a forward crossing ends
the region's episode as `terminated` with reward r + v_plus(s') (so it is not bootstrapped
again), a backward crossing ends it with the task's failure reward, the task's own success or
failure ends it with the task's success or failure reward, and a time-out ends it as truncated
(bootstrapped with the region's value). GAE runs per region over these episodes for an
on-policy learner (PPO); an off-policy learner (SAC) gets the transitions with `dones` marking
the ends of its region's episodes.

A given controller's value is read where the previous region hands over to it, states that are
one in a region episode of hundreds in the stream: so the stream follows every episode of a
given controller's region that starts at a hand-over (a forward crossing into it) and records
its entry state with the discounted return of the episode from there (Monte Carlo: the given
controller and the env are fixed, bootstrapped only at a time-out); `take_entries` hands them
over for the controller's value fit (GivenController.remember).

With `handovers` (a method's exit models, btbench.method.ExitModel), the stream also keeps
every forward crossing's state s' (a terminal state of the region left) and, once the region
entered at s' ends, whether it succeeded (left forward, or the task succeeded in it):
`take_handovers` hands both over, per boundary.

A seed group (several seeds of one configuration trained together) shares one stream: member
k owns env slots k * n .. k * n + n - 1, reset from its own seeds, and every row handed to a
controller carries its member, so each member's episodes are those of its seed alone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from btbench.sb3.learners import Batch, Replay
from btbench.task import EnvTask

# (region, next obs, their members) -> v_plus
BoundaryValue = Callable[[int, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class _Transitions:
    """Transitions of one region in one chunk, step by step."""

    parts: list[tuple[np.ndarray, ...]] = field(default_factory=list)

    def add(self, *arrays: np.ndarray) -> None:
        self.parts.append(arrays)

    def __len__(self) -> int:
        return sum(len(p[0]) for p in self.parts)


@dataclass
class StreamLog:
    """What the stream saw: finished region episodes and finished task episodes."""

    # (member, step, region, return, length)
    region_episodes: list[tuple[int, int, int, float, int]] = field(default_factory=list)
    # (member, step, return, length, success, failure)
    task_episodes: list[tuple[int, int, float, int, bool, bool]] = field(default_factory=list)


class SharedStream:
    """`n` full-task episodes per member stepped together; `collect` runs one chunk and returns
    per-region batches. `regions` maps observations to region indices (all zeros for a single
    policy); `steps` counts env steps per member."""

    def __init__(
        self,
        task: EnvTask,
        controllers: dict[int, Any],
        regions: Callable[[np.ndarray], np.ndarray],
        rewards: Callable[[int, dict, np.ndarray], np.ndarray],
        boundary_value: BoundaryValue,
        n_envs: int,
        seeds: list[int],
        handovers: bool = False,
    ) -> None:
        self.task = task
        self.controllers = controllers
        self.regions = regions
        self.rewards = rewards
        self.boundary_value = boundary_value
        self.per_member = n_envs
        self.n = n = n_envs * len(seeds)
        self.members = np.repeat(np.arange(len(seeds)), n_envs)
        self.envs = np.tile(np.arange(n_envs), len(seeds))  # a member's own env index
        self.core = task.make_batch(n)
        starts = [seed * 100_003 + i for seed in seeds for i in range(n_envs)]
        self.obs = self.core.reset(np.arange(n), starts)
        self.steps = 0
        self.log = StreamLog()
        self._region_return = np.zeros(n)
        self._region_length = np.zeros(n, dtype=np.int64)
        self._task_return = np.zeros(n)
        self._task_length = np.zeros(n, dtype=np.int64)
        # Hand-over episodes followed (module docstring): the region followed (-1: none), the
        # entry state, the discounted return so far and the discount of the next reward.
        self._follow = {r for r, c in controllers.items() if getattr(c, "given", False)}
        self._entry_region = np.full(n, -1, dtype=np.int64)
        self._entry_obs = np.zeros_like(self._obs)
        self._entry_return = np.zeros(n)
        self._entry_discount = np.ones(n)
        self._entries: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
        # Hand-overs (exit models): the region each slot entered at a forward crossing (-1:
        # none) and its entry state; per boundary (region left), the crossings' states and the
        # entry states whose region then succeeded, each with its members.
        self._handovers = handovers
        self._entered = np.full(n, -1, dtype=np.int64)
        self._entered_obs = np.zeros_like(self._obs)
        self._crossings: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
        self._successes: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}

    @property
    def obs(self) -> np.ndarray:
        return self._obs

    @obs.setter
    def obs(self, value: np.ndarray) -> None:
        # The regions of the current observations are kept from step to step (one BT tick each).
        self._obs = value
        self._region = self.regions(value)

    def collect(self, n_steps: int) -> dict[int, Batch | Replay]:
        store = {r: _Transitions() for r in self.controllers}
        for t in range(n_steps):
            obs = self.obs
            region = self._region
            actions = np.zeros((self.n, *self.core.action_space.shape), dtype=np.float32)
            acted = {}
            for r, controller in self.controllers.items():
                idx = np.flatnonzero(region == r)
                if idx.size:
                    member = self.members[idx]
                    env_actions, raw, values, log_probs = controller.act(
                        obs[idx], member, self.envs[idx]
                    )
                    actions[idx] = env_actions
                    acted[r] = (idx, member, raw, values, log_probs)
            next_obs, task_reward, terminated, truncated, info = self.core.step(actions)
            next_region = self.regions(next_obs)
            done = terminated | truncated
            for r, (idx, member, raw, values, log_probs) in acted.items():
                reward = self.rewards(r, {k: v[idx] for k, v in info.items()}, task_reward[idx])
                nr = next_region[idx]
                crossed = ~terminated[idx] & (nr != r)
                forward = crossed & ((nr > r) | (nr < 0))
                backward = crossed & (nr >= 0) & (nr < r)
                bonus = np.zeros(idx.size)
                if forward.any():
                    ahead = idx[forward]
                    bonus[forward] = self.boundary_value(r, next_obs[ahead], member[forward])
                    reward += bonus
                reward[backward] += self.task.backward_value
                ends = terminated[idx] | crossed
                end = ends | truncated[idx] | (t == n_steps - 1)
                if self.controllers[r].on_policy:
                    next_values = np.zeros(idx.size)
                    live = ~ends
                    if live.any():
                        on = idx[live]
                        next_values[live] = self.controllers[r].value(next_obs[on], member[live])
                    columns = (values, log_probs, next_values, ends, end, idx, member)
                    store[r].add(obs[idx], raw, reward, *columns)
                    if r in self._follow:
                        self._accumulate(r, idx, reward, ends, truncated[idx], next_values)
                else:
                    columns = (next_obs[idx], ends, forward, bonus, member)
                    store[r].add(obs[idx], raw, reward, *columns)
                if self._handovers:
                    won = forward | (terminated[idx] & info["is_success"][idx].astype(bool))
                    self._handover(r, idx, forward, won, ends | truncated[idx], nr, next_obs)
                if self._follow and forward.any():  # after the step: it may end a followed one
                    self._enter(idx[forward], nr[forward], next_obs)
                self._region_return[idx] += reward
                self._region_length[idx] += 1
                finished = idx[ends | truncated[idx]]
                for i in finished:
                    self.log.region_episodes.append(
                        (
                            int(self.members[i]),
                            self.steps + t * self.per_member,
                            r,
                            float(self._region_return[i]),
                            int(self._region_length[i]),
                        )
                    )
                self._region_return[finished] = 0.0
                self._region_length[finished] = 0
            self._task_return += task_reward
            self._task_length += 1
            for i in np.flatnonzero(done):
                self.log.task_episodes.append(
                    (
                        int(self.members[i]),
                        self.steps + t * self.per_member,
                        float(self._task_return[i]),
                        int(self._task_length[i]),
                        bool(info["is_success"][i]),
                        bool(info["failure"][i]),
                    )
                )
            self._task_return[done] = 0.0
            self._task_length[done] = 0
            self._entry_region[done] = -1  # a hand-over at the task's last step is not followed
            self._entered[done] = -1
            if done.any():
                self.core.reset(np.flatnonzero(done))
                next_obs = self.core.observe()
                next_region[done] = self.regions(next_obs[done])
            self._obs, self._region = next_obs, next_region
        self.steps += n_steps * self.per_member
        return {r: self._batch(r, store[r]) for r in self.controllers if len(store[r])}

    def _enter(self, slots: np.ndarray, regions: np.ndarray, next_obs: np.ndarray) -> None:
        """Start following the episodes that `slots` begin in `regions` at a hand-over."""
        pick = np.isin(regions, list(self._follow))
        slots = slots[pick]
        self._entry_region[slots] = regions[pick]
        self._entry_obs[slots] = next_obs[slots]
        self._entry_return[slots] = 0.0
        self._entry_discount[slots] = 1.0

    def _accumulate(
        self,
        region: int,
        idx: np.ndarray,
        reward: np.ndarray,
        ends: np.ndarray,
        truncated: np.ndarray,
        next_values: np.ndarray,
    ) -> None:
        """Add a step of region `region` to the hand-over episodes followed; record the ended."""
        on = self._entry_region[idx] == region
        slots = idx[on]
        self._entry_return[slots] += self._entry_discount[slots] * reward[on]
        self._entry_discount[slots] *= self.controllers[region].gamma
        cut = truncated[on] & ~ends[on]  # a time-out: bootstrapped with the region's value
        self._entry_return[slots[cut]] += self._entry_discount[slots[cut]] * next_values[on][cut]
        closed = slots[ends[on] | truncated[on]]
        if closed.size:
            record = (self._entry_obs[closed], self._entry_return[closed], self.members[closed])
            self._entries.setdefault(region, []).append(record)
            self._entry_region[closed] = -1

    def _handover(
        self,
        region: int,
        idx: np.ndarray,
        forward: np.ndarray,
        won: np.ndarray,
        ended: np.ndarray,
        nr: np.ndarray,
        next_obs: np.ndarray,
    ) -> None:
        """Record region `region`'s step for the exit models: the entry states of its episodes
        begun at a hand-over that now succeed, and its forward crossings (terminal states)."""
        closing = idx[ended & (self._entered[idx] == region)]
        good = idx[won & (self._entered[idx] == region)]
        if good.size and region > 0:
            self._successes.setdefault(region - 1, []).append(
                (self._entered_obs[good].copy(), self.members[good])
            )
        self._entered[closing] = -1
        onward = forward & (nr > region)
        ahead = idx[onward]
        if ahead.size:
            self._crossings.setdefault(region, []).append(
                (next_obs[ahead].copy(), self.members[ahead])
            )
            self._entered[ahead] = nr[onward]
            self._entered_obs[ahead] = next_obs[ahead]

    def take_handovers(self) -> dict[int, tuple[np.ndarray, ...]]:
        """Boundary (the region left) -> (terminal states of its crossings, their members,
        entry states of the next region's episodes that then succeeded, their members), for
        the hand-overs seen since the last call."""
        no_obs, no_members = np.zeros((0, *self._obs.shape[1:]), np.float32), np.zeros(0, np.int64)
        out = {}
        for r in sorted(set(self._crossings) | set(self._successes)):
            parts = []
            for store in (self._crossings, self._successes):
                pairs = store.get(r, [])
                parts.append(np.concatenate([o for o, _ in pairs]) if pairs else no_obs)
                parts.append(np.concatenate([m for _, m in pairs]) if pairs else no_members)
            out[r] = tuple(parts)
        self._crossings, self._successes = {}, {}
        return out

    def take_entries(self) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Region -> (entry states, their discounted returns, members) of the hand-over
        episodes that ended since the last call."""
        out = {
            r: tuple(np.concatenate(c) for c in zip(*parts, strict=True))
            for r, parts in self._entries.items()
        }
        self._entries = {}
        return out

    def _batch(self, region: int, transitions: _Transitions) -> Batch | Replay:
        controller = self.controllers[region]
        columns = [np.concatenate(c) for c in zip(*transitions.parts, strict=True)]
        if not controller.on_policy:
            obs, actions, reward, next_obs, ends, forward, bonus, members = columns
            flags = ends.astype(np.float32), forward.astype(np.float32), bonus.astype(np.float32)
            return Replay(obs, actions, reward, next_obs, flags[0], members, *flags[1:])
        obs, raw, reward, values, log_probs, next_values, ends, end, env, members = columns
        step = np.concatenate([np.full(len(p[0]), k) for k, p in enumerate(transitions.parts)])
        order = np.lexsort((step, env))  # each env's transitions in time order
        gamma, lam = controller.gamma, controller.gae_lambda
        delta = reward + gamma * next_values * ~ends - values
        advantages = np.zeros(len(delta))
        running = 0.0
        for k in order[::-1]:
            running = delta[k] + (0.0 if end[k] else gamma * lam * running)
            advantages[k] = running
        return Batch(
            obs=obs,
            actions=raw,
            values=values,
            log_probs=log_probs,
            advantages=advantages,
            returns=advantages + values,
            members=members,
        )
