"""Shared fixtures."""

from collections.abc import Callable

import numpy as np
import pytest
import torch

from btbench.sb3.learners import Replay

# One thread, as the runner gives each run: tests that train directly would otherwise run
# two OpenMP threads per process on a shared 2-core machine, which slows small ops manyfold.
torch.set_num_threads(1)


@pytest.fixture
def random_replay() -> Callable[..., Replay]:
    """A factory of `Replay` rows: observations and actions uniform in [-1, 1], normal rewards,
    a done with probability `done_rate`; drawn from the caller's generator in field order."""

    def make(
        rng: np.random.Generator, n: int, obs_dim: int, act_dim: int = 2, done_rate: float = 0.0
    ) -> Replay:
        return Replay(
            rng.uniform(-1, 1, (n, obs_dim)).astype(np.float32),
            rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
            rng.normal(size=n).astype(np.float32),
            rng.uniform(-1, 1, (n, obs_dim)).astype(np.float32),
            (rng.random(n) < done_rate).astype(np.float32),
            np.zeros(n, dtype=np.int64),  # all rows of member 0
        )

    return make
