"""The training environment through its Python face: gymnasium's checker, shapes, determinism,
autoreset and errors."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from gazepilot_env import GazepilotEnv, GazepilotVectorEnv
from gymnasium.utils.env_checker import check_env

FORWARD = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0], np.float32)


def test_the_single_env_passes_gymnasiums_checker() -> None:
    check_env(GazepilotEnv(seed=3), skip_render_check=True)


def test_batches_have_the_documented_shapes_and_stay_in_their_spaces() -> None:
    env = GazepilotVectorEnv(3, seed=1)
    obs, info = env.reset()
    assert info == {}
    assert obs["heatmap"].shape == (3, 54, 96) and obs["depth"].shape == (3, 54, 96)
    assert obs["occupancy"].shape == (3, 2, 64, 64) and obs["state"].shape == (3, 10)
    assert env.observation_space.contains({k: v.copy() for k, v in obs.items()})
    obs, reward, terminated, truncated, info = env.step(np.tile(FORWARD * 0.3, (3, 1)))
    assert reward.shape == (3,) and reward.dtype == np.float32
    assert terminated.dtype == np.bool_ and not terminated.any() and not truncated.any()
    assert info["success"].shape == (3,)


def rollout(env: GazepilotVectorEnv, steps: int, seed: int) -> list[np.ndarray]:
    obs, _ = env.reset(seed=seed)
    out = [obs["state"].copy()]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        actions = rng.uniform(-1.0, 1.0, (env.num_envs, 6)).astype(np.float32)
        obs, reward, *_ = env.step(actions)
        out += [obs["state"].copy(), reward.copy()]
    return out


def test_one_seed_gives_one_rollout_whatever_the_threads() -> None:
    single = rollout(GazepilotVectorEnv(2, threads=1), 15, seed=7)
    threaded = rollout(GazepilotVectorEnv(2, threads=2), 15, seed=7)
    other = rollout(GazepilotVectorEnv(2, threads=1), 15, seed=8)
    assert all(np.array_equal(a, b) for a, b in zip(single, threaded, strict=True))
    assert not all(np.array_equal(a, b) for a, b in zip(single, other, strict=True))


def test_an_ended_episode_restarts_in_the_same_step() -> None:
    env = GazepilotVectorEnv(1, seed=3, end_on_collision=True, safety_filter=False)
    obs, _ = env.reset()
    first_goal = obs["state"][0, :3].copy()
    for step in range(150):
        obs, _, terminated, truncated, info = env.step(FORWARD[None, :])
        if terminated[0] or truncated[0]:
            break
    else:
        pytest.fail("flying straight ahead at full speed ended no episode in 150 steps")
    assert step < 149 and terminated[0] and info["collision"][0] and not info["success"][0]
    # A new room: the goal, seen from the new start, is somewhere else.
    assert not np.allclose(obs["state"][0, :3], first_goal)


def _hits_flying_ahead(env: GazepilotVectorEnv, speed: float = 1.0) -> tuple[int, int, bool, bool]:
    """Collisions in 150 steps straight ahead (`speed` of full); the last step, how it ended."""
    env.reset()
    hits = 0
    for step in range(150):
        _, _, terminated, truncated, info = env.step(FORWARD[None, :] * speed)
        hits += int(info["collision"][0])
        if terminated[0] or truncated[0]:
            break
    return hits, step, bool(terminated[0]), bool(truncated[0])


def test_a_collision_is_flown_through_by_default() -> None:
    hits, step, terminated, truncated = _hits_flying_ahead(
        GazepilotVectorEnv(1, seed=3, safety_filter=False)
    )
    assert hits >= 1, "flying straight ahead at full speed hit nothing"
    assert truncated and not terminated and step == 149


def test_the_runtimes_shield_is_on_by_default_and_takes_out_collisions() -> None:
    # At the expert's cruise speed (half of full), three rooms. The shield cannot keep off
    # what the camera never saw (sliding along a wall into a corner beside it), so not all.
    def hits(**shield: bool) -> int:
        return sum(
            _hits_flying_ahead(GazepilotVectorEnv(1, seed=seed, **shield), speed=0.5)[0]
            for seed in (3, 4, 5)
        )

    bare, shielded = hits(safety_filter=False), hits()
    assert shielded < bare, f"collisions: {shielded} shielded, {bare} bare"
    assert hits(safety_filter=True) == shielded


def test_bad_actions_are_errors_that_say_what_was_expected() -> None:
    env = GazepilotVectorEnv(2)
    env.reset()
    with pytest.raises(ValueError, match=r"expected \(2, 6\)"):
        env.step(np.zeros((3, 6), np.float32))
    with pytest.raises(ValueError, match="unusable action"):
        env.step(np.full((2, 6), np.nan, np.float32))


def test_the_reactive_expert_reaches_goals_in_the_vector_env() -> None:
    env = GazepilotVectorEnv(2, seed=20, threads=2)
    env.reset()
    ended = successes = 0
    for _ in range(300):
        actions = env.expert_actions()
        assert actions.shape == (2, 6) and np.all(np.abs(actions) <= 1.0)
        _, _, terminated, truncated, info = env.step(actions)
        done = terminated | truncated
        ended += int(done.sum())
        successes += int(info["success"][done].sum())
    assert ended >= 4 and successes >= 1, (ended, successes)


def rewards(env: GazepilotVectorEnv, actions: np.ndarray, steps: int) -> np.ndarray:
    env.reset()
    return np.array([env.step(actions)[1].copy() for _ in range(steps)])


def test_the_exploration_weights_pay_for_new_voxels_and_bad_ones_are_named() -> None:
    # Hover while the camera turns right: the same flight, with and without the term.
    turning = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 0.6]], np.float32)
    plain = rewards(GazepilotVectorEnv(1, seed=4), turning, 12)
    exploring = GazepilotVectorEnv(1, seed=4, new_voxel=0.01, new_fixation_voxel=0.01)
    paid = rewards(exploring, turning, 12)
    assert np.all(paid >= plain - 1e-6) and (paid - plain).sum() > 0.3, paid - plain
    with pytest.raises(ValueError, match="new_voxel = NaN: expected a finite reward weight"):
        GazepilotVectorEnv(1, new_voxel=float("nan"))
    # The predecessor's information gain pays while the camera turns to what it has not seen.
    informed = rewards(GazepilotVectorEnv(1, seed=4, information_gain=100.0), turning, 12)
    assert np.all(informed >= plain - 1e-6) and (informed - plain).sum() > 0.1
    with pytest.raises(ValueError, match="unknown_near = inf"):
        GazepilotVectorEnv(1, unknown_near=float("inf"))


def test_the_occupancy_grid_remembers_what_the_camera_saw() -> None:
    # Turn the body in place: the grid of each frame alone holds only what the camera sees now.
    turn = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0]], np.float32)

    def occupied(**settings: Any) -> int:
        env = GazepilotVectorEnv(1, seed=6, **settings)
        env.reset()
        for _ in range(30):
            obs = env.step(turn)[0]
        return int((obs["occupancy"] > 0.75).sum())

    frame_alone = occupied(map=False)
    # The map (the sim config's default) and the obstacle memory both keep what turned away.
    assert occupied() > frame_alone + 20
    assert occupied(map=False, occupancy_memory_frames=30) > frame_alone + 20
    assert GazepilotVectorEnv(1).camera_limits_deg == (60.0, 45.0)
    with pytest.raises(ValueError, match="memory_frames"):
        GazepilotVectorEnv(1, occupancy_memory_frames=10_000)
