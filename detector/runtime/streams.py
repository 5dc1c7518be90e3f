"""Batched streams for :class:`detector.Detector`: the arguments of ``detect_streams`` and the per-slot templates.

``Detector.detect_streams(ranges (B, N), slots (B,), new (B,), scored (B,))`` is the batched call of
:class:`detector.runtime.protocol.StreamBatcher`: row ``b`` is the next scan of the stream held in slot ``slots[b]``. Each
slot keeps its own state between calls, the state one :class:`~detector.Detector` keeps for its one stream:

* DROW (T scans): the last T scans (a ring buffer per slot, filled like the one-stream buffer);
* DR-SPAAM: the attention template, the gate memory ``(1, N', C, L)`` (C = 256 channels, L = 14 points) of the
  slot's last scan. The templates of a call's rows are stacked into one ``(B, N', C, L)`` memory for one network
  pass and split back afterwards (:func:`stack_templates`, :func:`split_templates`);
* DROW3: nothing (stateless).

This module holds what does not need the network: :func:`check_stream_batch` (one clear error per bad argument)
and the template stacking, which keeps the memory layout the network's fast path leaves the templates in.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["StreamBatch", "check_stream_batch", "stack_templates", "split_templates"]

_WHO = "Detector.detect_streams"


@dataclass(frozen=True)
class StreamBatch:
    """The checked arguments of one ``detect_streams`` call.

    Fields:
        ranges: ``(B, N)`` ranges in metres as given (each row is checked by ``Detector.check_scan``).
        slots: ``(B,)`` int64, distinct, ``>= 0``: the slot whose stream row ``b`` continues.
        new: ``(B,)`` bool: the row starts a new stream in its slot (the slot's state is dropped first).
        scored: ``(B,)`` bool: detect (True) or only observe (False).
    """

    ranges: np.ndarray
    slots: np.ndarray
    new: np.ndarray
    scored: np.ndarray

    def __len__(self) -> int:
        return int(self.slots.shape[0])


def _flags(name: str, value: Any, num_rows: int) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype != np.bool_:
        raise TypeError(f"{_WHO}: field {name} has dtype {a.dtype}: must be a bool array of shape ({num_rows},)")
    if a.shape != (num_rows,):
        raise ValueError(f"{_WHO}: field {name} has shape {a.shape}: must be ({num_rows},), one flag per row")
    return a


def _slots(value: Any, num_rows: int) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
        raise TypeError(f"{_WHO}: field slots has dtype {a.dtype}: must be an integer array of shape ({num_rows},)")
    if a.shape != (num_rows,):
        raise ValueError(f"{_WHO}: field slots has shape {a.shape}: must be ({num_rows},), one slot per row")
    if (a < 0).any():
        b = int(np.flatnonzero(a < 0)[0])
        raise ValueError(f"{_WHO}: field slots[{b}] = {int(a[b])}: slots must be >= 0")
    unique, counts = np.unique(a, return_counts=True)
    if (counts > 1).any():
        s = int(unique[counts > 1][0])
        raise ValueError(f"{_WHO}: field slots = {a.tolist()}: slot {s} appears {int(counts[unique == s][0])} "
                         f"times (one scan per stream and call)")
    return a.astype(np.int64)


def check_stream_batch(ranges: Any, slots: Any, new: Any, scored: Any, num_beams: int) -> StreamBatch:
    """The arguments of ``detect_streams`` checked against each other and against ``num_beams`` (N).

    Raises:
        ValueError: ``ranges`` is not ``(B, N)``; a flag or slot array is not ``(B,)``; a slot is negative or
            appears twice. The message names the field and the value.
        TypeError: ``slots`` is not an integer array, or ``new`` / ``scored`` not a bool array.
    """
    r = np.asarray(ranges)
    if r.ndim != 2 or r.shape[1] != num_beams:
        raise ValueError(f"{_WHO}: field ranges has shape {r.shape}: must be (B, {num_beams}), one scan per row")
    num_rows = r.shape[0]
    return StreamBatch(r, _slots(slots, num_rows), _flags("new", new, num_rows), _flags("scored", scored, num_rows))


# ----------------------------------------------------------------------------------------------
# DR-SPAAM templates: (1, N', C, L) per slot <-> one (B, N', C, L) memory
# ----------------------------------------------------------------------------------------------
def _channels_last(t) -> bool:
    """Whether a ``(..., C, L)`` template is stored with C fastest (the network's fast path keeps them so)."""
    return t.transpose(-1, -2).is_contiguous()


def stack_templates(templates: list):
    """Per-slot templates ``(1, N', C, L)`` -> one memory ``(B, N', C, L)``, in the layout they are stored in.

    ``torch.cat`` would return a (C, L)-contiguous tensor; the gate picks its weight layout and flattening from
    the memory layout, so the stacked memory keeps the channels-last layout of the fast path's templates.
    """
    import torch

    if all(_channels_last(t) for t in templates):
        return torch.cat([t.transpose(-1, -2) for t in templates]).transpose(-1, -2)
    return torch.cat(templates)


def split_templates(memory) -> list:
    """One memory ``(B, N', C, L)`` -> ``B`` templates ``(1, N', C, L)``, each its own copy in the same layout.

    Copies, not views: a view would keep the whole batch's memory alive for as long as any of its slots is
    not called again (a finished stream's slot may never be).
    """
    return [memory[b:b + 1].clone() for b in range(memory.shape[0])]
