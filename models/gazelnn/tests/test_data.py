from __future__ import annotations

import random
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
    assert D.dataset_hash([copy]) == D.dataset_hash([tiny_dataset])
    (copy / "split.json").write_text('{"train": [], "val": [], "test": []}')
    assert D.dataset_hash([copy]) != D.dataset_hash([tiny_dataset])


def test_zoom_crop_moves_fixations_with_the_window() -> None:
    image = torch.zeros(3, 256, 384, dtype=torch.uint8)
    image[:, 128:, 192:] = 200  # bright bottom-right quadrant
    cells = torch.tensor([[[16.0, 24.0], [0.0, 0.0]]])
    cropped, moved = D.zoom_crop(image, cells, 0.5, 1.0, 1.0)  # keep the bottom-right quarter
    assert int(cropped.float().mean()) >= 199
    assert torch.allclose(moved[0, 0], torch.tensor([0.0, 0.0]))
    assert torch.allclose(moved[0, 1], torch.tensor([0.0, 0.0]))  # outside: clamped to the edge
    _, same = D.zoom_crop(image, cells, 1.0, 0.3, 0.7)
    assert torch.allclose(same, cells)


def test_colour_jitter_keeps_shape_and_range_and_varies() -> None:
    image = torch.randint(0, 256, (3, 8, 8), dtype=torch.uint8)
    rng = random.Random(1)
    outs = [D.colour_jitter(image, rng) for _ in range(4)]
    assert all(o.shape == image.shape and o.dtype == torch.uint8 for o in outs)
    assert any(not torch.equal(o, image) for o in outs)


def test_flip_augmentation_never_changes_colours() -> None:
    image = torch.randint(0, 256, (3, 8, 8), dtype=torch.uint8)
    cells = torch.tensor([[[1.0, 2.0]]])
    rng = random.Random(0)
    for _ in range(6):
        out, _ = D.augment(image, cells, "flip", rng)
        assert torch.equal(out, image) or torch.equal(out, image.flip(-1))


def test_a_set_without_durations_with_sizes_per_image_and_zero_based_pixels(
    tiny_scenes: Path,
) -> None:
    samples = D.load_samples(tiny_scenes, D.load_split(tiny_scenes, "train"), 250.0)
    names = ("0000.jpg", "0001.jpg")
    assert [s.image for s in samples] == [f"{tiny_scenes.name}/{n}" for n in names]
    for s in samples:  # the first fixation is each image's centre, square or portrait
        assert torch.allclose(s.cells[0, 0], torch.tensor([16.0, 24.0]))
    dts = samples[0].dts[0]
    assert dts[0] == 0.0 and torch.all(dts[1:] == 1.0)  # no durations: the mean, as in flight


def test_the_dt_unit_comes_from_the_sets_with_durations(
    tiny_dataset: Path, tiny_scenes: Path
) -> None:
    train = D.load_split(tiny_dataset, "train")
    assert D.mean_duration_ms([(tiny_dataset, train), (tiny_scenes, ["0000.jpg"])]) == 250.0
    try:
        D.mean_duration_ms([(tiny_scenes, ["0000.jpg"])])
    except ValueError as e:
        assert str(tiny_scenes) in str(e) and "duration" in str(e)
    else:
        raise AssertionError("a training set without durations must be refused")


def test_sets_keep_equal_file_names_apart(tiny_dataset: Path, tiny_scenes: Path) -> None:
    roots = [tiny_dataset, tiny_scenes]
    a, b = D.image_key(tiny_dataset, "0000.jpg"), D.image_key(tiny_scenes, "0000.jpg")
    assert a != b
    assert D.stimulus_path(roots, a) == tiny_dataset / "stimuli" / "0000.jpg"
    assert D.stimulus_path(roots, b) == tiny_scenes / "stimuli" / "0000.jpg"
    assert D.dataset_hash(roots) != D.dataset_hash(roots[::-1])
    try:
        D.check_distinct_names([tiny_dataset, tiny_dataset])
    except ValueError as e:
        assert "folder name" in str(e)
    else:
        raise AssertionError("two sets with one folder name must be refused")


def test_a_start_cross_shows_in_the_offsets_and_can_be_left_out(tiny_scenes: Path) -> None:
    names = D.load_split(tiny_scenes, "train")
    first, later = D.first_fixation_offsets(tiny_scenes, names)
    assert first == 0.0 and later > 0.1  # every scanpath starts on the centre
    kept = D.load_samples(tiny_scenes, names, 250.0)
    dropped = D.load_samples(tiny_scenes, names, 250.0, drop_first=True)
    assert torch.equal(dropped[0].cells[0, :5], kept[0].cells[0, 1:6])
    assert dropped[0].mask[0].sum() == kept[0].mask[0].sum() - 1
    assert dropped[0].dts[0, 0] == 0.0  # the new first step still follows no fixation


def test_durations_can_be_ignored_as_flight_ignores_them(tiny_dataset: Path) -> None:
    names = D.load_split(tiny_dataset, "train")
    timed = D.load_samples(tiny_dataset, names, dt_scale_ms=500.0)
    assert torch.allclose(timed[0].dts[0, 1:6], torch.full((5,), 0.5))
    flat = D.load_samples(tiny_dataset, names, dt_scale_ms=500.0, with_durations=False)
    assert flat[0].dts[0, 0] == 0.0 and torch.all(flat[0].dts[0, 1:] == 1.0)
