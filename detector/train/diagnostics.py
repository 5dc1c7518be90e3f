"""What a training run's validation measures besides AP: has DR-SPAAM's attention learned anything?

Two measurements the simulator makes possible (its sidecar labels every beam with the agent it hit):

* :func:`gate_distance`: how far the attention gate's parameters have moved from their initialisation
  (relative L2 distance and cosine similarity over every gate parameter; BatchNorm's running statistics
  are not parameters and are left out). A gate that has not moved is not learning: the review that
  opened this work found the shipped gate 12.7 % from its seed (cosine 0.992).
* the **same-agent attention share** (:func:`stream_validate`): for every beam of a validation scan that
  hits an agent (a pedestrian, a walker or a wheelchair user), the share of its attention weights that
  lands on template beams whose previous scan hit the same agent; beside it the share a uniform
  window would give (the beams of the same agent in the window over the window's size), which is what
  an untrained gate scores. Attention that realigns the template on moving people scores above chance.

:func:`stream_validate` scores a network the way the bench runs it: each validation recording streamed
scan by scan (DR-SPAAM's template carried over, :meth:`detector.nets.models.DrSpaam.forward` with
``inference=True``), several recordings in lockstep as one batch, every annotated scan after
``burn_in`` scored with the DROW protocol.
"""
from __future__ import annotations

import dataclasses
import math
from contextlib import nullcontext
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from detector.nets.cutout import CutoutConfig
from detector.data.drow import DrowFormatError, Recording, laser_phi
from detector.data.sidecar import person_beams, read_labels

__all__ = ["gate_parameters", "gate_distance", "stream_validate", "attention_share", "check_beam_counts"]

def gate_parameters(net: torch.nn.Module) -> dict[str, torch.Tensor]:
    """Copies of the attention gate's parameters (``gate.*``), float32 on the CPU; empty for DROW3."""
    return {k: v.detach().float().cpu().clone() for k, v in net.named_parameters() if k.startswith("gate.")}


def gate_distance(net: torch.nn.Module, init: dict[str, torch.Tensor]) -> dict[str, float] | None:
    """``{"relative": ||g - g0|| / ||g0||, "cosine": <g, g0> / (||g|| ||g0||)}`` over all gate parameters."""
    now = gate_parameters(net)
    if not now or not init:
        return None
    if set(now) != set(init):
        raise ValueError(f"gate_distance: the initial gate holds {sorted(init)}, the network {sorted(now)}")
    g = torch.cat([now[k].reshape(-1) for k in sorted(now)]).double()
    g0 = torch.cat([init[k].reshape(-1) for k in sorted(init)]).double()
    n0 = float(g0.norm())
    return {"relative": float((g - g0).norm()) / n0 if n0 > 0 else math.nan,
            "cosine": float(g @ g0) / (float(g.norm()) * n0) if n0 > 0 and float(g.norm()) > 0 else math.nan}


def attention_share(band: np.ndarray, now: np.ndarray, before: np.ndarray, window_size: int) -> tuple[float, float, int]:
    """Same-agent attention of one batch of frames.

    Args:
        band: ``(B, N, w)`` attention weights of the new frames (row ``n`` over cutouts ``n - w//2 ..``).
        now: ``(B, N)`` agent id hit by each beam of the new frames (-1: none).
        before: ``(B, N)`` the same for the frames the templates were last updated with.

    Returns:
        ``(sum of same-agent shares, sum of uniform-window shares, beams counted)`` over the beams of
        ``now`` that hit an agent.
    """
    B, N, w = band.shape
    hw = window_size // 2
    cols = np.arange(N)[:, None] + np.arange(-hw, hw + 1)[None, :]           # (N, w)
    valid = (cols >= 0) & (cols < N)
    nb = before[:, np.clip(cols, 0, N - 1)]                                  # (B, N, w)
    same = valid[None] & (nb == now[:, :, None]) & (now[:, :, None] >= 0)
    hit = now >= 0
    learned = (band * same).sum(-1)[hit]
    uniform = (same.sum(-1) / valid.sum(-1)[None])[hit]
    return float(learned.sum()), float(uniform.sum()), int(hit.sum())


def _sidecar(rec: Recording) -> dict | None:
    """The recording's label sidecar (``crowdsim-generate``'s ``labels.npz``), or None without a readable one."""
    if rec.path is None:
        return None
    try:
        return read_labels(rec.path)
    except DrowFormatError:
        return None


def _beam_objects(rec: Recording) -> np.ndarray | None:
    """``(S, N)`` agent ids of a recording's beams from its sidecar, or None without one."""
    side = _sidecar(rec)
    if side is None:
        return None
    obj = side.get("beam_object")
    if obj is None or obj.shape != rec.scans.shape:
        return None
    return np.asarray(obj, dtype=np.int64)


def _person_beams(rec: Recording, strict: bool = False) -> list[np.ndarray] | None:
    """How many beams hit each annotated person (:func:`detector.data.sidecar.person_beams`), or None without a
    sidecar that describes every person (``strict``: an unreadable one raises its DrowFormatError)."""
    side = (read_labels(rec.path) if rec.path is not None else None) if strict else _sidecar(rec)
    return None if side is None else person_beams(side, rec.annotated_seqs,
                                                       [rec.persons[a] for a in range(rec.num_annotated)])


def check_beam_counts(recordings: Sequence[Recording], min_beams: int, option: str = "min_beams") -> None:
    """A don't-care rule (``min_beams > 0``) needs every recording's beam counts: a recording whose label sidecar
    is missing, unreadable, or does not describe every annotated person is refused, never validated as if the
    rule were off.

    Raises:
        ValueError: naming ``option``, its value and the sidecar file.
    """
    from detector.data.drow import recording_prefix
    from detector.data.sidecar import LABELS_SUFFIX

    if min_beams <= 0:
        return
    for rec in recordings:
        side = None if rec.path is None else f"{recording_prefix(rec.path)}.{LABELS_SUFFIX}"
        if side is None:
            why = f"recording {rec.name} has no file, so no label sidecar"
        else:
            try:
                why = None if _person_beams(rec, strict=True) is not None else \
                    f"{side} does not give the beam counts of every annotated person (a foreign or altered file)"
            except DrowFormatError as e:
                why = str(e)
        if why is not None:
            raise ValueError(f"{option} = {min_beams}: {why}; without beam counts the rule cannot be applied "
                             f"({option} 0 counts every person)")


@dataclasses.dataclass(frozen=True)
class _Streaming:
    """How :func:`stream_validate` feeds and scores the recordings (its arguments of the same names)."""

    device: torch.device
    burn_in: int
    min_beams: int
    num_scans: int
    scan_stride: int
    cutout: CutoutConfig
    stride: int = 1


class _ShareSums:
    """The sums of :func:`attention_share` over a validation, added up in stream order."""

    def __init__(self) -> None:
        self.learned = self.uniform = 0.0
        self.counted = 0
        self.distance = 0.0                 # sum of template distances over the person beams counted
        self.distance_beams = 0

    def add(self, learned: float, uniform: float, counted: int) -> None:
        self.learned, self.uniform = self.learned + learned, self.uniform + uniform
        self.counted += counted


def template_distance(new: np.ndarray, template: np.ndarray, hit: np.ndarray) -> tuple[float, int]:
    """How far DR-SPAAM's template is from the new scan's features where the beams hit an agent: the sum over
    those beams of ``|x_new - template| / |x_new|`` (block-2 features ``(B, N, C, L)``, the template at the same
    beam, the one the attention starts from) and their number. A slower scanner moves the person further between
    the template and the new scan, so the same beam's template describes less of the same leg."""
    d = np.linalg.norm((new - template).reshape(*new.shape[:2], -1), axis=-1)
    n = np.maximum(np.linalg.norm(new.reshape(*new.shape[:2], -1), axis=-1), 1e-12)
    return float((d / n)[hit].sum()), int(hit.sum())


@torch.no_grad()
def stream_validate(net: torch.nn.Module, recordings: Sequence[Recording], device: torch.device,
                    precision: str = "fp32", *, burn_in: int = 10, max_scans: int | None = None,
                    batch: int = 16, min_beams: int = 0, num_scans: int = 1, scan_stride: int = 1,
                    cutout: CutoutConfig | None = None, stride: int = 1) -> dict[str, Any]:
    """AP0.3 / AP0.5 of a network streamed over whole recordings as the bench runs it at stride 1: DR-SPAAM
    carrying its template, DROW3 scan by scan, DROW (T = ``num_scans``) on each scored scan with the
    ``T - 1`` scans before it (every ``scan_stride``-th, as it was trained; a recording's first scan fills
    the slots before it, as :class:`detector.Detector`'s buffer does).

    Args:
        recordings: validation recordings (:func:`detector.data.drow.read_recording`); the sidecar next to
            each, if any, gives the attention share.
        burn_in: scans of each recording fed before the first scored one (the template warms up, as in
            the bench).
        max_scans: at most this many scans of each recording (None: all).
        batch: recordings run in lockstep per network call.
        min_beams: persons hit by fewer beams are don't-care, as in the bench (``--min-beams``), from the
            sidecar's count of the beams that hit each (0: every person counts, the plain DROW rule); every
            recording must then have a sidecar with those counts (:func:`check_beam_counts`).
        num_scans, scan_stride: DROW's T and the spacing of its scans (1 for DR-SPAAM and DROW3).
        cutout: the cutout the network was trained with (default: the fixed cutout of DROW3 and
            DR-SPAAM; DROW's is ``CutoutConfig(fixed=False)``, as :class:`detector.Detector` cuts for it).
        stride: stream every ``stride``-th scan of each recording (scans ``0, stride, 2 stride, ...`` of the
            first ``max_scans``), as the bench's ``--stride``: a slower scanner. ``burn_in`` still counts
            the recording's scans (a scan is scored when its index is at least ``burn_in``), DROW's
            ``T - 1`` earlier scans are the stream's (``scan_stride`` stream scans apart), and the attention
            share compares each scan with the stream's previous one.

    Returns:
        ``{"0.3": {...}, "0.5": {...}}`` (:meth:`detector.eval.evaluation.EvalResult.to_dict`), plus
        ``"attention_share"``, ``"uniform_share"`` and ``"template_distance"`` (:func:`template_distance`, mean
        over the beams on agents; None without sidecars or for DROW3) and ``"scored"``.
    """
    from detector.eval.evaluation import evaluate_frames

    check_beam_counts(recordings, min_beams)
    was_training = net.training
    net.eval()
    if not isinstance(stride, int) or stride < 1:
        raise ValueError(f"stream_validate: stride = {stride!r} must be an integer >= 1")
    how = _Streaming(device, burn_in, min_beams, num_scans, scan_stride,
                     CutoutConfig(fixed=True) if cutout is None else cutout, stride)
    frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    share = _ShareSums()
    # lockstep batches need recordings of one length
    by_length: dict[int, list[Recording]] = {}
    for rec in recordings:
        S = rec.num_scans if max_scans is None else min(rec.num_scans, max_scans)
        by_length.setdefault(S, []).append(rec)
    cast = (torch.autocast(device.type, dtype=torch.bfloat16) if precision == "bf16" else nullcontext())
    with torch.inference_mode(), cast:
        for S, group in sorted(by_length.items()):
            for g in range(0, len(group), batch):
                _stream_batch(net, group[g:g + batch], S, how, frames, share)
        if hasattr(net, "gate"):
            net.reset()
    net.train(was_training)
    res = evaluate_frames(frames).to_dict()
    res["scored"] = len(frames)
    res["dont_care"] = int(sum(int(f[3].sum()) for f in frames if f[3] is not None))
    res["attention_share"] = share.learned / share.counted if share.counted else None
    res["uniform_share"] = share.uniform / share.counted if share.counted else None
    res["template_distance"] = share.distance / share.distance_beams if share.distance_beams else None
    return res


def _stream_batch(net: torch.nn.Module, recs: Sequence[Recording], S: int, how: _Streaming,
                  frames: list, share: _ShareSums) -> None:
    """The first ``S`` scans of ``recs`` streamed in lockstep: every scored annotated scan appended to
    ``frames``, DR-SPAAM's same-agent attention added to ``share``."""
    from detector.nets.cutout import scans_to_cutout_torch

    spaam = hasattr(net, "gate")
    phi = laser_phi(recs[0].num_beams)
    objects = [_beam_objects(r) for r in recs] if spaam else [None]
    have_objects = all(o is not None for o in objects) and spaam
    ann = [{int(s): a for a, s in enumerate(r.annotated_seqs)} for r in recs]
    hits = [_person_beams(r) if how.min_beams > 0 else None for r in recs]
    if spaam:
        net.reset()
    fed = np.arange(0, S, how.stride)                                      # the stream's scans
    scans = torch.from_numpy(np.stack([r.scans[fed] for r in recs]))       # (B, S', N)
    seen: dict = {}
    hook = net.gate.register_forward_pre_hook(
        lambda m, args: seen.update(new=args[0], template=m._memory)) if spaam and have_objects else None
    try:
        for j, t in enumerate(fed):
            if t < how.burn_in and not spaam:
                continue                       # only the template needs the unscored scans
            rows = [max(0, j - k * how.scan_stride) for k in range(how.num_scans - 1, -1, -1)]  # oldest first
            x = scans_to_cutout_torch(scans[:, rows], phi, how.cutout).to(how.device)  # (B, N, T, M)
            out = net(x, inference=True) if spaam else net(x)
            if spaam and have_objects and t >= how.burn_in and out[2] is not None:
                now = np.stack([o[t] for o in objects])
                before = np.stack([o[fed[j - 1]] for o in objects])
                share.add(*attention_share(out[2].float().cpu().numpy(), now, before, net.gate.window_size))
                d, n = template_distance(seen["new"].float().cpu().numpy(), seen["template"].float().cpu().numpy(),
                                         now >= 0)
                share.distance, share.distance_beams = share.distance + d, share.distance_beams + n
            _score_frame(recs, t, how, ann, hits, phi, out, frames)
    finally:
        if hook is not None:
            hook.remove()


def _score_frame(recs, t, how, ann, hits, phi, out, frames) -> None:
    """Post-process and collect the detections of stream scan ``t`` of every recording of the batch (if scored)."""
    from detector.nets.postprocess import postprocess

    if t < how.burn_in:
        return
    cls = torch.sigmoid(out[0][..., 0].float()).cpu().numpy()
    reg = out[1].float().cpu().numpy()
    for b, r in enumerate(recs):
        a = ann[b].get(int(r.seqs[t]))
        if a is None:
            continue
        dets = postprocess(r.scans[t], phi, cls[b], reg[b])
        ignore = None if hits[b] is None else hits[b][a] < how.min_beams
        frames.append((dets[0], dets[1], np.asarray(r.persons[a]), ignore))


def read_validation(root: Path, split: str) -> list[Recording]:
    """Every recording of ``root/split`` (read and checked now)."""
    from detector.data.drow import list_recordings, read_recording

    return [read_recording(p) for p in list_recordings(Path(root) / split)]
