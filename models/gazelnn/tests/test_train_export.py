"""End to end on the tiny dataset: train, resume, export, onnxruntime round trip, warm start."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import onnx
import torch

from gazelnn import data as D
from gazelnn import export, train
from gazelnn.model import GazeLNN
from gazelnn.weights import load_backbone_weights, load_onnx_weights


def train_on(data: list[Path], run: Path, *flags: str) -> None:
    """The recipe on the test sets into `run`, on one thread, with `flags` added."""
    train.main(["--data", *map(str, data), "--out", str(run), "--threads", "1", *flags])


def trained_and_pretrained(run: Path, strides: tuple[int, ...]) -> tuple[GazeLNN, GazeLNN]:
    """The model `run` trained last, and the ImageNet-initialised one it started from."""
    trained = GazeLNN("efficientnet-lite0", strides)
    trained.load_state_dict(torch.load(run / "last.pt")["model"])
    pretrained = GazeLNN("efficientnet-lite0", strides)
    load_backbone_weights(pretrained, None)
    return trained, pretrained


def test_train_resume_export_and_warm_start(tiny_dataset: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    cache = ["--cache", str(tmp_path / "cache")]
    train_on([tiny_dataset], run, *cache, "--epochs", "1", "--saliency-epochs", "1")
    history = json.loads((run / "history.json").read_text())
    assert [h["epoch"] for h in history] == [1]
    assert len(list((tmp_path / "cache").glob("trunk-*.pt"))) == 1
    train_on([tiny_dataset], run, *cache, "--epochs", "2", "--resume")
    history = json.loads((run / "history.json").read_text())
    assert [h["epoch"] for h in history] == [1, 2]

    out, parity = tmp_path / "export", tmp_path / "parity"
    export.main(["--checkpoint", str(run / "best.pt"), "--out", str(out), "--parity", str(parity)])
    meta = {p.key: p.value for p in onnx.load(str(out / "step.onnx")).metadata_props}
    assert meta["gazepilot.role"] == "step" and meta["gazepilot.map_size"] == "48x32"
    assert meta["gazepilot.backbone"] == "efficientnet-lite0"
    assert json.loads(meta["gazepilot.normalisation"]) == {"mean": [0.5] * 3, "std": [0.5] * 3}
    assert len(meta["gazepilot.data_hash"]) == 16
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["files"]) == {"encoder.onnx", "step.onnx"}
    reference = np.fromfile(parity / "reference.f32", dtype="<f4")
    assert reference.size == 32 * 48 * 9

    # onnxruntime on the exported graphs equals PyTorch on the checkpoint.
    model = GazeLNN()
    model.load_state_dict(torch.load(run / "best.pt")["model"])
    model.eval()
    image = export.synthetic_image()
    t_feats, t_maps = export.run_torch(model, image, 1.0)
    o_feats, o_maps = export.run_onnxruntime(out, image.numpy(), 1.0)
    assert np.abs(t_maps - o_maps).max() < 1e-5 and np.abs(t_feats - o_feats).max() < 1e-5

    # The graphs are folded: no batch norm, cast, shape arithmetic or pad left.
    for name in ("encoder.onnx", "step.onnx"):
        ops = {n.op_type for n in onnx.load(str(out / name)).graph.node}
        assert not ops & {"BatchNormalization", "Cast", "Constant", "Shape", "Pad"}, name

    # A warm start from the folded export computes what the trained model computes; every
    # weight outside the trunk's convolutions and batch norms is the trained one exactly.
    fresh = GazeLNN()
    load_onnx_weights(fresh, out)
    fresh.eval()
    f_feats, f_maps = export.run_torch(fresh, image, 1.0)
    assert np.abs(t_maps - f_maps).max() < 1e-5 and np.abs(t_feats - f_feats).max() < 1e-4
    for (name, a), b in zip(model.state_dict().items(), fresh.state_dict().values()):
        if "num_batches_tracked" not in name and not name.startswith("encoder.backbone."):
            assert torch.equal(a, b), name


def test_reference_rollout_is_the_training_rollout_at_mean_durations(tiny_dataset: Path) -> None:
    """The export's reference rollout (the one Rust must match) gives the first step dt = 0 like
    the training data, so at average fixation durations it equals the training forward pass."""
    from gazelnn import data as D

    samples = D.load_samples(tiny_dataset, D.load_split(tiny_dataset, "train"), 250.0)
    assert export.rollout_dts(1.0) == samples[0].dts[1].tolist()  # every duration is the mean
    torch.manual_seed(0)
    model = GazeLNN().eval()
    image = export.synthetic_image()
    _, maps = export.run_torch(model, image, 1.0)
    with torch.no_grad():
        trained = model(image, torch.tensor([export.rollout_dts(1.0)])).exp()[0].numpy()
    assert np.abs(maps - trained).max() < 1e-6
    # A constant dt (the rollout before this convention) gives a different first map.
    with torch.no_grad():
        constant = model(image, torch.ones(1, 8)).exp()[0].numpy()
    assert np.abs(constant[0] - trained[0]).max() > 1e-6


def trunk_and_head(model: GazeLNN) -> tuple[dict, dict]:
    state = {k: v.clone() for k, v in model.state_dict().items()}
    trunk = {k: v for k, v in state.items() if k.startswith("encoder.backbone.")}
    return trunk, {k: v for k, v in state.items() if k not in trunk}


def test_phase_one_trains_the_readout_and_step_on_a_frozen_trunk(
    tiny_dataset: Path, tmp_path: Path
) -> None:
    run = tmp_path / "frozen"
    train_on(
        [tiny_dataset], run, "--epochs", "1", "--strides", "8", "--cache", str(tmp_path / "cache")
    )
    trained, pretrained = trained_and_pretrained(run, (8,))
    trunk_after, head_after = trunk_and_head(trained)
    trunk_before, head_before = trunk_and_head(pretrained)
    assert all(torch.equal(trunk_after[k], v) for k, v in trunk_before.items())
    assert not torch.equal(
        head_after["encoder.squeeze.weight"], head_before["encoder.squeeze.weight"]
    )


def test_phase_two_tunes_only_the_last_blocks(tiny_dataset: Path, tmp_path: Path) -> None:
    run = tmp_path / "tuned"
    train_on(
        [tiny_dataset],
        run,
        *("--epochs", "1", "--strides", "8", "--finetune-blocks", "1", "--backbone-lr-scale", "1"),
    )
    trained, pretrained = trained_and_pretrained(run, (8,))
    after, before = trunk_and_head(trained)[0], trunk_and_head(pretrained)[0]
    changed = {
        k.split(".")[4]
        for k, v in before.items()
        if k.endswith("weight") and "_blocks" in k and not torch.equal(after[k], v)
    }
    assert changed == {"4"}  # the last of the five blocks that reach stride 8
    assert torch.equal(
        after["encoder.backbone.net._conv_stem.weight"],
        before["encoder.backbone.net._conv_stem.weight"],
    )


def test_two_sets_train_together_and_select_on_their_human_ratios(
    tiny_dataset: Path, tiny_scenes: Path, tmp_path: Path
) -> None:
    """The sets pool their train splits; each val split is scored apart and the selection score
    is the mean of model / human over the sets (a stand-in gazepilot gives the scores)."""
    fake = tmp_path / "gazepilot"
    scores = {tiny_dataset.name: (0.40, 0.50), tiny_scenes.name: (0.30, 0.40)}
    fake.write_text(
        f"#!{sys.executable}\n"
        "import json, pathlib, sys\n"
        f"scores = {scores!r}\n"
        "model, human = scores[pathlib.Path(sys.argv[sys.argv.index('--dataset') + 1]).name]\n"
        "print(json.dumps({'model': {'scanmatch': {'mean': model}},"
        " 'human': {'scanmatch': {'mean': human}}}))\n"
    )
    fake.chmod(0o755)
    run = tmp_path / "run"
    train_on(
        [tiny_dataset, tiny_scenes],
        run,
        *("--cache", str(tmp_path / "cache"), "--epochs", "1", "--gazepilot", str(fake)),
    )
    (row,) = json.loads((run / "history.json").read_text())
    assert row[f"val_scanmatch_{tiny_dataset.name}"] == 0.40
    assert row[f"val_scanmatch_{tiny_scenes.name}"] == 0.30
    assert row[f"val_human_{tiny_scenes.name}"] == 0.40
    assert abs(row["val_scanmatch"] - 0.35) < 1e-9
    assert abs(row["val_human_ratio"] - (0.8 + 0.75) / 2) < 1e-9
    meta = torch.load(run / "best.pt")["meta"]
    assert meta["datasets"] == [tiny_dataset.name, tiny_scenes.name]
    assert meta["data_hash"] == D.dataset_hash([tiny_dataset, tiny_scenes])


def test_a_balanced_epoch_gives_each_set_an_equal_share() -> None:
    def samples(name: str, n: int) -> list[D.Sample]:
        empty = torch.zeros(1, 8)
        cells = torch.zeros(1, 8, 2)
        return [D.Sample(f"{name}/{i}", cells, empty, empty.bool()) for i in range(n)]

    small, large = samples("small", 3), samples("large", 9)
    plain = train.epoch_order([small, large], 1, balance=False)
    assert sorted(s.image for s in plain) == sorted(s.image for s in small + large)
    order = train.epoch_order([small, large], 1, balance=True)
    assert len(order) == 12
    names = [s.image for s in order]
    assert sum(n.startswith("small/") for n in names) == 6  # every small image twice
    assert all(names.count(s.image) == 2 for s in small)
    assert len({n for n in names if n.startswith("large/")}) == 6  # 6 of the 9, once each
    other = train.epoch_order([small, large], 2, balance=True)
    assert {s.image for s in other} != set(names), "another epoch, another subset"
