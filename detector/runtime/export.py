"""Writing model files: a model-only copy of a training checkpoint, the network as an ONNX model (float32), and
its int8 quantization calibrated on generated scans; ``python -m detector.runtime.export`` on the command line.

    python -m detector.runtime.export SRC DST [--full]                          # model-only, float16 by default
    python -m detector.runtime.export SRC DST.onnx --onnx [--int8 --calib DATA]

The ONNX graph's inputs, outputs and metadata are described in :mod:`detector.runtime.onnx`, which runs them.
"""
from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from detector.runtime.checkpoint import export_model
from detector.runtime.onnx import OPSET, TEMPLATE_SHAPE, read_metadata, require_extra

__all__ = ["export_onnx", "quantize_int8", "calibration_inputs", "stream_scans", "main"]

_OPTIMIZE = True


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

    from detector.runtime.detector import Detector
    from detector.runtime.modelfile import checkpoint_model

    onnx = require_extra("onnx")
    require_extra("onnxscript")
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


# ----------------------------------------------------------------------------------------------
# int8
# ----------------------------------------------------------------------------------------------
def calibration_inputs(src: str | Path, scans: Iterable[np.ndarray], beam_angles: np.ndarray | None = None) -> list:
    """Feeds of ``src`` (a float model) for calibration: each scan of ``scans`` (one stream, oldest first) cut as
    :class:`Detector` cuts it, DR-SPAAM's template carried along by the float model itself."""
    from detector.runtime.detector import Detector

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
    quant = require_extra("onnxruntime.quantization")
    onnx = require_extra("onnx")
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


def stream_scans(root: str | Path, split: str = "val", max_scans: int = 200, max_streams: int = 4
                 ) -> list[np.ndarray]:
    """Calibration streams from a DROW-format split: up to ``max_streams`` recordings, ``max_scans`` scans in all."""
    from detector.data.drow import list_recordings, read_recording

    paths = list_recordings(Path(root) / split)
    if not paths:
        raise ValueError(f"calibration data: no recordings in {Path(root) / split}")
    paths = paths[:max_streams]
    per = max(1, max_scans // len(paths))
    return [read_recording(p).scans[:per] for p in paths]


PROG = "python -m detector.runtime.export"


def main(argv: list[str] | None = None) -> int:
    """``python -m detector.runtime.export SRC DST [--full] [--onnx [--int8 --calib DATA]]``: write a model-only
    (float16) copy, or the network as an ONNX model (:mod:`detector.runtime.onnx`), float32 or int8."""
    from detector.cli import ArgumentParser, run_main

    def body(argv) -> int:
        from detector.cli import UsageError, check_input_file, check_output_file

        p = ArgumentParser(prog=PROG, description=main.__doc__)
        p.add_argument("src", help="the checkpoint to copy")
        p.add_argument("dst", help="the model-only copy (or with --onnx the .onnx model) to write")
        p.add_argument("--full", action="store_true", help="keep float32 weights")
        p.add_argument("--onnx", action="store_true", help="write DST as an ONNX model for ONNX Runtime (detector.runtime.onnx)")
        p.add_argument("--int8", action="store_true", help="with --onnx: int8, calibrated on --calib")
        p.add_argument("--calib", default=None, metavar="DATA",
                       help="with --int8: a crowdsim-generate folder whose --calib-split is the calibration data "
                            "(generated validation data, never the bench suite)")
        p.add_argument("--calib-split", default="val", help="the split of --calib to calibrate on")
        p.add_argument("--calib-scans", type=int, default=100, help="calibration scans (in up to 4 streams)")
        a = p.parse_args(argv)
        if a.int8 and not (a.onnx and a.calib):
            raise UsageError("--int8 needs --onnx and --calib DATA")
        if a.onnx and a.full:
            raise UsageError("--full is for checkpoint copies; an ONNX model is float32 (or --int8)")
        if a.calib_scans < 1:
            raise UsageError(f"--calib-scans {a.calib_scans}: must be >= 1")
        check_input_file("SRC", a.src)
        check_output_file("DST", a.dst, suffix=".onnx" if a.onnx else None)
        if a.onnx:
            for module in ("onnx", "onnxscript"):
                try:
                    require_extra(module)
                except ImportError as err:                 # the onnx extra is not installed
                    raise UsageError(f"--onnx: {err}") from None
            if a.int8:
                streams = stream_scans(a.calib, a.calib_split, max_scans=a.calib_scans)
                with tempfile.TemporaryDirectory() as tmp:
                    fp32 = export_onnx(a.src, Path(tmp) / "float32.onnx")
                    out = quantize_int8(fp32, a.dst, streams)
            else:
                out = export_onnx(a.src, a.dst)
        else:
            out = export_model(a.src, a.dst, half=not a.full)
        print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")
        return 0

    return run_main(PROG, body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
