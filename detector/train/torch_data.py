"""torch adapter for :class:`detector.data.samples.DrowSamples`: cutouts, flip augmentation, collate.

Imports torch (``detector.data.drow`` and ``detector.nets.targets`` stay numpy-only). The cutout comes from
``detector.nets.cutout.scans_to_cutout(scans (T, N), phi (N,), config, **overrides) -> (N', T, M)``,
called once per sample on all T scans (the joint call of training).

Left-right flip: beams reversed, annotation angles negated, targets flipped
(:func:`detector.data.samples.flip_sample`), then cut out. This is a mirror image of the scene only because
``phi`` is antisymmetric about the x axis (``phi[N-1-i] == -phi[i]``): exact for
:func:`detector.data.drow.laser_phi`; a non-symmetric ``phi`` is refused.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch

from detector.data.samples import DrowSample, DrowSamples, flip_sample

__all__ = ["DrowTorchDataset", "collate_samples"]


class DrowTorchDataset(torch.utils.data.Dataset):
    """Cutouts and targets of :class:`DrowSamples`, as tensors.

    Item: ``{"input": (N', T, M) float32, "target_cls": (N',) int64 or None, "target_reg": (N', 2)
    float32 or None, "persons": (k, 2) float64 (r, phi), "recording": str, "seq": int, "flipped": bool}``.
    ``N' = N`` unless the cutout config strides over beams (``config.stride``); the targets are
    then taken at the same beams.

    Args:
        samples: the numpy dataset.
        cutout_config: a ``detector.nets.cutout.CutoutConfig`` (None: its defaults).
        flip_prob: probability of the left-right flip per item (0 for evaluation; 0.5 for training).
        generator: torch generator for the flip draw (None: torch's global RNG, which DataLoader seeds
            per worker and epoch).
        cutout_overrides: passed on to ``scans_to_cutout``.
    """

    def __init__(self, samples: DrowSamples, cutout_config: Any = None, *, flip_prob: float = 0.0,
                 generator: torch.Generator | None = None, **cutout_overrides: Any) -> None:
        if not 0.0 <= float(flip_prob) <= 1.0:
            raise ValueError(f"DrowTorchDataset: flip_prob = {flip_prob!r} must lie in [0, 1]")
        from detector.nets.cutout import CutoutConfig, scans_to_cutout  # the cutout module is optional at import

        self.samples = samples
        self.cutout_config = CutoutConfig() if cutout_config is None else cutout_config
        self.cutout_overrides = dict(cutout_overrides)
        self.flip_prob = float(flip_prob)
        self.generator = generator
        self._cutout = scans_to_cutout

    def __len__(self) -> int:
        return len(self.samples)

    def _draw_flip(self) -> bool:
        if self.flip_prob <= 0.0:
            return False
        if self.flip_prob >= 1.0:
            return True
        return bool(torch.rand((), generator=self.generator) < self.flip_prob)

    def item_from_sample(self, sample: DrowSample, flip: bool = False) -> dict:
        """The item of one numpy sample (``flip``: mirror it first)."""
        if flip:
            sample = flip_sample(sample)
        cut = np.asarray(self._cutout(sample.scans, sample.phi, self.cutout_config, **self.cutout_overrides),
                         dtype=np.float32)
        n = sample.scans.shape[1]
        sel = slice(None)
        if cut.shape[0] != n:
            stride = self.cutout_overrides.get("stride", getattr(self.cutout_config, "stride", None))
            if not stride or len(range(0, n, int(stride))) != cut.shape[0]:
                raise ValueError(f"DrowTorchDataset: cutout has {cut.shape[0]} points for {n} beams "
                                 f"(beam stride {stride!r})")
            sel = slice(None, None, int(stride))
        cls = reg = None
        if sample.target_cls is not None:
            cls = torch.from_numpy(np.ascontiguousarray(sample.target_cls[sel]))
            reg = torch.from_numpy(np.ascontiguousarray(sample.target_reg[sel]))
        return {"input": torch.from_numpy(np.ascontiguousarray(cut)), "target_cls": cls, "target_reg": reg,
                "persons": torch.from_numpy(np.array(sample.persons, dtype=np.float64)),
                "recording": sample.recording, "seq": int(sample.seq), "flipped": bool(sample.flipped)}

    def __getitem__(self, index: int) -> dict:
        return self.item_from_sample(self.samples[index], flip=self._draw_flip())


def collate_samples(batch: Sequence[dict]) -> dict:
    """Stack items: ``input`` (B, N', T, M), ``target_cls`` (B, N'), ``target_reg`` (B, N', 2) (None if any
    item has no targets), ``seq`` (B,) int64, ``flipped`` (B,) bool; ``persons`` and ``recording`` stay lists."""
    if not batch:
        raise ValueError("collate_samples: empty batch")
    shapes = {tuple(b["input"].shape) for b in batch}
    if len(shapes) != 1:
        raise ValueError(f"collate_samples: items have different input shapes {sorted(shapes)}")
    has_targets = all(b["target_cls"] is not None for b in batch)
    return {
        "input": torch.stack([b["input"] for b in batch]),
        "target_cls": torch.stack([b["target_cls"] for b in batch]) if has_targets else None,
        "target_reg": torch.stack([b["target_reg"] for b in batch]) if has_targets else None,
        "persons": [b["persons"] for b in batch],
        "recording": [b["recording"] for b in batch],
        "seq": torch.tensor([b["seq"] for b in batch], dtype=torch.int64),
        "flipped": torch.tensor([b["flipped"] for b in batch], dtype=torch.bool),
    }
