"""Trains the active-camera policy: expert rollouts, the depth autoencoder, behaviour cloning,
DAgger, PPO, then the export the runtime embeds.

    python -m gazepilot_policy.train --run runs/main [--ppo-minutes 30] [--init export/weights.pt]

Every stage saves ``<run>/checkpoint.pt``; running the same command again resumes after the
last finished stage (PPO from its last update). ``--init`` warm-starts from committed weights
and skips the stages before DAgger. ``--export DIR`` writes policy.onnx, manifest.json,
parity.json and weights.pt there; curves go to ``<run>/curves.png``.

Under ``torchrun --nproc-per-node N`` the PPO stage runs on N processes (``distributed``), each
with the recipe's ``[ppo] envs`` of its own; the stages before it must be done (or ``--init``
given), and rank 0 alone saves, evaluates and exports.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import tomllib
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from . import distributed

# Before skrl (imported by ppo) would join torchrun's process group its own way.
RANK = distributed.setup()

from . import bc, dagger, depth_ae, expert, plots, ppo
from .envsettings import EnvSettings
from .evaluate import evaluate
from .export import export
from .network import DepthEncoder, NetworkConfig, build, reheaded

STAGES = ["expert", "depth", "bc", "dagger", "ppo"]


def _load_config(path: Path) -> dict[str, Any]:
    try:
        config = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise SystemExit(f"{path}: {e}") from e
    missing = [s for s in ("expert", "depth", "bc", "ppo", "eval") if s not in config]
    if missing:
        raise SystemExit(f"{path}: missing tables {missing}; see models/policy/recipe.toml")
    return config


def _ppo_config(table: dict[str, Any]) -> ppo.PpoConfig:
    known = ppo.PpoConfig.__dataclass_fields__
    unknown = sorted(set(table) - set(known) - {"seed"})
    if unknown:
        raise SystemExit(f"[ppo] {unknown}: unknown keys; expected some of {sorted(known)}")
    return ppo.PpoConfig(**{k: v for k, v in table.items() if k in known})


def _dagger_config(table: dict[str, Any]) -> dagger.DaggerConfig:
    known = dagger.DaggerConfig.__dataclass_fields__
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise SystemExit(f"[dagger] {unknown}: unknown keys; expected some of {sorted(known)}")
    return dagger.DaggerConfig(**table)


class Run:
    """The run directory: one checkpoint with whatever the finished stages produced."""

    def __init__(self, path: Path, writes: bool = True) -> None:
        """`writes` False (a torchrun rank but the first) reads the checkpoint, never saves."""
        self.path, self.writes = path, writes
        path.mkdir(parents=True, exist_ok=True)
        self.file = path / "checkpoint.pt"
        self.state: dict[str, Any] = (
            torch.load(self.file, weights_only=False) if self.file.exists() else {"done": []}
        )

    def done(self, stage: str) -> bool:
        return stage in self.state["done"]

    def save(self, stage: str | None = None, **items: Any) -> None:
        self.state.update(items)
        if stage is not None and stage not in self.state["done"]:
            self.state["done"].append(stage)
        if not self.writes:
            return
        tmp = self.file.with_suffix(".tmp")
        torch.save(self.state, tmp)
        tmp.replace(self.file)  # never a half-written checkpoint


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = Path(__file__).resolve().parent.parent
    parser.add_argument("--run", type=Path, required=True, help="run directory (resumable)")
    parser.add_argument("--config", type=Path, default=here / "recipe.toml")
    parser.add_argument("--init", type=Path, help="weights.pt to warm-start PPO from")
    parser.add_argument("--ppo-minutes", type=float, default=30.0)
    parser.add_argument("--ppo-steps", type=int, default=20_000_000)
    parser.add_argument("--export", type=Path, help="write the runtime's files here")
    parser.add_argument("--threads", type=int, default=2, help="torch's CPU threads")
    args = parser.parse_args()
    if args.ppo_minutes < 0:
        raise SystemExit(f"--ppo-minutes {args.ppo_minutes}: expected at least 0")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    config = _load_config(args.config)
    settings = EnvSettings.from_table(config.get("env", {}))
    try:
        net_config = NetworkConfig.from_table(config.get("network", {}))
    except (ValueError, TypeError) as e:
        raise SystemExit(f"{args.config}: {e}") from e
    if net_config.camera_bins is not None and args.ppo_minutes > 0:
        raise SystemExit(
            f"{args.config}: [network] camera_bins {list(net_config.camera_bins)} with "
            f"--ppo-minutes {args.ppo_minutes}: PPO trains the regression camera head only; "
            f"give --ppo-minutes 0 or drop camera_bins"
        )
    run = Run(args.run, writes=RANK.main)
    timings: dict[str, float] = run.state.setdefault("wall_s", {})

    if args.init is not None and not run.done("bc"):
        weights = torch.load(args.init, weights_only=False)
        # The recipe's camera head on the init's trunk (a new kind of head starts afresh).
        weights["actor"] = reheaded(weights["actor"], net_config)
        weights["network"] = net_config.table()
        run.save(weights=weights, init_from=str(args.init), done=["expert", "depth", "bc"])

    def stage(name: str) -> float:
        print(f"== {name}", flush=True)
        return time.perf_counter()

    dagger_config = _dagger_config(config.get("dagger", {"iterations": 0}))
    cloned = run.done("bc") and (dagger_config.iterations == 0 or run.done("dagger"))
    if RANK.distributed and not cloned:
        raise SystemExit(
            "torchrun runs the PPO stage only: run the stages before it in one process first, "
            "or give --init weights with [dagger] iterations = 0"
        )

    rollouts = None
    if not run.done("depth") or not run.done("bc"):
        t = stage("expert")
        e = config["expert"]
        rollouts = expert.collect(
            e["envs"], e["steps"], e["seed"], args.threads, e["action_noise"], settings=settings
        )
        ended = rollouts.done.sum()
        print(
            f"expert: {rollouts.steps} steps, {ended} episodes ended, "
            f"{rollouts.success.sum() / max(ended, 1):.0%} reached the goal"
        )
        timings["expert"] = time.perf_counter() - t

    if not run.done("depth"):
        t = stage("depth autoencoder")
        d = config["depth"]
        frames = rollouts.depth.reshape(-1, *rollouts.depth.shape[2:])
        fit = depth_ae.train(frames, d["features"], d["epochs"])
        print(
            f"depth: reconstruction MSE {fit.train_mse:.5f} train, {fit.held_out_mse:.5f} held out"
        )
        plots.depth_samples(fit.samples, run.path / "depth-reconstruction.png")
        timings["depth"] = time.perf_counter() - t
        run.save(
            "depth",
            depth_encoder=fit.encoder.state_dict(),
            depth_fit={"train_mse": fit.train_mse, "held_out_mse": fit.held_out_mse},
        )

    depth = DepthEncoder(net_config.depth_features)
    depth.load_state_dict(
        run.state["weights"]["depth"] if "weights" in run.state else run.state["depth_encoder"]
    )
    actor, critic = build(net_config, depth)

    if not run.done("bc"):
        t = stage("behaviour cloning")
        b = config["bc"]
        fit = bc.train(
            actor,
            critic,
            rollouts,
            b["epochs"],
            config["ppo"]["gamma"],
            b["sequence"],
            b["batch"],
            b["lr"],
            action_weights=b.get("action_weights"),
        )
        print(
            f"bc: action loss {fit.actor_mse[-1]:.4f} train (weighted by [bc] action_weights), "
            f"action MSE {fit.held_out_actor_mse:.4f} held out"
        )
        timings["bc"] = time.perf_counter() - t
        # Kept apart from `weights`, which PPO overwrites: a PPO sitting can start over from it.
        bc_weights = _weights(actor, critic)
        run.save("bc", weights=bc_weights, bc_weights=bc_weights, bc_fit=asdict(fit))

    weights = run.state["weights"]
    actor.load_state_dict(weights["actor"])
    critic.load_state_dict(weights["critic"])

    if not run.done("dagger") and dagger_config.iterations > 0:
        t = stage("dagger")
        b = config["bc"]
        rounds = dagger.train(
            actor,
            critic,
            dagger_config,
            config["ppo"]["gamma"],
            b,
            args.threads,
            [rollouts] if rollouts is not None else None,
            settings=settings,
        )
        timings["dagger"] = time.perf_counter() - t
        run.save("dagger", weights=_weights(actor, critic), dagger=[asdict(r) for r in rounds])
    del rollouts
    p = config["ppo"]
    ppo_config = _ppo_config(p)
    if not run.done("ppo") and args.ppo_minutes > 0:
        t = stage("ppo (skrl PPO_RNN)")
        agent, env = ppo.make_agent(
            actor,
            critic,
            ppo_config,
            p["seed"] + len(run.state.get("curves", {}).get("steps", [])),
            settings,
            RANK,
        )
        if "agent" in run.state:
            agent.policy.load_state_dict(run.state["agent"]["policy"])
            agent.value.load_state_dict(run.state["agent"]["value"])
            agent.optimizer.load_state_dict(run.state["agent"]["optimizer"])
        curves = ppo.Curves(**run.state.get("curves", {}))
        last_save = [time.perf_counter()]

        def on_update(c: ppo.Curves) -> None:
            # A checkpoint every two minutes of training, so a killed sitting loses little.
            if RANK.main and time.perf_counter() - last_save[0] > 120:
                _save_ppo(run, agent, actor, critic, c)
                plots.curves(c, run.path / "curves.png")
                last_save[0] = time.perf_counter()

        ppo.train(agent, env, ppo_config, args.ppo_minutes, args.ppo_steps, curves, on_update, RANK)
        timings["ppo"] = timings.get("ppo", 0.0) + time.perf_counter() - t
        _save_ppo(run, agent, actor, critic, curves)
        if not RANK.main:
            distributed.teardown(RANK)
            return
        plots.curves(curves, run.path / "curves.png")

    t = stage("evaluate")
    ev = config["eval"]
    result = evaluate(actor, ev["episodes"], ev["seed"], args.threads, settings=settings)
    print(json.dumps(result))
    run.save(evaluation=result)
    timings["evaluate"] = time.perf_counter() - t

    if args.export is not None:
        parity, camera_limits = _parity_observations(ev["seed"], settings)
        curves = run.state.get("curves", {})
        ppo_steps = curves["steps"][-1] if curves.get("steps") else 0
        stages = [s for s in STAGES if run.done(s) or (s == "expert" and run.done("bc"))]
        trained = {
            "stages": stages + (["ppo"] if ppo_steps else []),
            "init_from": run.state.get("init_from"),
            "ppo_env_steps": ppo_steps,
            "wall_s": {k: round(v, 1) for k, v in timings.items()},
            "machine": f"{_cpu()}, torch threads {args.threads}, processes {RANK.world}",
            "env": settings.kwargs(),
            "evaluation": result,
        }
        path = export(actor, args.export, parity, trained, camera_limits)
        torch.save(_weights(actor, critic), args.export / "weights.pt")
        print(f"exported {path}")
    distributed.teardown(RANK)


def _cpu() -> str:
    """The CPU's model name (Linux), else the architecture."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


def _weights(actor: torch.nn.Module, critic: torch.nn.Module) -> dict[str, Any]:
    return {
        "actor": actor.state_dict(),
        "critic": critic.state_dict(),
        "depth": actor.depth.state_dict(),
        "network": actor.config.table(),
    }


def _save_ppo(run: Run, agent: Any, actor: Any, critic: Any, curves: ppo.Curves) -> None:
    run.save(
        weights=_weights(actor, critic),
        agent={
            "policy": agent.policy.state_dict(),
            "value": agent.value.state_dict(),
            "optimizer": agent.optimizer.state_dict(),
        },
        curves=asdict(curves),
    )


def _parity_observations(
    seed: int, settings: EnvSettings
) -> tuple[list[dict[str, np.ndarray]], tuple[float, float]]:
    """Three consecutive observations of the expert's flight, and the env's gimbal range."""
    from gazepilot_env import GazepilotVectorEnv

    env = GazepilotVectorEnv(1, seed=seed, **settings.kwargs())
    obs, _ = env.reset()
    out = []
    for _ in range(3):
        out.append({k: v[0].copy() for k, v in obs.items()})
        obs, *_ = env.step(env.expert_actions())
    return out, env.camera_limits_deg


if __name__ == "__main__":
    main()
