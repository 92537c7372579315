"""The expert baseline reports rates of whole episodes, on any layout."""

from __future__ import annotations

import pytest

from gazepilot_policy.baseline import run


def test_the_baseline_counts_whole_episodes() -> None:
    result = run(episodes=3, envs=2, threads=1, seed=20)
    assert result.episodes == 3
    assert 0.0 <= result.success_rate <= 1.0 and 0.0 <= result.crash_rate <= 1.0
    # Rates of whole episodes: whole counts out of 3. The env flies through collisions, so an
    # episode may both touch something and reach the goal: the rates need not add up to 1.
    for rate in (result.success_rate, result.crash_rate):
        assert abs(rate * 3 - round(rate * 3)) < 1e-9
    assert result.steps_per_s > 0


def test_a_named_test_layout_can_be_flown_and_bad_counts_are_refused() -> None:
    assert run(episodes=1, world="corridor", envs=1, threads=1).world == "corridor"
    with pytest.raises(ValueError, match="at least 1"):
        run(episodes=0)
    with pytest.raises(ValueError, match="garden"):
        run(episodes=1, world="garden", envs=1)
