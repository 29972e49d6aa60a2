"""Hand-overs to a given controller on a two-region Meta-World task (push, drawer-open): where
evaluation episodes stall.

    python results/calibration/metaworld_handover.py RUN_DIR [RUN_DIR ...] [--episodes N]

Each RUN_DIR is a finished run of one task (`metaworld-push` or `metaworld-drawer-open`) with a
given controller in its last region, called Push below (Local / VF + Scripted or + Degraded; its
`models/reach.zip` and the last region's critic, `models/push.zip` or `models/pull.zip`, are
read). For each run it replays the composed policy deterministically on the evaluation layouts
and prints the share of episodes that enter Push, the share of those that cross back into Reach,
the success rate and the median closest approach of the tool centre to the object; and, at the
states where the scripted expert itself enters Push (the expert in both regions), the given
critic's value (what vf-chained's Reach is paid for a hand-over there) beside the run's given
controller's discounted Push-region return from them (Monte Carlo, the Table I pattern: step
cost + progress, +1 on success, -1 on a backward crossing).
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO, SAC

from btbench import registry
from btbench.sb3.run import EVAL_SEED
from btbench.tasks.metaworld.env import tcp_to_object
from btbench.tasks.metaworld.thresholds import threshold

REACH, PUSH = 0, 1
HORIZON = 200


def rollout(task, act_reach, act_push, n: int):
    """Deterministic episodes on the evaluation layouts; per episode: entered Push, crossed
    back, success, closest approach, and the first Push observation with the discounted
    Push-region return from there."""
    core = task.make_batch(n)
    obs = core.reset(np.arange(n), [EVAL_SEED + k for k in range(n)])
    done = np.zeros(n, bool)
    entered, back, success = (np.zeros(n, bool) for _ in range(3))
    closest = np.full(n, np.inf)
    entry_obs = np.zeros_like(obs)
    ret, discount = np.zeros(n), np.ones(n)
    counting = np.zeros(n, bool)  # inside the first Push episode
    for _ in range(HORIZON):
        region = task.region_of(obs)
        first = ~done & ~entered & (region == PUSH)
        entry_obs[first] = obs[first]
        entered |= first
        counting |= first
        closest = np.where(done, closest, np.minimum(closest, tcp_to_object(obs)))
        actions = np.zeros((n, *core.action_space.shape), np.float32)
        for r, act in ((REACH, act_reach), (PUSH, act_push)):
            pick = (region == r) & ~done
            if pick.any():
                actions[pick] = act(obs[pick])
        obs, _, terminated, truncated, info = core.step(actions)
        obs = core.observe()
        crossed_back = ~done & entered & (task.region_of(obs) == REACH)
        reward = (
            task.region_rewards[task.region_order[PUSH]](info)
            + task.success_reward * info["is_success"]
            + task.failure_reward * crossed_back
        )
        ret += np.where(counting, discount * reward, 0.0)
        discount = np.where(counting, discount * task.gamma, discount)
        back |= crossed_back
        success |= ~done & info["is_success"]
        counting &= ~(terminated | truncated | crossed_back)
        done |= terminated | truncated
    return entered, back, success, closest, entry_obs, ret


def _deterministic(model: SAC):
    return lambda obs: model.predict(obs, deterministic=True)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, default=50)
    args = parser.parse_args()
    warnings.filterwarnings("ignore", message=".*Constant.*")
    torch.set_num_threads(1)
    configs = {run: json.loads((run / "manifest.json").read_text())["config"] for run in args.runs}
    names = {config["task"] for config in configs.values()}
    if len(names) != 1:
        parser.error(f"the runs are of several tasks ({', '.join(sorted(names))}); give one task's")
    task = registry.task(names.pop())
    if len(task.region_order) != 2:
        parser.error(f"{task.name} has {len(task.region_order)} regions; this script reads two")
    last = task.region_order[PUSH]
    env_name = task.env_kwargs["env_name"]
    n = args.episodes
    expert = task.given(("scripted-reach", f"scripted-{last}"))
    entered, _, _, _, entry_obs, ret = rollout(task, expert[REACH].act, expert[PUSH].act, n)
    entries = entry_obs[entered]
    print(
        f"{task.name}, threshold {threshold(env_name)} m, {n} evaluation layouts; "
        f"the expert in both regions enters {last!r} on {entered.sum()}, and its discounted "
        f"{last!r} return from there is {ret[entered].mean():.3f} [{ret[entered].min():.3f}, "
        f"{ret[entered].max():.3f}]"
    )
    print(
        "| run | V_given at the expert's entries | the given's return from there "
        f"| enter {last!r} % | of those cross back % | success % | median closest approach m |"
    )
    print("|---|---|---|---|---|---|---|")
    truths = {}  # given names -> the given's return from the expert's entries (one rollout each)
    for run, config in configs.items():
        reach = SAC.load(run / "models" / "reach.zip", device="cpu")
        critic = PPO.load(run / "models" / f"{last}.zip", device="cpu")
        given = tuple(config["given"])
        push = task.given(given)[PUSH]
        with torch.no_grad():
            v = critic.policy.predict_values(torch.as_tensor(entries)).numpy().ravel()
        if given not in truths:
            reached, _, _, _, _, ret = rollout(task, expert[REACH].act, push.act, n)
            truths[given] = ret[reached].mean()
        entered, back, success, closest, _, _ = rollout(task, _deterministic(reach), push.act, n)
        crossed_back = 100 * back[entered].mean() if entered.any() else 0.0
        print(
            f"| {config['configuration']} seed {config['seed']} | {v.mean():.3f} | "
            f"{truths[given]:.3f} | "
            f"{100 * entered.mean():.0f} | {crossed_back:.0f} | "
            f"{100 * success.mean():.0f} | {np.median(closest):.3f} |"
        )


if __name__ == "__main__":
    main()
