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

With `transits` (a method's transition controllers, btbench.method.TransitionModel), a
forward crossing into region i + 1 hands the slot to boundary i's transition controller, which
acts until it has run `steps` steps (then region i + 1's controller takes over: the hand-over)
or the slot leaves region i + 1; its episodes end there (not bootstrapped), paid by the
boundary's model, and each run's states, with whether region i + 1 then succeeded, are kept for
the model (`take_runs`; a run whose outcome is a time-out, in the run or in the episode of
region i + 1 that followed it, settles nothing and is dropped). Region i + 1's own episodes
start at the hand-over.

A seed group (several seeds of one configuration trained together) shares one stream: member
k owns env slots k * n .. k * n + n - 1, reset from its own seeds, and every row handed to a
controller carries its member, so each member's episodes are those of its seed alone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from btbench.method import HANDED_OVER, LEFT_BACKWARD, LEFT_FORWARD, RUNNING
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
class Transits:
    """A method's transition controllers: boundary i -> the seed group's controller acting
    after forward crossings into region i + 1, per member boundary i -> its model, and how
    many steps each acts before it hands over."""

    controllers: dict[int, Any]
    models: list[dict[int, Any]]
    steps: int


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
        transits: Transits | None = None,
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
        # Transitions (module docstring): per slot the boundary whose transition controller
        # acts (-1: none) and its steps left, the run's states so far, and the boundary of a
        # run handed over whose outcome is pending (-1: none); per boundary the finished runs
        # (states, succeeded, member) and the last chunk's batches.
        self.transits = transits
        self._transit = np.full(n, -1, dtype=np.int64)
        self._left = np.zeros(n, dtype=np.int64)
        self._path: list[list[np.ndarray]] = [[] for _ in range(n)]
        self._pending = np.full(n, -1, dtype=np.int64)
        self._runs: dict[int, list[tuple[np.ndarray, bool, int]]] = {}
        self.transit_batches: dict[int, Batch | Replay] = {}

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
        transits = self.transits.controllers if self.transits else {}
        store_t = {b: _Transitions() for b in transits}
        for t in range(n_steps):
            obs = self.obs
            region = self._region
            if transits:  # -2: a transition controller acts there
                region = np.where(self._transit < 0, region, -2)
            actions = np.zeros((self.n, *self.core.action_space.shape), dtype=np.float32)
            acted, acted_t = {}, {}
            for b, controller in transits.items():
                idx = np.flatnonzero(self._transit == b)
                if idx.size:
                    member = self.members[idx]
                    out = controller.act(obs[idx], member, self.envs[idx])
                    actions[idx] = out[0]
                    acted_t[b] = (idx, member, *out[1:])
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
            for b, (idx, member, raw, values, log_probs) in acted_t.items():
                step = (obs, next_obs, terminated, truncated, info, next_region, t == n_steps - 1)
                self._transit_step(b, idx, member, raw, values, log_probs, step, store_t[b])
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
                if self.transits:
                    won = forward | (terminated[idx] & info["is_success"][idx].astype(bool))
                    self._settle(r, idx, won, ends & ~won, ends | truncated[idx])
                    self._begin(idx[forward & ~truncated[idx]], nr[forward & ~truncated[idx]])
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
            self._transit[done], self._pending[done] = -1, -1
            if done.any():
                self.core.reset(np.flatnonzero(done))
                next_obs = self.core.observe()
                next_region[done] = self.regions(next_obs[done])
            self._obs, self._region = next_obs, next_region
        self.steps += n_steps * self.per_member
        self.transit_batches = {
            b: self._batch(transits[b], store_t[b]) for b in transits if len(store_t[b])
        }
        return {
            r: self._batch(self.controllers[r], store[r]) for r in self.controllers if len(store[r])
        }

    def _transit_step(self, b, idx, member, raw, values, log_probs, step, store) -> None:
        """A step of boundary `b`'s transition controller in slots `idx`: its reward from each
        member's model, its transitions stored, its runs' states kept; a run ends at the
        hand-over or when the slot leaves region b + 1 (module docstring)."""
        obs, next_obs, terminated, truncated, info, next_region, last = step
        home, term, cut = b + 1, terminated[idx], truncated[idx]
        nr = next_region[idx]
        left = term | (nr != home)
        success = info["is_success"][idx].astype(bool)
        won = (~term & left & ((nr > home) | (nr < 0))) | (term & success)
        self._left[idx] -= 1
        handed = ~left & (self._left[idx] <= 0)
        outcome = np.full(idx.size, RUNNING, dtype=np.int8)
        outcome[handed], outcome[left & won], outcome[left & ~won] = (
            HANDED_OVER, LEFT_FORWARD, LEFT_BACKWARD
        )  # fmt: skip
        reward = np.zeros(idx.size)
        for m in np.unique(member):
            pick = member == m
            got = self.transits.models[m][b].reward(obs[idx][pick], next_obs[idx][pick],
                                                    outcome[pick])  # fmt: skip
            reward[pick] = np.asarray(got, dtype=np.float64)
        ends = left | handed
        controller = self.transits.controllers[b]
        if controller.on_policy:
            next_values = np.zeros(idx.size)
            if (~ends).any():
                next_values[~ends] = controller.value(next_obs[idx[~ends]], member[~ends])
            end = ends | cut | last
            store.add(obs[idx], raw, reward, values, log_probs, next_values, ends, end, idx, member)
        else:
            no = np.zeros(idx.size, dtype=bool)
            store.add(obs[idx], raw, reward, next_obs[idx], ends, no, no.astype(float), member)
        for k, i in enumerate(idx):
            self._path[i].append(obs[i].copy())
            if not (ends[k] or cut[k]):
                continue
            self._path[i].append(next_obs[i].copy())
            if cut[k] and not won[k]:  # a time-out settles nothing: the run is dropped
                self._path[i] = []
            elif handed[k]:  # its outcome: how region b + 1 then ends
                self._pending[i] = b
            else:
                self._record(b, i, bool(won[k]))
            self._transit[i] = -1

    def _begin(self, slots: np.ndarray, regions: np.ndarray) -> None:
        """Hand slots that crossed forward into a region with a transition controller to it."""
        pick = np.isin(regions - 1, list(self.transits.controllers)) & (regions > 0)
        for i, r in zip(slots[pick], regions[pick], strict=True):
            self._transit[i], self._left[i], self._path[i] = r - 1, self.transits.steps, []

    def _settle(self, region: int, idx: np.ndarray, won, lost, ended: np.ndarray) -> None:
        """The runs handed over to `region` whose region episode ended at this step: their
        outcome is whether it won; one that timed out (`ended`, not won, not `lost`) is
        dropped."""
        waiting = (self._pending[idx] == region - 1) & (region > 0) & ended
        for i, ok, bad in zip(idx[waiting], won[waiting], lost[waiting], strict=True):
            if ok or bad:
                self._record(region - 1, i, bool(ok))
            self._path[i], self._pending[i] = [], -1

    def _record(self, b: int, slot: int, succeeded: bool) -> None:
        states = np.stack(self._path[slot]).astype(np.float32)
        self._runs.setdefault(b, []).append((states, succeeded, int(self.members[slot])))
        self._path[slot] = []

    def take_runs(self) -> dict[int, list[tuple[np.ndarray, bool, int]]]:
        """Boundary -> the transition runs settled since the last call: (states, whether
        region b + 1 then succeeded, member)."""
        out, self._runs = self._runs, {}
        return out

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

    def _batch(self, controller: Any, transitions: _Transitions) -> Batch | Replay:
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
