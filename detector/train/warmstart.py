"""Function-preserving warm starts between the networks of one family (issue 24), as pure maps on state dicts.

DROW3 and DR-SPAAM share the backbone of SPEC section 6 and differ only in how the T scans' block-2 features
``f_1 .. f_T`` (``(256, M // 4)`` per cutout) are fused before block 3:

* DROW (T scans, :class:`detector.nets.models.DrowNet`) sums them: block 3 sees ``f_1 + ... + f_T``;
* DR-SPAAM (:class:`detector.nets.models.DrSpaam`) blends them into a template,
  ``alpha f_t + (1 - alpha) sum_j a_j m_j`` with attention weights summing to 1: block 3 sees features on the
  scale of one scan's.

The first layer after the fusion is block 3's first convolution (``conv_block_3.0.0``), which is linear: ``W (T
f) + b = (W T) f + b``. So scaling its weight (not its bias) by ``T_from / T_to`` maps a network trained on
``T_from`` scans to one on ``T_to`` scans that computes the same function wherever all its scans carry the same
features (five identical scans, for DROW (T=5) from DROW3); every later layer, BatchNorm included, then sees
the same values as before. A DR-SPAAM template counts as one scan.

* :func:`drow_from_drow3`: DROW (T) from DROW3. Exact up to float32 rounding (tested to 1e-5 on the golden
  data, ``tests/detector/train/test_warmstart.py``): on T copies of a scan's cutouts it gives DROW3's outputs
  on that scan.
* :func:`dr_spaam_from_drow`: DR-SPAAM from DROW3 (or DROW (T)): every backbone tensor copied (rescaled from
  ``T`` scans to one), the attention gate as the caller's freshly initialised DR-SPAAM has it. On the first
  scan of a stream the template is the scan's own features, so DR-SPAAM's outputs *are* DROW3's (exact up to
  float32 rounding; bit for bit on the golden scan). From the second scan on the template is ``alpha f_t +
  (1 - alpha) sum_j a_j m_j``, and the fresh gate attends almost uniformly (the weight on the cutout's own
  template is about 0.08, against 1/11 for a uniform window of 11), so it blends in the neighbours' features and
  the outputs move away from DROW3's. Measured on the golden stream of ten scans (golden DROW3 weights, window
  11, gate initialisations of seeds 0-2; ``tests/detector/train/test_warmstart.py``): the person probabilities of
  frames 2-10 differ from DROW3's on the same scan by 0.011-0.013 on average and by up to 0.09 at single
  points, the offsets by about 0.08 m on average (up to 0.45 m), about as much as DROW3's own probabilities
  change from one scan to the next (0.012-0.020); on ten identical scans (a static scene) 0.008 on average.
  So this warm start preserves DROW3's function on the first scan of each stream and approximately after it.

The maps keep the published state-dict keys, shapes and dtypes, so the results load into the published code
(``tests/golden/ref_keys_*.json``). They never modify their inputs.
"""
from __future__ import annotations

from typing import Mapping

from torch import Tensor

__all__ = ["FUSION_KEY", "GATE_PREFIX", "rescale_fusion", "drow_from_drow3", "dr_spaam_from_drow"]

#: the weight of the first linear layer after the T scans' fusion: block 3's first convolution
FUSION_KEY = "conv_block_3.0.0.weight"
#: the keys DR-SPAAM has beyond the backbone (the spatial-attention memory)
GATE_PREFIX = "gate."


def _check_scans(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"warmstart: {name} = {value!r} must be an int (a number of scans)")
    if value < 1:
        raise ValueError(f"warmstart: {name} = {value!r} must be >= 1")
    return value


def _check_state(state, who: str) -> None:
    if not isinstance(state, Mapping):
        raise TypeError(f"warmstart: {who} must be a state dict (a mapping of names to tensors), got "
                        f"{type(state).__name__}")
    if FUSION_KEY not in state:
        raise ValueError(f"warmstart: {who} has no {FUSION_KEY!r}: not a DROW3 / DR-SPAAM state dict")


def rescale_fusion(state: Mapping[str, Tensor], from_scans: int, to_scans: int) -> dict[str, Tensor]:
    """A copy of ``state`` for a network that fuses ``to_scans`` scans where ``state``'s fused ``from_scans``.

    Block 3's first convolution weight (:data:`FUSION_KEY`) is multiplied by ``from_scans / to_scans`` (in its
    own dtype); every other tensor is the same object as in ``state`` (not copied, never modified).

    Raises:
        TypeError: ``state`` not a mapping, or a scan count not an int. ValueError: a scan count below 1, or no
        :data:`FUSION_KEY` in ``state``.
    """
    _check_state(state, "state")
    from_scans, to_scans = _check_scans("from_scans", from_scans), _check_scans("to_scans", to_scans)
    out = dict(state)
    if from_scans != to_scans:
        w = state[FUSION_KEY]
        out[FUSION_KEY] = (w.double() * (from_scans / to_scans)).to(w.dtype)
    return out


def drow_from_drow3(drow3_state: Mapping[str, Tensor], num_scans: int) -> dict[str, Tensor]:
    """DROW (T = ``num_scans``) from DROW3's weights: on ``num_scans`` identical scans it gives DROW3's outputs.

    The same keys as ``drow3_state`` (DROW's state dict does not depend on T), block 3's first weight scaled
    by ``1 / num_scans`` (:func:`rescale_fusion`).
    """
    return rescale_fusion(drow3_state, 1, num_scans)


def dr_spaam_from_drow(drow_state: Mapping[str, Tensor], dr_spaam_init: Mapping[str, Tensor],
                       num_scans: int = 1) -> dict[str, Tensor]:
    """DR-SPAAM from a DROW backbone: ``drow_state``'s tensors, the gate of ``dr_spaam_init``.

    Args:
        drow_state: the state dict of a DROW3 (``num_scans = 1``) or DROW (T = ``num_scans``) network.
        dr_spaam_init: the state dict of a freshly built :class:`~detector.nets.models.DrSpaam` (its gate is kept
            as the model initialised it; its backbone tensors are replaced).
        num_scans: the scans ``drow_state``'s network fuses; its fusion weight is rescaled to one scan.

    Returns:
        A new state dict with ``dr_spaam_init``'s keys in its order: every backbone tensor from ``drow_state``
        (:data:`FUSION_KEY` times ``num_scans``), every ``gate.`` tensor from ``dr_spaam_init``.

    Raises:
        ValueError: ``drow_state`` holds gate keys (a DR-SPAAM state), lacks a backbone key, has one the
            backbone does not, or a tensor of another shape.
    """
    _check_state(drow_state, "drow_state")
    _check_state(dr_spaam_init, "dr_spaam_init")
    num_scans = _check_scans("num_scans", num_scans)
    gate_keys = [k for k in drow_state if k.startswith(GATE_PREFIX)]
    if gate_keys:
        raise ValueError(f"warmstart: drow_state holds attention-gate keys ({gate_keys[0]}, ...): a DR-SPAAM "
                         "state dict, not a DROW backbone")
    backbone = [k for k in dr_spaam_init if not k.startswith(GATE_PREFIX)]
    missing = [k for k in backbone if k not in drow_state]
    extra = [k for k in drow_state if k not in dr_spaam_init]
    shapes = [f"{k}: {tuple(drow_state[k].shape)} vs {tuple(dr_spaam_init[k].shape)}" for k in backbone
              if k in drow_state and tuple(drow_state[k].shape) != tuple(dr_spaam_init[k].shape)]
    if missing or extra or shapes:
        parts = ([f"missing {', '.join(missing[:5])}"] if missing else []) + \
                ([f"unexpected {', '.join(extra[:5])}"] if extra else []) + \
                ([f"shape mismatch {', '.join(shapes[:5])}"] if shapes else [])
        raise ValueError("warmstart: drow_state does not fit DR-SPAAM's backbone: " + "; ".join(parts))
    src = rescale_fusion(drow_state, num_scans, 1)
    return {k: (dr_spaam_init[k] if k.startswith(GATE_PREFIX) else src[k]) for k in dr_spaam_init}
