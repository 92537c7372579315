"""The camera head that picks among evenly spaced angles (``[network] camera_bins``)."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch
from onnx_parity import worst_difference

from gazepilot_policy import bc, ppo
from gazepilot_policy.export import export
from gazepilot_policy.network import (
    BODY_DIM,
    DepthEncoder,
    NetworkConfig,
    angle_bins,
    build,
    from_weights,
    likeliest_angle,
    reheaded,
)

BINS = NetworkConfig(camera_bins=(5, 9))
HERE = Path(__file__).resolve().parent.parent


def nets(config: NetworkConfig, seed: int = 0):
    torch.manual_seed(seed)
    return build(config, DepthEncoder(config.depth_features))


def test_the_grids_angles_map_to_their_bins_and_back() -> None:
    grid = torch.linspace(-1.0, 1.0, 9)
    assert angle_bins(grid, 9).tolist() == list(range(9))
    # Between two angles, the nearer one; beyond the range, the end.
    assert angle_bins(torch.tensor([-0.9, 0.13, 1.7]), 9).tolist() == [0, 5, 8]
    one_hot = torch.eye(9) * 3.0
    assert torch.allclose(likeliest_angle(one_hot).squeeze(-1), grid)


def test_cloning_a_two_sided_camera_picks_a_side_where_regression_averages_them() -> None:
    """The expert looks hard left or hard right, unpredictably: the squared error's best answer
    is the middle, which the expert never looks at; the bins' answer is one of the ends."""
    g = torch.Generator().manual_seed(3)
    hiddens = torch.randn(512, 64, generator=g)
    expert = torch.zeros(512, 6)
    expert[:, 5] = torch.where(torch.rand(512, generator=g) < 0.6, 1.0, -1.0)
    weights = torch.ones(6)
    yaws = {}
    for name, config in (("regression", NetworkConfig()), ("bins", BINS)):
        actor, _ = nets(config)
        optimiser = torch.optim.Adam(actor.head.parameters(), lr=1e-2)
        for _ in range(300):
            loss = bc.actor_loss_of(actor, hiddens, expert, weights)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        with torch.no_grad():
            yaws[name] = actor.output(hiddens)[:, 5]
    assert yaws["regression"].abs().mean() < 0.5
    assert (yaws["bins"].abs() == 1.0).float().mean() > 0.9


def test_a_new_kind_of_head_keeps_the_trunk_and_the_bodys_rows() -> None:
    regression, _ = nets(NetworkConfig(), seed=1)
    state = regression.state_dict()
    binned = reheaded(state, BINS)
    assert binned["head.weight"].shape == (BODY_DIM + 14, 64)
    assert torch.equal(binned["head.weight"][:BODY_DIM], state["head.weight"][:BODY_DIM])
    assert torch.equal(binned["gru.weight_ih"], state["gru.weight_ih"])
    actor, _ = nets(BINS)
    actor.load_state_dict(binned)
    back = reheaded(binned, NetworkConfig())
    assert back["head.weight"].shape == (6, 64)
    assert reheaded(state, NetworkConfig()) is state


def test_weights_files_name_their_head_and_older_files_hold_the_regression_head() -> None:
    actor, critic = nets(BINS, seed=2)
    weights = {
        "actor": actor.state_dict(),
        "critic": critic.state_dict(),
        "depth": actor.depth.state_dict(),
        "network": BINS.table(),
    }
    loaded, _ = from_weights(weights)
    assert loaded.config.camera_bins == (5, 9)
    plain, plain_critic = nets(NetworkConfig(), seed=2)
    old = {"actor": plain.state_dict(), "critic": plain_critic.state_dict(),
           "depth": plain.depth.state_dict()}  # fmt: skip
    assert from_weights(old)[0].config.camera_bins is None


def test_bad_camera_bins_are_named() -> None:
    with pytest.raises(ValueError, match=r"camera_bins \(1, 9\)"):
        NetworkConfig(camera_bins=(1, 9))
    with pytest.raises(ValueError, match="unknown keys"):
        NetworkConfig.from_table({"camera_bin": [5, 9]})


def test_a_binned_export_picks_the_same_angles_in_onnxruntime(tmp_path: Path) -> None:
    actor, _ = nets(BINS, seed=4)
    g = torch.Generator().manual_seed(5)
    parity = [
        {
            "heatmap": torch.rand(54, 96, generator=g).numpy(),
            "depth": torch.rand(54, 96, generator=g).numpy(),
            "occupancy": torch.rand(2, 64, 64, generator=g).round().numpy(),
            "state": torch.randn(10, generator=g).numpy(),
        }
        for _ in range(3)
    ]
    export(actor, tmp_path, parity, trained={"stages": []}, camera_limits_deg=(60.0, 45.0))
    session = ort.InferenceSession(str(tmp_path / "policy.onnx"))
    assert worst_difference(tmp_path / "parity.json", session) < 1e-4
    for step in json.loads((tmp_path / "parity.json").read_text())["steps"]:
        # The camera picks angles of the grid: pitch one of 5 (halves), yaw one of 9 (quarters).
        assert step["action"][4] * 2 == round(step["action"][4] * 2)
        assert step["action"][5] * 4 == round(step["action"][5] * 4)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["network"] == {"camera_bins": [5, 9]}


def test_ppo_refuses_a_binned_camera_and_names_the_way_out() -> None:
    actor, critic = nets(BINS)
    with pytest.raises(ValueError, match=r"camera_bins \(5, 9\).*--ppo-minutes 0"):
        ppo.make_agent(actor, critic, ppo.PpoConfig(envs=1), seed=0)


def test_the_recipe_refuses_camera_bins_with_ppo_before_any_work(tmp_path: Path) -> None:
    recipe = (HERE / "recipe.toml").read_text()
    if "camera_bins" not in tomllib.loads(recipe).get("network", {}):
        recipe = recipe.replace("[network]\n", "[network]\ncamera_bins = [5, 9]\n")
    config = tmp_path / "recipe.toml"
    config.write_text(recipe)
    done = subprocess.run(
        [sys.executable, "-m", "gazepilot_policy.train", "--run", str(tmp_path / "run"),
         "--config", str(config), "--ppo-minutes", "5"],
        capture_output=True, text=True, cwd=HERE, timeout=120,
    )  # fmt: skip
    assert done.returncode != 0
    assert "camera_bins [5, 9] with --ppo-minutes 5.0" in done.stderr
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def test_cloning_with_camera_bins_learns_the_experts_flights_and_dagger_flies_it() -> None:
    from gazepilot_policy import dagger, expert

    actor, critic = nets(BINS, seed=6)
    r = expert.collect(envs=4, steps=64, seed=5, threads=1, action_noise=0.1)
    fit = bc.train(actor, critic, r, epochs=3, gamma=0.98, length=16, batch_size=4, lr=1e-3)
    assert fit.actor_mse[-1] < fit.actor_mse[0]
    config = dagger.DaggerConfig(iterations=1, envs=4, steps=48, epochs=1, seed=11)
    settings = {"sequence": 16, "batch": 4, "lr": 1e-3}
    rounds = dagger.train(actor, critic, config, 0.98, settings, threads=1)
    assert rounds[0].steps == 192 and np.isfinite(rounds[0].mse_after)
