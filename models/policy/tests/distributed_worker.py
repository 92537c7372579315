"""One rank of `test_distributed.py`'s two-process PPO (run under torchrun): a few updates of
the recipe's PPO on tiny settings, then what the test compares written to OUT/rank<r>.json."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

from gazepilot_policy import distributed

RANK = distributed.setup()

from gazepilot_policy import ppo
from gazepilot_policy.envsettings import EnvSettings
from gazepilot_policy.network import DepthEncoder, NetworkConfig, build


def main() -> None:
    out = Path(sys.argv[1])
    torch.set_num_threads(1)
    # Each rank starts from other weights: skrl's broadcast must make them rank 0's.
    torch.manual_seed(RANK.rank)
    config = NetworkConfig()
    actor, critic = build(config, DepthEncoder(config.depth_features))
    settings = ppo.PpoConfig(
        envs=2, threads=1, rollout=4, sequence_length=4, epochs=1, minibatches=1
    )
    agent, env = ppo.make_agent(actor, critic, settings, 7, EnvSettings(map=False), RANK)
    first = env.reset()[0].sum().item()  # skrl hands out the observations flattened
    start = [p.detach().clone() for p in actor.parameters()]
    curves = ppo.train(agent, env, settings, 5.0, 3 * 2 * 4 * RANK.world, ppo.Curves(), rank=RANK)
    params = torch.cat([p.detach().ravel() for p in actor.parameters()])
    moved = sum((p.detach() - s).abs().sum().item() for p, s in zip(actor.parameters(), start))
    (out / f"rank{RANK.rank}.json").write_text(
        json.dumps(
            {
                "params": params[:: max(1, params.numel() // 512)].tolist(),
                "moved": moved,
                "steps": curves.steps,
                "first_state": first,
            }
        )
    )
    distributed.teardown(RANK)


if __name__ == "__main__":
    main()
