"""Train GazeLNN on a dataset in the OSIE schema.

    python -m gazelnn.train --data ../../../shared/datasets/osie --out runs/main

Adam at a constant learning rate, early stopping on the validation loss, a checkpoint every epoch
(`--resume` continues one), optional warm start from an exported model (`--init-onnx`), and
torch DDP when started under `torchrun` (gloo on CPU, nccl on GPU).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import time
from pathlib import Path

import torch
import torch.distributed as dist
from tqdm import tqdm

from . import data as D
from .loss import kl_dtw_loss, pooled_saliency_kl_loss, step_consensus_kl_loss
from .model import GazeLNN, describe
from .weights import load_backbone_weights, load_onnx_weights


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="dataset folder (OSIE schema)")
    p.add_argument("--out", type=Path, required=True, help="run folder: checkpoints, history")
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--patience", type=int, default=20, help="early stopping on validation loss")
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--sigma", type=float, default=1.5, help="target Gaussian sigma in map cells")
    p.add_argument("--gamma", type=float, default=0.1, help="soft-DTW smoothing")
    p.add_argument("--loss", choices=["kl-dtw", "step-consensus"], default="kl-dtw",
                   help="kl-dtw: the paper's, per subject; step-consensus: KL to the mean of "
                   "the subjects' step-t maps (what a per-step argmax decoder wants)")
    p.add_argument("--aux-saliency", type=float, default=0.0, metavar="WEIGHT",
                   help="add WEIGHT x KL(pooled fixation map || the encoder's map as saliency)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument("--init-onnx", type=Path, help="warm-start from an exported model folder")
    p.add_argument("--backbone-weights", type=Path, help="ImageNet MobileNetV3-Large state dict")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads per process")
    p.add_argument("--max-minutes", type=float, default=math.inf, help="stop after this long")
    p.add_argument("--limit-images", type=int, default=0, help="use only N images (smoke runs)")
    p.add_argument("--augment", choices=D.AUGMENTATIONS, default="flip",
                   help="flip: mirror half the samples; strong: also colour jitter and zoom crops")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def setup_distributed() -> tuple[int, int, torch.device]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1:
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend)
    rank = dist.get_rank() if world > 1 else 0
    if torch.cuda.is_available():
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)
    else:
        device = torch.device("cpu")
    return rank, world, device


class Images:
    """All images of a split, resized once and kept as uint8 (165 MB for OSIE's 560)."""

    def __init__(self, root: Path, names: list[str]) -> None:
        self.pixels = {n: D.load_image(root / "stimuli" / n) for n in tqdm(names, desc="images")}


def run_epoch(
    model: torch.nn.Module,
    samples: list[D.Sample],
    images: Images,
    args: argparse.Namespace,
    device: torch.device,
    optimiser: torch.optim.Optimizer | None,
    desc: str,
    show: bool,
) -> float:
    training = optimiser is not None
    augment_rng = random.Random(random.random())
    model.train(training)
    total, count = 0.0, 0
    bar = tqdm(samples, desc=desc, disable=not show, leave=False)
    for sample in bar:
        pixels, cells = images.pixels[sample.image], sample.cells
        if training:
            pixels, cells = D.augment(pixels, cells, args.augment, augment_rng)
        image = D.normalise(pixels).unsqueeze(0).to(device)
        target = D.target_maps(cells, args.sigma).to(device)
        with torch.set_grad_enabled(training):
            pred, features = model(image, sample.dts.to(device), with_features=True)
            mask = sample.mask.to(device)
            if args.loss == "step-consensus":
                loss = step_consensus_kl_loss(pred, target, mask)
            else:
                loss = kl_dtw_loss(pred, target, mask, args.gamma)
            if args.aux_saliency > 0:
                loss = loss + args.aux_saliency * pooled_saliency_kl_loss(features, target, mask)
        if training:
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        total += loss.item()
        count += 1
        bar.set_postfix(loss=f"{total / count:.3f}")
    stats = torch.tensor([total, float(count)])
    if dist.is_initialized():
        dist.all_reduce(stats)
    return (stats[0] / stats[1].clamp_min(1)).item()


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    rank, world, device = setup_distributed()
    random.seed(args.seed + rank)
    torch.manual_seed(args.seed)
    show = rank == 0
    args.out.mkdir(parents=True, exist_ok=True)

    train_names = D.load_split(args.data, "train")
    val_names = D.load_split(args.data, "val")
    if args.limit_images:
        train_names, val_names = train_names[: args.limit_images], val_names[: args.limit_images]
    dt_scale = D.mean_duration_ms(args.data, train_names)
    train = D.load_samples(args.data, train_names, dt_scale)
    val = D.load_samples(args.data, val_names, dt_scale)
    images = Images(args.data, train_names + val_names)

    model = GazeLNN().to(device)
    if show:
        print(describe(model))
    if args.backbone_weights:
        load_backbone_weights(model, args.backbone_weights)
    elif show:
        print("no ImageNet backbone weights given (--backbone-weights): training from scratch")
    if args.init_onnx:
        load_onnx_weights(model, args.init_onnx)
        if show:
            print(f"warm start from {args.init_onnx}")
    optimiser = torch.optim.Adam(model.parameters(), lr=args.lr)
    state = {"epoch": 0, "best": math.inf, "stale": 0, "history": []}
    last = args.out / "last.pt"
    if args.resume and last.exists():
        ckpt = torch.load(last, map_location=device)
        model.load_state_dict(ckpt["model"])
        optimiser.load_state_dict(ckpt["optimiser"])
        state = ckpt["state"]
        if show:
            print(f"resumed {last} at epoch {state['epoch']}")
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model

    meta = {"dt_scale_ms": dt_scale, "sigma": args.sigma, "data_hash": D.dataset_hash(args.data)}
    started = time.monotonic()
    while state["epoch"] < args.epochs and state["stale"] < args.patience:
        if (time.monotonic() - started) / 60 > args.max_minutes:
            if show:
                print(f"time budget of {args.max_minutes} min reached")
            break
        epoch = state["epoch"] + 1
        order = random.Random(args.seed + epoch).sample(train, len(train))
        # Equal shards: DDP all-reduces gradients every step, so ranks must step in lock-step.
        order = order[: len(order) // world * world][rank::world]
        t0 = time.monotonic()
        train_loss = run_epoch(net, order, images, args, device, optimiser, f"epoch {epoch}", show)
        val_loss = run_epoch(model, val[rank::world], images, args, device, None, "val", show)
        improved = val_loss < state["best"]
        state.update(epoch=epoch, stale=0 if improved else state["stale"] + 1)
        state["best"] = min(state["best"], val_loss)
        state["history"].append(
            {"epoch": epoch, "train": train_loss, "val": val_loss, "seconds": time.monotonic() - t0}
        )
        if show:
            print(f"epoch {epoch}: train {train_loss:.4f} val {val_loss:.4f}"
                  f"{' (best)' if improved else ''} {time.monotonic() - t0:.0f}s", flush=True)
            ckpt = {"model": model.state_dict(), "optimiser": optimiser.state_dict(),
                    "state": state, "meta": meta}
            torch.save(ckpt, args.out / "last.tmp")
            os.replace(args.out / "last.tmp", last)  # never leave a half-written checkpoint
            if improved:
                torch.save({"model": model.state_dict(), "state": state, "meta": meta},
                           args.out / "best.pt")
            (args.out / "history.json").write_text(json.dumps(state["history"], indent=1))
    if show and state["stale"] >= args.patience:
        print(f"early stop: no validation improvement for {args.patience} epochs")
    if dist.is_initialized():
        dist.destroy_process_group()


if __name__ == "__main__":
    main()
