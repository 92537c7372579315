"""The frozen trunk's features, computed once per image and per flip (phase 1 of training).

With the backbone frozen an epoch only trains the readout and the CfC step, so the trunk's
output is cached in memory as float16 and, keyed by everything it depends on (`cache_key`), on
disk.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import torch
from tqdm import tqdm

from . import data as D
from .model import Encoder


def cache_key(encoder: Encoder, images: dict[str, torch.Tensor]) -> str:
    """Everything the cached features depend on: the trunk's layout and its weights as they are
    (ImageNet's, or a warm start's), and the images' names and pixels."""
    h = hashlib.sha256()
    h.update(f"{encoder.backbone_name}|{encoder.strides}|{encoder.input_size}".encode())
    for name, tensor in encoder.backbone.state_dict().items():
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    for name in sorted(images):
        h.update(name.encode())
        h.update(images[name].contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


class TrunkFeatures:
    """features[(name, flipped)] = the trunk's outputs (float16, one tensor per stride)."""

    def __init__(
        self,
        encoder: Encoder,
        images: dict[str, torch.Tensor],
        cache_dir: Path | None,
        show: bool = True,
    ) -> None:
        names = sorted(images)
        path = cache_dir / f"trunk-{cache_key(encoder, images)}.pt" if cache_dir else None
        if path and path.exists():
            self.features = torch.load(path)
            if show:
                print(f"trunk features from {path}")
            return
        self.features: dict[tuple[str, bool], list[torch.Tensor]] = {}
        was_training = encoder.training
        encoder.eval()
        with torch.no_grad():
            for name in tqdm(names, desc="trunk features", disable=not show):
                for flipped in (False, True):
                    pixels = images[name].flip(-1) if flipped else images[name]
                    feats = encoder.trunk(
                        D.normalise(pixels, encoder.mean, encoder.std).unsqueeze(0)
                    )
                    self.features[(name, flipped)] = [f.half() for f in feats]
        encoder.train(was_training)
        if path:
            path.parent.mkdir(parents=True, exist_ok=True)
            torch.save(self.features, path.with_suffix(".tmp"))
            os.replace(path.with_suffix(".tmp"), path)  # never leave a half-written cache

    def get(self, name: str, flipped: bool, device: torch.device) -> list[torch.Tensor]:
        return [f.to(device).float() for f in self.features[(name, flipped)]]
