"""The training items of ``crowdsim-train``: published samples, and chunks of consecutive scans.

Two kinds of item, both keyed by ``(epoch, index)`` so that every random choice (flip, crop, chunk
offsets) comes from ``numpy.random.default_rng([seed, epoch, index])``, independent of worker processes
and of where a run was resumed:

* :class:`SampleItems` (the published recipe): one annotated scan with its ``T - 1`` previous scans;
  the loss is on the newest scan only.
* :class:`ChunkItems` (sequence training): ``L`` consecutive scans of one recording, each cut out on its
  own, streamed through the network as at inference (DR-SPAAM's template carried from scan to scan).
  The loss is on every annotated scan after the first ``burn_in`` of the chunk, whose templates are
  still warming up. A network's forward pass costs one scan per supervised scan (plus the burn-in),
  against ``T`` scans in the published recipe, which is where the speed of the shipped recipe comes
  from (``benchmarks/perf_train.py``). It needs scans annotated densely (``crowdsim-generate --annotate
  all``); sparse annotation leaves most frames without a loss.

Crops: ``crop_points`` contiguous cutouts, the same window for all frames of an item, so that the
attention band sees the same neighbours in every frame. :func:`cut_windows` says which share of
DR-SPAAM's attention windows a crop cuts at its edges (the recipe keeps it at most 5 %).
"""
from __future__ import annotations

import numpy as np
import torch

from detector.data.samples import DrowSamples
from detector.train.torch_data import DrowTorchDataset

__all__ = ["SampleItems", "ChunkItems", "epoch_batches", "collate_chunks", "cut_windows", "crop_slice"]


def crop_slice(rng: np.random.Generator, num_points: int, crop_points: int) -> slice:
    """A random window of ``crop_points`` contiguous cutouts (the whole scan if 0 or not smaller)."""
    if 0 < crop_points < num_points:
        s = int(rng.integers(0, num_points - crop_points + 1))
        return slice(s, s + crop_points)
    return slice(None)


def cut_windows(crop_points: int, num_points: int, window_size: int) -> float:
    """Share of the attention windows of a crop that reach past its edges (0 for a whole scan).

    A window of ``w`` cutouts centred on each of the ``C`` cutouts of a crop misses neighbours for the
    ``2 (w // 2)`` cutouts nearest the two edges; on a whole scan the scan's own ends are not a cut.
    """
    if crop_points <= 0 or crop_points >= num_points or window_size <= 1:
        return 0.0
    return min(2 * (window_size // 2), crop_points) / crop_points


class SampleItems(torch.utils.data.Dataset):
    """Published samples keyed by ``(epoch, index)``: flip and crop drawn from ``default_rng([seed, epoch, index])``.

    Item: :class:`detector.train.torch_data.DrowTorchDataset`'s, ``input (N', T, M)``, targets of the newest scan.
    """

    def __init__(self, base: DrowTorchDataset, seed: int, crop_points: int, flip_prob: float) -> None:
        self.base, self.seed, self.crop, self.flip_prob = base, int(seed), int(crop_points), float(flip_prob)

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, key: tuple[int, int]) -> dict:
        epoch, index = key
        rng = np.random.default_rng([self.seed, epoch, index])
        flip = bool(rng.random() < self.flip_prob)
        item = self.base.item_from_sample(self.base.samples[index], flip=flip)
        sel = crop_slice(rng, item["input"].shape[0], self.crop)
        for k in ("input", "target_cls", "target_reg"):
            item[k] = item[k][sel]
        return item


class ChunkItems(torch.utils.data.Dataset):
    """Chunks of ``length`` consecutive scans of one recording, keyed by ``(epoch, index)``.

    Recording ``r`` with ``S`` scans holds ``S // length`` chunks; in each epoch they start at an offset
    drawn in ``[0, S - length * (S // length)]`` (``default_rng([seed, epoch, 2**31 + r])``), so that the
    chunk borders move between epochs. With ``strides`` other than ``(1,)`` (a recipe change, off in ``make
    models``), each chunk's scans lie ``s`` apart, ``s`` drawn uniformly from ``strides`` per chunk and epoch
    (``default_rng([seed, epoch, 2**32 + index])``), as a scanner ``s`` times slower would deliver them; the
    chunk starts where its stride-1 chunk starts, moved back where it would run past the recording's end.
    Item::

        input (N', L, M) float32        every scan's own cutouts (DR-SPAAM's fixed cutout)
        target_cls (L, N') int64        the scan's labels; -1 (ignored) on the burn-in and unannotated scans
        target_reg (L, N', 2) float32
        supervised (L,) bool            which scans carry a loss

    Args:
        samples: every scan of the split, one scan each (``DrowSamples(..., num_scans=1, all_scans=True)``).
        cutout_config: the network's cutout (fixed).
        strides: the scan strides a chunk is drawn at (default: consecutive scans only).
    """

    def __init__(self, samples: DrowSamples, cutout_config, *, length: int, burn_in: int, seed: int,
                 crop_points: int, flip_prob: float, strides: tuple[int, ...] = (1,)) -> None:
        if not samples.all_scans or samples.num_scans != 1:
            raise ValueError("ChunkItems: samples must hold every scan, one scan each "
                             "(DrowSamples(..., num_scans=1, all_scans=True))")
        if not 1 <= int(length) or not 0 <= int(burn_in) < int(length):
            raise ValueError(f"ChunkItems: burn_in = {burn_in!r} must lie in [0, length = {length!r})")
        self.base = DrowTorchDataset(samples, cutout_config)
        self.samples = samples
        self.length, self.burn_in = int(length), int(burn_in)
        self.seed, self.crop, self.flip_prob = int(seed), int(crop_points), float(flip_prob)
        counts = samples.counts
        per = counts // self.length
        self._recording = np.repeat(np.arange(len(counts)), per)             # chunk -> recording
        self._rank = np.concatenate([np.arange(n) for n in per]) if len(per) else np.zeros(0, np.int64)
        self._spare = counts - per * self.length                             # room for the epoch's offset
        self._starts = np.concatenate([[0], np.cumsum(counts)])[:-1]         # first sample of each recording
        self._counts = counts
        self.strides = tuple(int(v) for v in strides)
        if not self.strides or min(self.strides) < 1:
            raise ValueError(f"ChunkItems: strides = {strides!r} must be positive integers")
        span = (self.length - 1) * max(self.strides) + 1
        for r in range(len(counts)):
            if per[r] and counts[r] < span:
                raise ValueError(f"{samples.paths[r]}: {int(counts[r])} scans, fewer than a chunk of {self.length} "
                                 f"scans at stride {max(self.strides)} spans ({span})")

    def __len__(self) -> int:
        return int(self._recording.shape[0])

    def supervised_per_chunk(self) -> int:
        """Scans with a loss per chunk when every scan is annotated."""
        return self.length - self.burn_in

    def rows(self, epoch: int, index: int) -> np.ndarray:
        """Sample indices of chunk ``index`` in ``epoch``: ``length`` scans of one recording, consecutive or
        at the chunk's drawn stride."""
        r = int(self._recording[index])
        offset = int(np.random.default_rng([self.seed, epoch, 2 ** 31 + r]).integers(0, self._spare[r] + 1))
        first = offset + int(self._rank[index]) * self.length
        if self.strides == (1,):
            return int(self._starts[r]) + np.arange(first, first + self.length)
        s = int(np.random.default_rng([self.seed, epoch, 2 ** 32 + index]).choice(self.strides))
        span = (self.length - 1) * s + 1
        first = min(first, int(self._counts[r]) - span)
        return int(self._starts[r]) + first + s * np.arange(self.length)

    def __getitem__(self, key: tuple[int, int]) -> dict:
        epoch, index = key
        rng = np.random.default_rng([self.seed, epoch, index])
        flip = bool(rng.random() < self.flip_prob)
        frames = [self.base.item_from_sample(self.samples[int(i)], flip=flip) for i in self.rows(epoch, index)]
        n = frames[0]["input"].shape[0]
        sel = crop_slice(rng, n, self.crop)
        inputs, cls, reg, supervised = [], [], [], []
        for t, f in enumerate(frames):
            inputs.append(f["input"][sel, 0])
            keep = f["target_cls"] is not None and t >= self.burn_in
            supervised.append(keep)
            if f["target_cls"] is None:
                cls.append(torch.full((n,), -1, dtype=torch.int64)[sel])
                reg.append(torch.zeros((n, 2), dtype=torch.float32)[sel])
            else:
                c = f["target_cls"][sel]
                cls.append(c if keep else torch.full_like(c, -1))
                reg.append(f["target_reg"][sel])
        return {"input": torch.stack(inputs, dim=1), "target_cls": torch.stack(cls), "target_reg": torch.stack(reg),
                "supervised": torch.tensor(supervised), "recording": frames[0]["recording"],
                "seq": int(frames[0]["seq"]), "flipped": flip}


def collate_chunks(batch: list[dict]) -> dict:
    """Stack chunk items: ``input (B, N', L, M)``, ``target_cls (B, L, N')``, ``target_reg (B, L, N', 2)``,
    ``supervised (B, L)``."""
    out = {k: torch.stack([b[k] for b in batch]) for k in ("input", "target_cls", "target_reg", "supervised")}
    out["recording"] = [b["recording"] for b in batch]
    return out


def epoch_batches(num_items: int, batch_size: int, seed: int, epoch: int) -> list[list[tuple[int, int]]]:
    """The epoch's shuffled batches of ``(epoch, index)`` keys (the last one may be smaller)."""
    order = np.random.default_rng([seed, epoch]).permutation(num_items)
    return [[(epoch, int(i)) for i in order[s:s + batch_size]] for s in range(0, num_items, batch_size)]
