"""Writes tests/fixtures/osie-mini/: three OSIE test images downscaled 4x (200 x 150) with five
subjects' scanpaths scaled to match, in OSIE's own schema, so `gazepilot eval` can be tested end
to end without the full dataset. Needs Pillow (the project venv has it).

Usage (from the repository root):
    .venv/bin/python tools/metrics-crosscheck/make_mini_dataset.py \
        --osie ../shared/datasets/osie --out tests/fixtures/osie-mini
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from PIL import Image

SCALE = 0.25
IMAGES = 3
SUBJECTS = 5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--osie", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()

    data = json.loads((args.osie / "fixations.json").read_text())
    split = json.loads((args.osie / "split.json").read_text())
    by_name = {img["image"]: img for img in data["images"]}
    names = split["test"][:IMAGES]
    width, height = round(data["image_width"] * SCALE), round(data["image_height"] * SCALE)

    (args.out / "stimuli").mkdir(parents=True, exist_ok=True)
    images = []
    for name in names:
        with Image.open(args.osie / "stimuli" / name) as img:
            img.convert("RGB").resize((width, height), Image.LANCZOS).save(args.out / "stimuli" / name, quality=85)
        subjects = []
        for subject in by_name[name]["subjects"][:SUBJECTS]:
            # Scale in 0-based pixels and store 1-based again, as OSIE does.
            fix = [[round((x - 1) * SCALE + 1, 2), round((y - 1) * SCALE + 1, 2), d] for x, y, d in subject["fixations"]]
            subjects.append({"subject": subject["subject"], "fixations": fix})
        images.append({"image": name, "subjects": subjects})

    (args.out / "fixations.json").write_text(
        json.dumps({"image_width": width, "image_height": height, "images": images}) + "\n"
    )
    (args.out / "split.json").write_text(json.dumps({"train": [], "val": [], "test": names}, indent=1) + "\n")
    (args.out / "LICENSE").write_text((args.osie / "LICENSE").read_text())
    (args.out / "README.md").write_text(
        "# osie-mini\n\n"
        f"{IMAGES} images of the OSIE test split ({', '.join(names)}), downscaled to {width} x {height}, "
        f"with the first {SUBJECTS} subjects' scanpaths scaled by {SCALE}, in OSIE's schema "
        "(1-based pixels). Made by `tools/metrics-crosscheck/make_mini_dataset.py`.\n\n"
        "From OSIE: Xu, Jiang, Wang, Kankanhalli, Zhao, \"Predicting human gaze beyond pixels\", "
        "Journal of Vision 14(1):28, 2014; (c) 2014 NUS VIP Lab, MIT License (see `LICENSE`).\n"
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
