"""The reactive expert's baseline in the training environment: how often it reaches the goal.

    python -m gazepilot_policy.baseline --episodes 100 [--world random] [--envs 2] [--threads 2]

Flies the reactive policy (`expert_actions()`) through whole episodes and prints the success
rate (within 1 m of the goal at the end of the 15 s), the crash rate, the mean return and the
environment steps a second. A learned policy has to beat these numbers.
"""

from __future__ import annotations

import argparse
import json
import time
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


def run(
    episodes: int, world: str = "random", envs: int = 2, threads: int = 2, seed: int = 0
) -> Baseline:
    if episodes < 1:
        raise ValueError(f"--episodes {episodes}: expected at least 1")
    env = GazepilotVectorEnv(envs, seed=seed, threads=threads, world=world)
    env.reset()
    returns = np.zeros(envs, np.float64)
    finished: list[tuple[bool, bool, float]] = []
    steps, started = 0, time.perf_counter()
    while len(finished) < episodes:
        _, reward, terminated, truncated, info = env.step(env.expert_actions())
        steps += envs
        returns += reward
        for i in np.flatnonzero(terminated | truncated):
            finished.append((bool(info["success"][i]), bool(terminated[i]), float(returns[i])))
            returns[i] = 0.0
            if len(finished) % 10 == 0:
                print(f"  {len(finished)} episodes", flush=True)
    finished = finished[:episodes]
    elapsed = time.perf_counter() - started
    return Baseline(
        world=world,
        episodes=episodes,
        success_rate=sum(s for s, _, _ in finished) / episodes,
        crash_rate=sum(c for _, c, _ in finished) / episodes,
        mean_return=float(np.mean([r for _, _, r in finished])),
        steps_per_s=steps / elapsed,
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
