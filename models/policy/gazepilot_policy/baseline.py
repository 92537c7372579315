"""The reactive expert's baseline in the training environment: how often it reaches the goal.

    python -m gazepilot_policy.baseline --episodes 100 [--world random] [--envs 2] [--threads 2]

Flies the reactive policy (`expert_actions()`) through whole episodes (the first episodes of every
environment, so a fixed set of seeds) and prints the success
rate (arrivals within the sim's goal radius, which end an episode), the crash rate (episodes with
a collision, which the flight goes on after), the mean return and the environment steps a
second. A learned policy has to beat these numbers.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
from gazepilot_env import GazepilotVectorEnv


@dataclass
class Baseline:
    world: str
    episodes: int
    success_rate: float
    crash_rate: float
    mean_return: float
    steps_per_s: float


def fly_episodes(
    env: GazepilotVectorEnv,
    episodes: int,
    act: Callable[[dict[str, np.ndarray], np.ndarray], np.ndarray],
) -> dict[str, float]:
    """Flies `act` through the first episodes of every env (`episodes` in all, as evenly as
    they divide): a fixed set of seeds, not the first episodes to end (those would be the short
    ones, the arrivals).
    `act(observations, starts)` gets, beside the observations, which envs began a new episode
    with them (a recurrent policy starts its state over there). Returns the success and
    collision rates, the mean return, the mean h per step and the env
    steps taken."""
    obs, _ = env.reset()
    n = env.num_envs
    per_env = -(-episodes // n)
    returns, h_sum, steps = np.zeros(n), np.zeros(n), np.zeros(n)
    crashed = np.zeros(n, np.bool_)
    ended: list[list[tuple[bool, bool, float, float]]] = [[] for _ in range(n)]
    calls, starts = 0, np.ones(n, np.bool_)
    while min(len(e) for e in ended) < per_env:
        obs, reward, terminated, truncated, info = env.step(act(obs, starts))
        starts = terminated | truncated
        calls += 1
        returns += reward
        h_sum += info["heatmap_reward"]
        steps += 1
        crashed |= info["collision"]
        for i in np.flatnonzero(terminated | truncated):
            success = bool(info["success"][i])
            ended[i].append((success, bool(crashed[i]), returns[i], h_sum[i] / steps[i]))
            returns[i] = h_sum[i] = steps[i] = 0.0
            crashed[i] = False
        if sum(len(e) for e in ended) % 10 == 0 and (terminated | truncated).any():
            print(f"  {sum(len(e) for e in ended)} episodes", flush=True)
    # Every env's first episode, then every env's second, ...: `episodes` of them.
    rows = np.array([e[k] for k in range(per_env) for e in ended][:episodes], np.float64)
    return {
        "episodes": len(rows),
        "success": float(rows[:, 0].mean()),
        "collisions": float(rows[:, 1].mean()),
        "mean_return": float(rows[:, 2].mean()),
        "mean_h": float(rows[:, 3].mean()),
        "env_steps": calls * n,
    }


def run(
    episodes: int, world: str = "random", envs: int = 2, threads: int = 2, seed: int = 0
) -> Baseline:
    if episodes < 1:
        raise ValueError(f"--episodes {episodes}: expected at least 1")
    env = GazepilotVectorEnv(envs, seed=seed, threads=threads, world=world)
    started = time.perf_counter()
    result = fly_episodes(env, episodes, lambda _obs, _starts: env.expert_actions())
    elapsed = time.perf_counter() - started
    return Baseline(
        world=world,
        episodes=int(result["episodes"]),
        success_rate=result["success"],
        crash_rate=result["collisions"],
        mean_return=result["mean_return"],
        steps_per_s=result["env_steps"] / elapsed,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--world", default="random", help="random, or a named test layout")
    parser.add_argument("--envs", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    result = run(args.episodes, args.world, args.envs, args.threads, args.seed)
    if args.json:
        print(json.dumps(asdict(result)))
    else:
        print(
            f"reactive expert, {result.world}, {result.episodes} episodes: "
            f"success {result.success_rate:.0%}, crashes {result.crash_rate:.0%}, "
            f"mean return {result.mean_return:.2f}, {result.steps_per_s:.0f} env steps/s"
        )


if __name__ == "__main__":
    main()
