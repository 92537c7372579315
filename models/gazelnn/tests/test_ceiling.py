from __future__ import annotations

import numpy as np
import pytest

from gazelnn import ceiling as C


def test_inhibition_moves_to_the_next_peak_and_falls_back_when_all_is_inhibited() -> None:
    m = C.gaussian_map([(10.5, 10.5), (20.5, 30.5)])
    m[10, 10] += 1.0  # the first peak is the higher one
    assert C.decode([m, m], radius=0) == [(10, 10), (10, 10)]
    assert C.decode([m, m], radius=3) == [(10, 10), (20, 30)]
    assert C.argmax_inhibited(m, [(10, 10), (20, 30)], radius=99) == 10 * C.MAP_W + 10


def test_per_step_ceiling_reproduces_a_scanpath_every_subject_shares() -> None:
    path = [[100.0 + 80 * t, 50.0 + 60 * t, 200.0] for t in range(8)]
    data = {"image_width": 800, "image_height": 600,
            "images": [{"image": "a.jpg",
                        "subjects": [{"fixations": path} for _ in range(3)]
                        + [{"fixations": path[:3]}]}]}  # too short: left out
    pairs = C.ceiling_pairs(data, {"a.jpg"}, "per-step", radius=3)["pairs"]
    assert len(pairs) == 3
    for pair in pairs:
        truth, predicted = np.array(pair["a"])[:, :2], np.array(pair["b"])[:, :2]
        assert np.abs(truth - predicted).max() <= 800 / 48  # within one cell
    # Pooled maps lose the order: the first fixation goes to the densest spot, not path[0].
    pooled = C.ceiling_pairs(data, {"a.jpg"}, "pooled", radius=3)["pairs"][0]
    assert pooled["b"] != pairs[0]["b"]


def test_summary_averages_the_metric_lines() -> None:
    lines = ['{"scanmatch": 0.25}', '{"scanmatch": 0.75}', ""]
    assert C.summarise(lines) == "ScanMatch 0.500 (0.250) over 2 pairs"
    with pytest.raises(SystemExit, match="no `gazepilot metrics` lines"):
        C.summarise([""])
