"""A tiny dataset in the OSIE schema, so the recipe's tests need no ../shared."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("tiny_osie")
    (root / "stimuli").mkdir()
    rng = np.random.default_rng(0)
    images = []
    for i in range(4):
        name = f"{i:04d}.jpg"
        pixels = rng.integers(0, 255, size=(60, 80, 3), dtype=np.uint8)
        Image.fromarray(pixels).save(root / "stimuli" / name)
        subjects = []
        for s in range(3):
            n = 3 + s * 3  # 3 (dropped: shorter than 4), 6, 9 (cut to 8)
            fix = [[float(rng.uniform(1, 80)), float(rng.uniform(1, 60)), 250.0] for _ in range(n)]
            subjects.append({"subject": s + 1, "fixations": fix})
        images.append({"image": name, "subjects": subjects})
    (root / "fixations.json").write_text(
        json.dumps({"image_width": 80, "image_height": 60, "images": images})
    )
    names = [e["image"] for e in images]
    (root / "split.json").write_text(
        json.dumps({"train": names[:2], "val": names[2:3], "test": names[3:]})
    )
    return root


@pytest.fixture(scope="session")
def tiny_scenes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A second set as FIGRIM and MIT1003 are packaged: 0-based pixels, a size per image (one
    portrait), and no durations."""
    root = tmp_path_factory.mktemp("scenes")
    (root / "stimuli").mkdir()
    rng = np.random.default_rng(1)
    images = []
    for i, (w, h) in enumerate([(40, 40), (30, 50), (40, 40), (40, 40)]):
        name = f"{i:04d}.jpg"  # the same names as tiny_dataset's: keys must keep them apart
        Image.fromarray(rng.integers(0, 255, size=(h, w, 3), dtype=np.uint8)).save(
            root / "stimuli" / name
        )
        fix = [[w / 2, h / 2]]  # the centre cross, as FIGRIM's first fixation
        fix += [[float(rng.uniform(0, w)), float(rng.uniform(0, h))] for _ in range(6)]
        images.append(
            {
                "image": name,
                "width": w,
                "height": h,
                "subjects": [{"subject": s, "fixations": fix} for s in range(2)],
            }
        )
    (root / "fixations.json").write_text(
        json.dumps({"image_width": 40, "image_height": 40, "pixel_origin": 0, "images": images})
    )
    names = [e["image"] for e in images]
    (root / "split.json").write_text(
        json.dumps({"train": names[:2], "val": names[2:3], "test": names[3:]})
    )
    return root
