from __future__ import annotations

import sys
from pathlib import Path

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
    data = {
        "image_width": 800,
        "image_height": 600,
        "images": [
            {
                "image": "a.jpg",
                "subjects": [{"fixations": path} for _ in range(3)] + [{"fixations": path[:3]}],
            }
        ],
    }  # too short: left out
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


FAKE_GAZEPILOT = """#!{python}
import json, sys
args = sys.argv[1:]
if args[0] == "eval":
    value = {{"center": 0.2, "itti-koch": 0.3}}.get(
        args[args.index("--baseline") + 1] if "--baseline" in args else "", 0.4)
    print(json.dumps({{"model": {{"scanmatch": {{"mean": value}}}},
                       "human": {{"scanmatch": {{"mean": 0.5}}}}}}))
elif args[0] == "metrics":
    for _ in json.load(sys.stdin)["pairs"]:
        print(json.dumps({{"scanmatch": 0.6}}))
else:
    sys.exit("unknown command")
"""


def test_chart_scores_every_bar_through_gazepilot_and_draws_them(
    tiny_dataset: Path, tmp_path: Path
) -> None:
    fake = tmp_path / "gazepilot"
    fake.write_text(FAKE_GAZEPILOT.format(python=sys.executable))
    fake.chmod(0o755)
    scores = C.measure(tiny_dataset, "val", fake, radius=3)
    assert scores == {
        "centre": 0.2,
        "Itti-Koch": 0.3,
        "GazeLNN": 0.4,
        "human": 0.5,
        "train-split prior, per step": 0.6,
        "ceiling, pooled": 0.6,
        "ceiling, per step": 0.6,
    }
    out = tmp_path / "chart.png"
    C.draw_chart(scores, out, "test")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    broken = tmp_path / "broken"
    broken.write_text(f"#!{sys.executable}\nimport sys; sys.exit('boom')\n")
    broken.chmod(0o755)
    with pytest.raises(SystemExit, match="boom"):
        C.measure(tiny_dataset, "val", broken, radius=3)


def test_the_prior_is_one_image_blind_scanpath_built_from_the_prior_images_only() -> None:
    early = [[100.0 + 80 * t, 50.0 + 60 * t, 200.0] for t in range(8)]
    late = [[700.0 - 80 * t, 550.0 - 60 * t, 200.0] for t in range(8)]
    data = {
        "image_width": 800,
        "image_height": 600,
        "images": [
            {"image": "train.jpg", "subjects": [{"fixations": early}] * 2},
            {"image": "a.jpg", "subjects": [{"fixations": late}] * 2},
            {"image": "b.jpg", "subjects": [{"fixations": late}] * 3},
        ],
    }
    pairs = C.ceiling_pairs(data, {"a.jpg", "b.jpg"}, "prior-per-step", 3, {"train.jpg"})["pairs"]
    assert len(pairs) == 5
    assert all(p["b"] == pairs[0]["b"] for p in pairs)  # the same for every image and subject
    # Built from train.jpg's scanpath, not from the evaluated images' own.
    assert np.abs(np.array(pairs[0]["b"])[:, :2] - np.array(early)[:, :2]).max() <= 800 / 48
    with pytest.raises(ValueError, match="needs the images"):
        C.ceiling_pairs(data, {"a.jpg"}, "prior-pooled", 3)
