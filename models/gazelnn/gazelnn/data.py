"""Scanpaths in the dataset schema of ../shared/datasets/osie (see docs/evaluation.md).

OSIE, MIT1003 and FIGRIM share the layout; what differs is read from each file: per-image sizes
(MIT1003 mixes landscape and portrait), 0- or 1-based pixels (`pixel_origin`) and whether
fixations carry durations (FIGRIM's do not). Several sets train together: each sample's image is
keyed `SET/NAME` (SET the folder's name), so equal file names in two sets never collide.
"""

from __future__ import annotations

import hashlib
import json
import random
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from .model import IMAGENET_MEAN, IMAGENET_STD, INPUT_H, INPUT_W, MAP_H, MAP_W, STEPS, gaussian_map

Triple = tuple[float, float, float]

MIN_FIXATIONS = 4


@dataclass
class Sample:
    image: str  # SET/NAME: the key of its pixels and cached features
    # [S, STEPS, 2] (row, col) in map cells; [S, STEPS] dt; [S, STEPS] mask
    cells: torch.Tensor
    dts: torch.Tensor
    mask: torch.Tensor


def dataset_hash(roots: Sequence[Path]) -> str:
    """Identifies the training data in the exported metadata: sha256 of the sets' eye data and
    splits, in the order given (one set hashes as it did before sets could be combined)."""
    h = hashlib.sha256()
    for root in roots:
        for name in ("fixations.json", "split.json"):
            h.update((root / name).read_bytes())
    return h.hexdigest()[:16]


def set_name(root: Path) -> str:
    """The key prefix of a set's images: its folder's name (`osie`, `mit1003`, `figrim`)."""
    return root.resolve().name


def image_key(root: Path, name: str) -> str:
    return f"{set_name(root)}/{name}"


def stimulus_path(roots: Sequence[Path], key: str) -> Path:
    """The image file of a `SET/NAME` key among the sets `roots`."""
    prefix, _, name = key.partition("/")
    for root in roots:
        if set_name(root) == prefix:
            return root / "stimuli" / name
    raise KeyError(f"image {key!r}: no set named {prefix!r} among {[str(r) for r in roots]}")


def check_distinct_names(roots: Sequence[Path]) -> None:
    names = [set_name(r) for r in roots]
    if len(set(names)) != len(names):
        raise ValueError(
            f"datasets {[str(r) for r in roots]}: two share a folder name; the "
            "recipe keys images by it, so give each set its own"
        )


def load_split(root: Path, split: str) -> list[str]:
    names = json.loads((root / "split.json").read_text())[split]
    if not names:
        raise ValueError(f"split '{split}' of {root / 'split.json'} is empty")
    return list(names)


def durations_ms(root: Path, images: list[str]) -> list[float]:
    """Every duration of the images' fixations; empty for a set without durations (FIGRIM)."""
    data = json.loads((root / "fixations.json").read_text())
    wanted = set(images)
    return [
        float(f[2])
        for entry in data["images"]
        if entry["image"] in wanted
        for s in entry["subjects"]
        for f in s["fixations"]
        if len(f) > 2
    ]


def mean_duration_ms(sets: Sequence[tuple[Path, list[str]]]) -> float:
    """The mean fixation duration over the sets (root, images) that record durations: the unit of
    the step's dt. Sets without durations take the mean for every fixation."""
    durs = [d for root, images in sets for d in durations_ms(root, images)]
    if not durs:
        roots = [str(root) for root, _ in sets]
        raise ValueError(
            f"datasets {roots}: no fixation has a duration; at least one training "
            "set must record durations ([x, y, duration_ms])"
        )
    return float(np.mean(durs))


def first_fixation_offsets(root: Path, images: list[str]) -> tuple[float, float]:
    """Mean distance from the image centre (in image widths and heights) of the scanpaths' first
    fixation and of their later ones: a first fixation far nearer the centre than the rest is the
    start cross of the set's protocol."""
    data = json.loads((root / "fixations.json").read_text())
    origin = float(data.get("pixel_origin", 1))
    wanted = set(images)
    first, later = [], []
    for entry in data["images"]:
        if entry["image"] not in wanted:
            continue
        w = float(entry.get("width", data["image_width"]))
        h = float(entry.get("height", data["image_height"]))
        for s in entry["subjects"]:
            for i, f in enumerate(s["fixations"][:STEPS]):
                offset = float(np.hypot((f[0] - origin) / w - 0.5, (f[1] - origin) / h - 0.5))
                (first if i == 0 else later).append(offset)
    return float(np.mean(first)), float(np.mean(later))


def to_cell(
    x: float, y: float, width: float, height: float, origin: float = 1.0
) -> tuple[float, float]:
    """Pixels (`origin` 1: MATLAB's 1-based, as OSIE; 0: 0-based) -> (row, col) in map cells."""
    return (y - origin) / height * MAP_H, (x - origin) / width * MAP_W


def load_samples(
    root: Path,
    images: list[str],
    dt_scale_ms: float,
    drop_first: bool = False,
    with_durations: bool = True,
) -> list[Sample]:
    """Scanpaths per image: shorter than 4 dropped, cut or padded to 8 with a mask.

    `drop_first` leaves out each scanpath's first fixation, for sets whose viewers started on a
    central fixation cross (MIT1003, FIGRIM): that fixation is the protocol's, not the image's,
    and a camera frame has no cross.

    dt of step t is the duration of fixation t-1 divided by dt_scale_ms (the training mean, so an
    average fixation is dt = 1, the value used in flight); the first step has dt = 0. Padded
    steps, fixations without a duration and every step without `with_durations` get dt = 1.
    """
    data = json.loads((root / "fixations.json").read_text())
    origin = float(data.get("pixel_origin", 1))
    by_name = {entry["image"]: entry for entry in data["images"]}
    samples = []
    for name in images:
        entry = by_name[name]
        width = float(entry.get("width", data["image_width"]))
        height = float(entry.get("height", data["image_height"]))
        cells, dts, masks = [], [], []
        for subject in entry["subjects"]:
            fix = subject["fixations"][1:] if drop_first else subject["fixations"]
            if len(fix) < MIN_FIXATIONS:
                continue
            fix = fix[:STEPS]
            n = len(fix)
            padding = [(0.0, 0.0)] * (STEPS - n)
            seen = [f[2] / dt_scale_ms if len(f) > 2 and with_durations else 1.0 for f in fix[:-1]]
            dt = [0.0] + seen + [1.0] * (STEPS - n)
            cells.append([to_cell(f[0], f[1], width, height, origin) for f in fix] + padding)
            dts.append(dt[:STEPS])
            masks.append([True] * n + [False] * (STEPS - n))
        if cells:
            samples.append(
                Sample(
                    image_key(root, name),
                    torch.tensor(cells, dtype=torch.float32),
                    torch.tensor(dts, dtype=torch.float32),
                    torch.tensor(masks),
                )
            )
    return samples


def load_image(path: Path, size: tuple[int, int] = (INPUT_W, INPUT_H)) -> torch.Tensor:
    """RGB uint8 [3, H, W] for size = (W, H), resized with the antialiased bilinear filter that
    gazepilot's preprocessing reproduces."""
    img = Image.open(path).convert("RGB").resize(size, Image.BILINEAR)
    return torch.from_numpy(np.asarray(img).copy()).permute(2, 0, 1).contiguous()


def normalise(
    image_u8: torch.Tensor, mean: Triple = IMAGENET_MEAN, std: Triple = IMAGENET_STD
) -> torch.Tensor:
    """uint8 [..., 3, H, W] -> float, (x / 255 - mean) / std per channel."""
    mean = torch.tensor(mean).view(3, 1, 1)
    std = torch.tensor(std).view(3, 1, 1)
    return (image_u8.float() / 255.0 - mean) / std


def target_maps(cells: torch.Tensor, sigma: float) -> torch.Tensor:
    """[S, STEPS, 2] cells -> [S, STEPS, MAP_H*MAP_W] probability maps."""
    maps = gaussian_map(cells[..., 0], cells[..., 1], sigma).flatten(-2) + 1e-6
    return maps / maps.sum(-1, keepdim=True)


def mirror_cells(cells: torch.Tensor) -> torch.Tensor:
    """Fixations (row, col) in map cells of the left-right mirrored image."""
    flipped = cells.clone()
    flipped[..., 1] = MAP_W - cells[..., 1]
    return flipped


def hflip(image_u8: torch.Tensor, cells: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mirror an image and its fixations left-right (the augmentation used in training)."""
    return image_u8.flip(-1), mirror_cells(cells)


def colour_jitter(image_u8: torch.Tensor, rng: random.Random) -> torch.Tensor:
    """Random brightness, contrast and saturation (each x0.75..1.25), as camera exposure varies."""
    img = image_u8.float()
    img = img * rng.uniform(0.75, 1.25)
    mean = img.mean()
    img = (img - mean) * rng.uniform(0.75, 1.25) + mean
    grey = img.mean(dim=-3, keepdim=True)
    img = (img - grey) * rng.uniform(0.75, 1.25) + grey
    return img.clamp(0, 255).round().to(torch.uint8)


def zoom_crop(
    image_u8: torch.Tensor, cells: torch.Tensor, scale: float, top: float, left: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Crop a window of `scale` times the image (its corner at fractions top/left of the slack)
    and resize it back; fixations move with it and those pushed outside are clamped to the edge."""
    h, w = image_u8.shape[-2:]
    ch, cw = round(h * scale), round(w * scale)
    y0, x0 = round((h - ch) * top), round((w - cw) * left)
    window = image_u8[..., y0 : y0 + ch, x0 : x0 + cw].float().unsqueeze(0)
    resized = torch.nn.functional.interpolate(window, size=(h, w), mode="bilinear", antialias=False)
    moved = cells.clone()
    moved[..., 0] = ((cells[..., 0] - y0 * MAP_H / h) / scale).clamp(0, MAP_H - 1e-3)
    moved[..., 1] = ((cells[..., 1] - x0 * MAP_W / w) / scale).clamp(0, MAP_W - 1e-3)
    return resized[0].clamp(0, 255).round().to(torch.uint8), moved


def augment(
    image_u8: torch.Tensor, cells: torch.Tensor, strength: str, rng: random.Random
) -> tuple[torch.Tensor, torch.Tensor]:
    """Training augmentation: `flip` mirrors half the samples; `strong` adds colour jitter and a
    zoom crop of 85..100 % (the validation loss flattened early with flips alone)."""
    if rng.random() < 0.5:
        image_u8, cells = hflip(image_u8, cells)
    if strength == "strong":
        image_u8 = colour_jitter(image_u8, rng)
        if rng.random() < 0.5:
            scale = rng.uniform(0.85, 1.0)
            image_u8, cells = zoom_crop(image_u8, cells, scale, rng.random(), rng.random())
    return image_u8, cells


AUGMENTATIONS = ("flip", "strong")

__all__ = [
    "AUGMENTATIONS",
    "MAP_H",
    "MAP_W",
    "Sample",
    "augment",
    "check_distinct_names",
    "colour_jitter",
    "dataset_hash",
    "durations_ms",
    "first_fixation_offsets",
    "hflip",
    "image_key",
    "load_image",
    "load_samples",
    "load_split",
    "mean_duration_ms",
    "mirror_cells",
    "normalise",
    "set_name",
    "stimulus_path",
    "target_maps",
    "zoom_crop",
]
