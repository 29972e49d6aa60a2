"""The SAC learner: its soft value estimate, its replay writes, and the algorithm switch."""

import shutil
from copy import deepcopy

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.logger import Logger

from btbench import check, paper, registry, suite
from btbench.cli import main
from btbench.errors import SpecError
from btbench.sb3.learners import Replay, _SpacesEnv
from btbench.sb3.sac import SAC_DEFAULTS, SACController, _actor_linears, _linears
from btbench.sb3.train import Budget, train
from btbench.storage import complete_runs, read_manifest

GAMMA, ALPHA, STEP = 0.9, 0.2, 0.25
SPACE = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)


def dynamics(x: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A 1-D walk: x' = clip(x + STEP a), reward -|x|; no terminal states."""
    return np.clip(x + STEP * a, -1.0, 1.0), -np.abs(x[:, 0])


def replay(obs, actions, rewards, next_obs, dones) -> Replay:
    return Replay(obs, actions, rewards, next_obs, dones, np.zeros(len(obs), dtype=np.int64))


def monte_carlo(controller: SACController, starts: np.ndarray, rollouts: int):
    """Means of sum_t gamma^t (r_t - alpha log pi(a_t | s_t)) (soft) and of sum_t gamma^t r_t
    over rollouts of the policy (held fixed, so SB3's actor of the member is the learner's)."""
    x = np.repeat(starts, rollouts, axis=0).astype(np.float32)
    soft, plain, discount = np.zeros(len(x)), np.zeros(len(x)), 1.0
    for _ in range(110):  # gamma^110 < 1e-5
        with th.no_grad():
            scaled, log_prob = controller.models[0].actor.action_log_prob(th.as_tensor(x))
        x_next, reward = dynamics(x, scaled.numpy())
        soft += discount * (reward - ALPHA * log_prob.numpy())
        plain += discount * reward
        x, discount = x_next.astype(np.float32), discount * GAMMA
    return [total.reshape(len(starts), rollouts).mean(axis=1) for total in (soft, plain)]


def test_soft_value_matches_monte_carlo_returns_of_a_fixed_policy():
    th.manual_seed(0)
    sac = {
        "gamma": GAMMA,
        "ent_coef": ALPHA,
        "value_samples": 64,
        "learning_rate": 1e-3,
        "tau": 0.05,  # policy evaluation converges in a few thousand steps
        "batch_size": 1024,
        "policy_kwargs": {"net_arch": [64, 64]},
    }
    controller = SACController(SPACE, SPACE, sac, seeds=[0])
    controller.actor.flat.requires_grad_(False)  # a fixed policy: only the critic learns
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (20_000, 1)).astype(np.float32)
    a = rng.uniform(-1, 1, (20_000, 1)).astype(np.float32)
    x_next, reward = dynamics(x, a)
    controller.store(replay(x, a, reward, x_next, np.zeros(len(x), np.float32)))
    for rate in (1e-3, 1e-4):  # then a smaller step: twin-critic minimum biases noise low
        controller.critic_optimizer.lr = rate
        for _ in range(1_500):
            controller.update()
    starts = np.array([[-0.9], [-0.4], [0.0], [0.5], [1.0]], dtype=np.float32)
    estimate = controller.value(starts, np.zeros(len(starts), dtype=np.int64))
    soft, plain = monte_carlo(controller, starts, rollouts=2_000)
    print("soft value", estimate, "Monte Carlo soft", soft, "plain", plain)
    # Within 10% of the largest return: the minimum over SAC's twin critics biases the critic
    # low (measured: 0.1-0.5 below at the ends, 0.0-0.15 inside), so a tighter bound fails.
    assert np.abs(estimate - soft).max() < 0.1 * np.abs(soft).max()
    # ... and the entropy term is in it: nearer the soft returns than the plain ones everywhere.
    assert np.all(np.abs(estimate - soft) < np.abs(estimate - plain))


@pytest.mark.parametrize("ent_coef", ["auto_0.01", 0.1])
def test_gradient_steps_match_sb3_sac_train_on_the_same_minibatches(ent_coef, random_replay):
    """Five steps of the stacked learner (one seed) against stock SB3 (its own, unfused Adam)
    on the same minibatches and action noise; a large learning rate so that differences would
    show. SB3 draws its two noise tensors per step from the global generator in the order the
    learner draws them from its own, so seeding both alike gives the same noise."""
    rng = np.random.default_rng(1)
    obs_space = gym.spaces.Box(-1.0, 1.0, (5,), dtype=np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    n, seed = 512, 3
    rows = random_replay(rng, n, obs_dim=5, done_rate=0.1)
    sac = {"batch_size": 64, "learning_rate": 1e-2, "ent_coef": ent_coef}
    ours = SACController(obs_space, act_space, sac, seeds=[seed])
    reference = SAC(
        "MlpPolicy",
        _SpacesEnv(obs_space, act_space),
        learning_starts=0,
        seed=seed,
        device="cpu",
        **deepcopy(SAC_DEFAULTS | sac),  # SB3 writes into policy_kwargs
    )
    reference.set_logger(Logger(folder=None, output_formats=[]))  # configure() makes a folder
    ours.store(rows)
    buffer = reference.replay_buffer
    for name, column in [
        ("observations", rows.obs),
        ("next_observations", rows.next_obs),
        ("actions", rows.actions),
        ("rewards", rows.rewards),
        ("dones", rows.dones),
    ]:
        getattr(buffer, name)[:n, 0] = column
    buffer.pos = n
    indices = th.Generator().manual_seed(seed)  # the learner's minibatch stream

    def sb3_sample(size: int, env=None):
        index = th.randint(n, (size,), generator=indices).numpy()
        return reference.replay_buffer._get_samples(index)

    reference.replay_buffer.sample = sb3_sample
    start = ours.actor.flat.detach().clone(), ours.critic.flat.detach().clone()
    th.manual_seed(seed + 2**48)  # the learner's noise stream
    for _ in range(5):
        ours.update()
        reference.train(gradient_steps=1, batch_size=64)
    trained = SACController(obs_space, act_space, sac, seeds=[seed])
    trained.actor.load(0, 0, _actor_linears(reference.actor))
    for c, q in enumerate(reference.critic.q_networks):
        trained.critic.load(0, c, _linears(q))
    for mine, theirs, before in [
        (ours.actor.flat, trained.actor.flat, start[0]),
        (ours.critic.flat, trained.critic.flat, start[1]),
    ]:
        assert (mine != before).float().mean() > 0.9, "did not train"
        th.testing.assert_close(mine, theirs, rtol=1e-4, atol=1e-5)
    if ent_coef == "auto_0.01":
        th.testing.assert_close(ours.log_alpha, reference.log_ent_coef)


def test_minibatches_come_from_the_filled_part_of_a_wrapped_buffer():
    controller = SACController(SPACE, SPACE, {"buffer_size": 8, "batch_size": 4096}, seeds=[0])
    obs = np.arange(5, dtype=np.float32).reshape(-1, 1)
    controller.store(replay(obs, obs, obs[:, 0], obs, np.zeros(5)))
    assert set(controller.sample()[0][0, :, 0].tolist()) == {0, 1, 2, 3, 4}
    more = np.arange(5, 12, dtype=np.float32).reshape(-1, 1)  # wraps: 12 rows into 8 slots
    controller.store(replay(more, more, more[:, 0], more, np.zeros(7)))
    assert set(controller.sample()[0][0, :, 0].tolist()) == set(range(4, 12))


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ({"use_sde": True}, "use_sde"),
        ({"learning_rate": lambda left: 1e-3 * left}, "constant"),
        ({"target_update_interval": 2}, "target_update_interval"),
        ({"policy_kwargs": {"share_features_extractor": True}}, "share_features_extractor"),
    ],
)
def test_settings_the_update_does_not_cover_are_rejected(setting, message):
    with pytest.raises(SpecError, match=message):
        SACController(SPACE, SPACE, setting, seeds=[0])


def test_replay_writes_wrap_around_like_add():
    controller = SACController(SPACE, SPACE, {"buffer_size": 5}, seeds=[0])
    for start in (0, 3):
        obs = np.arange(start, start + 3, dtype=np.float32).reshape(-1, 1)
        controller.store(replay(obs, obs, obs[:, 0], obs + 0.5, np.zeros(3)))
    obs, _, _, next_obs, *_ = controller.transitions(0)
    assert controller.size[0] == 5 and controller._pos[0] == 1
    assert obs[:, 0].tolist() == [5, 1, 2, 3, 4]
    assert next_obs[:, 0].tolist() == [5.5, 1.5, 2.5, 3.5, 4.5]


def test_cooperative_critic_needs_sac():
    task = registry.task("pushbox")
    ccp = registry.method_class("cooperative-critic")({"eta": 0.5})
    with pytest.raises(SpecError, match="needs algorithm 'sac'"):
        train(task, ccp, (), Budget(steps=64, n_envs=2, n_steps=8), seed=0, progress=False)


def test_smoke_tiers_of_the_sac_suites_end_to_end(tmp_path):
    sac = tmp_path / "sac"
    assert main(["run", "pushbox-sac", "--tier", "smoke", "--out", str(sac), "--workers", "2"]) == 0
    runs = {read_manifest(r)["config"]["configuration"]: r for r in complete_runs(sac)}
    assert len(runs) == 10
    assert check.rule_gaps(sac) == []  # every method's boundary rule paid a crossing
    # eta = 1 is local: the same seeds give the same controllers and the same episodes.
    pd.testing.assert_frame_equal(
        pd.read_parquet(runs["CCP (SAC) eta=1.0"] / "episodes.parquet"),
        pd.read_parquet(runs["Local (SAC)"] / "episodes.parquet"),
    )
    assert not pd.read_parquet(runs["CCP (SAC) eta=0.0"] / "episodes.parquet").equals(
        pd.read_parquet(runs["Local (SAC)"] / "episodes.parquet")
    )
    gates = tmp_path / "gates"
    assert main(["run", "pushbox-gates", "--tier", "smoke", "--out", str(gates)]) == 0
    assert check.rule_gaps(gates) == []
    assert main(["report", str(sac), str(gates), "--out", str(tmp_path / "report")]) == 0
    report = (tmp_path / "report" / "report.md").read_text()
    assert "## pushbox-gates" in report and "better exit % [95% CI]" in report
    assert "- SAC: eta=0: success" in report
    # The gates suite runs its one chosen cooperative-critic with the contrast CCP - Local.
    assert "| CCP (SAC) \\[eta=0.25\\] | Local (SAC) | success % |" in report
    for figure in ("pushbox_eta.png", "pushbox-gates_training.png", "pushbox-gates_contrasts.png"):
        assert (tmp_path / "report" / "figures" / figure).exists()
    assert not (tmp_path / "report" / "figures" / "pushbox-gates_eta.png").exists()
    # The paper's SAC tables: cooperative-critic against eta, the exit choice on the pen scene.
    made = paper.write([sac, gates], tmp_path / "paper")
    tables = {p.stem: p.read_text() for p in made.tables}
    assert r"better exit \% [95\% CI]" in tables["gates-pushbox-gates-table2"]
    eta = tables["sac-pushbox-eta"]
    assert "\nSAC & 0 & " in eta and "\nSAC & 1 & " in eta and r"\textit{local}" in eta
    assert "gates-pushbox-gates-contrasts" in tables
    assert {"sac-pushbox-eta", "gates-pushbox-gates-contrasts"} <= {p.stem for p in made.figures}
    if shutil.which("latexmk") and shutil.which("pdftoppm"):
        assert paper.build_pdf(made.main).pages >= 3


@pytest.mark.parametrize(
    ("config", "message"),
    [
        ({"method": "local", "algorithm": "td3"}, "unknown algorithm 'td3'"),
        ({"method": "cooperative-critic"}, "needs algorithm = 'sac'"),
        ({"method": "local", "algorithm": "sac", "tasks": ["gridrooms-chain3"]}, "solved exactly"),
        ({"method": "local", "ppo": {"n_epochs": 10}, "tasks": ["gridrooms-chain3"]}, "exactly"),
        ({"method": "local", "ppo": 10}, "ppo must be a table"),
    ],
)
def test_suites_name_a_bad_algorithm(config, message):
    data = {"name": "x", "tasks": ["pushbox", "gridrooms-chain3"], "configuration": [config]}
    if "tasks" not in config:
        config["tasks"] = ["pushbox"]
    with pytest.raises(SpecError, match=message):
        suite.parse(data)


def test_a_configuration_lays_its_learner_settings_over_the_tiers():
    tier = {"steps": 10, "ppo": {"ent_coef": 0.005, "n_epochs": 5}}
    net = {"policy_kwargs": {"net_arch": [8]}}
    data = {
        "name": "x",
        "tasks": ["pushbox"],
        "tiers": {"smoke": tier},
        "configuration": [
            {"name": "a", "method": "local"},
            {"name": "b", "method": "single", "ppo": {"n_epochs": 10, "batch_size": 512}},
            {"name": "c", "method": "single", "ppo": net},
        ],
    }
    a, b, c = suite.parse(data).cells("smoke")
    assert a.budget["ppo"] == {"ent_coef": 0.005, "n_epochs": 5}
    assert b.budget["ppo"] == {"ent_coef": 0.005, "n_epochs": 10, "batch_size": 512}
    assert b.budget["steps"] == 10 and b.to_dict()["budget"] == b.budget  # in the manifest
    assert tier["ppo"] == {"ent_coef": 0.005, "n_epochs": 5}  # the tier is not changed
    tier["ppo"]["policy_kwargs"] = {"log_std_init": -1.0}  # tables merge key by key
    (c,) = [cell for cell in suite.parse(data).cells("smoke") if cell.configuration.name == "c"]
    assert c.budget["ppo"]["policy_kwargs"] == {"log_std_init": -1.0, "net_arch": [8]}


def test_cooperative_critic_runs_exactly_on_tabular_tasks_without_an_algorithm():
    data = {
        "name": "x",
        "tasks": ["gridrooms-chain3"],
        "configuration": [{"method": "cooperative-critic"}],
    }
    (config,) = suite.parse(data).cells_by_task["gridrooms-chain3"]
    assert config.algorithm is None and config.method == "cooperative-critic"
