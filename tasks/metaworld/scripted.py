"""Meta-World's scripted experts (metaworld.policies) as batched given controllers, and a
deliberately degraded variant (the Meta-World counterpart of the paper's Push (Manual)).

The experts are stateless if/elif stage cascades with P-control on the observation, so any of
them can act in any region of its task (Lemma 2). The degraded expert adds Gaussian noise to every
action component, of a std chosen per task so that it alone succeeds in about 60-80% of
episodes (50 seeded episodes: push 62%, pick-place 72%; drawer-open 78% of 40 at std 1.0, 100%
at 0.5); the noise is drawn from a generator seeded by the observation's bytes, so the degraded
controller is still a deterministic function of the state and runs reproduce.
"""

from __future__ import annotations

import warnings
import zlib

import numpy as np

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    import metaworld.policies as policies

from btbench.tasks.metaworld.env import MetaWorldEnv, check_name

# metaworld.policies.move warns on every call with p = 10 ("Constant(s) may be too high").
warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")

DEGRADED_NOISE = 0.5  # std of the added action noise (actions are in [-1, 1]) ...
NOISE_BY_TASK = {"drawer-open-v3": 1.0}  # ... except where the expert shrugs that off
_CLASS_NAMES = {"peg-insert-side-v3": "SawyerPegInsertionSideV3Policy"}


def expert_class(name: str) -> type:
    """The metaworld.policies class of a v3 env name (`push-v3` -> SawyerPushV3Policy)."""
    check_name(name)
    base = "".join(part.capitalize() for part in name.removesuffix("-v3").split("-"))
    return getattr(policies, _CLASS_NAMES.get(name, f"Sawyer{base}V3Policy"))


class Expert:
    """The scripted expert of one task, on a batch of observations."""

    def __init__(self, name: str) -> None:
        self.policy = expert_class(name)()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        return np.stack([self.policy.get_action(o) for o in obs]).astype(np.float32)


class DegradedExpert(Expert):
    """The expert with state-seeded Gaussian action noise of std `noise` (default: the task's)."""

    def __init__(self, name: str, noise: float | None = None) -> None:
        super().__init__(name)
        self.noise = NOISE_BY_TASK.get(name, DEGRADED_NOISE) if noise is None else noise

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        actions = super().__call__(obs)
        obs32 = np.ascontiguousarray(obs, dtype=np.float32)
        for k, row in enumerate(obs32):
            rng = np.random.default_rng(zlib.crc32(row.tobytes()))
            actions[k] += self.noise * rng.standard_normal(actions.shape[1])
        return np.clip(actions, -1.0, 1.0)


def expert_episode(env: MetaWorldEnv, expert: Expert, seed: int) -> tuple[np.ndarray, bool]:
    """Every observation of the episode `expert` plays from `env.reset(seed=seed)`, the last
    one included, and whether it succeeded."""
    obs, _ = env.reset(seed=seed)
    states = [obs]
    while True:
        obs, _, terminated, truncated, _ = env.step(expert(obs[None])[0])
        states.append(obs)
        if terminated or truncated:
            return np.array(states), terminated
