"""A tier's budget is checked whole before anything runs: each bad key is named in one line,
the built-in suites pass, and what passes builds the learners."""

import inspect
import tomllib

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO, SAC

from btbench import suite
from btbench.errors import SpecError
from btbench.sb3.budget import Budget, check_budget
from btbench.sb3.learners import PPO_DEFAULTS, GivenController, PPOController
from btbench.sb3.sac import LEARNER_DEFAULTS, SAC_DEFAULTS, SACController
from btbench.task import EnvGivenController

SPACE = gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
GAMMA = 0.9  # as train() lays task.gamma over the budget's learner settings

# Every key a budget accepts, at the edges of its range where it has one.
FULL = {
    "steps": 300_000,
    "n_envs": 1,
    "n_steps": 1,
    "checkpoints": 1,
    "eval_episodes": 1,
    "ppo": {
        "learning_rate": 1,
        "batch_size": 1,
        "n_epochs": 1,
        "gae_lambda": 0.0,
        "clip_range": 0.1,
        "clip_range_vf": 0.2,
        "normalize_advantage": False,
        "ent_coef": 0,
        "vf_coef": 0.0,
        "max_grad_norm": 10,
        "use_sde": True,
        "sde_sample_freq": -1,
        "target_kl": 0.02,
        "policy_kwargs": {"net_arch": [8], "log_std_init": -1.0, "ortho_init": False},
    },
    "sac": {
        "learning_rate": 1e-3,
        "buffer_size": 1,
        "batch_size": 1,
        "tau": 1.0,
        "ent_coef": "auto_0.1",
        "target_entropy": -2,
        "utd": 0.01,
        "learning_starts": 0,
        "value_samples": 1,
        "policy_kwargs": {"net_arch": [8], "n_critics": 3, "log_std_init": -2.0},
    },
}


def test_a_valid_budget_passes_and_builds_the_same_budget():
    check_budget(FULL)
    assert Budget.from_dict(FULL) == Budget(**FULL)
    assert Budget.from_dict({"steps": 64}) == Budget(steps=64)


def test_a_toml_tier_delivers_python_ints():
    tier = tomllib.loads("steps = 300_000\nn_envs = 8\nsac = { utd = 0.5 }")
    assert type(tier["steps"]) is int and tier["steps"] == 300_000
    check_budget(tier)


@pytest.mark.parametrize(
    ("ppo", "sac"),
    [
        ({"ent_coef": 0.005, "gae_lambda": 1}, {"ent_coef": "auto", "target_entropy": "auto"}),
        ({"normalize_advantage": True, "batch_size": 2}, {"ent_coef": 0.2, "tau": 0.005}),
        ({}, {"ent_coef": 0}),
    ],
)
def test_more_valid_learner_settings_pass(ppo, sac):
    check_budget({"steps": 1, "ppo": ppo, "sac": sac})


def test_the_learners_defaults_are_valid_budget_settings():
    """Everything the learners default to, but gamma (the task's)."""
    ppo = {k: v for k, v in PPO_DEFAULTS.items() if k != "gamma"}
    sac = {k: v for k, v in (SAC_DEFAULTS | LEARNER_DEFAULTS).items() if k != "gamma"}
    check_budget({"steps": 1, "ppo": ppo, "sac": sac})


BAD = [
    ({"steps": 64, "bogus": 1}, "unknown budget key 'bogus'; accepted: ["),
    ({"steps": 0}, "'steps' must be an integer >= 1 (below 2**40), got 0"),
    ({"steps": "1000"}, "'steps' must be an integer >= 1 (below 2**40), got '1000'"),
    ({"steps": 1e6}, "'steps' must be an integer >= 1 (below 2**40), got 1000000.0"),
    ({"n_envs": 0}, "'n_envs' must be an integer >= 1 (below 2**40), got 0"),
    ({"n_envs": 1.5}, "'n_envs' must be an integer >= 1 (below 2**40), got 1.5"),
    ({"n_envs": True}, "'n_envs' must be an integer >= 1 (below 2**40), got True"),
    ({"n_steps": 0}, "'n_steps' must be an integer >= 1 (below 2**40), got 0"),
    ({"checkpoints": 0}, "'checkpoints' must be an integer >= 1 (below 2**40), got 0"),
    ({"eval_episodes": 0}, "'eval_episodes' must be an integer >= 1 (below 2**40), got 0"),
    ({"ppo": 10}, "'ppo' must be a table, got 10"),
    ({"sac": []}, "'sac' must be a table, got []"),
    ({"ppo": {"learnig_rate": 1e-3}}, "ppo: unknown key 'learnig_rate'; accepted: ["),
    ({"sac": {"learnig_rate": 1e-3}}, "sac: unknown key 'learnig_rate'; accepted: ["),
    ({"ppo": {"gamma": 0.9}}, "ppo: key 'gamma' is not accepted: the task sets gamma"),
    ({"sac": {"gamma": 0.9}}, "sac: key 'gamma' is not accepted: the task sets gamma"),
    ({"ppo": {"n_steps": 64}}, "ppo: key 'n_steps' is not accepted: btbench sets it"),
    ({"ppo": {"seed": 1}}, "ppo: key 'seed' is not accepted: btbench sets it"),
    ({"sac": {"device": "cuda"}}, "sac: key 'device' is not accepted: btbench sets it"),
    ({"ppo": {"rollout_buffer_kwargs": {}}}, "ppo: key 'rollout_buffer_kwargs' is not"),
    ({"ppo": {"tensorboard_log": "tb"}}, "ppo: key 'tensorboard_log' is not accepted"),
    ({"sac": {"use_sde": True}}, "sac: key 'use_sde' is not accepted: the SAC update does"),
    ({"sac": {"target_update_interval": 2}}, "sac: key 'target_update_interval' is not"),
    ({"sac": {"n_steps": 3}}, "sac: key 'n_steps' is not accepted: the SAC update does"),
    ({"sac": {"optimize_memory_usage": True}}, "sac: key 'optimize_memory_usage' is not"),
    ({"sac": {"train_freq": 4}}, "sac: key 'train_freq' is not accepted: only SB3's learn()"),
    ({"sac": {"gradient_steps": 2}}, "sac: key 'gradient_steps' is not accepted"),
    ({"ppo": {"learning_rate": 0}}, "ppo.learning_rate must be a number > 0, got 0"),
    ({"ppo": {"learning_rate": "3e-4"}}, "ppo.learning_rate must be a number > 0, got '3e-4'"),
    ({"sac": {"learning_rate": True}}, "sac.learning_rate must be a number > 0, got True"),
    ({"ppo": {"batch_size": 0}}, "ppo.batch_size must be an integer >= 1 (below 2**40), got 0"),
    ({"ppo": {"batch_size": 1}}, "ppo.batch_size must be an integer >= 2 while normalize_adv"),
    ({"ppo": {"n_epochs": 2.0}}, "ppo.n_epochs must be an integer >= 1 (below 2**40), got 2.0"),
    ({"ppo": {"gae_lambda": 1.5}}, "ppo.gae_lambda must be a number in [0, 1], got 1.5"),
    ({"ppo": {"clip_range": 0}}, "ppo.clip_range must be a number > 0, got 0"),
    ({"ppo": {"clip_range_vf": -1}}, "ppo.clip_range_vf must be a number > 0, got -1"),
    ({"ppo": {"ent_coef": -0.1}}, "ppo.ent_coef must be a number >= 0, got -0.1"),
    ({"ppo": {"ent_coef": "auto"}}, "ppo.ent_coef must be a number >= 0, got 'auto'"),
    ({"ppo": {"vf_coef": -1}}, "ppo.vf_coef must be a number >= 0, got -1"),
    ({"ppo": {"max_grad_norm": 0}}, "ppo.max_grad_norm must be a number > 0, got 0"),
    ({"ppo": {"normalize_advantage": 1}}, "ppo.normalize_advantage must be true or false"),
    ({"ppo": {"use_sde": "yes"}}, "ppo.use_sde must be true or false, got 'yes'"),
    ({"ppo": {"sde_sample_freq": 1.5}}, "ppo.sde_sample_freq must be an integer >= -1"),
    ({"ppo": {"target_kl": 0}}, "ppo.target_kl must be a number > 0, got 0"),
    ({"ppo": {"policy_kwargs": 5}}, "ppo.policy_kwargs must be a table, got 5"),
    ({"ppo": {"policy_kwargs": {"log_std_int": -1}}}, "ppo.policy_kwargs: unknown key 'log_std_"),
    ({"ppo": {"policy_kwargs": {"use_sde": True}}}, "ppo.policy_kwargs: key 'use_sde' is not"),
    (
        {"sac": {"policy_kwargs": {"share_features_extractor": True}}},
        "sac.policy_kwargs: key 'share_features_extractor' is not accepted",
    ),
    ({"sac": {"buffer_size": 0}}, "sac.buffer_size must be an integer >= 1 (below 2**40), got 0"),
    ({"sac": {"batch_size": 0}}, "sac.batch_size must be an integer >= 1 (below 2**40), got 0"),
    ({"sac": {"tau": 0}}, "sac.tau must be a number in (0, 1], got 0"),
    ({"sac": {"tau": 1.5}}, "sac.tau must be a number in (0, 1], got 1.5"),
    ({"sac": {"ent_coef": -1}}, 'sac.ent_coef must be a number >= 0, "auto" or "auto_<number'),
    ({"sac": {"ent_coef": "auto_0"}}, 'sac.ent_coef must be a number >= 0, "auto" or'),
    ({"sac": {"ent_coef": "auto_x"}}, "sac.ent_coef must be"),
    ({"sac": {"ent_coef": "autox"}}, "sac.ent_coef must be"),
    ({"sac": {"target_entropy": "high"}}, 'sac.target_entropy must be a number or "auto"'),
    ({"sac": {"utd": 0}}, "sac.utd must be a number in (0, 1000], got 0"),
    (
        {"sac": {"learning_starts": -1}},
        "sac.learning_starts must be an integer >= 0 (below 2**40), got -1",
    ),
    (
        {"sac": {"learning_starts": 1.5}},
        "sac.learning_starts must be an integer >= 0 (below 2**40), got 1.5",
    ),
    ({"sac": {"value_samples": 0}}, "sac.value_samples must be an integer >= 1 (below 2**40)"),
    ({"steps": 2**70}, "'steps' must be an integer >= 1 (below 2**40), got 1180591620717411303424"),
    ({"ppo": {"learning_rate": float("inf")}}, "ppo.learning_rate must be a number > 0, got inf"),
    ({"sac": {"utd": 1e300}}, "sac.utd must be a number in (0, 1000], got 1e+300"),
]


@pytest.mark.parametrize(("bad", "message"), BAD, ids=[message for _, message in BAD])
def test_a_bad_budget_is_named_in_one_line(bad, message):
    raw = {"steps": 64} | bad
    with pytest.raises(SpecError) as caught:
        check_budget(raw)
    assert str(caught.value).startswith(message)
    assert "\n" not in str(caught.value)
    with pytest.raises(SpecError):  # run time parses with the same check
        Budget.from_dict(raw)


def test_steps_is_required():
    with pytest.raises(SpecError, match="the tier's budget needs 'steps'"):
        Budget.from_dict({"n_envs": 4})


@pytest.mark.parametrize(("learner", "algorithm"), [("ppo", PPO), ("sac", SAC)])
def test_every_constructor_key_is_accepted_and_built_or_refused(learner, algorithm):
    """Each of SB3's keyword arguments is either in FULL (built below) or refused by name."""
    for name, parameter in inspect.signature(algorithm.__init__).parameters.items():
        if name == "self" or name in FULL[learner]:
            continue
        default = None if parameter.default is inspect.Parameter.empty else parameter.default
        with pytest.raises(SpecError, match=f"{learner}: key '{name}' is not accepted: "):
            check_budget({"steps": 1, learner: {name: default}})


def test_a_budget_that_passes_builds_the_learners():
    budget = Budget.from_dict(FULL)
    ppo = budget.ppo | {"gamma": GAMMA}
    sac = budget.sac | {"gamma": GAMMA}
    learner = PPOController(SPACE, SPACE, ppo, seed=0)
    assert learner.model.use_sde and learner.model.n_epochs == 1
    given = EnvGivenController("hold", lambda obs: np.zeros((len(obs), 3), np.float32))
    GivenController(given, SPACE, SPACE, ppo, 0)
    controller = SACController(SPACE, SPACE, sac, seeds=[0])
    assert controller.learning_starts == 0 and controller.critic.copies == 3


def test_the_built_in_suites_budgets_pass():
    """Every tier of every built-in suite with each configuration's ppo / sac laid over it
    (`Configuration.budget`, a tier's `seeds` taken out), as the runner receives it."""
    checked = 0
    for path in suite.builtin_suites().values():
        loaded = suite.load(str(path))
        for tier in loaded.tiers:
            for cell in loaded.cells(tier):
                check_budget(cell.budget)
                checked += 1
    assert checked > 100  # the five learned suites' cells
