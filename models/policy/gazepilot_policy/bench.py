"""How fast the recipe's PPO runs here: env steps a second, and the share of the learner.

    python -m gazepilot_policy.bench [--steps 16384] [--threads 2]

Runs the recipe's PPO loop (`ppo.train`, the recipe's settings) from the committed weights
(`export/weights.pt`) for `--steps` env steps and prints the rate, the time spent stepping the
env and the time spent in PPO's updates. Nothing is saved.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import torch

from . import ppo
from .network import DepthEncoder, NetworkConfig, build

EXPORT = Path(__file__).resolve().parent.parent / "export"


def _timed(method: Any, total: list[float]) -> Any:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        started = time.perf_counter()
        result = method(*args, **kwargs)
        total[0] += time.perf_counter() - started
        return result

    return wrapper


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=16384, help="env steps (64 per step)")
    parser.add_argument("--threads", type=int, default=2, help="torch's and the env's threads")
    args = parser.parse_args()
    if args.steps < 2048:
        raise SystemExit(f"--steps {args.steps}: expected at least 2048 (one update)")
    torch.set_num_threads(args.threads)
    weights = torch.load(EXPORT / "weights.pt", weights_only=False)
    config = NetworkConfig()
    depth = DepthEncoder(config.depth_features)
    depth.load_state_dict(weights["depth"])
    actor, critic = build(config, depth)
    actor.load_state_dict(weights["actor"])
    critic.load_state_dict(weights["critic"])
    settings = ppo.PpoConfig(threads=args.threads)
    agent, env = ppo.make_agent(actor, critic, settings, seed=1234)
    env_s, update_s = [0.0], [0.0]
    env.step = _timed(env.step, env_s)
    agent.update = _timed(agent.update, update_s)
    curves = ppo.train(agent, env, settings, 60.0, args.steps, ppo.Curves())
    steps, wall = curves.steps[-1], curves.wall_s[-1]
    print(
        f"{steps} env steps in {wall:.1f} s: {steps / wall:.0f} steps/s; "
        f"env {env_s[0]:.1f} s ({env_s[0] / wall:.0%}), updates {update_s[0]:.1f} s "
        f"({update_s[0] / wall:.0%}), the rest (acting, recording) {wall - env_s[0] - update_s[0]:.1f} s"
    )


if __name__ == "__main__":
    main()
