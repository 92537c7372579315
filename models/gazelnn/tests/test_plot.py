"""The curves PNG, with and without validation ScanMatch in the history."""

from __future__ import annotations

from pathlib import Path

from PIL import Image

from gazelnn.plot import plot


def test_a_scored_history_gets_a_second_panel(tmp_path: Path) -> None:
    losses = [{"epoch": e, "train": 3.0 - 0.1 * e, "val": 3.1 - 0.05 * e} for e in (1, 2, 3)]
    plot(losses, tmp_path / "loss.png", "losses")
    scored = [{**h, "val_scanmatch": 0.45 + 0.01 * h["epoch"]} for h in losses]
    plot(scored, tmp_path / "scored.png", "scored")
    loss_width = Image.open(tmp_path / "loss.png").size[0]
    assert Image.open(tmp_path / "scored.png").size[0] > 1.5 * loss_width
