"""DROW3 and DR-SPAAM networks (SPEC section 6), state-dict compatible with the published checkpoints.

Both networks read per-point cutouts ``x`` of shape ``(B, N, T, M)`` (batch, cutouts = scan points,
scans oldest first, samples per cutout; see :mod:`detector.nets.cutout`) and predict, per cutout, one
person logit and a 2D offset to the person's centre:

* backbone: 1D conv units (kernel 3, BatchNorm, LeakyReLU 0.1); blocks 1-3 are three units each and
  end with max-pool 2 and dropout; block 4 is two units, then average pooling over the points and
  1x1 conv heads. Channels 1-64-64-128 | 128-128-256 | 256-256-512 | 256-128; points M, M/2, M/4, M/8.
* :class:`DrowNet` (DROW3): the T scans' block-2 features are summed.
* :class:`DrSpaam`: the block-2 features of each new scan pass through :class:`SpatialAttentionMemory`,
  which keeps a template per cutout and updates it auto-regressively with spatial attention over the
  ``window_size`` neighbouring templates.

Two execution paths compute the same function:

* the module path: ``nn.Conv1d`` / ``nn.BatchNorm1d`` calls in ``(cutouts, C, L)`` layout, used for
  training and whenever autograd is recording;
* a fast inference path (``model.eval()`` and no autograd, e.g. under ``torch.inference_mode()``):
  channels-last activations with zero pad rows, each conv unit three accumulated GEMMs with the
  BatchNorm folded into the weights. It agrees with the module path to float32 rounding (about 1e-6).
  Set ``model.use_fast_path = False`` to disable it (the default is True).

Which path is faster depends on the CPU (oneDNN's convolutions against MKL's GEMMs; 2 threads,
``benchmarks/perf_detector.py``): the fast path was about 1.8x faster on an AVX2 AMD EPYC, but is
slower on an AMD EPYC with AVX-512 (avx512_bf16, VNNI): DROW3 0.58x, DR-SPAAM 0.66x. So
:class:`detector.Detector` does not rely on the default: it measures both paths once per process
and sets ``use_fast_path`` (and ``gate.use_fast_path``) to the faster one
(:mod:`detector.runtime.execution`).
"""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

__all__ = ["DrowNet", "DrSpaam", "SpatialAttentionMemory", "dense_similarity", "cpu_has_bf16"]

_BLOCK_CHANNELS = (
    (1, 64, 64, 128),
    (128, 128, 128, 256),
    (256, 256, 256, 512),
    (512, 256, 128),
)
_LEAKY_SLOPE = 0.1
_FAST_CHUNK = 4608        # cutouts per pass of the fast path's blocks 1-2 (10 DROW scans + a bit)


def _conv_unit(in_channels: int, out_channels: int, kernel_size: int = 3, padding: int = 1) -> nn.Sequential:
    """Conv1d, BatchNorm1d, LeakyReLU(0.1). ``(B, in, L) -> (B, out, L - kernel_size + 1 + 2 padding)``."""
    return nn.Sequential(
        nn.Conv1d(in_channels, out_channels, kernel_size=kernel_size, padding=padding),
        nn.BatchNorm1d(out_channels),
        nn.LeakyReLU(negative_slope=_LEAKY_SLOPE, inplace=True),
    )


def _conv_block(channels: tuple[int, ...]) -> nn.Sequential:
    """Kernel-3 conv units ``channels[0] -> channels[1] -> ...``; the length is kept."""
    return nn.Sequential(*[_conv_unit(a, b) for a, b in zip(channels[:-1], channels[1:])])


def _init_weights(module: nn.Module) -> None:
    for m in module.modules():
        if isinstance(m, nn.Conv1d):
            nn.init.kaiming_normal_(m.weight, a=_LEAKY_SLOPE, nonlinearity="leaky_relu")
        elif isinstance(m, nn.BatchNorm1d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


_NATIVE_LOWP: Optional[bool] = None


def cpu_has_bf16() -> bool:
    """Whether this CPU has bfloat16 arithmetic units (AVX512-BF16 or AMX), probed once per process; without them
    oneDNN emulates bf16 and a bf16 network runs *slower* than float32: about 4x on AVX-512 Ice Lake, 10x or more
    on an AVX2 AMD EPYC (``benchmarks/perf_detector.py``; the README's "Speed")."""
    global _NATIVE_LOWP
    if _NATIVE_LOWP is None:
        try:
            _NATIVE_LOWP = bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
        except Exception:  # noqa: BLE001 - private torch helpers; unknown means "assume yes"
            _NATIVE_LOWP = True
    return _NATIVE_LOWP


def _as_float(t: Tensor) -> Tensor:
    # outputs of a bf16/fp16 autocast region come back as float32; float64 models stay float64
    return t.float() if t.dtype in (torch.bfloat16, torch.float16) else t


def _param_tag(tensors) -> tuple:
    """Identity and in-place version of each tensor: the cache key of folded weights."""
    tag = []
    for t in tensors:
        if t is None:
            continue
        try:
            version = t._version
        except RuntimeError:            # inference tensors (a model built under inference_mode) have none
            version = -1
        tag.append((t.data_ptr(), version))
    return tuple(tag)


def _folded(unit: nn.Sequential, cache: dict, dtype: torch.dtype) -> tuple[list[Tensor], Tensor]:
    """Conv + eval-mode BatchNorm of ``unit`` as one affine map, per kernel tap.

    Returns ``(taps, bias)``: ``taps[k]`` is the ``(C_in, C_out)`` matrix applied to the input
    shifted by ``k - 1`` points, ``bias`` is ``(C_out,)``, both in ``dtype``. Cached until a parameter or buffer
    changes (in-place updates bump ``Tensor._version``; moving the model changes ``data_ptr``).
    """
    conv, bn = unit[0], unit[1]
    tensors = (conv.weight, conv.bias, bn.weight, bn.bias, bn.running_mean, bn.running_var)
    key = _param_tag(tensors)
    hit = cache.get((id(unit), dtype))
    if hit is not None and hit[0] == key:
        return hit[1], hit[2]
    with torch.no_grad():
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
        b = ((bias - bn.running_mean) * scale + bn.bias).to(dtype)
        w = conv.weight * scale[:, None, None]                          # (C_out, C_in, K)
        taps = [w[:, :, k].t().contiguous().to(dtype) for k in range(w.shape[2])]
    cache[(id(unit), dtype)] = (key, taps, b)
    return taps, b


# The fast path keeps activations channels-last in a padded layout: (S, L + 2, C) with a zero row
# before and after each cutout's L points. Flattened to (S (L + 2), C), the input rows shifted by
# -1, 0, +1 points are then three row-offset views of one matrix, so a kernel-3 conv is three
# accumulated GEMMs with no im2col copy; the rows computed across cutout borders land on the pad
# rows and are zeroed afterwards.

def _zero_pad_rows(buf: Tensor) -> Tensor:
    buf[:, 0].zero_()
    buf[:, -1].zero_()
    return buf


def _fast_first_unit(x: Tensor, unit: nn.Sequential, cache: dict) -> Tensor:
    """The 1-channel first unit, eval mode: cutouts ``(S, M)`` -> padded ``(S, M + 2, C_out)``."""
    taps, b = _folded(unit, cache, x.dtype)
    S, M = x.shape
    xp = F.pad(x, (2, 2))
    cols = torch.stack((xp[:, :-2], xp[:, 1:-1], xp[:, 2:]), dim=-1)    # (S, M + 2, 3), tiny
    y = torch.addmm(b, cols.view(-1, 3), torch.cat(taps)).view(S, M + 2, -1)
    return _zero_pad_rows(F.leaky_relu_(y, _LEAKY_SLOPE))


def _fast_unit(buf: Tensor, unit: nn.Sequential, cache: dict) -> Tensor:
    """One kernel-3 conv unit, eval mode: padded ``(S, L + 2, C_in) -> (S, L + 2, C_out)``."""
    taps, b = _folded(unit, cache, buf.dtype)
    S, Lp, C = buf.shape
    R = S * Lp
    flat = buf.view(R, C)
    out_buf = buf.new_empty(S, Lp, taps[0].shape[1])
    out = out_buf.view(R, -1)[1:R - 1]                                  # row r + 1 <- input rows r .. r + 2
    torch.addmm(b, flat[0:R - 2], taps[0], out=out)
    out.addmm_(flat[1:R - 1], taps[1])
    out.addmm_(flat[2:R], taps[2])
    return _zero_pad_rows(F.leaky_relu_(out_buf, _LEAKY_SLOPE))


def _fast_pool(buf: Tensor, padded: bool = True) -> Tensor:
    """Max-pool 2 over the points: padded ``(S, L + 2, C)`` -> padded ``(S, L // 2 + 2, C)``
    (or the unpadded, contiguous ``(S, L // 2, C)``)."""
    S, Lp, C = buf.shape
    h = (Lp - 2) // 2
    if not padded:
        return torch.maximum(buf[:, 1:2 * h:2], buf[:, 2:2 * h + 1:2])
    out = buf.new_empty(S, h + 2, C)
    torch.maximum(buf[:, 1:2 * h:2], buf[:, 2:2 * h + 1:2], out=out[:, 1:-1])
    return _zero_pad_rows(out)


def _pad_points(x: Tensor) -> Tensor:
    """Unpadded ``(S, L, C)`` -> padded ``(S, L + 2, C)``."""
    S, L, C = x.shape
    buf = x.new_empty(S, L + 2, C)
    buf[:, 1:-1] = x
    return _zero_pad_rows(buf)


class _FoldedWeightsCache:
    """Mixin: a cache of BatchNorm-folded weights for the fast path, emptied whenever the module
    changes mode (``train()`` / ``eval()``) or is moved or cast (``to()``, ``float()``, ...).
    Entries are also keyed by each tensor's in-place version, so ``load_state_dict`` and optimizer
    steps invalidate them. Edits through ``.data`` bypass the version counter: call
    :meth:`clear_fast_cache` (or ``eval()``) after those."""

    def clear_fast_cache(self) -> None:
        for m in self.modules():
            if isinstance(m, _FoldedWeightsCache):
                m._fold_cache.clear()

    def train(self, mode: bool = True):
        self._fold_cache.clear()
        return super().train(mode)

    def _apply(self, fn, *args, **kwargs):
        self._fold_cache.clear()
        return super()._apply(fn, *args, **kwargs)


class _Backbone(_FoldedWeightsCache, nn.Module):
    """Conv blocks 1-4 and the heads shared by DROW3 and DR-SPAAM (parameter names as published)."""

    def __init__(self, dropout: float = 0.5) -> None:
        super().__init__()
        if not 0.0 <= float(dropout) < 1.0:
            raise ValueError(f"{type(self).__name__}: dropout = {dropout!r} must lie in [0, 1)")
        self.dropout = float(dropout)
        self.conv_block_1 = _conv_block(_BLOCK_CHANNELS[0])
        self.conv_block_2 = _conv_block(_BLOCK_CHANNELS[1])
        self.conv_block_3 = _conv_block(_BLOCK_CHANNELS[2])
        self.conv_block_4 = _conv_block(_BLOCK_CHANNELS[3])
        self.conv_cls = nn.Conv1d(128, 1, kernel_size=1)
        self.conv_reg = nn.Conv1d(128, 2, kernel_size=1)
        self.use_fast_path = True
        self._fold_cache: dict = {}

    # --- module path: (S, C, L) -------------------------------------------------------------
    def _pool_drop(self, x: Tensor) -> Tensor:
        x = F.max_pool1d(x, kernel_size=2)
        if self.dropout > 0:
            x = F.dropout(x, p=self.dropout, training=self.training)
        return x

    def _front(self, x: Tensor) -> Tensor:
        """Blocks 1-2: cutouts ``(S, 1, M) -> (S, 256, M // 4)``."""
        x = self._pool_drop(self.conv_block_1(x))
        return self._pool_drop(self.conv_block_2(x))

    def _back(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Blocks 3-4 and heads: ``(S, 256, L) -> (cls (S, 1), reg (S, 2))``."""
        x = self._pool_drop(self.conv_block_3(x))
        x = self.conv_block_4(x)
        x = F.avg_pool1d(x, kernel_size=x.shape[-1])
        return self.conv_cls(x)[..., 0], self.conv_reg(x)[..., 0]

    # --- fast inference path: channels-last (S, L, C) ------------------------------------------
    def _fast(self, x: Tensor) -> bool:
        if not self.use_fast_path or self.training or torch.is_grad_enabled():
            return False
        # Without native bf16 units (AVX512-BF16 / AMX) the GEMMs of the fast path run bf16 in a
        # slow emulation; oneDNN's convolutions (module path) cope better, so autocast uses those.
        return not (x.device.type == "cpu" and torch.is_autocast_enabled("cpu") and not cpu_has_bf16())

    def _front_fast(self, x: Tensor, padded: bool = True) -> Tensor:
        """Blocks 1-2, eval mode: cutouts ``(S, M)`` -> channels-last ``(S, M // 4 (+ 2 pad), 256)``.

        Runs in the autocast dtype when autocast is on: the GEMMs write into preallocated buffers
        (``out=``, in place), which autocast leaves alone, so the dtype is chosen here.
        """
        if torch.is_autocast_enabled(x.device.type):
            x = x.to(torch.get_autocast_dtype(x.device.type))
        if x.shape[0] > _FAST_CHUNK:
            # bound the activation memory (~30 kB per cutout and buffer in block 1): in pieces
            first = self._front_fast(x[:_FAST_CHUNK], padded)
            out = first.new_empty(x.shape[0], *first.shape[1:])
            out[:_FAST_CHUNK] = first
            for i in range(_FAST_CHUNK, x.shape[0], _FAST_CHUNK):
                out[i:i + _FAST_CHUNK] = self._front_fast(x[i:i + _FAST_CHUNK], padded)
            return out
        units = list(self.conv_block_1)
        h = _fast_first_unit(x, units[0], self._fold_cache)
        for unit in units[1:]:
            h = _fast_unit(h, unit, self._fold_cache)
        h = _fast_pool(h)
        for unit in self.conv_block_2:
            h = _fast_unit(h, unit, self._fold_cache)
        return _fast_pool(h, padded=padded)

    def _back_fast(self, h: Tensor) -> tuple[Tensor, Tensor]:
        """Blocks 3-4 and heads, eval mode: padded ``(S, L + 2, 256)`` -> ``(cls (S, 1), reg (S, 2))``."""
        if torch.is_autocast_enabled(h.device.type):
            h = h.to(torch.get_autocast_dtype(h.device.type))
        for unit in self.conv_block_3:
            h = _fast_unit(h, unit, self._fold_cache)
        h = _fast_pool(h)
        for unit in self.conv_block_4:
            h = _fast_unit(h, unit, self._fold_cache)
        h = h[:, 1:-1].mean(dim=1)
        cls = F.linear(h, self.conv_cls.weight[..., 0], self.conv_cls.bias)
        reg = F.linear(h, self.conv_reg.weight[..., 0], self.conv_reg.bias)
        return cls, reg

    @staticmethod
    def _check_input(x: Tensor, who: str, num_pts: Optional[int] = None) -> None:
        if x.dim() != 4:
            raise ValueError(f"{who}: input must be cutouts (B, N, T, M), got shape {tuple(x.shape)}")
        if num_pts is not None and x.shape[-1] != num_pts:
            raise ValueError(f"{who}: cutouts have M = {x.shape[-1]} points, the model was built for {num_pts}")
        if x.shape[-1] < 8:
            raise ValueError(f"{who}: cutouts need M >= 8 points (three max-pools), got {x.shape[-1]}")


class DrowNet(_Backbone):
    """DROW3: the backbone with the T scans' block-2 features summed.

    Args:
        dropout: dropout probability after blocks 1-3 (training only).
        num_scans: if given, the number of scans ``T`` every input must have; ``None`` accepts any
            ``T`` (the sum makes the weights independent of it).

    Shape:
        input ``(B, N, T, M)`` cutouts; output ``(cls_logits (B, N, 1), reg (B, N, 2))``.
    """

    def __init__(self, dropout: float = 0.5, num_scans: Optional[int] = None) -> None:
        super().__init__(dropout)
        if num_scans is not None and (not isinstance(num_scans, int) or num_scans < 1):
            raise ValueError(f"DrowNet: num_scans = {num_scans!r} must be a positive integer or None")
        self.num_scans = num_scans
        _init_weights(self)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        self._check_input(x, "DrowNet")
        B, N, T, M = x.shape
        if self.num_scans is not None and T != self.num_scans:
            raise ValueError(f"DrowNet: input has T = {T} scans, the model was built for {self.num_scans}")
        if self._fast(x):
            feat = self._front_fast(x.reshape(B * N * T, M))              # (BNT, L + 2, C) padded
            if T > 1:
                feat = feat.view(B * N, T, *feat.shape[1:]).sum(dim=1)    # pad rows stay zero
            cls, reg = self._back_fast(feat)
        else:
            feat = self._front(x.reshape(B * N * T, 1, M))                # (BNT, C, L)
            feat = feat.view(B * N, T, *feat.shape[1:]).sum(dim=1)
            cls, reg = self._back(feat)
        return _as_float(cls).view(B, N, 1), _as_float(reg).view(B, N, 2)

    def forward_frames(self, x: Tensor) -> tuple[Tensor, Tensor, list]:
        """Every frame of ``x (B, N, T, M)`` on its own (DROW3 on T consecutive scans): ``(cls (B, T, N, 1),
        reg (B, T, N, 2), [])``, the signature of :meth:`DrSpaam.forward_frames`, for sequence training."""
        B, N, T, M = x.shape
        cls, reg = self(x.permute(0, 2, 1, 3).reshape(B * T, N, 1, M))
        return cls.view(B, T, N, 1), reg.view(B, T, N, 2), []


def _band_columns(num: int, window_size: int, panoramic: bool, device) -> tuple[Tensor, Tensor]:
    """Neighbour columns of every cutout: ``(cols (num, w) long, valid (num, w) bool)``.

    Row ``n`` covers cutouts ``n - w//2 .. n + w//2``. Without wrap, columns beyond the scan are
    invalid (the published code clamps them, which makes them duplicates of the edge cutout, and
    then writes a 0/1 mask, so each cutout counts once). With ``panoramic`` they wrap around; when
    the scan is shorter than the window, only the first occurrence of a column counts.
    """
    hw = window_size // 2
    offsets = torch.arange(-hw, hw + 1, device=device)
    cols = torch.arange(num, device=device)[:, None] + offsets
    if panoramic:
        valid = (offsets + hw < num).expand(num, -1)
        cols = cols % num
    else:
        valid = (cols >= 0) & (cols < num)
        cols = cols.clamp(0, num - 1)
    return cols, valid


def dense_similarity(band: Tensor, window_size: int, panoramic: bool = False) -> Tensor:
    """Scatter band attention weights ``(B, N, w)`` into the dense ``(B, N, N)`` matrix."""
    B, N, w = band.shape
    cols, valid = _band_columns(N, window_size, panoramic, band.device)
    dense = band.new_zeros(B, N, N)
    return dense.scatter_add_(2, cols.expand(B, N, w), band * valid)


class SpatialAttentionMemory(_FoldedWeightsCache, nn.Module):
    """SPAAM: a template per cutout, updated with attention over the neighbouring templates.

    For a new frame's features ``x`` and the templates ``m`` (both ``(B, N, C, L)``), cutout ``n``
    embeds ``e_n = f(x_n)`` and each neighbour's template ``t_j = f(m_j)`` with ``f`` = conv over all
    ``L`` points (``C -> E``), BatchNorm, LeakyReLU; weights ``a_nj = softmax_j(e_n . t_j)`` over the
    ``window_size`` neighbours ``j``; the template becomes ``alpha x_n + (1 - alpha) sum_j a_nj m_j``.
    The first frame after :meth:`reset` becomes the template as it is.

    Attention runs on the band only: ``(N, window_size)`` logits, and the weighted sum as a block
    banded matrix product, never the ``(N, N)`` matrix.

    Args:
        n_pts: points per feature map ``L``; n_channel: ``C``; embedding_length: ``E``;
        alpha: weight of the new frame; window_size: neighbours attended (odd; an even value
        attends ``window_size + 1``, as the published code does); panoramic_scan: wrap the window
        around the scan ends (a 360 deg scan).

    Shape:
        input ``(B, N, C, L)``; output ``(templates (B, N, C, L), weights (B, N, window) or None)``.
    """

    def __init__(self, n_pts: int = 14, n_channel: int = 256, embedding_length: int = 128, alpha: float = 0.5,
                 window_size: int = 17, panoramic_scan: bool = False) -> None:
        super().__init__()
        if not isinstance(window_size, int) or window_size < 1:
            raise ValueError(f"SpatialAttentionMemory: window_size = {window_size!r} must be a positive integer")
        if not 0.0 <= float(alpha) <= 1.0:
            raise ValueError(f"SpatialAttentionMemory: alpha = {alpha!r} must lie in [0, 1]")
        self.n_pts, self.n_channel, self.embedding_length = n_pts, n_channel, embedding_length
        self.alpha = float(alpha)
        self.window_size = window_size
        self.panoramic_scan = bool(panoramic_scan)
        self.conv = _conv_unit(n_channel, embedding_length, kernel_size=n_pts, padding=0)
        self.use_fast_path = True
        self._memory: Optional[Tensor] = None
        self._fold_cache: dict = {}

    @property
    def memory(self) -> Optional[Tensor]:
        """The templates ``(B, N, C, L)``, or ``None`` after :meth:`reset`."""
        return self._memory

    def reset(self) -> None:
        """Forget the templates: the next frame starts a new sequence."""
        self._memory = None

    def neighbor_mask(self, num_cutouts: int, device=None) -> Tensor:
        """Dense ``(N, N)`` float 0/1 mask of the cutouts each cutout attends to."""
        cols, valid = _band_columns(num_cutouts, self.window_size, self.panoramic_scan, device)
        mask = torch.zeros(num_cutouts, num_cutouts, device=device)
        # add, not assign: clamped duplicates (valid = 0) must not overwrite a valid 1
        return mask.scatter_add_(1, cols, valid.float())

    def dense_similarity(self, band: Tensor) -> Tensor:
        """Band weights ``(B, N, w)`` as returned by :meth:`forward` -> dense ``(B, N, N)``."""
        return dense_similarity(band, self.window_size, self.panoramic_scan)

    def _embed(self, feats: list[Tensor]) -> list[Tensor]:
        """Embeddings ``(B, N, E)`` of feature maps ``(B, N, C, L)``."""
        B, N, C, L = feats[0].shape
        if self.use_fast_path and not self.training and not torch.is_grad_enabled():
            # BatchNorm folded into one linear map; the flattening order follows the memory layout
            # (the fast backbone's maps are channels-last) so that no copy is needed
            conv, bn = self.conv[0], self.conv[1]
            channels_last = feats[0].transpose(-1, -2).is_contiguous()
            w, b = _folded_linear(conv, bn, channels_last, self._fold_cache, ("emb", channels_last))
            return [F.leaky_relu_(F.linear((f.transpose(-1, -2) if channels_last else f).reshape(B * N, C * L),
                                           w, b), _LEAKY_SLOPE).view(B, N, -1) for f in feats]
        # training: one call per map, so that BatchNorm sees each map's own batch statistics
        return [self.conv(f.reshape(B * N, C, L)).view(B, N, -1) for f in feats]

    def forward(self, x_new: Tensor) -> tuple[Tensor, Optional[Tensor]]:
        if x_new.dim() != 4 or x_new.shape[2:] != (self.n_channel, self.n_pts):
            raise ValueError(f"SpatialAttentionMemory: features must be (B, N, {self.n_channel}, {self.n_pts}), "
                             f"got {tuple(x_new.shape)}")
        if self._memory is None:
            self._memory = x_new
            return x_new, None
        memory = self._memory
        if memory.shape != x_new.shape:
            raise ValueError(f"SpatialAttentionMemory: frame of shape {tuple(x_new.shape)} does not match the "
                             f"templates {tuple(memory.shape)}; call reset() before a new sequence")
        emb_x, emb_t = self._embed([x_new, memory])
        atten, band = self._attend(emb_x, emb_t, memory)
        self._memory = self.alpha * x_new + (1.0 - self.alpha) * atten
        return self._memory, band

    def _attend(self, emb_x: Tensor, emb_t: Tensor, memory: Tensor) -> tuple[Tensor, Tensor]:
        """Band softmax and weighted templates: ``(B, N, E) x2, (B, N, C, L) -> (B, N, C, L), (B, N, w)``.

        Rows are processed in blocks of ``rb`` cutouts; a block only meets the ``rb + w - 1``
        templates around it, so both products (logits, weighted sum) are small dense matrix
        products of ``(rb, rb + w - 1)`` blocks: O(N w) work and memory, never ``(N, N)``. The
        logits come out of a GEMM over the embedding axis, like the published dense product, which
        keeps its float32 rounding (the logits are large, and a different summation order alone moves
        the attention weights by ~1.5e-5).
        """
        B, N, E = emb_x.shape
        w = 2 * (self.window_size // 2) + 1
        hw = w // 2
        dev = emb_x.device
        rb = max(32, 2 * w)                                                   # rows per block
        nb = (N + rb - 1) // rb                                              # ceil; non-negative, so also as ONNX integer division
        width = rb + 2 * hw                                                   # templates a block meets
        src = torch.arange(-hw, nb * rb + hw, device=dev)                    # padded template sequence
        # wrapped, or clamped: a clamped duplicate always gets weight 0
        src = src % N if self.panoramic_scan else src.clamp(0, N - 1)
        r = torch.arange(nb * rb, device=dev) % rb
        place = (r[:, None] + torch.arange(w, device=dev)).expand(B, -1, -1)  # band offset -> block column

        # logits and softmax at least in float32 even under autocast: the logits reach ~1e2, where
        # bfloat16 resolves only ~0.5
        work = torch.promote_types(emb_x.dtype, torch.float32)
        with torch.autocast(dev.type, enabled=False):
            rows_x = F.pad(emb_x.to(work), (0, 0, 0, nb * rb - N)).view(B, nb, rb, E)
            emb_blocks = emb_t.to(work)[:, src].unfold(1, width, rb)        # (B, nb, E, width)
            logits = torch.matmul(rows_x, emb_blocks).reshape(B, nb * rb, width)
            logits = logits.gather(2, place)[:, :N]                          # (B, N, w)
            _, valid = _band_columns(N, self.window_size, self.panoramic_scan, dev)
            # softmax spelled out: torch.softmax's fused kernel uses a faster, less exact exp, and
            # over ten frames the template feedback turns that into ~1e-5 in the weights
            logits = logits.masked_fill(~valid, float("-inf"))
            band = torch.exp(logits - logits.amax(dim=-1, keepdim=True))
            band = band / band.sum(dim=-1, keepdim=True)

        channels_last = memory.transpose(-1, -2).is_contiguous()
        mem = (memory.transpose(-1, -2) if channels_last else memory).reshape(B, N, -1)
        D = mem.shape[-1]
        blocks = mem[:, src].unfold(1, width, rb).transpose(-1, -2)         # (B, nb, width, D)
        weights = band.new_zeros(B, nb * rb, width)
        weights.scatter_(2, place, F.pad(band, (0, 0, 0, nb * rb - N)))
        atten = torch.matmul(weights.view(B, nb, rb, width), blocks.to(weights.dtype))
        atten = atten.reshape(B, nb * rb, D)[:, :N]
        if channels_last:
            atten = atten.reshape(B, N, self.n_pts, self.n_channel).transpose(-1, -2)
        else:
            atten = atten.reshape(B, N, self.n_channel, self.n_pts)
        return atten, band


def _folded_linear(conv: nn.Conv1d, bn: nn.BatchNorm1d, channels_last: bool, cache: dict, key) -> tuple[Tensor, Tensor]:
    """The full-length conv + eval BatchNorm as ``(weight (E, C L), bias (E,))``, flattened (L, C) or (C, L)."""
    tensors = (conv.weight, conv.bias, bn.weight, bn.bias, bn.running_mean, bn.running_var)
    tag = _param_tag(tensors)
    hit = cache.get(key)
    if hit is not None and hit[0] == tag:
        return hit[1], hit[2]
    with torch.no_grad():
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
        b = (bias - bn.running_mean) * scale + bn.bias
        wt = conv.weight * scale[:, None, None]                               # (E, C, L)
        wt = (wt.transpose(1, 2) if channels_last else wt).reshape(wt.shape[0], -1).contiguous()
    cache[key] = (tag, wt, b)
    return wt, b


class DrSpaam(_Backbone):
    """DR-SPAAM: the backbone with a spatial-attention memory after block 2.

    Args:
        dropout: dropout probability after blocks 1-3 (training only).
        num_pts: ``M``, points per cutout.
        embedding_length: ``E`` of the attention embeddings.
        alpha: weight of the new frame in the template update.
        window_size: neighbouring cutouts each cutout attends to (11 in the paper, 17 in the released
            detector).
        panoramic_scan: wrap the attention window around the scan ends (360 deg scans).

    Shape:
        input ``(B, N, T, M)`` cutouts; output ``(cls_logits (B, N, 1), reg (B, N, 2), sim)`` for the
        last of the ``T`` frames. ``sim`` holds the attention weights of that frame: ``(B, N, w)``
        band weights by default (``None`` when the frame started the sequence), or the dense
        ``(B, N, N)`` matrix with ``return_sim=True`` (see also :meth:`dense_similarity`).

    With ``inference=False`` each call is a sequence on its own: the memory is reset and the T
    frames are fed in turn. With ``inference=True`` the templates carry over from the previous call
    (feed one new frame per call; :meth:`reset` starts a new sequence). Templates kept between
    calls are detached from the autograd graph.
    """

    def __init__(self, dropout: float = 0.5, num_pts: int = 56, embedding_length: int = 128, alpha: float = 0.5,
                 window_size: int = 17, panoramic_scan: bool = False) -> None:
        super().__init__(dropout)
        if not isinstance(num_pts, int) or num_pts < 8:
            raise ValueError(f"DrSpaam: num_pts = {num_pts!r} must be an integer >= 8")
        self.num_pts = num_pts
        self.gate = SpatialAttentionMemory(n_pts=(num_pts // 2) // 2, n_channel=256,
                                           embedding_length=embedding_length, alpha=alpha,
                                           window_size=window_size, panoramic_scan=panoramic_scan)
        _init_weights(self)

    def reset(self) -> None:
        """Forget the templates (start a new sequence)."""
        self.gate.reset()

    def neighbor_mask(self, num_cutouts: int, device=None) -> Tensor:
        """Dense ``(N, N)`` 0/1 mask of the attention window (see :class:`SpatialAttentionMemory`)."""
        return self.gate.neighbor_mask(num_cutouts, device)

    def dense_similarity(self, band: Tensor) -> Tensor:
        """Band weights ``(B, N, w)`` -> dense ``(B, N, N)`` attention matrix."""
        return self.gate.dense_similarity(band)

    def forward(self, x: Tensor, inference: bool = False, return_sim: bool = False
                ) -> tuple[Tensor, Tensor, Optional[Tensor]]:
        self._check_input(x, "DrSpaam", self.num_pts)
        B, N, T, M = x.shape
        if not inference:
            self.gate.reset()
        self.gate.use_fast_path = self.use_fast_path
        band = None
        if self._fast(x):
            # blocks 1-2 of all frames in one pass, then the memory frame by frame
            frames = x.permute(2, 0, 1, 3).reshape(T * B * N, M)
            feats = self._front_fast(frames, padded=False)                   # (T B N, L, C)
            feats = feats.view(T, B, N, *feats.shape[1:]).transpose(-1, -2)  # (T, B, N, C, L) view
            for t in range(T):
                out, band = self.gate(feats[t])
            out = out.transpose(-1, -2).reshape(B * N, out.shape[-1], out.shape[-2])
            cls, reg = self._back_fast(_pad_points(out))
        else:
            for t in range(T):
                feat = self._front(x[:, :, t].reshape(B * N, 1, M))
                out, band = self.gate(feat.view(B, N, *feat.shape[1:]))
            cls, reg = self._back(out.reshape(B * N, *out.shape[2:]))
        if inference and self.gate._memory is not None:
            self.gate._memory = self.gate._memory.detach()
        sim = band
        if return_sim and band is not None:
            sim = self.gate.dense_similarity(_as_float(band))
        return _as_float(cls).view(B, N, 1), _as_float(reg).view(B, N, 2), sim

    def forward_frames(self, x: Tensor, select: Optional[Tensor] = None) -> tuple[Tensor, Tensor, list]:
        """A fresh sequence with an output for every frame (sequence training): ``x (B, N, T, M)`` ->
        ``(cls (B, T, N, 1), reg (B, T, N, 2), bands)``, ``bands[t - 1]`` the ``(B, N, w)`` attention weights
        of frame ``t >= 1``.

        Frame ``t``'s outputs equal those of :meth:`forward` on frames ``0..t`` up to BatchNorm: in training
        mode blocks 1-2 and 3-4 run on all ``T`` frames in one call each (their batch statistics pool the
        frames), and the template is not detached between frames, so the loss of a late frame reaches the
        gate through every earlier update (backpropagation through the chunk).

        ``select``: ``(K,)`` int64 indices into the ``B x T x N`` cutouts in row-major order (``(b T + t) N +
        n``); blocks 1-2 and the memory still run on every cutout (the templates need all of them), blocks
        3-4 and the heads on the selected ones only, and the outputs are ``(cls (1, K, 1), reg (1, K, 2))``:
        the sampled loss of :mod:`detector.train.sampling` for DR-SPAAM, where blocks 3-4 are two thirds of a
        cutout's multiply-adds and nearly all of its backward pass once blocks 1-2 are frozen.
        """
        self._check_input(x, "DrSpaam", self.num_pts)
        B, N, T, M = x.shape
        self.gate.reset()
        feats = self._front(x.permute(0, 2, 1, 3).reshape(B * T * N, 1, M))
        feats = feats.view(B, T, N, *feats.shape[1:])                       # (B, T, N, C, L)
        outs, bands = [], []
        for t in range(T):
            out, band = self.gate(feats[:, t])
            outs.append(out)
            if band is not None:
                bands.append(band)
        self.gate.reset()                     # no graph kept alive in the module between calls
        out = torch.stack(outs, dim=1).reshape(B * T * N, *outs[0].shape[2:])
        if select is not None:
            cls, reg = self._back(out[select.to(out.device)])
            return _as_float(cls).view(1, -1, 1), _as_float(reg).view(1, -1, 2), bands
        cls, reg = self._back(out)
        return _as_float(cls).view(B, T, N, 1), _as_float(reg).view(B, T, N, 2), bands
