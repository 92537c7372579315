"""Replaying an export's parity.json through onnxruntime: what the recipe's tests compare."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnxruntime as ort


def feeds(step: dict) -> dict[str, np.ndarray]:
    """One parity step's inputs as the exported graph takes them (batch 1)."""
    return {
        "heatmap": np.array(step["heatmap"], np.float32).reshape(1, 54, 96),
        "depth": np.array(step["depth"], np.float32).reshape(1, 54, 96),
        "occupancy": np.array(step["occupancy"], np.float32).reshape(1, 2, 64, 64),
        "state": np.array(step["state"], np.float32).reshape(1, 10),
        "hidden": np.array(step["hidden"], np.float32).reshape(1, -1),
    }


def worst_difference(path: Path, session: ort.InferenceSession) -> float:
    """The largest difference between the actions and hidden states `session` computes for the
    steps of parity file `path` and those PyTorch recorded there."""
    worst = 0.0
    for step in json.loads(path.read_text())["steps"]:
        action, hidden = session.run(None, feeds(step))
        worst = max(worst, np.abs(action.ravel() - step["action"]).max())
        worst = max(worst, np.abs(hidden.ravel() - step["hidden_out"]).max())
    return worst
