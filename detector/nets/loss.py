"""Training loss of DROW3 / DR-SPAAM (SPEC section 6).

``total = cls_weight * cls_loss + reg_loss`` with

* ``cls_loss``: binary cross-entropy with logits, averaged over the points whose class target is
  not negative (a negative target marks a point to ignore);
* ``reg_loss``: mean, over the foreground points (target > 0), of the Euclidean norm of
  ``reg - target_reg`` (metres); 0 when a batch holds no foreground point.

This is the published training objective (``cls_loss_weight = 1``). Two notes from the golden data:
the published trainer crops a scan to a random contiguous run of ``max_num_pts`` points (1000 for
DR-SPAAM) only when it has more points than that, so DROW's 450-point scans are never cropped;
and a DR-SPAAM forward over ``T`` frames returns the predictions of the last (newest) frame, which
are what the loss compares with the targets of that frame.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["detection_loss"]


def detection_loss(cls_logits: Tensor, reg: Tensor, target_cls: Tensor, target_reg: Tensor,
                   cls_weight: float = 1.0) -> tuple[Tensor, Tensor, Tensor]:
    """Loss of one batch.

    Args:
        cls_logits: ``(B, N, 1)`` or ``(B, N)`` person logits.
        reg: ``(B, N, 2)`` predicted offsets to the person centre.
        target_cls: ``(B, N)`` (or ``(B, N, 1)``) labels: 1 (or > 0) person, 0 background,
            negative = ignore.
        target_reg: ``(B, N, 2)`` target offsets; used only where ``target_cls > 0``.
        cls_weight: weight of the classification term in ``total``.

    Returns:
        ``(total, cls_loss, reg_loss)``, scalar tensors. A term with no point to average over
        (every label ignored; no foreground point) is 0 and still connected to the graph.
    """
    if reg.dim() != 3 or reg.shape[-1] != 2:
        raise ValueError(f"detection_loss: reg must be (B, N, 2), got {tuple(reg.shape)}")
    B, N = reg.shape[:2]
    logits = cls_logits.reshape(-1)
    labels = torch.as_tensor(target_cls, device=reg.device).reshape(-1)
    if logits.numel() != B * N or labels.numel() != B * N:
        raise ValueError(f"detection_loss: cls_logits {tuple(cls_logits.shape)} and target_cls "
                         f"{tuple(labels.shape)} must hold B * N = {B * N} values like reg")
    target_reg = torch.as_tensor(target_reg, device=reg.device)
    if target_reg.shape != reg.shape:
        raise ValueError(f"detection_loss: target_reg {tuple(target_reg.shape)} must match reg {tuple(reg.shape)}")

    valid = labels >= 0
    if bool(valid.all()):
        cls_loss = F.binary_cross_entropy_with_logits(logits, labels.to(logits.dtype), reduction="mean")
    elif bool(valid.any()):
        cls_loss = F.binary_cross_entropy_with_logits(logits[valid], labels[valid].to(logits.dtype), reduction="mean")
    else:
        cls_loss = logits.sum() * 0.0

    fg = labels > 0
    if bool(fg.any()):
        err = reg.reshape(-1, 2)[fg] - target_reg.reshape(-1, 2)[fg].to(reg.dtype)
        reg_loss = torch.linalg.vector_norm(err, ord=2, dim=1).mean()
    else:
        reg_loss = reg.sum() * 0.0                     # keeps the graph, so backward() still works
    return cls_weight * cls_loss + reg_loss, cls_loss, reg_loss
