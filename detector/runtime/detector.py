"""The streaming person detector: one call per new laser scan.

    >>> det = Detector("dr_spaam.pt", model="DR-SPAAM")         # DROW scanner: 450 beams, 224.5 deg
    >>> for scan in scans:                                     # (450,) ranges in metres, oldest first
    ...     dets_xy, dets_cls, instance_mask = det(scan)
    >>> det.reset()                                            # before the next, unrelated sequence

Each call cuts the scan into per-point cutouts (:mod:`detector.nets.cutout`), runs the network and groups
the regressed centres into detections (:mod:`detector.nets.postprocess`, distance NMS by default like the
published detector, or DROW voting).

Models:

* ``"DR-SPAAM"``: one cutout per point of the new scan; the network's spatial-attention template is
  carried from call to call (``inference=True`` path), so the detector sees the whole sequence.
* ``"DROW3"``: single-scan DROW (T = 1).
* ``"DROW"``: the DROW (T = ``num_scans``, default 5) baseline. The detector keeps a ring buffer of the
  last T scans and cuts all of them with windows sized and placed by the *newest* scan
  (``fixed=False``). Until T scans have been seen, the first scan of the sequence fills the missing
  older slots (so the first call sees T copies of scan 0, the second T-1 copies of scan 0 and scan 1, ...).

Several streams at once: ``det.detect_streams(ranges (B, N), slots (B,), new (B,), scored (B,))`` advances B
independent streams by one scan each, each slot with its own DROW scan buffer or DR-SPAAM template
(:class:`detector.runtime.protocol.StreamBatcher`, :mod:`detector.runtime.streams`); the detections are those of each stream
run alone (:meth:`Detector.detect_streams` says to what rounding).

Execution path: the torch networks have a module path and a fast path (:mod:`detector.nets.models`) that agree to
float32 rounding, and which is faster depends on the CPU. With ``execution="auto"`` (the default) the Detector
measures it on its first network run, once per process and configuration, together with whether batched passes
of several streams pay (:attr:`Detector.batched`), and :attr:`Detector.execution` says what runs;
``execution="fast"`` / ``"module"`` or ``CROWDSIM_EXECUTION=fast`` / ``module`` force it
(:mod:`detector.runtime.execution`). ONNX Runtime is unaffected.

Beam angles: pass ``beam_angles`` ((N,) radians, increasing, beam 0 rightmost) or the field of view
from first to last beam as ``fov`` (radians) or ``fov_deg`` (degrees; the published detector's
``set_laser_fov(224.5)`` is ``fov_deg=224.5``); with neither, the DROW SICK S300 preset (450 beams,
0.5 deg apart, 224.5 deg) is used. ``fov`` gives float64 angles ``(i - (N-1)/2) * fov/(N-1)`` (:func:`detector.data.drow.laser_phi`); the
published detector used a float32 linspace, and since the cutout arithmetic follows the dtype of the
angles, reproducing its output exactly needs ``beam_angles=np.linspace(..., dtype=np.float32)``.

``stride`` is the *spatial* stride of the published detector: only every ``stride``-th beam gets a
cutout and can become a detection (``instance_mask`` then has ``ceil(N / stride)`` entries). For
temporal sub-sampling, feed every n-th scan.

Input checking: a scan of the wrong length, or with a NaN, infinite or negative range raises
:class:`ScanError` (a ValueError) naming the first offending beam and its value; ranges above 29.99 m are clipped to
29.99 m (the DROW "no return" padding value). A range of 0 is accepted.

Precision: ``"float32"`` (default) or ``"bfloat16"``: the network runs under
``torch.autocast(dtype=torch.bfloat16)`` on CPU or CUDA, cutouts and post-processing stay float32.
bf16 pays off only with bf16 hardware (CUDA, or CPUs with AVX512-BF16 / AMX); other CPUs emulate it,
4x (AVX-512 Ice Lake) to 10x or more (AVX2 AMD EPYC) slower than float32, and the Detector then warns
(RuntimeWarning).
Measured on the golden scans (random golden weights, 10 frames, CPU): per-point scores within 0.0044
of float32, regressed centres within a median 5 mm (99th percentile 2 cm, max 8 cm); 74-94 % of the
float32 NMS detections have a bf16 twin within 5 cm, with scores within 0.01 (the rest move because
near-equal scores swap and NMS keeps another point of the same cluster). Tested with about 2x margin
in tests/detector/runtime/test_detector.py::test_bfloat16_agrees_with_float32.
"""
from __future__ import annotations

import contextlib
import math
import warnings
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch

from detector.runtime.checkpoint import CheckpointError, load_checkpoint, load_model_state
from detector.runtime.execution import (MAX_PASS_STREAMS, ExecutionChoice, ExecutionKey, choose_execution,
                                        forced_choice, parse_execution, resolve_execution)
from detector.runtime.modelfile import build_model, canonical_model_name, file_model_name
from detector.nets.models import cpu_has_bf16
from detector.nets.cutout import CutoutConfig, scans_to_cutout
from detector.data.drow import laser_phi
from detector.nets.postprocess import PostprocessConfig, postprocess
from detector.runtime.streams import check_stream_batch, split_templates, stack_templates

__all__ = ["Detector", "parse_device", "ScanError",
           "DROW_FOV_DEG", "DROW_NUM_BEAMS", "MAX_RANGE"]

DROW_NUM_BEAMS = 450
DROW_FOV_DEG = 224.5           # first to last beam of the 450 DROW keeps (0.5 deg steps)
MAX_RANGE = 29.99              # larger ranges are clipped to the cutout padding value
DEFAULT_NUM_SCANS = {"DR-SPAAM": 1, "DROW3": 1, "DROW": 5}


class ScanError(ValueError):
    """A scan a :class:`Detector` cannot take: wrong shape or type, or a NaN, infinite or negative range."""


def _parse_precision(precision: str) -> torch.dtype:
    p = str(precision).lower()
    if p in ("float32", "fp32", "f32"):
        return torch.float32
    if p in ("bfloat16", "bf16"):
        return torch.bfloat16
    raise ValueError(f"precision must be 'float32' or 'bfloat16', got {precision!r}")


BACKENDS = ("torch", "onnxruntime")


def _parse_backend(backend: str | None, path: Any) -> str:
    """``None``: ``"onnxruntime"`` for a ``.onnx`` file, else ``"torch"``."""
    if backend is None:
        return "onnxruntime" if str(path).endswith(".onnx") else "torch"
    if backend not in BACKENDS:
        raise ValueError(f"Detector: field backend = {backend!r}: must be one of {BACKENDS}")
    if (backend == "onnxruntime") != str(path).endswith(".onnx"):
        raise ValueError(f"Detector: field backend = {backend!r}: {path} is "
                         + ("not an .onnx file (export it: python -m detector.runtime.export --onnx)"
                            if backend == "onnxruntime" else "an ONNX model (backend='onnxruntime')"))
    return backend


def parse_device(device: str | torch.device) -> torch.device:
    """``"cpu"``, ``"cuda"`` or ``"cuda:1"`` as a ``torch.device`` that exists here.

    Raises:
        ValueError: an unknown device string, a device type other than cpu/cuda, or CUDA that is not available.
    """
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"device {str(device)!r}: not a torch device; use cpu or cuda (e.g. cuda:0)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {str(device)!r}: CUDA is not available in this torch build / machine")
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"device must be 'cpu' or 'cuda', got {str(device)!r}")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ValueError(f"device {str(device)!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return dev


_parse_device = parse_device


class Detector:
    """Streaming DR-SPAAM / DROW3 / DROW person detector (see the module docstring).

    Args:
        ckpt_path: checkpoint with a ``"model_state"`` state dict (published or ours); loaded strictly.
            Or an ONNX model exported by :func:`detector.runtime.export.export_onnx` (``.onnx``): ONNX Runtime runs it.
        model: ``"DR-SPAAM"``, ``"DROW3"`` or ``"DROW"`` (case and ``-``/``_`` do not matter); default: the
            file's own (our checkpoints and ONNX models name it), else ``"DR-SPAAM"``.
        backend: ``"torch"`` or ``"onnxruntime"`` (default: ``"onnxruntime"`` for a ``.onnx`` file). ONNX
            Runtime runs the exported graph on the CPU in the file's precision (float32 or int8), with the same
            cutouts, template handling and post-processing; ``precision`` must stay ``"float32"``.
        num_scans: DROW only: scans fused per detection (default: the checkpoint's, else 5).
        window_size: DR-SPAAM attention window in cutouts (default: the checkpoint's ``model_config``,
            else 17 as in the released detector; the paper trained with 11). The window holds no
            weights, so any value loads any DR-SPAAM checkpoint.
        device: ``"cpu"`` or ``"cuda"``.
        stride: spatial stride: cut around (and detect at) every ``stride``-th beam only.
        beam_angles: ``(N,)`` beam angles in radians; or ``fov`` (radians) / ``fov_deg`` (degrees) with
            ``num_beams`` (default 450); see the module docstring.
        precision: ``"float32"`` or ``"bfloat16"`` (autocast for the network).
        postprocess: a :class:`~detector.nets.postprocess.PostprocessConfig` (default: distance NMS 0.5 m).
        panoramic_scan: DR-SPAAM: the scan closes a full circle (attention wraps around).
        associations: DR-SPAAM on torch only: after every detection (``__call__``, ``detect_streams``), link each
            detection to the previous scan's of its stream through the attention (:mod:`detector.track.tracklets`,
            the paper's tracklets): :attr:`last_links` ``(K,)`` int64 after ``__call__``, :attr:`last_stream_links`
            (one array per scored row, None for an observed one) after ``detect_streams``; -1: no link. A scan that
            was only observed gives the next one no links.
        execution: the network's execution path (torch only): ``"auto"`` (default) measures once per process
            which of the fast and the module path is faster here, and whether passes of several streams pay
            (:mod:`detector.runtime.execution`); ``"fast"``, ``"module"``, ``"fast:B"`` or ``"module:B"`` force
            it (``B`` streams per pass). The environment variable ``CROWDSIM_EXECUTION`` takes the same values
            and replaces ``"auto"``. :attr:`execution` says what runs. The detections do not depend on it beyond
            float32 rounding. With ``backend="onnxruntime"`` only ``"auto"`` (the exported graph runs).
    """

    def __init__(self, ckpt_path: str | Path, model: str | None = None, *, num_scans: int | None = None,
                 window_size: int | None = None, device: str | torch.device = "cpu", stride: int = 1,
                 beam_angles: np.ndarray | None = None, fov: float | None = None, fov_deg: float | None = None,
                 num_beams: int | None = None, precision: str = "float32",
                 postprocess: PostprocessConfig | None = None, panoramic_scan: bool = False,
                 backend: str | None = None, execution: str = "auto", associations: bool = False) -> None:
        self.backend = _parse_backend(backend, ckpt_path)
        onnx_net = None
        if self.backend == "onnxruntime":
            from detector.runtime.onnx import OnnxNetwork

            onnx_net = OnnxNetwork(ckpt_path)
        self.model_name = None if model is None else canonical_model_name(model)
        self._configure_run(device, precision, stride, postprocess, onnx=onnx_net is not None)
        asked = self._parse_execution(execution)
        self.beam_angles = self._resolve_angles(beam_angles, fov, fov_deg, num_beams)
        self.num_beams = int(self.beam_angles.shape[0])
        ckpt = self._read_model_file(ckpt_path, onnx_net)
        self._configure_scans(num_scans, window_size, ckpt.get("model_config") or {})
        if onnx_net is not None:
            self._use_onnx(onnx_net, ckpt_path, panoramic_scan)
        else:
            net = build_model(self.model_name, window_size=self.window_size, panoramic_scan=panoramic_scan)
            load_model_state(net, ckpt["model_state"], ckpt_path)
            self.net = net.to(self.device).eval()
            self.checkpoint_info = {k: v for k, v in ckpt.items()
                                    if k not in ("model_state", "optimizer_state", "rng_state")}
        self._execution = asked
        if asked is not None and self.backend == "torch":
            self._apply_execution()
        self._configure_associations(associations)

    # --- set-up helpers -------------------------------------------------------------------
    def _configure_associations(self, associations) -> None:
        """``associations``: DR-SPAAM's tracklet links (:mod:`detector.track.tracklets`) after every detection."""
        if not isinstance(associations, bool):
            raise ValueError(f"Detector: field associations = {associations!r} must be True or False")
        if associations and (self.model_name != "DR-SPAAM" or self.backend != "torch"):
            raise ValueError(f"Detector: field associations = True needs DR-SPAAM on the torch backend (its attention "
                             f"weights), got {self.model_name} on {self.backend}")
        self.associations = associations
        self.last_links: np.ndarray | None = None
        self.last_stream_links: list | None = None
        self._last_band: np.ndarray | None = None
        self._assoc_prev: tuple | None = None
        self._slot_assoc: dict[int, tuple | None] = {}

    def _links(self, band, dets: tuple, prev: tuple | None) -> np.ndarray:
        from detector.track.tracklets import associate

        return associate(band, dets[2], None if prev is None else prev[0], dets[0],
                         None if prev is None else prev[1])

    def _parse_execution(self, execution) -> ExecutionChoice | None:
        """The forced execution (``execution``, else ``CROWDSIM_EXECUTION``), or None: measure on first use
        (:attr:`execution`). ONNX Runtime: its own, fixed."""
        if self.backend == "onnxruntime":
            if parse_execution(execution, "Detector: field execution")[0] is not None:
                raise ValueError(f"Detector: field execution = {execution!r}: backend='onnxruntime' runs the exported "
                                 "graph; the torch execution paths do not apply (use 'auto')")
            return ExecutionChoice("onnxruntime", 1, "backend")
        path, streams, source = resolve_execution(execution)
        return None if path is None else forced_choice(path, streams, source, self.device.type)

    def _apply_execution(self) -> None:
        """Set the network's (and DR-SPAAM's gate's) ``use_fast_path`` to :attr:`execution`'s path."""
        fast = self._execution.fast_path
        self.net.use_fast_path = fast
        gate = getattr(self.net, "gate", None)
        if gate is not None:
            gate.use_fast_path = fast

    def _configure_run(self, device, precision: str, stride, postprocess, *, onnx: bool) -> None:
        """Device, precision, spatial stride and post-processing, checked (ONNX Runtime: float32 on the CPU)."""
        self.device = _parse_device(device)
        self.dtype = _parse_precision(precision)
        if onnx and (self.device.type != "cpu" or self.dtype != torch.float32):
            raise ValueError(f"Detector: backend='onnxruntime' runs the file's own precision on the CPU; got "
                             f"device={str(device)!r}, precision={precision!r} (int8: export with --int8)")
        if self.dtype == torch.bfloat16 and self.device.type == "cpu" and not cpu_has_bf16():
            warnings.warn("Detector: precision='bfloat16' on a CPU without bf16 units (no AVX512-BF16 / AMX): "
                          "bf16 is emulated and 4x to 10x or more slower than float32 here", RuntimeWarning,
                          stacklevel=3)
        if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
            raise ValueError(f"Detector: stride must be an integer >= 1, got {stride!r}")
        self.stride = int(stride)
        self.postprocess_config = PostprocessConfig() if postprocess is None else postprocess
        if not isinstance(self.postprocess_config, PostprocessConfig):
            raise ValueError(f"Detector: postprocess must be a PostprocessConfig, got {type(postprocess).__name__}")

    def _read_model_file(self, ckpt_path, onnx_net) -> dict:
        """The model file's contents (an ONNX model: its model name and configuration); settles
        :attr:`model_name` (the one asked for, else the file's own, else DR-SPAAM) and refuses a file of
        the other network."""
        if onnx_net is not None:
            ckpt = {"model": onnx_net.model_name, "model_config": {"num_scans": onnx_net.num_scans,
                                                                   "window_size": onnx_net.window_size}}
        else:
            ckpt = load_checkpoint(ckpt_path, map_location="cpu")
        saved = ckpt.get("model")
        saved_c = None if saved is None else file_model_name(saved, ckpt_path)
        if self.model_name is None:             # the file's own model, else DR-SPAAM (the published default)
            self.model_name = saved_c or "DR-SPAAM"
        # DROW3 and DROW share the network; only DR-SPAAM vs DrowNet is a real mismatch
        if saved_c is not None and (saved_c == "DR-SPAAM") != (self.model_name == "DR-SPAAM"):
            raise CheckpointError(f"checkpoint {ckpt_path} holds a {saved} model, not {self.model_name}")
        return ckpt

    def _configure_scans(self, num_scans, window_size, cfg: dict) -> None:
        """Scans per detection and the attention window (asked for, else the file's ``model_config``), the cutout
        configuration, and the empty scan buffers."""
        if self.model_name == "DROW":
            n = num_scans if num_scans is not None else cfg.get("num_scans", DEFAULT_NUM_SCANS["DROW"])
        else:
            if num_scans not in (None, 1):
                raise ValueError(f"Detector: num_scans={num_scans!r} is for model 'DROW' only; "
                                 f"{self.model_name} takes one new scan per call")
            n = 1
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"Detector: num_scans must be an integer >= 1, got {n!r}")
        self.num_scans = int(n)
        if window_size is None:
            window_size = cfg.get("window_size", 17)
        if isinstance(window_size, bool) or not isinstance(window_size, (int, np.integer)) or window_size < 1:
            raise ValueError(f"Detector: window_size must be an integer >= 1, got {window_size!r}")
        self.window_size = int(window_size)
        self.cutout_config = CutoutConfig(fixed=self.model_name != "DROW", stride=self.stride)
        self._buffer: deque[np.ndarray] = deque(maxlen=self.num_scans)
        # detect_streams: each slot's own state (DROW's last scans, DR-SPAAM's template), by slot
        self._slot_buffers: dict[int, deque[np.ndarray]] = {}
        self._slot_templates: dict[int, Any] = {}

    def _use_onnx(self, onnx_net, ckpt_path, panoramic_scan: bool) -> None:
        """Run ``onnx_net``: the graph holds T and the attention window, so they must be the ones asked for."""
        for what, asked, held in (("num_scans", self.num_scans, onnx_net.num_scans),
                                  ("window_size", self.window_size, onnx_net.window_size)):
            if asked != held and (what == "num_scans" or self.model_name == "DR-SPAAM"):
                raise ValueError(f"Detector: field {what} = {asked}: {ckpt_path} was exported with {held}")
        if panoramic_scan:
            raise ValueError("Detector: field panoramic_scan = True: the ONNX export is for open scans")
        self.net = onnx_net
        self.checkpoint_info = dict(onnx_net.metadata)
    @staticmethod
    def _resolve_angles(beam_angles, fov, fov_deg, num_beams) -> np.ndarray:
        given = [x is not None for x in (beam_angles, fov, fov_deg)]
        if sum(given) > 1:
            raise ValueError("Detector: give at most one of beam_angles, fov (radians) and fov_deg (degrees)")
        if beam_angles is not None:
            phi = np.asarray(beam_angles)
            if phi.ndim != 1 or phi.shape[0] < 2 or not np.issubdtype(phi.dtype, np.floating):
                raise ValueError(f"Detector: beam_angles must be a 1-D float array of >= 2 angles, "
                                 f"got shape {phi.shape} dtype {phi.dtype}")
            if num_beams is not None and num_beams != phi.shape[0]:
                raise ValueError(f"Detector: num_beams={num_beams} but beam_angles has {phi.shape[0]} entries")
            if not np.all(np.isfinite(phi)):
                i = int(np.flatnonzero(~np.isfinite(phi))[0])
                raise ValueError(f"Detector: beam_angles[{i}] = {phi[i]!r} is not finite")
            d = np.diff(phi.astype(np.float64))
            if not np.all(d > 0):
                i = int(np.flatnonzero(d <= 0)[0])
                raise ValueError(f"Detector: beam_angles must increase; beam_angles[{i + 1}] = {phi[i + 1]!r} "
                                 f"<= beam_angles[{i}] = {phi[i]!r}")
            return phi.copy()
        n = DROW_NUM_BEAMS if num_beams is None else num_beams
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise ValueError(f"Detector: num_beams must be an integer >= 2, got {num_beams!r}")
        if fov is None:
            fov = math.radians(DROW_FOV_DEG if fov_deg is None else float(fov_deg))
        fov = float(fov)
        if not (math.isfinite(fov) and 0 < fov <= 2 * math.pi):
            raise ValueError(f"Detector: field of view must lie in (0, 2 pi] rad, got {fov!r} rad")
        # the DROW format's beam-angle formula (the same as crowdsim's ScannerSpec.beam_angles())
        return laser_phi(int(n), fov / (int(n) - 1))

    # --- the stages (public so that benchmarks can time them) ------------------------------
    def check_scan(self, scan: Any) -> np.ndarray:
        """Validate one scan and return it as float32 ``(N,)`` with ranges clipped to 29.99 m."""
        try:
            a = np.asarray(scan)
        except (TypeError, ValueError) as e:   # ragged nested lists
            raise ScanError(f"Detector: scan is not an array of {self.num_beams} ranges ({e})") from None
        if a.ndim != 1 or a.shape[0] != self.num_beams:
            raise ScanError(f"Detector: scan must have shape ({self.num_beams},), got {a.shape}")
        if a.dtype == np.bool_ or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise ScanError(f"Detector: scan must hold numbers, got dtype {a.dtype}")
        bad = ~np.isfinite(a) | (a < 0)
        if bad.any():
            idx = np.flatnonzero(bad)
            i = int(idx[0])
            raise ScanError(f"Detector: scan beam {i} has range {a[i]!r} (ranges must be finite and >= 0)"
                             + (f"; {idx.size} bad beams in all" if idx.size > 1 else ""))
        return np.minimum(a, MAX_RANGE).astype(np.float32)

    def make_cutout(self, scan: np.ndarray) -> np.ndarray:
        """Cutouts ``(N', T, M)`` of a checked scan; for DROW this pushes the scan into the ring buffer."""
        return self._cutout_after(scan, self._buffer)

    def _cutout_after(self, scan: np.ndarray, buffer: deque[np.ndarray] | None) -> np.ndarray:
        """Cutouts ``(N', T, M)`` of ``scan`` pushed into ``buffer`` (a stream's last T scans; None when T = 1)."""
        if self.num_scans == 1:
            stack = scan[None]
        else:
            self._push(scan, buffer)
            stack = np.stack(buffer)
        return scans_to_cutout(stack, self.beam_angles, self.cutout_config)

    def _push(self, scan: np.ndarray, buffer: deque[np.ndarray] | None = None) -> None:
        """Append a checked scan to a stream's ring buffer (default: the one-stream buffer)."""
        buffer = self._buffer if buffer is None else buffer
        if not buffer:                        # a new sequence: its first scan fills every slot
            buffer.extend([scan] * self.num_scans)
        else:
            buffer.append(scan)

    def _autocast(self):
        if self.dtype == torch.float32:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=self.dtype)

    def run_network(self, cutout: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Network on ``(N', T, M)`` cutouts -> (person probability ``(N',)``, offsets ``(N', 2)``), float32.

        DR-SPAAM carries its template to the next call.
        """
        if self.backend == "onnxruntime":
            return self.net.run(cutout)
        cls, reg = self._run_torch(cutout[None])
        return cls[0], reg[0]

    def _run_torch(self, cutouts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The torch network on a batch ``(B, N', T, M)`` -> (probabilities ``(B, N')``, offsets ``(B, N', 2)``).

        DR-SPAAM reads and leaves its template in the gate's memory ``(B, N', C, L)``.
        """
        if self._execution is None:
            self._choose_execution()
        x = torch.from_numpy(cutouts).to(self.device)
        with torch.inference_mode(), self._autocast():
            if self.model_name == "DR-SPAAM":
                logits, reg, band = self.net(x, inference=True)
                if self.associations:          # (B, N', w) attention weights; None on a stream's first scan
                    self._last_band = None if band is None else band.float().cpu().numpy()
            else:
                logits, reg = self.net(x)
        cls = torch.sigmoid(logits[:, :, 0].float())
        return cls.cpu().numpy(), reg.float().cpu().numpy()

    def postprocess_predictions(self, scan: np.ndarray, pred_cls: np.ndarray, pred_reg: np.ndarray,
                                config: PostprocessConfig | None = None):
        """Group per-point predictions of a checked scan into ``(dets_xy, dets_cls, instance_mask)``."""
        s = self.stride
        return postprocess(scan[::s], self.beam_angles[::s], pred_cls, pred_reg,
                           self.postprocess_config if config is None else config)

    # --- the public streaming API ---------------------------------------------------------
    def predict(self, scan: Any) -> tuple[np.ndarray, np.ndarray]:
        """Advance the sequence by one scan and return the raw per-point ``(pred_cls (N',), pred_reg (N', 2))``."""
        return self.run_network(self.make_cutout(self.check_scan(scan)))

    @property
    def name(self) -> str:
        """The run's name from the checkpoint's metadata (``crowdsim-train`` writes it: ``"DR-AM"``,
        ``"DR-SPAAM (frozen gate)"``, ...), else the model's (``"DROW (T=5)"`` for DROW)."""
        saved = self.checkpoint_info.get("name", self.checkpoint_info.get("crowdsim.name"))   # (ONNX: its metadata)
        if isinstance(saved, str) and saved:
            return saved
        return f"DROW (T={self.num_scans})" if self.model_name == "DROW" else self.model_name

    @property
    def stateless(self) -> bool:
        """DROW3 (one scan, no template): its detections depend on the current scan alone
        (:data:`detector.runtime.protocol.STATELESS_ATTRIBUTE`)."""
        return self.model_name != "DR-SPAAM" and self.num_scans == 1

    def observe(self, scan: Any) -> None:
        """Advance the sequence by one scan without detecting.

        DROW / DROW3 only store the scan in the ring buffer (no network run: their state is the
        buffer); DR-SPAAM has to run the network to update its template. Afterwards the detector is
        in the same state as after ``det(scan)``.
        """
        s = self.check_scan(scan)
        if self.model_name == "DR-SPAAM":
            self.run_network(self.make_cutout(s))
            self._assoc_prev = None            # not post-processed: the next scan's detections get no links
        elif self.num_scans > 1:
            self._push(s)

    def __call__(self, scan: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Detect persons in the next scan of the sequence.

        Args:
            scan: ``(N,)`` ranges in metres, beam 0 rightmost.

        Returns:
            ``dets_xy (K, 2)`` detection centres (x forward, y left, metres), ``dets_cls (K,)`` scores,
            ``instance_mask (N',)`` the detection each point voted for (see :mod:`detector.nets.postprocess`).

        With ``associations=True`` (DR-SPAAM), :attr:`last_links` then holds each detection's link to the
        previous scan's detections (:func:`detector.track.tracklets.associate`; -1: none).
        """
        s = self.check_scan(scan)
        cls, reg = self.run_network(self.make_cutout(s))
        dets = self.postprocess_predictions(s, cls, reg)
        if self.associations:
            band = None if self._last_band is None else self._last_band[0]
            self.last_links = self._links(band, dets, self._assoc_prev)
            self._assoc_prev = (dets[2], dets[0])
        return dets

    # --- the execution path (detector.runtime.execution) ----------------------------------------
    @property
    def execution(self) -> ExecutionChoice:
        """How the network runs: the path (``"fast"``, ``"module"``; ``"onnxruntime"``), the streams per pass when
        batched, and why (measured, with the figures, or forced); ``str()`` of it is one line for printouts. With
        ``execution="auto"`` reading it measures, once per process and :class:`~detector.runtime.execution.ExecutionKey`
        (about a second on two cores), as the first network run would; the choice then stays with this Detector."""
        if self._execution is None:
            self._choose_execution()
        return self._execution

    def _choose_execution(self) -> None:
        """Measure (or take from the process's cache) the fastest execution for this network, and apply it."""
        spaam = self.model_name == "DR-SPAAM"
        key = ExecutionKey("DR-SPAAM" if spaam else "DROW", self.num_scans, self.window_size if spaam else None,
                           str(self.device), str(self.dtype).removeprefix("torch."), torch.get_num_threads())
        self._execution = choose_execution(key)
        self._apply_execution()

    # --- batched streams (detector.runtime.protocol.StreamBatcher; the per-slot state: detector.runtime.streams) ------
    @property
    def batched(self) -> bool:
        """Whether runners should feed this detector several streams per call (:meth:`detect_streams`): whether
        :attr:`execution` chose passes of several streams.

        On CUDA, True (passes of :data:`MAX_PASS_STREAMS` streams fill the GPU; not measured). On the CPU, measured
        (``execution="auto"``): passes of 2, 4, ... streams against one stream a call, a batch only when at least
        :data:`~detector.runtime.execution.BATCH_MARGIN` faster per scan; forced ``"fast"`` / ``"module"``: False,
        ``"fast:B"`` / ``"module:B"``: ``B > 1``. On the 2-core AMD EPYC with AVX-512 a 450-beam scan already makes
        matrix products large enough for both cores, and a batch only adds memory traffic (``benchmarks/perf_detector.py
        --batched-only``, module path: batched / per-call scans per second 0.59-0.73 at B = 4, 0.41-0.56 at B = 16),
        so runners keep the one-stream calls there;
        :meth:`detect_streams` itself works on every device and gives the same detections.

        False with ONNX Runtime: the exported graph takes one stream (DR-SPAAM's template is an input of shape
        ``(N', 256, 14)``), so there :meth:`detect_streams` runs its rows one by one (the same detections, no
        faster), and runners use the one-stream calls instead (:func:`detector.eval.streaming.detect_recordings`).
        """
        if self.backend != "torch":
            return False
        if self._execution is None and self.device.type == "cuda":
            return True                       # measured on CUDA, the path only: batching is kept there
        return self.execution.batched

    def _pass_streams(self) -> int:
        """Streams per network pass of :meth:`detect_streams`: the measured (or forced) batch when batched, else
        :data:`MAX_PASS_STREAMS` (a caller that batches anyway)."""
        choice = self.execution
        return min(choice.streams_per_pass, MAX_PASS_STREAMS) if choice.batched else MAX_PASS_STREAMS

    def detect_streams(self, ranges: Any, slots: Any, new: Any, scored: Any) -> list:
        """Advance several independent streams by one scan each (:class:`detector.runtime.protocol.StreamBatcher`).

        Args:
            ranges: ``(B, N)`` ranges in metres; row ``b`` is the next scan of the stream in slot ``slots[b]``.
            slots: ``(B,)`` distinct integers ``>= 0``. Each slot holds one stream's state (DROW's last T scans,
                DR-SPAAM's template), apart from the one-stream state of :meth:`__call__` and :meth:`observe`;
                slots missing from a call keep theirs.
            new: ``(B,)`` bool: the row starts a new stream in its slot (:meth:`reset` for that slot alone). A
                slot that has held no stream since :meth:`reset` starts one either way.
            scored: ``(B,)`` bool: detect, or only observe (the slot's state advances as :meth:`observe`
                advances it: DR-SPAAM runs the network, DROW stores the scan, DROW3 does nothing).

        Returns:
            ``B`` entries: ``(dets_xy (K, 2), dets_cls (K,), instance_mask (N',))`` as :meth:`__call__` returns
            them for a scored row, ``None`` for an observed one.

        Detections are those of running each stream alone (tests/detector/runtime/test_batched.py). With torch on the CPU the
        offsets and DR-SPAAM's templates are bit-identical to the one-stream path, the person probabilities equal
        to float32 rounding: MKL's matrix-vector product, the 1-output classification head, sums a product's
        last rows in another order, and in a batch a stream's last cutouts are no longer the product's last
        rows. A few of them (within the last 10 of 450) may differ by an ulp (measured: at most 6e-8); the
        template, hence every later scan, does not. ONNX Runtime runs one row at a time: bit-identical.

        Raises:
            ValueError: ``ranges`` not ``(B, N)``, a flag or slot array not ``(B,)``, a negative or repeated slot.
            TypeError: ``slots`` not integers, ``new`` or ``scored`` not bool.
            ScanError: a bad range; the message names the row, its slot and the beam.
        """
        batch = check_stream_batch(ranges, slots, new, scored, self.num_beams)
        scans = [self._check_row(batch, b) for b in range(len(batch))]
        for s in batch.slots[batch.new].tolist():
            self._forget_slot(s)
        slot_ids = batch.slots.tolist()
        bands: list = [None] * len(scans)
        if self.model_name == "DR-SPAAM":
            preds = self._spaam_streams(scans, slot_ids, bands)
        else:
            preds = self._drow_streams(scans, slot_ids, batch.scored.tolist())
        out = [self.postprocess_predictions(s, *p) if sc else None for s, p, sc in zip(scans, preds, batch.scored)]
        if self.associations:                  # each scored row's links to its stream's previous detections
            self.last_stream_links = []
            for slot, dets, band in zip(slot_ids, out, bands):
                prev = self._slot_assoc.get(slot)
                self.last_stream_links.append(None if dets is None else self._links(band, dets, prev))
                self._slot_assoc[slot] = None if dets is None else (dets[2], dets[0])
        return out

    def _check_row(self, batch, b: int) -> np.ndarray:
        """Row ``b``'s scan as :meth:`check_scan` returns it; a bad one names the row and its slot."""
        try:
            return self.check_scan(batch.ranges[b])
        except ScanError as e:
            why = str(e).removeprefix("Detector: ")
            raise ScanError(f"Detector.detect_streams: row {b} (slot {int(batch.slots[b])}): {why}") from None

    def _forget_slot(self, slot: int) -> None:
        self._slot_buffers.pop(slot, None)
        self._slot_templates.pop(slot, None)
        self._slot_assoc.pop(slot, None)

    def _drow_streams(self, scans: list[np.ndarray], slots: list[int], scored: list[bool]) -> list:
        """DROW3 / DROW: each row's scan joins its slot's buffer (T > 1); only the scored rows run the network,
        in one pass, as :meth:`observe` runs none. ``(pred_cls (N',), pred_reg (N', 2))`` per scored row, else None."""
        cuts = []
        for scan, slot, sc in zip(scans, slots, scored):
            buffer = None
            if self.num_scans > 1:
                buffer = self._slot_buffers.setdefault(slot, deque(maxlen=self.num_scans))
            if sc:
                cuts.append(self._cutout_after(scan, buffer))
            elif buffer is not None:
                self._push(scan, buffer)
        preds = iter(self._run_rows(cuts))
        return [next(preds) if sc else None for sc in scored]

    def _run_rows(self, cuts: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Stateless networks on several streams' cutouts ``(N', T, M)``: torch passes of up to
        :meth:`_pass_streams` streams, or ONNX Runtime row by row."""
        if not cuts:
            return []
        if self.backend == "onnxruntime":
            return [self.net.run(c) for c in cuts]
        out, step = [], self._pass_streams()
        for i in range(0, len(cuts), step):
            cls, reg = self._run_torch(np.stack(cuts[i:i + step]))
            out.extend(zip(cls, reg))
        return out

    def _spaam_streams(self, scans: list[np.ndarray], slots: list[int], bands: list | None = None) -> list:
        """DR-SPAAM: every row runs the network, scored or not, since its template must advance.

        The gate takes one memory for a whole pass (or none: then each row's features become its template), so rows
        whose slot holds a template and rows that start one run in separate passes (a call usually has one kind
        only), each of up to :meth:`_pass_streams` streams.
        """
        cuts = [self._cutout_after(s, None) for s in scans]
        out: list = [None] * len(scans)
        warm = [b for b, s in enumerate(slots) if s in self._slot_templates]
        cold = [b for b, s in enumerate(slots) if s not in self._slot_templates]
        step = self._pass_streams()
        passes = [rows[i:i + step] for rows in (cold, warm) for i in range(0, len(rows), step)]
        for rows in passes:
            preds, templates = self._spaam_pass([cuts[b] for b in rows],
                                                [self._slot_templates.get(slots[b]) for b in rows])
            for i, (b, pred, template) in enumerate(zip(rows, preds, templates)):
                out[b] = pred
                self._slot_templates[slots[b]] = template
                if bands is not None and self.associations and self._last_band is not None:
                    bands[b] = self._last_band[i]
        return out

    def _spaam_pass(self, cuts: list[np.ndarray], templates: list) -> tuple[list, list]:
        """DR-SPAAM on cutouts ``(N', 1, M)`` of several streams, continuing ``templates`` (all None, or all set).

        Returns the per-row ``(pred_cls, pred_reg)`` and the rows' new templates. The network keeps its one-stream
        template in the gate (torch) or the session (ONNX Runtime); it is set aside for the pass and put back.
        """
        if self.backend == "onnxruntime":
            return self._spaam_rows_onnx(cuts, templates)
        gate = self.net.gate
        own = gate._memory          # (models.py has no setter; the gate reads and writes _memory itself)
        try:
            with torch.inference_mode():
                gate._memory = None if templates[0] is None else stack_templates(templates)
            cls, reg = self._run_torch(np.stack(cuts))
            with torch.inference_mode():
                new = split_templates(gate._memory)
        finally:
            gate._memory = own
        return list(zip(cls, reg)), new

    def _spaam_rows_onnx(self, cuts: list[np.ndarray], templates: list) -> tuple[list, list]:
        """DR-SPAAM under ONNX Runtime: the graph takes one template ``(N', 256, 14)``, so one row at a time."""
        own = self.net.template
        preds, new = [], []
        try:
            for cut, template in zip(cuts, templates):
                self.net.template = template
                preds.append(self.net.run(cut))
                new.append(self.net.template)
        finally:
            self.net.template = own
        return preds, new

    def reset(self) -> None:
        """Forget the sequence: DR-SPAAM's template and DROW's scan buffer, and every slot of :meth:`detect_streams`."""
        self._buffer.clear()
        self._slot_buffers.clear()
        self._slot_templates.clear()
        self._slot_assoc.clear()
        self._assoc_prev = None
        self._last_band = None
        if hasattr(self.net, "reset"):
            self.net.reset()

    def __repr__(self) -> str:
        return (f"Detector(model={self.model_name!r}, num_scans={self.num_scans}, num_beams={self.num_beams}, "
                f"stride={self.stride}, device={str(self.device)!r}, precision={str(self.dtype)[6:]!r})")
