"""Cheaper supervised scans for the stateless networks (DROW3, DROW (T)): cutouts sampled per scan (issue 24).

DROW3 and DROW (T) classify every cutout on its own: a cutout's outputs depend only on its own ``T x M``
samples (in eval mode exactly; in training mode BatchNorm's batch statistics couple the cutouts of a batch, see
below). So the loss of a scan can be estimated from a subset of its cutouts, and only that subset needs a
forward and backward pass. Per scan ``b`` of a batch, :func:`sample_cutouts` keeps

* every *positive* cutout (class target > 0) and every *near-positive* one: a negative (target 0) within
  ``near_beams`` beams of a positive of the same scan, the hard negatives just outside a person's label
  radius; each with weight 1;
* ``n_b = min(num_negatives, R_b)`` of the scan's ``R_b`` other negatives, drawn uniformly without replacement:
  each is kept with probability ``pi = n_b / R_b`` and weighted ``1 / pi = R_b / n_b`` (Horvitz-Thompson);
* no ignored cutout (target < 0): the full loss never sees them either.

:func:`sampled_detection_loss` is then :func:`detector.nets.loss.detection_loss` with the class term
reweighted: ``cls = sum_kept w_i bce_i / V``, ``V`` the number of non-ignored cutouts of the *whole* batch (the
full loss's denominator). Its expectation over the draw is exactly the full-batch class loss, and the offset
term (a mean over the positives, which are all kept) is the full one itself, so ``E[sampled] = full``
(``tests/detector/train/test_sampling.py`` checks it over many seeds). With ``num_negatives >= R_b`` for every
scan nothing is dropped and the loss equals ``detection_loss``'s to float32 rounding.

What it saves: a DROW-like scan of 450 cutouts with a few persons keeps its positives, their near-positives and
``num_negatives`` others, e.g. about 60 + 32 cutouts instead of 450 or a crop of 224
(``benchmarks/perf_train.py`` measures the supervised scans per second). The cutouts themselves are still made
for the whole scan by the data loader (``detector.train.torch_data``).

Caveat, training mode: blocks 3-4 (and 1-2 unless frozen) normalise with the statistics of the batch they
see, and a sampled batch holds a larger share of persons than a whole scan; the gradient estimate is
unbiased for the network as it normalises the sampled batch, and BatchNorm's running averages (used at
inference) are those of sampled batches. Measured with the shipped DROW3 on 24 scans of crowdsim-generate's
DROW-like defaults (blocks 1-2 frozen, ``--sample-negatives 32``: 14 % of the cutouts run, 20 % of them positive
against 2.8 % of a whole scan): the per-channel batch variances at blocks 3-4's BatchNorms are 0.96-1.12 times
the whole batch's (medians per layer) and the means move by at most 0.07 standard deviations; validation (whole
scans, eval mode) measures what is left of it.

DR-SPAAM (and DR-AM): its attention mixes every cutout with its neighbours' templates, so blocks 1-2 and the
memory must run on every cutout of every scan of a chunk; what follows the memory (blocks 3-4 and the heads) is
per cutout again, and there the draw applies: :meth:`detector.nets.models.DrSpaam.forward_frames` with
``select`` runs them on the kept cutouts only (``crowdsim-train --sequence L --sample-negatives N``). A kept
cutout's outputs are then exactly the full chunk's (in eval mode; tested), so the loss stays unbiased, and the
gradient reaches the gate through every template update of the chunk as before. Blocks 3-4 are about two
thirds of a cutout's multiply-adds and, with blocks 1-2 frozen, nearly all of the backward pass.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from detector.nets.loss import detection_loss

__all__ = ["NEAR_BEAMS", "CutoutSample", "near_positive_mask", "sample_cutouts", "sampled_detection_loss",
           "sampled_forward_loss", "step_rng"]

#: default ``near_beams``: negatives within this many beams of a positive are always kept (5 beams of 0.5 deg:
#: 0.13 m at 3 m, 0.44 m at 10 m beyond the edge of a person's 0.35 m label radius)
NEAR_BEAMS = 5


@dataclasses.dataclass(frozen=True)
class CutoutSample:
    """The cutouts kept of a ``(B, N)`` batch of scans, and their loss weights.

    Fields:
        batch, point: ``(K,)`` int64, the scan (``0..B-1``) and the cutout (``0..N-1``) of each kept cutout, in
            row-major order of the batch.
        weight: ``(K,)`` float32, the inverse inclusion probability of each (1 for positives and near-positives).
        num_valid: ``V``, the non-ignored cutouts of the whole batch: the denominator of the full class loss.
        num_points: ``B N``, every cutout of the batch.
    """

    batch: Tensor
    point: Tensor
    weight: Tensor
    num_valid: int
    num_points: int

    @property
    def num_kept(self) -> int:
        """``K``, the cutouts kept."""
        return int(self.batch.shape[0])

    def take(self, t: Tensor) -> Tensor:
        """The kept entries of a per-cutout tensor ``(B, N, ...)`` as one scan of ``K`` cutouts: ``(1, K, ...)``."""
        return t[self.batch.to(t.device), self.point.to(t.device)][None]


def step_rng(seed: int, step: int) -> np.random.Generator:
    """The draw of optimizer step ``step`` of a run seeded ``seed``: ``default_rng([seed, 2**40 + step, 0])``, a key
    no data draw of ``crowdsim-train`` uses (those are ``[seed, epoch, index]`` and ``[seed, epoch]``, epochs below
    2**40), fixed by the seed and the step alone, so a resumed run draws what an uninterrupted one does."""
    return np.random.default_rng([int(seed), 2 ** 40 + int(step), 0])


def _labels(target_cls) -> np.ndarray:
    labels = target_cls.detach().cpu().numpy() if isinstance(target_cls, Tensor) else np.asarray(target_cls)
    if labels.ndim != 2:
        raise ValueError(f"sample_cutouts: target_cls must be (B, N), got shape {labels.shape}")
    if not np.issubdtype(labels.dtype, np.integer):
        raise TypeError(f"sample_cutouts: target_cls must hold integer labels, got {labels.dtype}")
    return labels


def _check_count(name: str, value, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"sample_cutouts: {name} = {value!r} must be an int")
    if value < lo:
        raise ValueError(f"sample_cutouts: {name} = {value!r} must be >= {lo}")
    return int(value)


def near_positive_mask(target_cls, near_beams: int = NEAR_BEAMS) -> np.ndarray:
    """The cutouts always kept: ``(B, N)`` bool, positives (> 0) and the negatives (== 0) within ``near_beams``
    beams of a positive of the same scan (ignored cutouts, < 0, never)."""
    labels = _labels(target_cls)
    near_beams = _check_count("near_beams", near_beams, 0)
    pos = labels > 0
    B, N = pos.shape
    # a window sum of the positives over [i - near_beams, i + near_beams], by cumulative sums
    c = np.concatenate([np.zeros((B, 1), np.int64), np.cumsum(pos, axis=1, dtype=np.int64)], axis=1)
    idx = np.arange(N)
    lo, hi = np.clip(idx - near_beams, 0, N), np.clip(idx + near_beams + 1, 0, N)
    near = (c[:, hi] - c[:, lo]) > 0
    return pos | (near & (labels == 0))


def sample_cutouts(target_cls, num_negatives: int, rng: np.random.Generator,
                   near_beams: int = NEAR_BEAMS) -> CutoutSample:
    """Every positive and near-positive cutout of each scan, and ``num_negatives`` of its other negatives.

    Args:
        target_cls: ``(B, N)`` integer class targets (> 0 person, 0 background, < 0 ignored), tensor or array.
        num_negatives: far negatives drawn per scan, uniformly without replacement (all of them where a scan
            has no more).
        rng: the source of the draw (a ``numpy.random.Generator``; the trainer seeds one per step).
        near_beams: see :func:`near_positive_mask`.

    Returns:
        The :class:`CutoutSample`, far negatives weighted ``R_b / n_b``. A batch whose cutouts are all ignored
        keeps one, at weight 0 (its loss is 0, as the full loss's is).

    Raises:
        ValueError: ``target_cls`` not 2-D, a count below its minimum (``num_negatives`` 1, ``near_beams`` 0).
        TypeError: non-integer labels or counts, or ``rng`` not a numpy Generator.
    """
    labels = _labels(target_cls)
    num_negatives = _check_count("num_negatives", num_negatives, 1)
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"sample_cutouts: rng must be a numpy.random.Generator, got {type(rng).__name__}")
    sure = near_positive_mask(labels, near_beams)
    far = (labels == 0) & ~sure
    B, N = labels.shape
    num_far = far.sum(axis=1)                                           # R_b
    drawn = np.minimum(num_far, num_negatives)                          # n_b
    # a uniform draw without replacement per row: random keys, far cutouts first, the n_b smallest kept
    keys = np.where(far, rng.random((B, N)), 2.0)
    rank = np.empty((B, N), np.int64)
    rank[np.arange(B)[:, None], np.argsort(keys, axis=1, kind="stable")] = np.arange(N)
    take_far = far & (rank < drawn[:, None])
    weight = np.where(take_far, (num_far / np.maximum(drawn, 1))[:, None], 1.0)
    keep = sure | take_far
    if not keep.any():          # every cutout ignored: one, at weight 0, so that the network still runs
        keep[0, 0], weight[0, 0] = True, 0.0
    b, p = np.nonzero(keep)
    return CutoutSample(batch=torch.from_numpy(b.astype(np.int64)), point=torch.from_numpy(p.astype(np.int64)),
                        weight=torch.from_numpy(weight[b, p].astype(np.float32)),
                        num_valid=int((labels >= 0).sum()), num_points=B * N)


def sampled_detection_loss(cls_logits: Tensor, reg: Tensor, target_cls: Tensor, target_reg: Tensor,
                           sample: CutoutSample, cls_weight: float = 1.0) -> tuple[Tensor, Tensor, Tensor]:
    """The loss of a sampled batch, unbiased for :func:`~detector.nets.loss.detection_loss` of the full batch.

    Args:
        cls_logits: ``(1, K, 1)`` (or ``(1, K)``) logits of the kept cutouts (``sample.take`` order).
        reg: ``(1, K, 2)`` their offsets.
        target_cls, target_reg: the *full* batch's targets, ``(B, N)`` and ``(B, N, 2)``.
        sample: the draw (:func:`sample_cutouts` on ``target_cls``).
        cls_weight: as in ``detection_loss``.

    Returns:
        ``(total, cls_loss, reg_loss)``: ``cls_loss = sum_kept w_i bce_i / V``; ``reg_loss`` is
        ``detection_loss``'s on the kept cutouts, the mean over every positive of the batch.
    """
    labels = sample.take(torch.as_tensor(target_cls, device=reg.device))
    offsets = sample.take(torch.as_tensor(target_reg, device=reg.device))
    # the shapes checked, and the offset term, as the full loss computes them (all positives are kept)
    _, _, reg_loss = detection_loss(cls_logits, reg, labels, offsets)
    logits = cls_logits.reshape(-1)
    if sample.num_valid == 0 or logits.numel() == 0:
        cls_loss = logits.sum() * 0.0
    else:
        w = sample.weight.to(device=logits.device, dtype=logits.dtype)
        bce = F.binary_cross_entropy_with_logits(logits, labels.reshape(-1).to(logits.dtype),
                                                 weight=w, reduction="sum")
        cls_loss = bce / sample.num_valid
    return cls_weight * cls_loss + reg_loss, cls_loss, reg_loss


def sampled_forward_loss(net: torch.nn.Module, x: Tensor, target_cls: Tensor, target_reg: Tensor,
                         num_negatives: int, rng: np.random.Generator, near_beams: int = NEAR_BEAMS
                         ) -> tuple[Tensor, Tensor, Tensor, CutoutSample]:
    """Draw, forward the kept cutouts only, and the sampled loss: ``x (B, N, T, M)`` cutouts of a
    :class:`~detector.nets.models.DrowNet` -> ``(total, cls_loss, reg_loss, sample)``."""
    sample = sample_cutouts(target_cls, num_negatives, rng, near_beams)
    logits, reg = net(sample.take(x))[:2]
    loss, cls_loss, reg_loss = sampled_detection_loss(logits.float(), reg.float(), target_cls, target_reg, sample)
    return loss, cls_loss, reg_loss, sample
