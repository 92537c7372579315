"""How fast the recipe's PPO runs here: env steps a second, and the share of the learner.

    python -m gazepilot_policy.bench [--steps 16384] [--threads 2] [--epochs 4] ...
    torchrun --nproc-per-node 2 -m gazepilot_policy.bench --threads 1

Runs the recipe's PPO loop (`ppo.train`, the recipe's settings unless a flag changes one) from
the committed weights (`export/weights.pt`) for `--steps` env steps (of all processes together
under torchrun) and prints the rate, the time spent stepping the env and the time spent in PPO's
updates. Nothing is saved.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import tomllib
from pathlib import Path
from typing import Any

import torch

from . import distributed

# Before skrl (imported by ppo) would join torchrun's process group its own way.
RANK = distributed.setup()

from . import ppo
from .envsettings import EnvSettings
from .network import NetworkConfig, from_weights, reheaded

HERE = Path(__file__).resolve().parent.parent
EXPORT = HERE / "export"


def _timed(method: Any, total: list[float]) -> Any:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        started = time.perf_counter()
        result = method(*args, **kwargs)
        total[0] += time.perf_counter() - started
        return result

    return wrapper


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=16384, help="env steps, all processes")
    parser.add_argument("--threads", type=int, default=2, help="torch's and the env's threads")
    parser.add_argument("--envs", type=int, help="environments per process")
    parser.add_argument("--epochs", type=int, help="PPO epochs per update")
    parser.add_argument("--minibatches", type=int, help="minibatches per epoch")
    parser.add_argument(
        "--shared-trunk", action="store_true", help="one trunk for actor and critic"
    )
    parser.add_argument("--no-map", action="store_true", help="the env without the map")
    parser.add_argument("--map-ray-stride", type=int, help="every n-th depth cell into the map")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    recipe = tomllib.loads((HERE / "recipe.toml").read_text())
    table = {k: v for k, v in recipe["ppo"].items() if k != "seed"}
    table["threads"] = args.threads
    for key in ("envs", "epochs", "minibatches"):
        if getattr(args, key) is not None:
            table[key] = getattr(args, key)
    if args.shared_trunk:
        table["shared_trunk"] = True
    settings = ppo.PpoConfig(**table)
    batch = settings.envs * settings.rollout * RANK.world
    if args.steps < batch:
        raise SystemExit(f"--steps {args.steps}: expected at least {batch} (one update)")
    # The recipe's [env], validated as train.py does, with the flags' changes on top.
    env_settings = EnvSettings.from_table(recipe.get("env", {}))
    if args.no_map:
        env_settings = dataclasses.replace(env_settings, map=False)
    if args.map_ray_stride:
        env_settings = dataclasses.replace(env_settings, map_ray_stride=args.map_ray_stride)
    weights = torch.load(EXPORT / "weights.pt", weights_only=False)
    # PPO trains the regression head: the committed trunk with one (the same cost either way).
    weights = {**weights, "actor": reheaded(weights["actor"], NetworkConfig()), "network": {}}
    actor, critic = from_weights(weights)
    agent, env = ppo.make_agent(actor, critic, settings, 1234, env_settings, RANK)
    env_s, update_s = [0.0], [0.0]
    env.step = _timed(env.step, env_s)
    agent.update = _timed(agent.update, update_s)
    curves = ppo.train(agent, env, settings, 60.0, args.steps, ppo.Curves(), rank=RANK)
    steps, wall = curves.steps[-1], curves.wall_s[-1]
    if RANK.main:
        print(
            f"{steps} env steps in {wall:.1f} s: {steps / wall:.0f} steps/s "
            f"({RANK.world} process(es), {args.threads} thread(s) each, {settings.envs} envs, "
            f"{settings.epochs} epochs x {settings.minibatches} minibatches, "
            f"shared trunk {settings.shared_trunk}, env {env_settings}); "
            f"env {env_s[0]:.1f} s ({env_s[0] / wall:.0%}), updates {update_s[0]:.1f} s "
            f"({update_s[0] / wall:.0%}), the rest (acting, recording) "
            f"{wall - env_s[0] - update_s[0]:.1f} s"
        )
    distributed.teardown(RANK)


if __name__ == "__main__":
    main()
