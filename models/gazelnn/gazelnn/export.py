"""Export a trained GazeLNN as two ONNX graphs (encoder, one step), metadata and checksums.

    python -m gazelnn.export --checkpoint runs/main/best.pt --out export

Also checks the graphs against PyTorch in onnxruntime and writes the parity fixture that the
Rust tests compare against (`--parity DIR`). `--parity-only` writes that fixture from graphs
already in `--out`, without a checkpoint (after a change to the rollout, say).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

from . import RECIPE_VERSION
from .fold import fold_model
from .model import (
    DEFAULT_BACKBONE,
    DEFAULT_INPUT,
    DEFAULT_STRIDES,
    HIDDEN,
    MAP_H,
    MAP_W,
    STEPS,
    TRUNKS,
    ExportEncoder,
    ExportStep,
    GazeLNN,
    centre_map,
    describe,
)

OPSET = 17
MANIFEST_KEYS = ("data_hash", "epoch", "val_loss", "val_scanmatch", "dt_scale_ms")
PRIOR_SIGMA = 1.5  # sigma (cells) of the centre Gaussian that stands in for a 'previous' fixation


def synthetic_image(size: tuple[int, int] = DEFAULT_INPUT) -> torch.Tensor:
    """A fixed, already-normalised input of size (W, H) that Rust can rebuild exactly
    (tests/parity)."""
    width, height = size
    c = torch.arange(3, dtype=torch.float64).view(3, 1, 1)
    y = torch.arange(height, dtype=torch.float64).view(1, height, 1)
    x = torch.arange(width, dtype=torch.float64).view(1, 1, width)
    return (2.0 * torch.sin(0.05 * x + 0.09 * y + 1.3 * c)).float().unsqueeze(0)


def metadata(role: str, model: GazeLNN, meta: dict) -> dict[str, str]:
    enc = model.encoder
    return {
        "gazepilot.role": role,
        "gazepilot.recipe_version": RECIPE_VERSION,
        "gazepilot.backbone": enc.backbone_name,
        "gazepilot.strides": ",".join(str(s) for s in enc.strides),
        "gazepilot.input_size": "{}x{}".format(*enc.input_size),
        "gazepilot.normalisation": json.dumps({"mean": enc.mean, "std": enc.std}),
        "gazepilot.map_size": f"{MAP_W}x{MAP_H}",
        "gazepilot.hidden": str(HIDDEN),
        "gazepilot.steps": str(STEPS),
        "gazepilot.prior_sigma_cells": str(PRIOR_SIGMA),
        "gazepilot.dt_scale_ms": str(meta.get("dt_scale_ms", "")),
        "gazepilot.data_hash": str(meta.get("data_hash", "untrained")),
        "gazepilot.epoch": str(meta.get("epoch", 0)),
        "gazepilot.val_loss": str(meta.get("val_loss", "")),
    }


def add_metadata(path: Path, props: dict[str, str]) -> None:
    model = onnx.load(str(path))
    del model.metadata_props[:]
    for key, value in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def export_graphs(model: GazeLNN, out: Path, meta: dict) -> None:
    model.eval()
    out.mkdir(parents=True, exist_ok=True)
    image = synthetic_image(model.encoder.input_size)
    with torch.no_grad():
        feats, frame = ExportEncoder(model)(image)
    step_inputs = (feats, frame, centre_map(1), torch.zeros(1, HIDDEN), torch.ones(1, 1))
    # PRESERVE keeps BatchNorm as its own op, so initialisers keep the PyTorch names that
    # warm starts match on; gazelnn.fold then folds it into its convolution under those names.
    common = {
        "opset_version": OPSET,
        "dynamo": False,
        "training": torch.onnx.TrainingMode.PRESERVE,
    }
    # No constant folding in torch: it would fold the coordinates' product into one vector and
    # drop w_coords, which warm starts need. gazelnn.fold folds everything but parameters.
    torch.onnx.export(
        ExportEncoder(model),
        (image,),
        str(out / "encoder.onnx"),
        input_names=["image"],
        output_names=["features", "frame"],
        do_constant_folding=False,
        **common,
    )
    torch.onnx.export(
        ExportStep(model.step),
        step_inputs,
        str(out / "step.onnx"),
        input_names=["features", "frame", "prev_map", "hidden", "dt"],
        output_names=["map", "hidden_out"],
        **common,
    )
    for role in ("encoder", "step"):
        path = out / f"{role}.onnx"
        graph = onnx.load(str(path))
        folded = fold_model(graph)
        print(f"{path.name} folded: " + ", ".join(f"{n} {what}" for what, n in folded.items()))
        onnx.save(graph, str(path))
        add_metadata(path, metadata(role, model, meta))
    manifest = {
        "recipe_version": RECIPE_VERSION,
        "files": {
            name: hashlib.sha256((out / name).read_bytes()).hexdigest()
            for name in ("encoder.onnx", "step.onnx")
        },
        "backbone": model.encoder.backbone_name,
        "strides": list(model.encoder.strides),
        "input_size": list(model.encoder.input_size),
        **{k: meta[k] for k in MANIFEST_KEYS if k in meta},
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")


def rollout_dts(dt: float) -> list[float]:
    """dt of each step of a frame: 0 for the first, which follows no fixation (as in training,
    see data.load_samples), then `dt`."""
    return [0.0] + [dt] * (STEPS - 1)


def run_torch(model: GazeLNN, image: torch.Tensor, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Reference 8-step rollout with the exported step (probabilities fed back)."""
    model.eval()
    step = ExportStep(model.step)
    with torch.no_grad():
        feats, frame = ExportEncoder(model)(image)
        prev, hidden, maps = centre_map(1), torch.zeros(1, HIDDEN), []
        for step_dt in rollout_dts(dt):
            prev, hidden = step(feats, frame, prev, hidden, torch.full((1, 1), step_dt))
            maps.append(prev.numpy().copy())
    return feats.numpy().reshape(-1), np.concatenate(maps).reshape(STEPS, -1)


def run_onnxruntime(folder: Path, image: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    enc = ort.InferenceSession(str(folder / "encoder.onnx"), opts)
    step = ort.InferenceSession(str(folder / "step.onnx"), opts)
    feats, frame = enc.run(None, {"image": image})
    prev = centre_map(1).numpy()
    hidden = np.zeros((1, HIDDEN), np.float32)
    maps = []
    for step_dt in rollout_dts(dt):
        prev, hidden = step.run(
            None,
            {
                "features": feats,
                "frame": frame,
                "prev_map": prev,
                "hidden": hidden,
                "dt": np.full((1, 1), step_dt, np.float32),
            },
        )
        maps.append(prev)
    return feats.reshape(-1), np.concatenate(maps).reshape(STEPS, -1)


def write_parity(
    folder: Path, feats: np.ndarray, maps: np.ndarray, dt: float, model_dir: Path
) -> None:
    """Little-endian f32: features (32*48) then the 8 maps (8*32*48); a JSON header beside."""
    folder.mkdir(parents=True, exist_ok=True)
    data = np.concatenate([feats, maps.reshape(-1)]).astype("<f4")
    (folder / "reference.f32").write_bytes(data.tobytes())
    argmax = [int(np.argmax(m)) for m in maps]
    manifest = json.loads((model_dir / "manifest.json").read_text())
    header = {
        "model_sha256": manifest["files"],
        "dt": dt,
        "first_dt": rollout_dts(dt)[0],
        "features": int(feats.size),
        "steps": STEPS,
        "map": [MAP_H, MAP_W],
        "argmax_cells": [[a // MAP_W, a % MAP_W] for a in argmax],
        "input": "2*sin(0.05*x + 0.09*y + 1.3*c), already normalised, [1,3,{1},{0}]".format(
            *graph_input_size(model_dir)
        ),
    }
    (folder / "reference.json").write_text(json.dumps(header, indent=1) + "\n")


def parse_size(text: str) -> tuple[int, int]:
    """'384x256' -> (384, 256), width first as in the graphs' metadata."""
    try:
        width, height = (int(v) for v in text.split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT, e.g. 384x256") from None
    return width, height


def parse_strides(text: str) -> tuple[int, ...]:
    """'8,16,32' -> (8, 16, 32), the trunk strides the readout reads."""
    try:
        return tuple(int(s) for s in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected strides like 8,16") from None


def graph_input_size(folder: Path) -> tuple[int, int]:
    """The input size an exported encoder declares in its metadata."""
    props = {p.key: p.value for p in onnx.load(str(folder / "encoder.onnx")).metadata_props}
    return parse_size(props["gazepilot.input_size"])


def from_checkpoint(path: Path) -> tuple[GazeLNN, dict]:
    """The model of a training checkpoint and the metadata of its best epoch."""
    ckpt = torch.load(path, map_location="cpu")
    meta = dict(ckpt.get("meta", {}))
    model = GazeLNN(meta["backbone"], tuple(meta["strides"]), tuple(meta["input_size"]))
    model.load_state_dict(ckpt["model"])
    state = ckpt.get("state", {})
    history = state.get("history") or [{}]
    # The best epoch is `stale` epochs before the last one (best.pt is saved with stale = 0).
    best = history[max(len(history) - 1 - state.get("stale", 0), 0)]
    meta.update(epoch=best.get("epoch", 0), val_loss=best.get("val", math.nan))
    if "val_scanmatch" in best:
        meta["val_scanmatch"] = best["val_scanmatch"]
    return model, meta


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--checkpoint", type=Path, help="best.pt of a run (random weights if absent)")
    p.add_argument("--out", type=Path, required=True, help="folder for encoder.onnx, step.onnx")
    p.add_argument("--parity", type=Path, help="write the Rust parity fixture here")
    p.add_argument(
        "--parity-only",
        action="store_true",
        help="only write --parity, from the graphs already in --out",
    )
    p.add_argument(
        "--backbone",
        choices=sorted(TRUNKS),
        default=DEFAULT_BACKBONE,
        help="without --checkpoint: the random-weight model's backbone (for latency)",
    )
    p.add_argument(
        "--strides",
        type=parse_strides,
        default=DEFAULT_STRIDES,
        help="without --checkpoint: its strides, e.g. 8,16",
    )
    p.add_argument(
        "--input-size",
        type=parse_size,
        default=DEFAULT_INPUT,
        help="without --checkpoint: its input WIDTHxHEIGHT",
    )
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.parity_only:
        if not args.parity:
            p.error("--parity-only needs --parity DIR")
        image = synthetic_image(graph_input_size(args.out))
        feats, maps = run_onnxruntime(args.out, image.numpy(), dt=1.0)
        write_parity(args.parity, feats, maps, 1.0, args.out)
        print(f"parity fixture written to {args.parity} from {args.out}")
        return

    torch.manual_seed(args.seed)
    if args.checkpoint:
        model, meta = from_checkpoint(args.checkpoint)
    else:
        model, meta = GazeLNN(args.backbone, args.strides, args.input_size), {}
    print(describe(model))
    export_graphs(model, args.out, meta)

    image = synthetic_image(model.encoder.input_size)
    t_feats, t_maps = run_torch(model, image, dt=1.0)
    o_feats, o_maps = run_onnxruntime(args.out, image.numpy(), dt=1.0)
    diff = max(np.abs(t_feats - o_feats).max(), np.abs(t_maps - o_maps).max())
    print(f"onnxruntime vs torch max |diff|: {diff:.2e}")
    if diff > 1e-4:
        raise SystemExit(f"exported graphs disagree with PyTorch by {diff:.2e} (> 1e-4)")
    if args.parity:
        write_parity(args.parity, o_feats, o_maps, 1.0, args.out)
        print(f"parity fixture written to {args.parity}")
    sizes = {n: (args.out / n).stat().st_size / 1e6 for n in ("encoder.onnx", "step.onnx")}
    print("exported: " + ", ".join(f"{n} {s:.1f} MB" for n, s in sizes.items()))


if __name__ == "__main__":
    main()
