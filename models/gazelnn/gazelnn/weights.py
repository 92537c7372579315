"""Weights in and out: ImageNet backbone weights, and warm starts from an exported model."""

from __future__ import annotations

import sys
from pathlib import Path

import onnx
import torch
from onnx import numpy_helper

from .model import BACKBONE_CUT, GazeLNN


def load_backbone_weights(model: GazeLNN, path: Path) -> None:
    """Load a torchvision MobileNetV3-Large state dict (only features[:7] are used)."""
    if not path.exists():
        sys.exit(f"--backbone-weights {path}: no such file (a torchvision .pth state dict)")
    state = torch.load(path, map_location="cpu")
    prefix = "features."
    mine = {}
    for key, value in state.items():
        if key.startswith(prefix) and int(key.split(".")[1]) < BACKBONE_CUT:
            mine[key[len(prefix) :]] = value
    missing, unexpected = model.encoder.backbone.load_state_dict(mine, strict=False)
    if missing or unexpected:
        sys.exit(f"{path}: not a MobileNetV3-Large state dict (missing {missing[:3]}...)")


def onnx_initialisers(path: Path) -> dict[str, torch.Tensor]:
    graph = onnx.load(str(path)).graph
    return {t.name: torch.from_numpy(numpy_helper.to_array(t).copy()) for t in graph.initializer}


def load_onnx_weights(model: GazeLNN, folder: Path) -> None:
    """Warm-start from exported graphs: their initialisers keep the PyTorch parameter names."""
    for part, module in (("encoder", model.encoder), ("step", model.step)):
        found = onnx_initialisers(folder / f"{part}.onnx")
        state = module.state_dict()
        # ExportStep wraps Step as `step.`; the encoder is exported as itself.
        strip = "step." if part == "step" else ""
        loaded = {k[len(strip) :]: v for k, v in found.items() if k.startswith(strip)}
        missing = [k for k in state if k not in loaded and "num_batches_tracked" not in k]
        if missing:
            sys.exit(f"{folder / (part + '.onnx')}: lacks weights {missing[:4]}; was it exported "
                     "by this recipe?")
        module.load_state_dict({k: loaded.get(k, v) for k, v in state.items()})
