"""Validation ScanMatch, the quality goal's metric, scored by gazepilot itself: the checkpoint is
exported and `gazepilot eval` decodes and scores it exactly as the runtime would."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path


def eval_table(
    gazepilot: Path, data: Path, split: str, model_dir: Path
) -> dict[str, dict[str, float]]:
    """Mean of each Table I metric on `split`: `model` (the model in `model_dir`) and `human`
    (the inter-observer agreement of the same images)."""
    args = [
        str(gazepilot),
        "eval",
        "--dataset",
        str(data),
        "--split",
        split,
        "--model",
        str(model_dir),
        "--json",
    ]
    done = subprocess.run(args, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed: {done.stderr.strip()[-500:]}")
    table = json.loads(done.stdout)
    return {
        row: {metric: float(v["mean"]) for metric, v in table[row].items()}
        for row in ("model", "human")
    }
