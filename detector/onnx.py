"""The shipped networks as ONNX models: export, int8 quantization, and an ONNX Runtime session for :class:`Detector`.

    python -m detector.checkpoint export --onnx detector/weights/dr_spaam_crowdsim.pt out/dr_spaam.onnx
    python -m detector.checkpoint export --onnx --int8 --calib data/calib detector/weights/drow3_crowdsim.pt out/drow3_int8.onnx

    >>> det = Detector("out/dr_spaam.onnx")        # backend="onnxruntime" from the suffix; same calls as ever

The graph is the network alone (the module path of :mod:`detector.models`, BatchNorm in eval mode), with the
sigmoid applied. Inputs and outputs, float32, ``N`` cutouts (dynamic: one per beam, ``ceil(N / stride)``):

==================  =====================  ====================================================================
name                shape                  meaning
==================  =====================  ====================================================================
``cutout``          ``(N, T, 56)``         :func:`detector.cutout.scans_to_cutout` of the scan(s), oldest first;
                                           T = 1 (DROW3, DR-SPAAM) or 5 (DROW, windows placed by the newest scan)
``template``        ``(N, 256, 14)``       DR-SPAAM only: the template the previous call returned (zeros at a
                                           sequence start)
``template_valid``  ``(1,)`` bool          DR-SPAAM only: False at a sequence start (the new features become the
                                           template), True after
``pred_cls``        ``(N,)``               person probability per cutout (sigmoid of the logit)
``pred_reg``        ``(N, 2)``             offset of the person's centre from the point (across, along the beam):
                                           :func:`detector.postprocess.regressed_centres`
``template_out``    ``(N, 256, 14)``       DR-SPAAM only: the updated template, fed back as ``template`` next call
==================  =====================  ====================================================================

Detections then come from :func:`detector.postprocess.postprocess` (numpy only: distance NMS 0.5 m by default).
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

import json
import tempfile
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

__all__ = ["export_onnx", "quantize_int8", "OnnxNetwork", "read_metadata", "OPSET", "TEMPLATE_SHAPE"]

OPSET = 18
_OPTIMIZE = True
TEMPLATE_SHAPE = (256, 14)          # DR-SPAAM's block-2 features per cutout: channels, points


def _require(module: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise ImportError(f"detector.onnx: {module} is not installed; pip install 'crowdsim[onnx]'") from e


# ----------------------------------------------------------------------------------------------
# export
# ----------------------------------------------------------------------------------------------
def _export_module(net, model: str):
    """The network as one stateless step: ``cutout [, template, template_valid] -> outputs`` (see module doc)."""
    import torch

    class DrowStep(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, cutout):
            logits, reg = self.net(cutout[None])
            return torch.sigmoid(logits[0, :, 0]), reg[0]

    class SpaamStep(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, cutout, template, template_valid):
            net, gate = self.net, self.net.gate
            n, _, m = cutout.shape
            feat = net._front(cutout.reshape(n, 1, m)).reshape(1, n, *TEMPLATE_SHAPE)
            memory = template.reshape(1, n, *TEMPLATE_SHAPE)
            emb_x, emb_t = gate._embed([feat, memory])
            atten, _ = gate._attend(emb_x, emb_t, memory)
            new = torch.where(template_valid, gate.alpha * feat + (1.0 - gate.alpha) * atten, feat)
            logits, reg = net._back(new.reshape(n, *TEMPLATE_SHAPE))
            return torch.sigmoid(logits[:, 0]), reg, new.reshape(n, *TEMPLATE_SHAPE)

    return (SpaamStep if model == "DR-SPAAM" else DrowStep)(net).eval()


def export_onnx(ckpt_path: str | Path, dst: str | Path, *, model: str | None = None, num_scans: int | None = None,
                window_size: int | None = None, num_beams: int = 450) -> Path:
    """Export a checkpoint's network (DR-SPAAM, DROW3 or DROW) to an ONNX file at ``dst`` (written atomically).

    ``model``, ``num_scans`` and ``window_size`` default to the checkpoint's metadata (as :class:`Detector`
    reads it); ``num_beams`` only sizes the example input (``N`` stays dynamic).
    """
    import torch

    from detector.detector import Detector
    from detector.protocol import checkpoint_model

    onnx = _require("onnx")
    _require("onnxscript")
    if model is None:
        model, defaults = checkpoint_model(str(ckpt_path))
        num_scans = defaults.get("num_scans", num_scans) if num_scans is None else num_scans
        window_size = defaults.get("window_size", window_size) if window_size is None else window_size
    det = Detector(ckpt_path, model=model, num_scans=num_scans, window_size=window_size, num_beams=num_beams)
    net = det.net.cpu().eval()
    net.use_fast_path = False                 # the module path: plain Conv / BatchNorm / MatMul for the exporter
    if hasattr(net, "gate"):
        net.gate.use_fast_path = False
    step = _export_module(net, det.model_name)
    n = torch.export.Dim("N", min=2)
    cutout = torch.zeros(num_beams, det.num_scans, det.cutout_config.num_points)
    if det.model_name == "DR-SPAAM":
        args = (cutout, torch.zeros(num_beams, *TEMPLATE_SHAPE), torch.ones(1, dtype=torch.bool))
        names, outs = ["cutout", "template", "template_valid"], ["pred_cls", "pred_reg", "template_out"]
        dyn = ({0: n}, {0: n}, None)
    else:
        args, names, outs, dyn = (cutout,), ["cutout"], ["pred_cls", "pred_reg"], ({0: n},)
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        program = torch.onnx.export(step, args, input_names=names, output_names=outs, dynamic_shapes=dyn,
                                    opset_version=OPSET, dynamo=True, verbose=False, optimize=_OPTIMIZE)
    proto = program.model_proto
    meta = {"crowdsim.model": det.model_name, "crowdsim.num_scans": str(det.num_scans),
            "crowdsim.window_size": str(det.window_size), "crowdsim.cutout_fixed": str(det.cutout_config.fixed),
            "crowdsim.quantization": "none", "crowdsim.source": Path(ckpt_path).name, "crowdsim.name": det.name,
            "crowdsim.checkpoint": json.dumps({k: det.checkpoint_info.get(k)
                                               for k in ("global_step", "epoch", "seed", "selected_step")})}
    _set_metadata(proto, meta)
    onnx.checker.check_model(proto)
    _save_atomic(proto, dst)
    return dst


def _set_metadata(proto, meta: dict[str, str]) -> None:
    keep = [p for p in proto.metadata_props if p.key not in meta]
    del proto.metadata_props[:]
    proto.metadata_props.extend(keep)
    for k, v in meta.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = k, v


def _save_atomic(proto, dst: Path) -> None:
    import os

    import onnx

    fd, tmp = tempfile.mkstemp(prefix=f".{dst.name}.", suffix=".tmp", dir=dst.parent)
    os.close(fd)
    try:
        onnx.save_model(proto, tmp)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)             # mkstemp makes 0600; give it the usual umask mode
        os.replace(tmp, dst)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_metadata(path: str | Path) -> dict[str, str]:
    """The ``crowdsim.*`` metadata of an exported model (ValueError if it is not one of ours)."""
    onnx = _require("onnx")
    try:
        proto = onnx.load_model(str(path), load_external_data=False)
    except Exception as e:  # noqa: BLE001 - any parse failure: name the file
        raise ValueError(f"{path}: not a readable ONNX model: {e}") from e
    meta = {p.key: p.value for p in proto.metadata_props}
    if "crowdsim.model" not in meta:
        raise ValueError(f"{path}: no crowdsim.model in its metadata (not exported by detector.onnx)")
    return meta


# ----------------------------------------------------------------------------------------------
# int8
# ----------------------------------------------------------------------------------------------
def calibration_inputs(src: str | Path, scans: Iterable[np.ndarray], beam_angles: np.ndarray | None = None) -> list:
    """Feeds of ``src`` (a float model) for calibration: each scan of ``scans`` (one stream, oldest first) cut as
    :class:`Detector` cuts it, DR-SPAAM's template carried along by the float model itself."""
    from detector.detector import Detector

    det = Detector(src, beam_angles=beam_angles)
    feeds = []
    for scan in scans:
        cut = det.make_cutout(det.check_scan(scan))
        feeds.append(det.net.feed(cut))
        if det.model_name == "DR-SPAAM":        # the next feed's template
            det.net.run(cut)
    return feeds


def quantize_int8(src: str | Path, dst: str | Path, streams: Sequence[Sequence[np.ndarray]],
                  beam_angles: np.ndarray | None = None) -> Path:
    """Static int8 quantization of an exported float model (see the module docstring), calibrated on ``streams``:
    sequences of scans ``(N,)`` from generated validation data. Written atomically to ``dst``."""
    quant = _require("onnxruntime.quantization")
    onnx = _require("onnx")
    src, dst = Path(src), Path(dst)
    feeds = [f for stream in streams for f in calibration_inputs(src, stream, beam_angles)]
    if not feeds:
        raise ValueError("quantize_int8: no calibration scans")

    class Reader(quant.CalibrationDataReader):
        def __init__(self):
            self.it = iter(feeds)

        def get_next(self):
            return next(self.it, None)

    dst.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=dst.parent) as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant.shape_inference.quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
        out = Path(tmp) / "int8.onnx"
        quant.quantize_static(str(pre), str(out), Reader(), quant_format=quant.QuantFormat.QDQ,
                              op_types_to_quantize=["Conv"], per_channel=True, reduce_range=True,
                              activation_type=quant.QuantType.QUInt8, weight_type=quant.QuantType.QInt8,
                              calibrate_method=quant.CalibrationMethod.MinMax)
        proto = onnx.load_model(str(out))
        meta = read_metadata(src)
        meta.update({"crowdsim.quantization": "int8", "crowdsim.calibration_scans": str(len(feeds))})
        _set_metadata(proto, meta)
        _save_atomic(proto, dst)
    return dst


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
        ort = _require("onnxruntime")
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"OnnxNetwork: field path = {str(path)!r}: no such file")
        self.metadata = read_metadata(self.path)
        self.model_name = self.metadata["crowdsim.model"]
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
        if self.model_name == "DR-SPAAM":
            self._template = out[2]
        return out[0], out[1]

    def __repr__(self) -> str:
        return f"OnnxNetwork({self.path.name!r}, model={self.model_name!r}, quantization={self.quantization!r})"


def stream_scans(root: str | Path, split: str = "val", max_scans: int = 200, max_streams: int = 4
                 ) -> list[np.ndarray]:
    """Calibration streams from a DROW-format split: up to ``max_streams`` recordings, ``max_scans`` scans in all."""
    from detector.drow import list_recordings, read_recording

    paths = list_recordings(Path(root) / split)
    if not paths:
        raise ValueError(f"calibration data: no recordings in {Path(root) / split}")
    paths = paths[:max_streams]
    per = max(1, max_scans // len(paths))
    return [read_recording(p).scans[:per] for p in paths]


def describe(path: str | Path) -> dict[str, Any]:
    """Inputs, outputs and metadata of an exported model, for the README and ``--help``."""
    ort = _require("onnxruntime")
    s = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return {"inputs": [(i.name, i.shape, i.type) for i in s.get_inputs()],
            "outputs": [(o.name, o.shape, o.type) for o in s.get_outputs()], "metadata": read_metadata(path)}
