"""Train GazeLNN on one or several datasets in the OSIE schema.

    python -m gazelnn.train --data ../../../shared/datasets/{osie,mit1003,figrim} --out runs/main \
        --gazepilot ../../target/release/gazepilot

Several sets pool their train splits; each set's val split is scored on its own, and the
selection score is the mean over sets of validation ScanMatch divided by that set's human
agreement, so a set with easier images or fewer viewers does not outweigh the others.

The backbone starts from ImageNet weights (EfficientNet-Lite0's come with its PyPI package).
Phase 1 (`--finetune-blocks 0`, the default) keeps it frozen and caches its features once per
image and flip, so an epoch trains only the readout and the CfC step; phase 2 (`--finetune-blocks
N --init-onnx ...`) also trains the trunk's last N blocks at `--backbone-lr-scale` x the rate.

Adam at a constant learning rate, a checkpoint every epoch (`--resume` continues one), early
stopping and best.pt on validation ScanMatch scored by `gazepilot eval` when `--gazepilot` is
given (else on the validation loss), optional warm start from an exported model (`--init-onnx`),
and torch DDP when started under `torchrun` (gloo on CPU, nccl on GPU).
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
from .export import export_graphs, parse_size, parse_strides
from .features import TrunkFeatures
from .loss import kl_dtw_loss, pooled_saliency_kl_loss, step_consensus_kl_loss
from .model import (
    DEFAULT_BACKBONE,
    DEFAULT_INPUT,
    DEFAULT_STRIDES,
    NORMALISATION,
    TRUNKS,
    GazeLNN,
    describe,
)
from .scoring import eval_table
from .weights import load_backbone_weights, load_onnx_weights


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument(
        "--data",
        type=Path,
        nargs="+",
        required=True,
        help="dataset folders (OSIE schema); several train together",
    )
    p.add_argument("--out", type=Path, required=True, help="run folder: checkpoints, history")
    p.add_argument(
        "--drop-first",
        type=lambda s: [n for n in s.split(",") if n],
        default=[],
        metavar="SET,...",
        help="sets (folder names) whose scanpaths start on a central fixation cross: "
        "their first fixation is left out of training (the run prints each set's "
        "first-fixation offset from the centre to tell)",
    )
    p.add_argument(
        "--durations",
        choices=["dt", "ignore"],
        default="dt",
        help="dt: each step's dt is the previous fixation's duration over the mean; "
        "ignore: dt = 1 for every step, as in flight (with sets that lack durations, "
        "a constant dt would otherwise tell those sets apart from the rest)",
    )
    p.add_argument(
        "--balance",
        action="store_true",
        help="each set an equal share of every epoch's images (as many as the sets "
        "hold together): small sets repeat, large ones give a new subset each epoch",
    )
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--patience", type=int, default=20, help="early stopping on validation loss")
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--sigma", type=float, default=1.5, help="target Gaussian sigma in map cells")
    p.add_argument("--gamma", type=float, default=0.1, help="soft-DTW smoothing")
    p.add_argument(
        "--loss",
        choices=["kl-dtw", "step-consensus"],
        default="kl-dtw",
        help="kl-dtw: the paper's, per subject; step-consensus: KL to the mean of "
        "the subjects' step-t maps (what a per-step argmax decoder wants)",
    )
    p.add_argument(
        "--aux-saliency",
        type=float,
        default=0.0,
        metavar="WEIGHT",
        help="add WEIGHT x KL(pooled fixation map || the encoder's map as saliency)",
    )
    p.add_argument(
        "--saliency-epochs",
        type=int,
        default=0,
        metavar="K",
        help="first train the readout alone for K epochs as a saliency map (pooled "
        "fixations), so the sequence model starts from a map that already means it",
    )
    p.add_argument("--saliency-lr", type=float, default=1e-3)
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument("--init-onnx", type=Path, help="warm-start from an exported model folder")
    p.add_argument(
        "--init-step", type=Path, help="warm-start only the CfC step from an exported model folder"
    )
    p.add_argument("--backbone", choices=sorted(TRUNKS), default=DEFAULT_BACKBONE)
    p.add_argument(
        "--strides",
        type=parse_strides,
        default=DEFAULT_STRIDES,
        help="trunk strides the readout reads, e.g. 8 or 8,16 or 8,16,32",
    )
    p.add_argument(
        "--backbone-weights",
        type=Path,
        help="ImageNet state dict (default for efficientnet-lite0: the PyPI package's; "
        "mobilenet-v3-large: a torchvision .pth, else it trains from scratch)",
    )
    p.add_argument(
        "--input-size",
        type=parse_size,
        default=DEFAULT_INPUT,
        help="encoder input WIDTHxHEIGHT, multiples of 32 (the map stays 48x32)",
    )
    p.add_argument(
        "--finetune-blocks",
        type=int,
        default=0,
        metavar="N",
        help="0: frozen trunk with cached features; N: also train its last N blocks",
    )
    p.add_argument(
        "--backbone-lr-scale",
        type=float,
        default=0.1,
        help="learning rate of fine-tuned trunk blocks, relative to --lr",
    )
    p.add_argument(
        "--cache",
        type=Path,
        default=Path("runs/cache"),
        help="folder for the frozen trunk's cached features",
    )
    p.add_argument(
        "--gazepilot",
        type=Path,
        help="gazepilot binary: score validation ScanMatch each epoch and select on it",
    )
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads per process")
    p.add_argument("--max-minutes", type=float, default=math.inf, help="stop after this long")
    p.add_argument("--limit-images", type=int, default=0, help="use only N images (smoke runs)")
    p.add_argument(
        "--augment",
        choices=D.AUGMENTATIONS,
        default="flip",
        help="flip: mirror half the samples; strong: also colour jitter and zoom crops",
    )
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
    """The images keyed SET/NAME, resized once and kept as uint8 (74 kB each at 192x128)."""

    def __init__(self, roots: list[Path], keys: list[str], size: tuple[int, int]) -> None:
        self.pixels = {
            k: D.load_image(D.stimulus_path(roots, k), size) for k in tqdm(keys, desc="images")
        }


def epoch_order(by_set: list[list[D.Sample]], seed: int, balance: bool) -> list[D.Sample]:
    """One epoch's training samples, shuffled: every image once, or with `balance` an equal share
    of as many from each set."""
    rng = random.Random(seed)
    pooled = [s for samples in by_set for s in samples]
    if not balance:
        return rng.sample(pooled, len(pooled))
    share = len(pooled) // len(by_set)
    order = []
    for samples in by_set:
        passes = share // len(samples) + 1
        order += [s for _ in range(passes) for s in rng.sample(samples, len(samples))][:share]
    rng.shuffle(order)
    return order


def validation_scores(gazepilot: Path, roots: list[Path], model_dir: Path) -> dict[str, float]:
    """Each set's validation ScanMatch (`val_scanmatch_SET`) and human agreement (`val_human_SET`),
    the sets' mean ScanMatch (`val_scanmatch`) and mean ratio of the two (`val_human_ratio`)."""
    row, models, ratios = {}, [], []
    for root in roots:
        table = eval_table(gazepilot, root, "val", model_dir)
        model, human = table["model"]["scanmatch"], table["human"]["scanmatch"]
        row[f"val_scanmatch_{D.set_name(root)}"] = model
        row[f"val_human_{D.set_name(root)}"] = human
        models.append(model)
        ratios.append(model / human)
    row["val_scanmatch"] = sum(models) / len(models)
    row["val_human_ratio"] = sum(ratios) / len(ratios)
    return row


def run_epoch(
    model: torch.nn.Module,
    samples: list[D.Sample],
    images: Images,
    trunk: TrunkFeatures | None,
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
        if trunk is not None:  # frozen trunk: a flip is the cached flipped image
            flipped = training and augment_rng.random() < 0.5
            if flipped:
                cells = D.mirror_cells(cells)
            inputs = trunk.get(sample.image, flipped, device)
        else:
            if training:
                pixels, cells = D.augment(pixels, cells, args.augment, augment_rng)
            inputs = D.normalise(pixels, *NORMALISATION[args.backbone]).unsqueeze(0).to(device)
        target = D.target_maps(cells, args.sigma).to(device)
        with torch.set_grad_enabled(training):
            pred, features = model(
                inputs, sample.dts.to(device), with_features=True, from_trunk=trunk is not None
            )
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


def warm_up_readout(
    model: GazeLNN,
    train: list[D.Sample],
    val: list[D.Sample],
    trunk: TrunkFeatures,
    args: argparse.Namespace,
    device: torch.device,
    show: bool,
) -> None:
    """Fit the readout alone to each image's pooled fixations (the saliency loss), on the cached
    trunk features with flips: seconds an epoch, against minutes for the sequence model."""
    readout = [p for n, p in model.encoder.named_parameters() if not n.startswith("backbone.")]
    optimiser = torch.optim.Adam(readout, lr=args.saliency_lr)
    rng = random.Random(args.seed)

    def loss_of(sample: D.Sample, flipped: bool) -> torch.Tensor:
        cells = D.mirror_cells(sample.cells) if flipped else sample.cells
        feats = model.encoder.readout(trunk.get(sample.image, flipped, device))
        target = D.target_maps(cells, args.sigma).to(device)
        return pooled_saliency_kl_loss(feats, target, sample.mask.to(device))

    for epoch in range(1, args.saliency_epochs + 1):
        model.train(True)
        for sample in rng.sample(train, len(train)):
            loss = loss_of(sample, rng.random() < 0.5)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        model.train(False)
        with torch.no_grad():
            val_loss = sum(loss_of(s, False).item() for s in val) / max(len(val), 1)
        if show:
            print(
                f"saliency warm-up {epoch}/{args.saliency_epochs}: val KL {val_loss:.4f}",
                flush=True,
            )


def trainable_groups(model: GazeLNN, args: argparse.Namespace) -> list[dict]:
    """The readout and the step at --lr; of a pretrained trunk only the last --finetune-blocks
    blocks, at --backbone-lr-scale x --lr (a trunk without ImageNet weights trains whole)."""
    encoder = model.encoder
    head = [p for n, p in model.named_parameters() if not n.startswith("encoder.backbone.")]
    if not encoder.frozen_statistics:
        return [{"params": list(model.parameters())}]
    trunk = list(encoder.backbone.parameters())
    for p in trunk:
        p.requires_grad_(False)
    blocks = getattr(encoder.backbone, "net", None)
    layers = blocks._blocks if blocks is not None else encoder.backbone.features
    if not 0 <= args.finetune_blocks <= len(layers):
        raise SystemExit(
            f"--finetune-blocks {args.finetune_blocks}: expected 0 to "
            f"{len(layers)}, the trunk's blocks"
        )
    tuned = [
        p for layer in layers[len(layers) - args.finetune_blocks :] for p in layer.parameters()
    ]
    for p in tuned:
        p.requires_grad_(True)
    groups = [{"params": head}]
    if args.finetune_blocks > 0:
        groups.append({"params": tuned, "lr": args.lr * args.backbone_lr_scale})
    return groups


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    rank, world, device = setup_distributed()
    random.seed(args.seed + rank)
    torch.manual_seed(args.seed)
    show = rank == 0
    args.out.mkdir(parents=True, exist_ok=True)

    roots = list(args.data)
    D.check_distinct_names(roots)
    unknown = sorted(set(args.drop_first) - {D.set_name(r) for r in roots})
    if unknown:
        raise SystemExit(
            f"--drop-first {','.join(unknown)}: not among the sets {[D.set_name(r) for r in roots]}"
        )
    splits = {root: (D.load_split(root, "train"), D.load_split(root, "val")) for root in roots}
    if args.limit_images:
        n = args.limit_images
        splits = {r: (t[:n], v[:n]) for r, (t, v) in splits.items()}
    dt_scale = D.mean_duration_ms([(r, t) for r, (t, _) in splits.items()])

    def samples(root: Path, names: list[str]) -> list[D.Sample]:
        return D.load_samples(
            root,
            names,
            dt_scale,
            D.set_name(root) in args.drop_first,
            with_durations=args.durations == "dt",
        )

    train_by_set = [samples(r, t) for r, (t, _) in splits.items()]
    train = [s for by_set in train_by_set for s in by_set]
    val = [s for r, (_, v) in splits.items() for s in samples(r, v)]
    keys = [D.image_key(r, n) for r, (t, v) in splits.items() for n in t + v]
    images = Images(roots, keys, args.input_size)
    if show:
        sizes = ", ".join(f"{D.set_name(r)} {len(t)} / {len(v)}" for r, (t, v) in splits.items())
        print(f"train / val images: {sizes}; dt unit {dt_scale:.1f} ms")
        for r, (t, _) in splits.items():
            first, later = D.first_fixation_offsets(r, t)
            dropped = " (left out: --drop-first)" if D.set_name(r) in args.drop_first else ""
            print(
                f"{D.set_name(r)}: first fixation {first:.3f} from the centre, later ones "
                f"{later:.3f}{dropped}"
            )

    model = GazeLNN(args.backbone, args.strides, args.input_size).to(device)
    if show:
        print(describe(model))
    weights = None
    if args.backbone_weights or args.backbone == "efficientnet-lite0":
        weights = load_backbone_weights(model, args.backbone_weights)
        model.encoder.frozen_statistics = True
        if show:
            print(f"ImageNet backbone weights: {weights}")
    elif show:
        print("no ImageNet backbone weights given (--backbone-weights): training from scratch")
    if args.init_onnx:
        load_onnx_weights(model, args.init_onnx)
        if show:
            print(f"warm start from {args.init_onnx}")
    if args.init_step:
        load_onnx_weights(model, args.init_step, parts=("step",))
        if show:
            print(f"step warm start from {args.init_step}")
    trunk = None
    if args.finetune_blocks == 0 and weights is not None:
        trunk = TrunkFeatures(model.encoder, images.pixels, args.cache, show)
    optimiser = torch.optim.Adam(trainable_groups(model, args), lr=args.lr)
    state = {"epoch": 0, "best": math.inf, "stale": 0, "history": []}
    last = args.out / "last.pt"
    resuming = args.resume and last.exists()
    if args.saliency_epochs and not resuming:
        if trunk is None:
            raise SystemExit(
                "--saliency-epochs needs the frozen trunk (--finetune-blocks 0 and "
                "ImageNet weights)"
            )
        warm_up_readout(model, train, val, trunk, args, device, show)
    if resuming:
        ckpt = torch.load(last, map_location=device)
        model.load_state_dict(ckpt["model"])
        optimiser.load_state_dict(ckpt["optimiser"])
        state = ckpt["state"]
        if show:
            print(f"resumed {last} at epoch {state['epoch']}")
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model

    meta = {
        "dt_scale_ms": dt_scale,
        "sigma": args.sigma,
        "data_hash": D.dataset_hash(roots),
        "datasets": [D.set_name(r) for r in roots],
        "drop_first": args.drop_first,
        "balance": args.balance,
        "durations": args.durations,
        "backbone": args.backbone,
        "strides": list(args.strides),
        "input_size": list(args.input_size),
    }
    started = time.monotonic()
    while state["epoch"] < args.epochs and state["stale"] < args.patience:
        if (time.monotonic() - started) / 60 > args.max_minutes:
            if show:
                print(f"time budget of {args.max_minutes} min reached")
            break
        epoch = state["epoch"] + 1
        order = epoch_order(train_by_set, args.seed + epoch, args.balance)
        # Equal shards: DDP all-reduces gradients every step, so ranks must step in lock-step.
        order = order[: len(order) // world * world][rank::world]
        t0 = time.monotonic()
        train_loss = run_epoch(
            net, order, images, trunk, args, device, optimiser, f"epoch {epoch}", show
        )
        val_loss = run_epoch(
            model, val[rank::world], images, trunk, args, device, None, "val", show
        )
        row = {"epoch": epoch, "train": train_loss, "val": val_loss}
        # Lower is better for the selection score: -(ScanMatch / human), or the validation loss.
        score = val_loss
        if args.gazepilot and show:
            export_graphs(model, args.out / "val-export", {**meta, "epoch": epoch})
            row.update(validation_scores(args.gazepilot, roots, args.out / "val-export"))
            score = -row["val_human_ratio"]
        if args.gazepilot and dist.is_initialized():  # every rank stops and selects alike
            shared = torch.tensor([score])
            dist.broadcast(shared, 0)
            score = shared.item()
        improved = score < state["best"]
        state.update(epoch=epoch, stale=0 if improved else state["stale"] + 1)
        state["best"] = min(state["best"], score)
        state["history"].append({**row, "seconds": time.monotonic() - t0})
        if show:
            scanmatch = ""
            if "val_scanmatch" in row:
                per_set = " ".join(
                    f"{D.set_name(r)} {row[f'val_scanmatch_{D.set_name(r)}']:.4f}" for r in roots
                )
                scanmatch = f" val ScanMatch {per_set}, / human {row['val_human_ratio']:.4f}"
            print(
                f"epoch {epoch}: train {train_loss:.4f} val {val_loss:.4f}{scanmatch}"
                f"{' (best)' if improved else ''} {time.monotonic() - t0:.0f}s",
                flush=True,
            )
            ckpt = {
                "model": model.state_dict(),
                "optimiser": optimiser.state_dict(),
                "state": state,
                "meta": meta,
            }
            torch.save(ckpt, args.out / "last.tmp")
            os.replace(args.out / "last.tmp", last)  # never leave a half-written checkpoint
            if improved:
                torch.save(
                    {"model": model.state_dict(), "state": state, "meta": meta},
                    args.out / "best.pt",
                )
            (args.out / "history.json").write_text(json.dumps(state["history"], indent=1))
    if show and state["stale"] >= args.patience:
        print(f"early stop: no validation improvement for {args.patience} epochs")
    if dist.is_initialized():
        dist.destroy_process_group()


if __name__ == "__main__":
    main()
