from __future__ import annotations

from pathlib import Path

import torch

from gazelnn import data as D


def test_short_scanpaths_are_dropped_and_long_ones_cut(tiny_dataset: Path) -> None:
    names = D.load_split(tiny_dataset, "train")
    samples = D.load_samples(tiny_dataset, names, dt_scale_ms=250.0)
    assert len(samples) == 2
    s = samples[0]
    assert s.cells.shape == (2, 8, 2)  # the 3-fixation subject is dropped
    assert s.mask.sum(1).tolist() == [6, 8]
    assert s.dts[0, 0] == 0.0 and torch.allclose(s.dts[0, 1:6], torch.ones(5))
    assert torch.all(s.dts[0, 6:] == 1.0)  # padding


def test_fixations_map_to_cells_in_zero_based_pixels(tiny_dataset: Path) -> None:
    samples = D.load_samples(tiny_dataset, D.load_split(tiny_dataset, "val"), 250.0)
    cells = samples[0].cells[samples[0].mask]
    assert torch.all(cells[:, 0] >= 0) and torch.all(cells[:, 0] < 32)
    assert torch.all(cells[:, 1] >= 0) and torch.all(cells[:, 1] < 48)


def test_hflip_mirrors_image_and_columns() -> None:
    image = torch.arange(2 * 3 * 4, dtype=torch.uint8).view(2, 3, 4)
    cells = torch.tensor([[[1.0, 10.0]]])
    flipped, fcells = D.hflip(image, cells)
    assert torch.equal(flipped[..., 0], image[..., -1])
    assert float(fcells[0, 0, 1]) == 38.0 and float(fcells[0, 0, 0]) == 1.0


def test_dataset_hash_changes_with_the_data(tiny_dataset: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in ("fixations.json", "split.json"):
        (copy / name).write_bytes((tiny_dataset / name).read_bytes())
    assert D.dataset_hash(copy) == D.dataset_hash(tiny_dataset)
    (copy / "split.json").write_text('{"train": [], "val": [], "test": []}')
    assert D.dataset_hash(copy) != D.dataset_hash(tiny_dataset)
