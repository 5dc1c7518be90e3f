"""The shipped networks as ONNX models run by ONNX Runtime for :class:`Detector` (written by :mod:`detector.runtime.export`).

    python -m detector.runtime.export --onnx detector/weights/dr_spaam_crowdsim.pt out/dr_spaam.onnx
    python -m detector.runtime.export --onnx --int8 --calib data/calib detector/weights/drow3_crowdsim.pt out/drow3_int8.onnx

    >>> det = Detector("out/dr_spaam.onnx")        # backend="onnxruntime" from the suffix; same calls as ever

The graph is the network alone (the module path of :mod:`detector.nets.models`, BatchNorm in eval mode), with the
sigmoid applied. Inputs and outputs, float32, ``N`` cutouts (dynamic: one per beam, ``ceil(N / stride)``):

==================  =====================  ====================================================================
name                shape                  meaning
==================  =====================  ====================================================================
``cutout``          ``(N, T, 56)``         :func:`detector.nets.cutout.scans_to_cutout` of the scan(s), oldest first;
                                           T = 1 (DROW3, DR-SPAAM) or 5 (DROW, windows placed by the newest scan)
``template``        ``(N, 256, 14)``       DR-SPAAM only: the template the previous call returned (zeros at a
                                           sequence start)
``template_valid``  ``(1,)`` bool          DR-SPAAM only: False at a sequence start (the new features become the
                                           template), True after
``pred_cls``        ``(N,)``               person probability per cutout (sigmoid of the logit)
``pred_reg``        ``(N, 2)``             offset of the person's centre from the point (across, along the beam):
                                           :func:`detector.nets.postprocess.regressed_centres`
``template_out``    ``(N, 256, 14)``       DR-SPAAM only: the updated template, fed back as ``template`` next call
==================  =====================  ====================================================================

Detections then come from :func:`detector.nets.postprocess.postprocess` (numpy only: distance NMS 0.5 m by default).
The model's ``metadata_props`` hold ``crowdsim.model``, ``crowdsim.num_scans``, ``crowdsim.window_size``,
``crowdsim.cutout_fixed`` and ``crowdsim.quantization`` (``none`` or ``int8``), so :class:`Detector` needs nothing
else, and ``crowdsim.name`` (the checkpoint's run name, :attr:`Detector.name`: ``"DR-AM"``, ...).

int8 (:func:`quantize_int8`): static quantization with ``onnxruntime.quantization`` of the convolutions (the
backbone's cost; DR-SPAAM's attention products stay float32), per-channel int8 weights with ``reduce_range`` (7-bit
weights, so that CPUs without VNNI, whose u8s8 kernels saturate 16-bit sums, compute the same numbers as those with
it), uint8 activations calibrated (min-max) on scans of a ``crowdsim-generate`` split, never the bench suite. It is
for CPUs without bf16 units, where bfloat16 is emulated and slower than float32 (``benchmarks/perf_detector.py``).

Needs the ``onnx`` extra (``onnx``, ``onnxscript`` for torch's exporter, ``onnxruntime``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["OnnxNetwork", "read_metadata", "check_metadata", "describe", "require_extra", "OPSET", "TEMPLATE_SHAPE"]

OPSET = 18
TEMPLATE_SHAPE = (256, 14)          # DR-SPAAM's block-2 features per cutout: channels, points


def require_extra(module: str):
    """``module`` of the ``onnx`` extra, imported; an ImportError that says how to install it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise ImportError(f"detector.runtime.onnx: {module} is not installed; pip install 'crowdsim[onnx]'") from e


def read_metadata(path: str | Path) -> dict[str, str]:
    """The ``crowdsim.*`` metadata of an exported model, checked (:func:`check_metadata`).

    Raises:
        ValueError: naming the file: not a readable ONNX model, not one of ours, or metadata that is not what
            the exporter writes (an unknown model, a ``num_scans`` that is not a whole number, ...).
    """
    return check_metadata(path, _load(path).metadata_props)


def _load(path: str | Path):
    onnx = require_extra("onnx")
    try:
        return onnx.load_model(str(path), load_external_data=False)
    except Exception as e:  # noqa: BLE001 - any parse failure: name the file
        raise ValueError(f"{path}: not a readable ONNX model: {e}") from e


#: the whole-number metadata fields and their ranges (what :func:`detector.runtime.export.export_onnx` writes)
_INT_FIELDS = {"crowdsim.num_scans": (1, 100), "crowdsim.window_size": (1, 1_001)}
#: ``crowdsim.model``: the exporter writes :data:`detector.runtime.modelfile.MODEL_NAMES` exactly (Detector's
#: canonical names; not imported from there: modelfile reads this module)
EXPORTED_MODELS = ("DR-SPAAM", "DROW3", "DROW")


def check_metadata(path: str | Path, props) -> dict[str, str]:
    """``{key: value}`` of an exported model's ``metadata_props``, refused (ValueError naming ``path``, the key
    and the value) unless it names a known model (DR-SPAAM, DROW3, DROW), whole numbers in range for
    ``crowdsim.num_scans`` and ``crowdsim.window_size`` and a known ``crowdsim.quantization``: a file is never
    run as another network than the one it holds."""
    meta = {p.key: p.value for p in props}
    if "crowdsim.model" not in meta:
        raise ValueError(f"{path}: no crowdsim.model in its metadata (not exported by detector.runtime.onnx)")

    def bad(key: str, why: str) -> ValueError:
        return ValueError(f"{path}: metadata {key} = {meta.get(key)!r}: {why} (not as detector.runtime.export "
                          "writes it: a damaged or edited file)")

    if meta["crowdsim.model"] not in EXPORTED_MODELS:
        raise bad("crowdsim.model", f"not one of {', '.join(EXPORTED_MODELS)}")
    for key, (lo, hi) in _INT_FIELDS.items():
        if key not in meta:
            raise bad(key, "missing")
        text = meta[key]
        if not (text.isascii() and text.isdigit()) or not lo <= int(text) <= hi:     # as str(int) writes it
            raise bad(key, f"must be a whole number from {lo} to {hi}")
    if meta.get("crowdsim.quantization", "none") not in ("none", "int8"):
        raise bad("crowdsim.quantization", "must be none or int8")
    return meta


def _first_nan_initializer(proto) -> str | None:
    """``"name (k of n values)"`` of the first floating-point weight of the graph holding NaN, or None (not inf:
    the exported attention masks with a ``-inf`` constant)."""
    from onnx import numpy_helper

    for init in proto.graph.initializer:
        a = numpy_helper.to_array(init)
        if a.dtype.kind == "f":
            bad = int(np.isnan(a).sum())
            if bad:
                return f"{init.name} ({bad} of {a.size} values)"
    return None


# ----------------------------------------------------------------------------------------------
# the runtime
# ----------------------------------------------------------------------------------------------
class OnnxNetwork:
    """An ONNX Runtime session with :class:`Detector`'s network interface: ``run(cutout) -> (pred_cls, pred_reg)``.

    DR-SPAAM's template is kept here between calls (:meth:`reset` starts a new sequence), exactly as the torch
    network keeps it. ``threads``: ONNX Runtime's intra-op threads (default: torch's, so timings compare); idle
    threads do not spin.
    """

    def __init__(self, path: str | Path, threads: int | None = None) -> None:
        ort = require_extra("onnxruntime")
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"OnnxNetwork: field path = {str(path)!r}: no such file")
        proto = _load(self.path)
        self.metadata = check_metadata(self.path, proto.metadata_props)
        bad = _first_nan_initializer(proto)
        if bad is not None:         # as load_checkpoint refuses a diverged checkpoint
            raise ValueError(f"{self.path}: NaN weights in the graph: {bad}: a diverged or damaged model")
        del proto
        self.model_name = self.metadata["crowdsim.model"]          # one of EXPORTED_MODELS, checked
        self.num_scans = int(self.metadata["crowdsim.num_scans"])
        self.window_size = int(self.metadata["crowdsim.window_size"])
        self.quantization = self.metadata.get("crowdsim.quantization", "none")
        opts = ort.SessionOptions()
        if threads is None:
            import torch

            threads = torch.get_num_threads()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        # idle worker threads sleep instead of spinning: no CPU burnt between scans (a robot runs other things)
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.session = ort.InferenceSession(str(self.path), sess_options=opts, providers=["CPUExecutionProvider"])
        self._template: np.ndarray | None = None
        self.calls = 0                  # since the last reset, for the error messages

    @property
    def template(self) -> np.ndarray | None:
        """DR-SPAAM: the template ``(N, 256, 14)`` after the last call, or ``None`` after :meth:`reset`."""
        return self._template

    @template.setter
    def template(self, value: np.ndarray | None) -> None:
        """The template the next call continues from (``None``: a new sequence); ``Detector.detect_streams`` keeps
        one per stream and sets it before each row."""
        if value is not None and (not isinstance(value, np.ndarray) or value.ndim != 3
                                  or value.shape[1:] != TEMPLATE_SHAPE):
            what = value.shape if isinstance(value, np.ndarray) else type(value).__name__
            raise ValueError(f"OnnxNetwork: field template = {what}: must be None or an (N, 256, 14) array")
        self._template = value

    def reset(self) -> None:
        """Forget the template: the next scan starts a new sequence."""
        self._template = None
        self.calls = 0

    def feed(self, cutout: np.ndarray) -> dict[str, np.ndarray]:
        """The session inputs for ``cutout (N, T, M)`` in the current state."""
        cutout = np.ascontiguousarray(cutout, np.float32)
        if self.model_name != "DR-SPAAM":
            return {"cutout": cutout}
        n = cutout.shape[0]
        valid = self._template is not None and self._template.shape[0] == n
        template = self._template if valid else np.zeros((n, *TEMPLATE_SHAPE), np.float32)
        return {"cutout": cutout, "template": template, "template_valid": np.array([valid])}

    def run(self, cutout: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(pred_cls (N,), pred_reg (N, 2))`` float32 of ``cutout (N, T, M)``; DR-SPAAM carries its template."""
        out = self.session.run(None, self.feed(cutout))
        self.calls += 1
        for name, a in zip(("pred_cls", "pred_reg"), out):     # (a NaN template shows there on the next call)
            bad = ~np.isfinite(a)
            if bad.any():           # never grouped into detections: say which file, output and call
                cut = np.asarray(cutout)
                raise ValueError(f"{self.path}: output {name} has {int(bad.sum())} non-finite value(s) on call "
                                 f"{self.calls} since the last reset (a scan of {cut.shape[0]} cutouts; its input "
                                 f"{'is' if np.isfinite(cut).all() else 'is not'} finite)")
        if self.model_name == "DR-SPAAM":
            self._template = out[2]
        return out[0], out[1]

    def __repr__(self) -> str:
        return f"OnnxNetwork({self.path.name!r}, model={self.model_name!r}, quantization={self.quantization!r})"


def describe(path: str | Path) -> dict[str, Any]:
    """Inputs, outputs and metadata of an exported model, for the README and ``--help``."""
    ort = require_extra("onnxruntime")
    s = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return {"inputs": [(i.name, i.shape, i.type) for i in s.get_inputs()],
            "outputs": [(o.name, o.shape, o.type) for o in s.get_outputs()], "metadata": read_metadata(path)}
