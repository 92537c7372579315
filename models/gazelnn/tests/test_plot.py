"""The curves PNG, with and without validation ScanMatch in the history."""

from __future__ import annotations

from pathlib import Path

from PIL import Image

from gazelnn.plot import plot, scored_sets


def test_a_scored_history_gets_a_second_panel(tmp_path: Path) -> None:
    losses = [{"epoch": e, "train": 3.0 - 0.1 * e, "val": 3.1 - 0.05 * e} for e in (1, 2, 3)]
    plot(losses, tmp_path / "loss.png", "losses")
    scored = [{**h, "val_scanmatch": 0.45 + 0.01 * h["epoch"]} for h in losses]
    plot(scored, tmp_path / "scored.png", "scored")
    loss_width = Image.open(tmp_path / "loss.png").size[0]
    assert Image.open(tmp_path / "scored.png").size[0] > 1.5 * loss_width


def test_a_history_of_several_sets_names_each_set() -> None:
    rows = [
        {"epoch": 1, "val_scanmatch_osie": 0.4, "val_scanmatch_figrim": 0.3},
        {"epoch": 2, "val_scanmatch_mit1003": 0.4, "val_scanmatch_osie": 0.41},
    ]
    assert scored_sets(rows) == ["osie", "figrim", "mit1003"]
    assert scored_sets([{"epoch": 1, "val_scanmatch": 0.4}]) == []


def test_several_sets_plot_with_their_human_lines(tmp_path: Path) -> None:
    rows = [
        {
            "epoch": e,
            "train": 2.5,
            "val": 2.6,
            "val_scanmatch": 0.44,
            "val_human_ratio": 0.9,
            "val_scanmatch_osie": 0.47,
            "val_human_osie": 0.49,
            "val_scanmatch_figrim": 0.41,
            "val_human_figrim": 0.47,
        }
        for e in (1, 2)
    ]
    plot(rows, tmp_path / "sets.png", "two sets")
    assert Image.open(tmp_path / "sets.png").size[0] > 1000
