"""`tstar` (T-STAR's terminal-state regularisation): its discriminator separates the entry
states the next region succeeds from from the terminal states of the region before; through
the learning backend it learns from the stream's hand-overs, and its bonus alone tells it from
`local` (weight 0 is local, bit for bit)."""

import pickle

import numpy as np
import pandas as pd
import pytest

from btbench import registry
from btbench.errors import ParameterError
from btbench.methods.local import Local
from btbench.methods.tstar import Discriminator, TStar, TStarParams
from btbench.sb3.budget import Budget
from btbench.sb3.train import train
from btbench.suite import load as load_suite


def _data(rng, n, centre):
    return (centre + 0.3 * rng.standard_normal((n, 4))).astype(np.float32)


def test_the_discriminator_separates_successful_entries_from_terminal_states():
    rng = np.random.default_rng(0)
    d = Discriminator(4, TStarParams(), seed=0)
    for _ in range(150):  # chunks of hand-overs: successes around +1, terminal states around -1
        d.update(_data(rng, 32, -1.0), _data(rng, 8, 1.0))
    good, bad = d.bonus(_data(rng, 500, 1.0)), d.bonus(_data(rng, 500, -1.0))
    assert good.mean() > 0.8 and bad.mean() < 0.3, (good.mean(), bad.mean())
    assert ((good >= 0) & (good <= 1)).all()  # weight 1: 1 - (clip(D) - 1)^2 in [0, 1]
    # A training snapshot keeps it: the copy goes on as the original (weights, Adam, memory
    # and its own random stream).
    copy = pickle.loads(pickle.dumps(d))
    terminal, succeeded, probe = _data(rng, 32, -1.0), _data(rng, 8, 1.0), _data(rng, 10, 0.0)
    d.update(terminal, succeeded)
    copy.update(terminal, succeeded)
    np.testing.assert_array_equal(d.bonus(probe), copy.bonus(probe))


def test_bad_parameters_are_named():
    for bad in ({"weight": -1.0}, {"lr": 0.0}, {"minibatches": 0}, {"penalty": float("nan")}):
        with pytest.raises(ParameterError, match="tstar: " + next(iter(bad))):
            TStar(bad)


def _budget() -> Budget:
    raw = load_suite("pushbox").tiers["smoke"]
    return Budget.from_dict({k: v for k, v in raw.items() if k != "seeds"})


def test_it_learns_from_the_streams_hand_overs(monkeypatch):
    seen = {"terminal": 0, "succeeded": 0}
    update = Discriminator.update

    def counting(self, terminal, succeeded):
        seen["terminal"] += len(terminal)
        seen["succeeded"] += len(succeeded)
        update(self, terminal, succeeded)

    monkeypatch.setattr(Discriminator, "update", counting)
    task = registry.task("pushbox")
    train(task, TStar(), ("push-manual",), _budget(), seed=0, progress=False)
    # Push (Manual) succeeds from some hand-overs: both sides reach the discriminator.
    assert seen["terminal"] > 0 and 0 < seen["succeeded"] <= seen["terminal"], seen


def test_weight_zero_is_local_and_the_bonus_changes_what_is_learned():
    task, budget = registry.task("pushbox"), _budget()
    local = train(task, Local(), (), budget, seed=0, progress=False)
    zero = train(task, TStar({"weight": 0.0}), (), budget, seed=0, progress=False)
    pd.testing.assert_frame_equal(local.curves, zero.curves)  # nothing else moved
    one = train(task, TStar(), (), budget, seed=0, progress=False)
    assert not np.allclose(local.probes["values"].iloc[-1], one.probes["values"].iloc[-1])
