"""Weights in and out: ImageNet backbone weights, and warm starts from an exported model."""

from __future__ import annotations

import sys
from pathlib import Path

import onnx
import torch
from onnx import numpy_helper

from .efficientnet import packaged_weights
from .model import GazeLNN, MobileNetTrunk


def load_backbone_weights(model: GazeLNN, path: Path | None) -> Path:
    """Load ImageNet weights into the trunk: for EfficientNet-Lite0 the PyPI package's unless
    `path` names another state dict; for MobileNetV3-Large a torchvision state dict at `path`.
    Returns the file loaded."""
    name = model.encoder.backbone_name
    if path is None:
        if name != "efficientnet-lite0":
            sys.exit(f"--backbone {name} needs --backbone-weights (a torchvision .pth state dict)")
        path = packaged_weights()
    if not path.exists():
        sys.exit(f"--backbone-weights {path}: no such file (a .pth state dict)")
    state = torch.load(path, map_location="cpu")
    trunk = model.encoder.backbone
    if isinstance(trunk, MobileNetTrunk):
        mine = trunk.features.state_dict()
        wanted = {k: state.get(f"features.{k}") for k in mine}
        missing = [k for k, v in wanted.items() if v is None]
        if missing:
            sys.exit(f"{path}: not a MobileNetV3-Large state dict (lacks features.{missing[0]})")
        trunk.features.load_state_dict(wanted)
    else:
        try:
            trunk.load_imagenet(state)
        except ValueError as err:
            sys.exit(f"{path}: {err}")
    return path


def onnx_initialisers(path: Path) -> dict[str, torch.Tensor]:
    graph = onnx.load(str(path)).graph
    return {t.name: torch.from_numpy(numpy_helper.to_array(t).copy()) for t in graph.initializer}


# Step parameters added in recipe 2.0.0: a step exported before them keeps their initial value.
NEWER_STEP_PARAMETERS = {"saliency_gain"}
BACKBONE_WEIGHT = "cell.backbone.0.weight"


def exported_parameters(folder: Path) -> dict[str, dict[str, torch.Tensor]]:
    """The encoder's and the step's parameters under their PyTorch names, from either layout:
    recipe 1 (encoder.onnx is the encoder, step.onnx wraps the step as `step.`) or recipe 2
    (encoder.onnx wraps both as `encoder.` and `step.`, the step's backbone weight split into
    w_features, w_coords there and w_prev, w_hidden in step.onnx; see model.ExportEncoder)."""
    enc = onnx_initialisers(folder / "encoder.onnx")
    step = onnx_initialisers(folder / "step.onnx")
    pieces = {**enc, **step}
    encoder = {
        k.removeprefix("encoder."): v
        for k, v in enc.items()
        if not k.startswith("step.") and not k.startswith("w_")
    }
    step_params = {k.removeprefix("step."): v for k, v in pieces.items() if k.startswith("step.")}
    split = ("w_features", "w_prev", "w_coords", "w_hidden")
    if BACKBONE_WEIGHT not in step_params and all(k in pieces for k in split):
        step_params[BACKBONE_WEIGHT] = torch.cat([pieces[k] for k in split], dim=0).t()
    return {"encoder": encoder, "step": step_params}


def unfold_batch_norms(module: torch.nn.Module, loaded: dict[str, torch.Tensor]) -> None:
    """A graph folded by gazelnn.fold holds each batch norm's scale in its convolution's weight
    and its shift as the batch norm's bias: the batch norms it lacks are read as that shift
    alone (scale 1, mean 0, variance 1 - eps), which computes what the folded graph computes."""
    for name, bn in module.named_modules():
        if not isinstance(bn, torch.nn.BatchNorm2d):
            continue
        key = f"{name}." if name else ""
        if f"{key}running_var" in loaded or f"{key}bias" not in loaded:
            continue
        loaded[f"{key}weight"] = torch.ones(bn.num_features)
        loaded[f"{key}running_mean"] = torch.zeros(bn.num_features)
        loaded[f"{key}running_var"] = torch.full((bn.num_features,), 1.0 - bn.eps)


def load_onnx_weights(
    model: GazeLNN, folder: Path, parts: tuple[str, ...] = ("encoder", "step")
) -> None:
    """Warm-start from exported graphs: their initialisers keep the PyTorch parameter names.
    `parts` = ("step",) takes only the sequence model (onto a new encoder, say)."""
    modules = {"encoder": model.encoder, "step": model.step}
    exported = exported_parameters(folder)
    for part in parts:
        module, loaded = modules[part], exported[part]
        unfold_batch_norms(module, loaded)
        state = module.state_dict()
        optional = NEWER_STEP_PARAMETERS if part == "step" else set()
        missing = [
            k
            for k in state
            if k not in loaded and "num_batches_tracked" not in k and k not in optional
        ]
        if missing:
            sys.exit(
                f"{folder / (part + '.onnx')}: lacks weights {missing[:4]}; was it exported "
                "by this recipe with the same backbone?"
            )
        module.load_state_dict({k: loaded.get(k, v) for k, v in state.items()})
