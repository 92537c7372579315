"""The frozen trunk's cache: one entry per image and flip, the same features as a live pass,
and read back from disk instead of recomputed."""

from __future__ import annotations

from pathlib import Path

import torch

from gazelnn import data as D
from gazelnn.features import TrunkFeatures
from gazelnn.model import GazeLNN


def test_cached_features_are_the_trunks_and_reload_from_disk(tmp_path: Path) -> None:
    torch.manual_seed(0)
    encoder = GazeLNN("efficientnet-lite0", (8, 16), (64, 64)).encoder.eval()
    images = {"a.jpg": torch.randint(0, 256, (3, 64, 64), dtype=torch.uint8)}
    cache = TrunkFeatures(encoder, images, tmp_path, show=False)
    assert set(cache.features) == {("a.jpg", False), ("a.jpg", True)}
    with torch.no_grad():
        flipped = encoder.trunk(
            D.normalise(images["a.jpg"].flip(-1), encoder.mean, encoder.std)[None]
        )
    for cached, live in zip(cache.get("a.jpg", True, torch.device("cpu")), flipped):
        assert cached.shape == live.shape
        assert torch.allclose(cached, live, atol=1e-2, rtol=1e-2)  # stored as float16
    (saved,) = tmp_path.glob("trunk-*.pt")
    # A second cache with the same key reads the file: poison it and see the poison come back.
    poisoned = {k: [torch.zeros_like(t) for t in v] for k, v in cache.features.items()}
    torch.save(poisoned, saved)
    again = TrunkFeatures(encoder, images, tmp_path, show=False)
    assert all(t.abs().max() == 0 for t in again.get("a.jpg", False, torch.device("cpu")))


def test_other_trunk_weights_or_pixels_get_their_own_cache(tmp_path: Path) -> None:
    """A warm start that changed the trunk (a fine-tuned export) must not read features cached
    for ImageNet's weights, nor a new image under an old name."""
    torch.manual_seed(0)
    encoder = GazeLNN("efficientnet-lite0", (8,), (64, 64)).encoder.eval()
    images = {"a.jpg": torch.randint(0, 256, (3, 64, 64), dtype=torch.uint8)}
    TrunkFeatures(encoder, images, tmp_path, show=False)
    with torch.no_grad():
        encoder.backbone.net._conv_stem.weight.add_(0.1)
    TrunkFeatures(encoder, images, tmp_path, show=False)
    TrunkFeatures(encoder, {"a.jpg": images["a.jpg"].flip(-1)}, tmp_path, show=False)
    assert len(list(tmp_path.glob("trunk-*.pt"))) == 3
