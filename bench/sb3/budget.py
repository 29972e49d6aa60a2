"""A learned task's budget (a suite's `[tiers.*]` table with a configuration's `ppo` / `sac`
laid over it), checked whole before anything runs.

`check_budget` is pure and cheap: it names the first bad key in one line with the accepted
values, so a malformed tier fails at parse time instead of as a segfault (`n_envs = 0` in
mujoco.rollout), an endless loop (`n_steps = 0`) or a TypeError once the learner is built.
Learner keys are those of SB3's `PPO.__init__` / `SAC.__init__` (read lazily, once) less the
ones btbench sets itself or whose effect the learners do not implement (`_EXCLUDED`, with the
reason each is refused), plus the SAC learner's own (`LEARNER_DEFAULTS` in btbench.sb3.sac).
Ranges are checked for the common numbers; the types of the rest are SB3's to judge.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from functools import cache
from typing import Any, NamedTuple

from btbench.errors import SpecError


@dataclass(frozen=True)
class Budget:
    steps: int  # env steps per trained controller and stage (btbench.sb3.train's docstring)
    n_envs: int = 16
    n_steps: int = 256  # steps of the shared stream per update
    checkpoints: int = 5  # value probes over training (paper Figure 10)
    eval_episodes: int = 1000
    ppo: dict[str, Any] = field(default_factory=dict)  # PPO settings over PPO_DEFAULTS
    sac: dict[str, Any] = field(default_factory=dict)  # SAC settings over SAC_DEFAULTS

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> Budget:
        check_budget(raw)
        return cls(**raw)


class _Rule(NamedTuple):
    accepts: Callable[[Any], bool]
    wanted: str  # "must be <wanted>"


_LIMIT = 2**40  # above any budget that could run: a typo, not a budget


def _is_number(value: Any) -> bool:
    """A finite number (TOML has inf and nan), not a boolean."""
    number = isinstance(value, int | float) and not isinstance(value, bool)
    return number and math.isfinite(value) and abs(value) < _LIMIT


def _integer(low: int) -> _Rule:
    def accepts(value: Any) -> bool:
        integer = isinstance(value, int) and not isinstance(value, bool)
        return integer and low <= value < _LIMIT

    return _Rule(accepts, f"an integer >= {low} (below 2**40)")


def _number(within: Callable[[float], bool], text: str) -> _Rule:
    return _Rule(lambda v: _is_number(v) and within(v), f"a number {text}")


def _sac_ent_coef(value: Any) -> bool:
    """A fixed coefficient >= 0, or learned: "auto" or "auto_<initial value > 0>"."""
    if not isinstance(value, str):
        return _is_number(value) and value >= 0
    head, _, initial = value.partition("_")
    if head != "auto" or not initial:
        return value == "auto"
    try:
        return float(initial) > 0
    except ValueError:
        return False


_COUNT = _integer(1)
_FLAG = _Rule(lambda v: isinstance(v, bool), "true or false")
_TABLE = _Rule(lambda v: isinstance(v, dict), "a table")
_POSITIVE = _number(lambda x: x > 0, "> 0")
_NON_NEGATIVE = _number(lambda x: x >= 0, ">= 0")
_FRACTION = _number(lambda x: 0 < x <= 1, "in (0, 1]")

_TOP_LEVEL: dict[str, _Rule] = {
    "steps": _COUNT,
    "n_envs": _COUNT,
    "n_steps": _COUNT,
    "checkpoints": _COUNT,
    "eval_episodes": _COUNT,
    "ppo": _TABLE,
    "sac": _TABLE,
}
_SHARED = {"learning_rate": _POSITIVE, "batch_size": _COUNT, "policy_kwargs": _TABLE}
_RANGES: dict[str, dict[str, _Rule]] = {
    "ppo": _SHARED
    | {
        "n_epochs": _COUNT,
        "gae_lambda": _number(lambda x: 0 <= x <= 1, "in [0, 1]"),
        "clip_range": _POSITIVE,
        "clip_range_vf": _POSITIVE,
        "normalize_advantage": _FLAG,
        "ent_coef": _NON_NEGATIVE,
        "vf_coef": _NON_NEGATIVE,
        "max_grad_norm": _POSITIVE,
        "use_sde": _FLAG,
        "sde_sample_freq": _integer(-1),
        "target_kl": _POSITIVE,
    },
    "sac": _SHARED
    | {
        "buffer_size": _COUNT,
        "tau": _FRACTION,
        "ent_coef": _Rule(_sac_ent_coef, 'a number >= 0, "auto" or "auto_<number > 0>"'),
        "target_entropy": _Rule(lambda v: v == "auto" or _is_number(v), 'a number or "auto"'),
        "utd": _number(lambda x: 0 < x <= 1000, "in (0, 1000]"),
        "learning_starts": _integer(0),
        "value_samples": _COUNT,
    },
}

_SET_HERE = "btbench sets it"
_LEARN_ONLY = "only SB3's learn() reads it, and btbench never calls learn()"
_NO_SDE = "the SAC update does not implement gSDE exploration"
_OWN_BUFFER = "the SAC update samples btbench's plain ReplayBuffer directly"
# Constructor keys a budget may not set, and why (a key set here would be overwritten, clash
# with btbench's own argument, or be silently ignored).
_EXCLUDED_COMMON = {
    "policy": f"{_SET_HERE} (MlpPolicy; network settings go in policy_kwargs)",
    "env": f"{_SET_HERE} (the shared stream feeds the learner)",
    "seed": f"{_SET_HERE} from the run's seed",
    "device": f"{_SET_HERE} (cpu)",
    "verbose": f"{_SET_HERE} (0)",
    "gamma": "the task sets gamma (task.gamma) and replaces any budget value",
    "tensorboard_log": _LEARN_ONLY,
    "stats_window_size": _LEARN_ONLY,
    "_init_setup_model": "SB3-internal",
}
_EXCLUDED: dict[str, dict[str, str]] = {
    "ppo": _EXCLUDED_COMMON
    | {
        "n_steps": f"{_SET_HERE} to ppo.batch_size (the stream's steps per update is the "
        "budget's top-level n_steps)",
        "rollout_buffer_class": f"{_SET_HERE}: each update fills its own RolloutBuffer",
        "rollout_buffer_kwargs": f"{_SET_HERE}: each update fills its own RolloutBuffer",
    },
    "sac": _EXCLUDED_COMMON
    | {
        "train_freq": f"{_LEARN_ONLY} (gradient steps per transition: sac.utd)",
        "gradient_steps": f"{_LEARN_ONLY} (gradient steps per transition: sac.utd)",
        "action_noise": _LEARN_ONLY,
        "use_sde": _NO_SDE,
        "sde_sample_freq": _NO_SDE,
        "use_sde_at_warmup": _NO_SDE,
        "n_steps": "the SAC update does not implement n-step returns (the stream's steps per "
        "update is the budget's top-level n_steps)",
        "target_update_interval": "the SAC update moves the target every gradient step",
        "replay_buffer_class": _OWN_BUFFER,
        "replay_buffer_kwargs": _OWN_BUFFER,
        "optimize_memory_usage": _OWN_BUFFER,
    },
}
_EXCLUDED_POLICY_COMMON = {
    "observation_space": "SB3 passes it",
    "action_space": "SB3 passes it",
    "lr_schedule": "SB3 passes it (from learning_rate)",
    "use_sde": "SB3 sets it from the learner's use_sde",
}
_EXCLUDED_POLICY: dict[str, dict[str, str]] = {
    "ppo": _EXCLUDED_POLICY_COMMON,
    "sac": _EXCLUDED_POLICY_COMMON
    | {"share_features_extractor": "the SAC update needs separate actor and critic extractors"},
}


def check_budget(raw: dict[str, Any]) -> None:
    """SpecError, one line naming the first bad key and what it accepts, unless `raw` is a
    valid budget: the keys of `Budget` (`steps` required) and each learner table's keys."""
    known = {f.name for f in fields(Budget)}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise SpecError(f"unknown budget key {unknown[0]!r}; accepted: {sorted(known)}")
    if "steps" not in raw:
        raise SpecError("the tier's budget needs 'steps' (env steps per region)")
    for key, value in raw.items():
        _check_value(repr(key), value, _TOP_LEVEL[key])
    for learner in _RANGES:
        _check_learner(learner, raw.get(learner, {}))


def _check_learner(learner: str, settings: dict[str, Any]) -> None:
    keys, policy_keys = _accepted(learner)
    _check_keys(learner, settings, keys, _EXCLUDED[learner])
    for key, value in settings.items():
        if key in _RANGES[learner]:
            _check_value(f"{learner}.{key}", value, _RANGES[learner][key])
    policy = settings.get("policy_kwargs", {})
    _check_keys(f"{learner}.policy_kwargs", policy, policy_keys, _EXCLUDED_POLICY[learner])
    normalized = learner == "ppo" and settings.get("normalize_advantage", True)
    if normalized and settings.get("batch_size") == 1:  # SB3 asserts it (NaN advantages)
        raise SpecError(
            "ppo.batch_size must be an integer >= 2 while normalize_advantage is true "
            "(advantages are normalised per minibatch), got 1"
        )


def _check_keys(
    where: str, given: dict[str, Any], accepted: frozenset[str], excluded: dict[str, str]
) -> None:
    for key in sorted(given):
        if key in excluded:
            raise SpecError(f"{where}: key {key!r} is not accepted: {excluded[key]}")
        if key not in accepted:
            raise SpecError(f"{where}: unknown key {key!r}; accepted: {sorted(accepted)}")


def _check_value(name: str, value: Any, rule: _Rule) -> None:
    if not rule.accepts(value):
        raise SpecError(f"{name} must be {rule.wanted}, got {value!r}")


@cache
def _accepted(learner: str) -> tuple[frozenset[str], frozenset[str]]:
    """(learner keys, policy_kwargs keys) a budget may set, from SB3's signatures."""
    from stable_baselines3 import PPO, SAC

    from btbench.sb3.sac import LEARNER_DEFAULTS

    algorithm = {"ppo": PPO, "sac": SAC}[learner]
    own = set(LEARNER_DEFAULTS) if learner == "sac" else set()
    keys = (_parameters(algorithm.__init__) - _EXCLUDED[learner].keys()) | own
    policy = _parameters(algorithm.policy_aliases["MlpPolicy"].__init__)
    return frozenset(keys), frozenset(policy - _EXCLUDED_POLICY[learner].keys())


def _parameters(function: Callable) -> set[str]:
    return set(inspect.signature(function).parameters) - {"self"}
