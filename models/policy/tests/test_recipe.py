"""The recipe's parts on small data: the network, expert rollouts, cloning, PPO and the export."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch
from gazepilot_env import GazepilotVectorEnv
from onnx_parity import worst_difference

from gazepilot_policy import bc, dagger, expert, ppo
from gazepilot_policy.envsettings import EnvSettings
from gazepilot_policy.errors import errors
from gazepilot_policy.export import INPUTS, export
from gazepilot_policy.network import DepthEncoder, NetworkConfig, build, from_weights

EXPORT = Path(__file__).resolve().parent.parent / "export"


def nets(seed: int = 0):
    torch.manual_seed(seed)
    return build(NetworkConfig(), DepthEncoder(NetworkConfig().depth_features))


def observations(b: int, length: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    return {
        "heatmap": torch.rand(b, length, 54, 96, generator=g),
        "depth": torch.rand(b, length, 54, 96, generator=g),
        "occupancy": torch.rand(b, length, 2, 64, 64, generator=g).round(),
        "state": torch.randn(b, length, 10, generator=g),
    }


def test_unrolling_a_sequence_equals_stepping_it_and_a_start_forgets_the_past() -> None:
    actor, _ = nets()
    obs = observations(2, 5)
    starts = torch.zeros(2, 5, dtype=torch.bool)
    starts[1, 3] = True
    h0 = torch.randn(2, actor.config.gru)
    with torch.no_grad():
        unrolled, last = actor.unroll(obs, h0, starts)
        h = h0
        for t in range(5):
            h = torch.where(starts[:, t : t + 1], torch.zeros_like(h), h)
            step, h = actor(*(obs[k][:, t] for k in ("heatmap", "depth", "occupancy", "state")), h)
            assert torch.allclose(unrolled[:, t], step, atol=1e-6)
        # From the start on, sequence 1 no longer depends on where it began.
        again, _ = actor.unroll(obs, torch.randn(2, actor.config.gru), starts)
    assert torch.allclose(last, h, atol=1e-6)
    assert torch.allclose(again[1, 3:], unrolled[1, 3:], atol=1e-6)
    assert not torch.allclose(again[1, :3], unrolled[1, :3])
    assert unrolled.abs().max() <= 1.0, "actions are in [-1, 1]"


def test_the_critic_has_its_own_frozen_depth_encoder() -> None:
    actor, critic = nets()
    assert actor.depth is not critic.depth
    assert not any(p.requires_grad for p in actor.depth.parameters())
    assert all(p.requires_grad for p in actor.heatmap.parameters())


def test_expert_rollouts_label_the_clean_expert_and_mark_episode_starts() -> None:
    r = expert.collect(envs=2, steps=160, seed=3, threads=1, action_noise=0.0)
    assert r.heatmap.shape == (160, 2, 54, 96) and r.heatmap.dtype == np.uint8
    assert r.expert.shape == (160, 2, 6) and np.abs(r.expert).max() <= 1.0
    assert r.starts[0].all()
    # 150-step episodes at most: each env ended one by step 150, and the next began after it.
    assert r.done[:150].any(axis=0).all()
    ends = np.argwhere(r.done[:-1])
    assert all(r.starts[t + 1, n] for t, n in ends)
    with pytest.raises(ValueError, match="action_noise"):
        expert.collect(envs=1, steps=1, seed=0, threads=1, action_noise=-1.0)


def test_learner_rollouts_fly_the_pilot_and_keep_the_experts_labels() -> None:
    def hover(obs: dict[str, np.ndarray], starts: np.ndarray) -> np.ndarray:
        return np.zeros((len(starts), 6), np.float32)

    flown = expert.collect(envs=2, steps=40, seed=3, threads=1, action_noise=0.0, pilot=hover)
    by_expert = expert.collect(envs=2, steps=40, seed=3, threads=1, action_noise=0.0)
    speed = np.abs(flown.state[:, :, 3:6]).max()
    assert speed < 0.2 < np.abs(by_expert.state[:, :, 3:6]).max(), "the pilot flew, not the expert"
    assert np.abs(flown.expert).max() > 0.2, "the labels are still the expert's actions"


def test_dagger_clones_the_expert_on_the_states_the_actor_flies_into() -> None:
    actor, critic = nets()
    config = dagger.DaggerConfig(iterations=2, envs=4, steps=48, epochs=3, seed=9)
    settings = {"sequence": 16, "batch": 4, "lr": 1e-3}
    rounds = dagger.train(actor, critic, config, 0.98, settings, threads=1)
    assert [r.steps for r in rounds] == [192, 192]
    assert all(np.isfinite([r.mse_before, r.mse_after]).all() for r in rounds)
    assert rounds[0].mse_after < rounds[0].mse_before, "cloning learned the round's labels"
    with pytest.raises(ValueError, match="sequence length 16"):
        dagger.train(actor, critic, dagger.DaggerConfig(steps=8), 0.98, settings, threads=1)


def test_returns_are_discounted_within_an_episode() -> None:
    r = expert.collect(envs=1, steps=3, seed=0, threads=1, action_noise=0.0)
    r.reward[:] = np.array([[1.0], [2.0], [4.0]])
    r.done[:] = np.array([[False], [True], [False]])
    assert np.allclose(r.returns(0.5)[:, 0], [1.0 + 0.5 * 2.0, 2.0, 4.0])


def test_cloning_brings_the_actor_towards_the_expert() -> None:
    actor, critic = nets()
    r = expert.collect(envs=4, steps=64, seed=5, threads=1, action_noise=0.1)
    fit = bc.train(actor, critic, r, epochs=3, gamma=0.98, length=16, batch_size=4, lr=1e-3)
    assert fit.actor_mse[-1] < fit.actor_mse[0]
    assert np.isfinite(fit.held_out_actor_mse)
    with pytest.raises(ValueError, match="collect more"):
        bc.train(actor, critic, r, epochs=1, gamma=0.98, length=64)


def test_action_weights_say_which_values_cloning_fits() -> None:
    actor, critic = nets()
    head = actor.head.weight.detach().clone()
    r = expert.collect(envs=4, steps=64, seed=5, threads=1, action_noise=0.1)
    only_velocity = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]
    bc.train(actor, critic, r, 1, 0.98, 16, 4, 1e-3, action_weights=only_velocity)
    moved = (actor.head.weight.detach() - head).abs().sum(dim=1)
    # The output rows of the unweighted values get no gradient; the weighted ones learn.
    assert torch.all(moved[3:] == 0.0) and torch.all(moved[:3] > 0.0), moved
    for bad in ([1.0] * 5, [1.0, -1.0, 1.0, 1.0, 1.0, 1.0], [0.0] * 6):
        with pytest.raises(ValueError, match="action_weights"):
            bc.train(actor, critic, r, 1, 0.98, 16, 4, 1e-3, action_weights=bad)


def test_ppo_runs_updates_and_changes_the_actor() -> None:
    actor, critic = nets()
    before = [p.detach().clone() for p in actor.mlp.parameters()]
    config = ppo.PpoConfig(envs=2, threads=1, rollout=4, sequence_length=4, minibatches=2)
    agent, env = ppo.make_agent(actor, critic, config, seed=7)
    curves = ppo.train(agent, env, config, minutes=5.0, max_steps=16, curves=ppo.Curves())
    assert curves.steps == [8, 16]
    assert all(np.isfinite(curves.policy_loss)) and all(np.isfinite(curves.value_loss))
    after = list(actor.mlp.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after))


def test_a_shared_trunk_runs_once_for_the_action_and_the_value_and_both_heads_learn() -> None:
    actor, critic = nets()
    config = ppo.PpoConfig(
        envs=2, threads=1, rollout=4, sequence_length=4, minibatches=2, shared_trunk=True
    )
    agent, env = ppo.make_agent(actor, critic, config, seed=7, settings=EnvSettings(map=False))
    assert agent.policy is agent.value
    calls = [0]
    actor.gru.register_forward_hook(lambda *_: calls.__setitem__(0, calls[0] + 1))
    # One step of the rollout: the action, then the value of the same observations.
    observations, _ = env.reset()
    hidden = [torch.zeros(1, 2, actor.config.gru)]
    with torch.no_grad():
        actions, _ = agent.policy.act({"observations": observations, "rnn": hidden}, role="policy")
        value, _ = agent.value.act({"observations": observations, "rnn": hidden}, role="value")
    assert calls[0] == 1, "the value reused the action's trunk"
    assert actions.shape == (2, 6) and value.shape == (2, 1)
    # The value is the value head on the actor's own GRU state.
    obs = {
        k: torch.as_tensor(v)
        for k, v in ppo.unflatten_tensorized_space(env.observation_space, observations).items()
    }
    with torch.no_grad():
        h = actor.gru(actor.features_of(obs), hidden[0][0])
        assert torch.allclose(value, critic.head(h), atol=1e-6)
        # Other observations are not answered from what was kept.
        calls[0] = 0
        agent.value.act({"observations": observations.clone(), "rnn": hidden}, role="value")
    assert calls[0] == 1
    before = [p.detach().clone() for p in (*actor.mlp.parameters(), *critic.head.parameters())]
    curves = ppo.train(agent, env, config, minutes=5.0, max_steps=16, curves=ppo.Curves())
    assert curves.steps == [8, 16]
    assert all(np.isfinite(curves.policy_loss)) and all(np.isfinite(curves.value_loss))
    after = [*actor.mlp.parameters(), *critic.head.parameters()]
    assert not any(torch.equal(a, b) for a, b in zip(before[-2:], after[-2:])), "value head"
    assert any(not torch.equal(a, b) for a, b in zip(before[:-2], after[:-2])), "trunk"


def test_depth_codes_stand_for_the_depth_images_the_networks_would_encode() -> None:
    actor, critic = nets()
    native = GazepilotVectorEnv(3, seed=11, threads=1)
    env = ppo.DepthCodes(native, actor)
    coded, _ = env.reset(seed=11)
    assert "depth" not in coded and coded["depth_code"].shape == (3, 64)
    assert env.observation_space.contains(coded)
    images, _ = GazepilotVectorEnv(3, seed=11, threads=1).reset(seed=11)
    raw = {k: torch.from_numpy(v.copy()) for k, v in images.items()}
    codes = {k: torch.from_numpy(np.array(v)) for k, v in coded.items()}
    h = torch.zeros(3, actor.config.gru)
    with torch.no_grad():
        for net in (actor, critic):  # the critic's frozen copy gives the same code
            from_images, _ = net.step(raw, h)
            from_codes, _ = net.step(codes, h)
            assert torch.allclose(from_images, from_codes, atol=1e-6)
    # Steps hand out the new frames' codes, not the first ones again.
    forward = np.zeros((3, 6), np.float32)
    forward[:, 0] = 1.0
    for _ in range(5):
        stepped, *_ = env.step(forward)
    assert not np.allclose(stepped["depth_code"], coded["depth_code"])


def test_an_export_runs_in_onnxruntime_as_in_pytorch(tmp_path: Path) -> None:
    actor, _ = nets(seed=4)
    obs = observations(1, 2)
    parity = [{k: v[0, t].numpy() for k, v in obs.items()} for t in range(2)]
    export(actor, tmp_path, parity, trained={"stages": []}, camera_limits_deg=(60.0, 45.0))
    session = ort.InferenceSession(str(tmp_path / "policy.onnx"))
    assert [i.name for i in session.get_inputs()] == INPUTS
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["gazepilot.recipe"] == "policy-recipe 2"
    limits = {"camera_pitch_limit_deg": 60.0, "camera_yaw_limit_deg": 45.0}
    assert json.loads(meta["gazepilot.camera_limits"]) == limits
    assert json.loads(meta["gazepilot.layout"])["hidden"] == [1, 64]
    assert worst_difference(tmp_path / "parity.json", session) < 1e-4
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    import hashlib

    digest = hashlib.sha256((tmp_path / "policy.onnx").read_bytes()).hexdigest()
    assert manifest["files"]["policy.onnx"]["sha256"] == digest


def test_the_committed_policy_is_pytorch_equals_onnxruntime() -> None:
    """weights.pt in PyTorch, policy.onnx in onnxruntime and the actions recorded at export
    agree within 1e-4 (tract is held to the same file by the runtime's own test)."""
    session = ort.InferenceSession(str(EXPORT / "policy.onnx"))
    assert worst_difference(EXPORT / "parity.json", session) < 1e-4
    weights = torch.load(EXPORT / "weights.pt", weights_only=False)
    actor, _ = from_weights(weights)
    actor.eval()
    steps = json.loads((EXPORT / "parity.json").read_text())["steps"]
    with torch.no_grad():
        for step in steps:
            args = [
                torch.tensor(step["heatmap"]).reshape(1, 54, 96),
                torch.tensor(step["depth"]).reshape(1, 54, 96),
                torch.tensor(step["occupancy"]).reshape(1, 2, 64, 64),
                torch.tensor(step["state"]).reshape(1, 10),
                torch.tensor(step["hidden"]).reshape(1, -1),
            ]
            action, hidden = actor(*args)
            assert np.abs(action.numpy().ravel() - step["action"]).max() < 1e-4
            assert np.abs(hidden.numpy().ravel() - step["hidden_out"]).max() < 1e-4


def test_maps_are_drawn_side_by_side_and_a_missing_map_is_named(tmp_path: Path) -> None:
    import matplotlib.pyplot as plt

    from gazepilot_policy.figure import side_by_side

    maps = []
    for i in range(3):
        path = tmp_path / f"map{i}.png"
        plt.imsave(path, np.full((20, 30, 3), i / 3.0))
        maps.append((f"panel {i}", path))
    side_by_side(maps, tmp_path / "all.png", "office, seed 1")
    width = plt.imread(tmp_path / "all.png").shape[1]
    assert width > 3 * 300, "three panels across"
    with pytest.raises(FileNotFoundError, match="nowhere.png"):
        side_by_side([("x", tmp_path / "nowhere.png")], tmp_path / "none.png")


def test_sweeps_become_one_table_with_medians(tmp_path: Path) -> None:
    from gazepilot_policy.compare import load, summary, table

    def flight(goal: bool, fixation: int, h: float | None) -> dict:
        return {
            "goal_reached": goal,
            "collisions": 0 if goal else 1,
            "voxels_total": 2 * fixation,
            "fixation_voxels": fixation,
            "mean_h": h,
        }

    pairs = [
        {
            "world": "office",
            "seed": s,
            "static": flight(False, 100, 0.01),
            "active": flight(True, f, 0.02),
        }
        for s, f in ((1, 200), (2, 300), (3, 50))
    ]
    path = tmp_path / "sweep.json"
    path.write_text(json.dumps(pairs))
    text = table({"learned": load(path)})
    assert "| office | 2 | no, 1, 200, 100, 0.0100 | yes, 0, 600, 300, 0.0200 | 3.00x |" in text
    lines = summary("learned", pairs)
    assert "learned active: goal in 3/3, a collision in 0/3, mean h 0.0200" in lines
    assert "fixation voxels 2.00x" in lines
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(SystemExit, match="not the output"):
        load(tmp_path / "bad.json")


def test_the_env_table_names_unknown_keys_and_passes_only_what_it_sets() -> None:
    settings = EnvSettings.from_table({"new_voxel": 0.001, "occupancy_memory_frames": 30})
    assert settings.kwargs() == {"new_voxel": 0.001, "occupancy_memory_frames": 30}
    assert EnvSettings.from_table({}).kwargs() == {}
    with pytest.raises(SystemExit, match=r"\['memory'\]: unknown keys"):
        EnvSettings.from_table({"memory": 30})


def test_per_value_errors_of_an_actor_that_always_hovers_are_the_labels_second_moment() -> None:
    actor, _ = nets(seed=6)
    # Its head gives 0 for every value: the error of each is the labels' mean square, at least
    # their variance, and more where the expert's mean action is not 0 (it flies forward).
    torch.nn.init.zeros_(actor.head.weight)
    torch.nn.init.zeros_(actor.head.bias)
    mse, variance = errors(actor, 2, 12, 31, 1, EnvSettings(map=False))
    assert mse.shape == variance.shape == (6,)
    assert np.all(mse >= variance - 1e-6)
    assert mse[0] > variance[0], (mse, variance)
