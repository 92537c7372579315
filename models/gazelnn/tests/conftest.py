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
