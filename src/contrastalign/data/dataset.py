"""A torch ``Dataset`` over a ``SampleSource``: corruption (eval), then transforms.

Randomness is derived from ``(seed, epoch, index)``, so a sample's augmentation does not depend
on the worker that loads it, and a resumed run sees the same augmentations.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch.utils.data

from contrastalign.data.misalign import RandomMisalign
from contrastalign.data.sample import Sample
from contrastalign.data.source import SampleSource
from contrastalign.data.transforms import SampleTransform

__all__ = ["DetectionDataset", "build_source", "build_transform", "build_dataset"]

# (source, index) -> Sample: e.g. a misalignment corruption (data/misalign.py).
Corruption = Callable[[SampleSource, int], Sample]


class DetectionDataset(torch.utils.data.Dataset):
    """Samples of one split, corrupted (optionally) and transformed.

    Args:
        source: the data source (synthetic world, nuScenes reader).
        transform: resize/crop and, in training, augmentation.
        seed: base seed for augmentation.
        corruption: optional ``(source, index) -> Sample`` applied before the transform; it
            replaces ``source[index]`` (misalignment: corrupt calibration or lag a modality).
        train_corruption: optional random ``(source, index, rng) -> Sample`` (training-time
            misalignment augmentation, ``misalign.RandomMisalign``), drawn per (seed, epoch, index).
    """

    def __init__(
        self,
        source: SampleSource,
        transform: SampleTransform | None = None,
        seed: int = 0,
        corruption: Corruption | None = None,
        train_corruption=None,
    ):
        self.source = source
        self.train_corruption = train_corruption
        self.transform = transform
        self.seed = int(seed)
        self.corruption = corruption
        # Set by the trainer before each epoch's iterator is created (workers are re-forked
        # per epoch, so they see it).
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.source)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __getitem__(self, index: int) -> Sample:
        index = int(index)
        rng = np.random.default_rng([self.seed, self.epoch, index, 0xA06])
        if self.corruption is not None:
            sample = self.corruption(self.source, index)
        elif self.train_corruption is not None:
            sample = self.train_corruption(self.source, index, rng)
        else:
            sample = self.source[index]
        if self.transform is not None:
            sample = self.transform(sample, rng)
        return sample


def build_source(data_cfg, split: str) -> SampleSource:
    """The data source named by ``data_cfg.name`` (``synthetic`` or ``nuscenes``)."""
    name = str(data_cfg.name)
    if name == "synthetic":
        from contrastalign.data.synthetic import SyntheticSource

        return SyntheticSource(data_cfg, split)
    if name == "nuscenes":
        from contrastalign.data.nuscenes import NuScenesSource

        return NuScenesSource.from_config(data_cfg, split)
    raise ValueError(f"unknown data source '{name}'; expected 'synthetic' or 'nuscenes' (data=...)")


def build_transform(cfg, train: bool) -> SampleTransform:
    """The resize/crop (and, in training, augmentation) of the composed config: ``cfg.image`` is
    the model input size, ``cfg.data.augment`` the augmentation (the evaluation and
    ``Detector.predict`` use ``train=False``)."""
    return SampleTransform((cfg.image.height, cfg.image.width), train=train, augment=cfg.data.augment)


def build_dataset(
    cfg, split: str, train: bool | None = None, corruption: Corruption | None = None
) -> DetectionDataset:
    """Dataset for ``split`` from the composed config (``cfg.data``, ``cfg.image``, ``cfg.seed``)."""
    train = (split == "train") if train is None else train
    source = build_source(cfg.data, split)
    aug = cfg.data.augment
    transform = build_transform(cfg, train)
    train_corruption = None
    if train and aug.enabled:
        rm = RandomMisalign(
            aug.misalign_prob,
            aug.misalign_rot_deg,
            aug.misalign_trans_m,
            aug.lag_prob,
            aug.lag_max_s,
            mode=str(getattr(aug, "misalign_mode", "rigid")),
            scale_max=float(getattr(aug, "misalign_scale_max", 1.0)),
        )
        train_corruption = rm if rm.active else None
    return DetectionDataset(
        source, transform, seed=int(cfg.seed), corruption=corruption, train_corruption=train_corruption
    )
