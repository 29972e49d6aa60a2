"""Seed batching (opt-in): python -m pytest tests/benchmarks/test_bench_seed_batch.py -m benchmark
--benchmark-enable -s. What K seeds of one configuration trained together (stacked learners,
one vector env of K x n_envs slots) cost against one seed, all on one torch thread (as the
runner sets it for every run):

- one SAC gradient step of `SACController` for K = 1, 3, 5, 10 (push-box sizes, batch 256,
  64 x 64 networks): ms per update and per seed-update, against SB3's `SAC.train` per gradient
  step and against the floor, the update's matrix-product FLOPs over this core's `torch.bmm`
  rate (`_update_flops`); CPU time, best of 5 interleaved rounds;
- the time of training 10 seeds of Local (SAC) on push-box together against one seed, at the
  `pushbox-sac` nightly learner settings, with and without the value probe at the end (62,500
  probe states: in a short run a far larger share than in a sweep's);
- the same for PPO (`pushbox` nightly settings), against 10 seeds one after the other;
- Meta-World push (SAC, `metaworld` nightly settings), 1 seed against 5, each run split into
  env time (the vector env's building, resets and steps, timed inside the run) and the rest
  (learner, stream, probe).

Training runs print wall and CPU seconds (one process, one thread: equal on an idle machine;
on a shared one CPU time is the steadier figure, and the env / learner split uses it). The
1-seed run goes before and after the group's and counts as the mean of the two. Runs are
short, learning from the min(1000, steps / 4)-th region transition so that updates happen,
in whole chunks of the stream (n_envs x n_steps); the file takes about 5-8 minutes on 2
cores. BTBENCH_BENCH_SCALE (default 1) multiplies every step count; BTBENCH_BENCH_STEPS sets
the push-box SAC run's env steps per region (default 2048).
"""

import dataclasses
import os
import time

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure

from btbench import registry, suite
from btbench.sb3.budget import Budget
from btbench.sb3.learners import Replay, _SpacesEnv
from btbench.sb3.sac import SAC_DEFAULTS, SACController
from btbench.sb3.train import train_group

pytestmark = pytest.mark.benchmark

SCALE = float(os.environ.get("BTBENCH_BENCH_SCALE", "1"))
GROUPS = (1, 3, 5, 10)
REPLAY_ROWS = 20_000  # per member
GRADIENT_STEPS = max(int(100 * SCALE), 1)  # per round and learner
ROUNDS = 5
MATMULS = 200  # bmm calls per rate measurement
_COLUMNS = ("obs", "actions", "rewards", "next_obs", "dones")  # Replay's, in order


def _scaled(steps: int) -> int:
    return max(int(steps * SCALE), 1)


@pytest.fixture(autouse=True)
def one_thread():
    before = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(before)


# -- one gradient step


def _macs(sizes: list[int]) -> tuple[int, int]:
    """Multiply-adds per row of one forward pass of an MLP, and those of its first layer."""
    return sum(i * o for i, o in zip(sizes[:-1], sizes[1:], strict=True)), sizes[0] * sizes[1]


def _update_flops(controller: SACController) -> int:
    """Matrix-product FLOPs of one seed's SAC update (`SACController.update`), 2 per multiply-add
    (biases, activations, losses and Adam are not matrix products and not counted). Per row of
    the batch, with `actor` and `critic` the multiply-adds of one forward pass of one copy (sum
    of fan_in x fan_out over layers) and `*_first` those of the first layer:

    forward:   actor on obs (the actor loss's actions) and on next_obs (the target's) 2 actor;
               target critic on (next_obs, next action), critic on (obs, replay action) and on
               (obs, actor action), every copy: 3 copies critic
    backward of the critic loss: weight grads of every layer, input grads of every layer but
               the first (its input, replay data, needs none): copies (2 critic - critic_first)
    backward of the actor loss: through the critic with its parameters detached, input grads
               only, the first layer's included (the action needs one): copies critic; through
               the actor, weight grads and input grads but the first layer's: 2 actor -
               actor_first

    The entropy coefficient's step uses the actor's log-probabilities already computed (no
    matrix product). A forward layer of B rows, its weight grad and its input grad are each
    B x fan_in x fan_out multiply-adds. torch.utils.flop_counter.FlopCounterMode counts the same
    on one `update()` (38.5 MFLOP per seed at push-box's sizes)."""
    actor, actor_first = _macs(controller.actor.sizes)
    critic, critic_first = _macs(controller.critic.sizes)
    copies = controller.critic.copies
    forward = 2 * actor + 3 * copies * critic
    critic_backward = copies * (2 * critic - critic_first)
    actor_backward = copies * critic + 2 * actor - actor_first
    return 2 * controller.batch_size * (forward + critic_backward + actor_backward)


def _members(rows: Replay, k: int) -> Replay:
    """The same rows for each of k members."""
    tiled = {name: np.concatenate([getattr(rows, name)] * k) for name in _COLUMNS}
    return Replay(**tiled, members=np.repeat(np.arange(k), len(rows)))


def _matmul_rate(k: int, batch: int, width: int) -> float:
    """FLOP/s of torch.bmm on (k, batch, width) x (k, width, width)."""
    x, w = th.randn(k, batch, width), th.randn(k, width, width)
    out = th.empty(k, batch, width)
    t0 = time.process_time()
    for _ in range(MATMULS):
        th.bmm(x, w, out=out)
    return MATMULS * 2 * k * batch * width * width / (time.process_time() - t0)


def test_sac_gradient_step_per_seed(benchmark, random_replay):
    obs_space = gym.spaces.Box(-1.0, 1.0, (8,), dtype=np.float32)  # push-box's sizes
    act_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    rows = random_replay(np.random.default_rng(0), REPLAY_ROWS, obs_dim=8, done_rate=0.01)
    ours = {}
    for k in GROUPS:
        ours[k] = SACController(obs_space, act_space, {}, seeds=list(range(k)))
        ours[k].store(_members(rows, k))
    stock = SAC(
        "MlpPolicy",
        _SpacesEnv(obs_space, act_space),
        learning_starts=0,
        seed=0,
        device="cpu",
        **SAC_DEFAULTS,
    )
    stock.set_logger(configure(None, [""]))
    buffer = stock.replay_buffer
    for name, column in zip(
        ("observations", "actions", "rewards", "next_observations", "dones"),
        (getattr(rows, c) for c in _COLUMNS),
        strict=True,
    ):
        getattr(buffer, name)[:REPLAY_ROWS, 0] = column
    buffer.pos = REPLAY_ROWS
    batch, width = ours[1].batch_size, ours[1].critic.sizes[1]
    times = {k: [] for k in GROUPS} | {"SAC.train": []}
    rates = {k: [] for k in GROUPS}
    for _ in range(ROUNDS):  # interleaved: every learner sees the same machine load
        for k in GROUPS:
            t0 = time.process_time()
            for _ in range(GRADIENT_STEPS):
                ours[k].update()
            times[k].append((time.process_time() - t0) / GRADIENT_STEPS)
            rates[k].append(_matmul_rate(k, batch, width))
        t0 = time.process_time()
        stock.train(gradient_steps=GRADIENT_STEPS, batch_size=stock.batch_size)
        times["SAC.train"].append((time.process_time() - t0) / GRADIENT_STEPS)
    best = {name: min(values) * 1e3 for name, values in times.items()}  # ms CPU
    flops = _update_flops(ours[1])
    sb3 = best["SAC.train"]
    print(
        f"\nSAC gradient step, batch {batch}, 64 x 64, one thread: CPU ms, best of {ROUNDS} "
        f"rounds of {GRADIENT_STEPS} steps; {flops / 1e6:.1f} MFLOP of matrix products per "
        "seed-update"
    )
    print(f"{'SAC.train':>12}: {sb3:6.2f} ms per step")
    for k in GROUPS:
        rate = max(rates[k])
        floor = k * flops / rate * 1e3
        per_seed = best[k] / k
        print(
            f"{f'K = {k}':>12}: {best[k]:6.2f} ms per update, {per_seed:5.2f} per seed-update "
            f"({per_seed / sb3:4.2f} x SAC.train), {best[k] / floor:5.1f} x the floor "
            f"({floor:.2f} ms at {rate / 1e9:.1f} GFLOP/s bmm)"
        )
        benchmark.extra_info |= {
            f"K={k} ms per update": best[k],
            f"K={k} ms per seed-update": per_seed,
            f"K={k} vs SAC.train": per_seed / sb3,
            f"K={k} vs floor": best[k] / floor,
            f"K={k} bmm GFLOP/s": rate / 1e9,
        }
    benchmark.extra_info |= {"SAC.train ms per step": sb3, "MFLOP per seed-update": flops / 1e6}
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    assert all(ms > 0 for ms in best.values())


# -- training runs


def _budget(suite_name: str, steps: int) -> Budget:
    """The suite's nightly tier with `steps` per region, one value probe, and, on SAC, learning
    from the min(1000, steps / 4)-th region transition."""
    nightly = dict(suite.load(suite_name).tiers["nightly"])
    nightly.pop("seeds", None)
    if "sac" in nightly:
        nightly["sac"] = nightly["sac"] | {"learning_starts": min(1_000, steps // 4)}
    return Budget.from_dict(nightly | {"steps": steps, "checkpoints": 1})


def _steps_per_seed(task, budget: Budget) -> int:
    """Env steps each seed takes: the stream runs whole chunks of n_envs x n_steps."""
    chunk = budget.n_envs * budget.n_steps
    return -(-budget.steps * task.n_regions // chunk) * chunk


def _clocks() -> np.ndarray:
    return np.array([time.perf_counter(), time.process_time()])


def _train(task, budget: Budget, seeds: list[int], algorithm: str) -> np.ndarray:
    """(wall, CPU) seconds of training the seeds together."""
    method = registry.method_class("local")()
    t0 = _clocks()
    results = train_group(task, method, (), budget, seeds, progress=False, algorithm=algorithm)
    seconds = _clocks() - t0
    assert not any(isinstance(r, Exception) for r in results)
    return seconds


def _one_and_group(task, budget: Budget, k: int, algorithm: str) -> dict[int, np.ndarray]:
    """(wall, CPU) seconds of 1 seed and of k seeds together; the 1-seed run goes before and
    after the group's and counts as the mean of the two, so a drift of the machine's load
    between runs evens out."""
    before = _train(task, budget, [0], algorithm)
    group = _train(task, budget, list(range(k)), algorithm)
    after = _train(task, budget, [0], algorithm)
    return {1: (before + after) / 2, k: group}


def _report(name: str, task, budget: Budget, seconds: dict[int, np.ndarray]) -> dict:
    """Print both runs' times and the group's ratio to one seed; the figures for extra_info."""
    k, per_seed = max(seconds), _steps_per_seed(task, budget)
    ratio = seconds[k] / seconds[1]
    print(f"\n{name}, {per_seed} env steps per seed, one thread:")
    for n in (1, k):
        wall, cpu = seconds[n]
        print(
            f"{f'{n} seed(s)':>12}: {wall:6.1f} s wall, {cpu:6.1f} s CPU, "
            f"{n * per_seed / wall:5.0f} env steps/s"
        )
    print(f"{f'{k} / 1':>12}: {ratio[0]:.2f}x wall, {ratio[1]:.2f}x CPU")
    return {
        "1 seed wall s": seconds[1][0],
        "1 seed CPU s": seconds[1][1],
        f"{k} seeds wall s": seconds[k][0],
        f"{k} seeds CPU s": seconds[k][1],
        "ratio wall": ratio[0],
        "ratio CPU": ratio[1],
    }


def _probe_seconds(task, budget: Budget, k: int) -> float:
    """CPU seconds of one value probe of k members (`values_all` on the task's probe states,
    one controller standing in for the regions' controllers, which split the states)."""
    core = task.make_batch(1)
    spaces = (core.observation_space, core.action_space)
    controller = SACController(*spaces, budget.sac | {"gamma": task.gamma}, list(range(k)))
    probes = task.probe_observations()
    t0 = time.process_time()
    controller.values_all(probes)
    return time.process_time() - t0


def test_sac_seeds_wall_time_pushbox(benchmark):
    task = registry.task("pushbox")
    steps = int(os.environ.get("BTBENCH_BENCH_STEPS", _scaled(2_048)))
    budget = _budget("pushbox-sac", steps)
    k = 10
    seconds = _one_and_group(task, budget, k, "sac")
    figures = _report("Local (SAC) on pushbox, pushbox-sac nightly learner", task, budget, seconds)
    probe = {n: _probe_seconds(task, budget, n) for n in (1, k)}
    bare = (seconds[k][1] - probe[k]) / (seconds[1][1] - probe[1])
    print(
        f"{'':>12}  (goal: at most 3x, ideally 2x); the value probe at the end takes about "
        f"{probe[1]:.1f} and {probe[k]:.1f} s CPU: without it {bare:.2f}x CPU"
    )
    benchmark.extra_info |= figures | {
        "1 seed probe CPU s": probe[1],
        f"{k} seeds probe CPU s": probe[k],
        "ratio CPU without the probe": bare,
    }
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    assert all(min(s) > 0 for s in seconds.values())


def test_ppo_seed_batching_pushbox(benchmark):
    task = registry.task("pushbox")
    budget = _budget("pushbox", _scaled(2_048))
    k = 10
    seconds = _one_and_group(task, budget, k, "ppo")
    figures = _report("Local (PPO) on pushbox, pushbox nightly learner", task, budget, seconds)
    gain = k * seconds[1] / seconds[k]
    print(
        f"{'':>12}  {k} seeds one after the other (estimate: {k} x 1 seed) take "
        f"{k * seconds[1][0]:.1f} s wall: together is {gain[0]:.2f}x faster ({gain[1]:.2f}x CPU)"
    )
    benchmark.extra_info |= figures | {"gain wall": gain[0], "gain CPU": gain[1]}
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    assert all(min(s) > 0 for s in seconds.values())


class _TimedCore:
    """A task's vector env that adds the CPU seconds of its calls to `spent[0]`."""

    def __init__(self, core, spent: list[float]) -> None:
        self._core, self._spent = core, spent

    def __getattr__(self, name: str):
        attr = getattr(self._core, name)
        if name not in ("step", "reset", "observe"):
            return attr

        def timed(*args, **kwargs):
            t0 = time.process_time()
            try:
                return attr(*args, **kwargs)
            finally:
                self._spent[0] += time.process_time() - t0

        return timed


def _env_timed(task) -> tuple[object, list[float]]:
    """The task with its vector envs timed (built, reset, stepped, observed): the env's share
    of a training run, measured inside that run."""
    spent = [0.0]

    def make_batch(n: int):
        t0 = time.process_time()
        core = task.make_batch(n)
        spent[0] += time.process_time() - t0
        return _TimedCore(core, spent)

    return dataclasses.replace(task, make_batch=make_batch), spent


def test_metaworld_seed_batching(benchmark):
    task = registry.task("metaworld-push")
    budget = _budget("metaworld", _scaled(512))
    k = 5
    task.probe_observations()  # built once per process (cached): not in the first run's time
    seconds, env = {}, {}
    for n in (1, k):
        timed, spent = _env_timed(task)
        seconds[n] = _train(timed, budget, list(range(n)), "sac")
        env[n] = spent[0]
    name = "Local (SAC) on metaworld-push, metaworld nightly learner"
    figures = _report(name, task, budget, seconds)
    gain = k * seconds[1] / seconds[k]
    print(f"{'':>12}  together {gain[0]:.2f}x faster than one after the other ({gain[1]:.2f}x CPU)")
    for n in (1, k):
        cpu = seconds[n][1]
        rest = cpu - env[n]
        print(
            f"{f'{n} seed(s)':>12}: env (built, reset, stepped) {env[n]:6.1f} s CPU "
            f"({env[n] / cpu:4.0%}), learner, stream and probe {rest:6.1f} s ({rest / cpu:4.0%})"
        )
        figures |= {f"{n} seeds env CPU s": env[n], f"{n} seeds rest CPU s": rest}
    benchmark.extra_info |= figures | {"gain wall": gain[0], "gain CPU": gain[1]}
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    assert all(min(s) > 0 for s in seconds.values())
