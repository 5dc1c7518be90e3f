"""The bench's rows: which detectors run, and their detections on a data set at a stride.

* :class:`Method`: a row's name and the :mod:`detector.runtime.protocol` detector it runs: the shipped ones
  (:func:`default_methods`), a checkpoint (``--ckpt``: :func:`method_from_checkpoint`,
  :func:`checkpoint_row_name`) or any factory or installed plug-in (``--detector``: :func:`methods_from_options`);
* :class:`Detections` and :func:`run_method`: a detector streamed over the recordings at a stride
  (:func:`detector.eval.streaming.detect_recordings`), its detections on the scored scans and its speed.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from benchmarks.bench.suite import BenchSequence
from detector.cli import UsageError
from detector.pretrained import PRETRAINED, pretrained_path
from detector.runtime.modelfile import checkpoint_model
from detector.runtime.protocol import (BUILTIN, ENTRY_POINT_GROUP, CheckedDetector, DetectorError, DetectorSpec,
                                       installed_detectors, parse_detector_arg, parse_detector_option, resolve)


@dataclass(frozen=True)
class Method:
    """A row of the table: a name and the detector it runs (any :mod:`detector.runtime.protocol` detector).

    ``model`` is the network family (``"DR-SPAAM"``, ``"DROW3"``, ``"DROW"``) of the shipped models and
    ``--ckpt`` rows, which also get the run's ``--precision`` and ``--device``; ``None`` for other detectors.
    """

    name: str
    spec: DetectorSpec
    model: str | None = None

    @property
    def source(self) -> str:
        """Where the detector comes from, for results.json."""
        t = self.spec.target
        try:
            path = resolve(t)
        except DetectorError:
            return t
        return t if path == t else f"{t} ({path})"

    def build(self, precision: str, device: str, beam_angles: np.ndarray, scan_period: float,
              execution: str | None = None, associations: bool = False) -> CheckedDetector:
        """The row's detector; a network row runs in ``precision`` on ``device`` and, when given, on the torch
        ``execution`` path (``"module:1"``, ...: :mod:`detector.runtime.execution`; default: measured here).
        ``associations``: a DR-SPAAM row (torch) also gives its tracklet links (``crowdsim-bench --track``)."""
        onnx = self.spec.target.endswith(".onnx")          # ONNX Runtime: the file's own precision, on the CPU
        extra = {"precision": precision, "device": device} if self.model is not None and not onnx else {}
        if extra and execution is not None:
            extra["execution"] = execution
        if extra and associations and self.model == "DR-SPAAM":
            extra["associations"] = True
        return self.spec.build(beam_angles, scan_period, **extra)


SHIPPED_NAMES = {"DR-SPAAM": "DR-SPAAM", "DROW3": "DROW3", "DROW": "DROW (T=5)", "legs": "legs"}

#: ``--backend`` / ``--precision`` of the network rows, and how a row's name is marked for each
BACKENDS = ("torch", "onnxruntime")
PRECISIONS = ("float32", "bfloat16", "int8")
#: int8 rows are calibrated on this many scans of their own small generated data set (never the bench suite)
CALIBRATION_SCANS = 100


def row_mark(backend: str, precision: str) -> str:
    """``""``, ``" [bf16]"``, ``" [onnx]"`` or ``" [int8]"``: how a network row's name says how it ran."""
    if precision == "int8":
        return " [int8]"
    if backend == "onnxruntime":
        return " [onnx]"
    return "" if precision == "float32" else " [bf16]"


def model_file(method: Method) -> Path:
    """The checkpoint (or ONNX model) a network row loads: the shipped weights, or ``--ckpt``'s file."""
    t = method.spec.target
    return Path(t[len("ckpt:"):]) if t.startswith("ckpt:") else pretrained_path(t)


def onnx_method(method: Method, precision: str, cache_dir: Path, calibration: Callable[[], list]) -> Method:
    """The network row ``method`` run by ONNX Runtime (``--backend onnxruntime``, ``--precision int8``): its
    checkpoint exported once (:func:`detector.runtime.export.export_onnx`, int8 through
    :func:`detector.runtime.export.quantize_int8` calibrated on ``calibration()``'s scan streams) into
    ``cache_dir/onnx/``, named after the checkpoint's SHA-256, the precision and the versions that make the file,
    and written atomically: a cached model is never a partial or stale one. An ``.onnx`` ``--ckpt`` runs as it is.
    """
    import crowdsim
    import onnxruntime

    from detector.data.manifest import sha256_file
    from detector.runtime.export import export_onnx, quantize_int8

    src = model_file(method)
    if src.suffix == ".onnx":
        return Method(method.name, DetectorSpec(method.name, f"ckpt:{src}", method.spec.kwargs), method.model)
    key = f"{sha256_file(src)[:16]}-{precision}-crowdsim{crowdsim.__version__}-ort{onnxruntime.__version__}"
    dst = cache_dir / "onnx" / f"{src.stem}-{key}.onnx"
    if not dst.is_file():
        import logging
        import tempfile
        import warnings

        dst.parent.mkdir(parents=True, exist_ok=True)
        quiet = logging.getLogger("torch.onnx")          # the exporter's notes on optional torchvision ops
        level = quiet.level
        try:
            quiet.setLevel(logging.ERROR)
            with warnings.catch_warnings(), tempfile.TemporaryDirectory(dir=dst.parent) as tmp:
                warnings.simplefilter("ignore", FutureWarning)
                if precision == "int8":
                    quantize_int8(export_onnx(src, Path(tmp) / "float32.onnx"), dst, calibration())
                else:
                    export_onnx(src, dst)
        finally:
            quiet.setLevel(level)
    return Method(method.name, DetectorSpec(method.name, f"ckpt:{dst}", method.spec.kwargs), method.model)


def default_methods(names: Sequence[str] | None = None) -> list[Method]:
    """The shipped detectors (all, or those named by key or table name): the three networks and the
    training-free leg detector; a missing network is an error."""
    keys = list(SHIPPED_NAMES)
    if names is not None:
        lookup = {**{k: k for k in keys}, **{v: k for k, v in SHIPPED_NAMES.items()}}
        unknown = [n for n in names if n not in lookup]
        if unknown:
            raise UsageError(f"--methods = {','.join(names)!r}: unknown {unknown}; shipped detectors: {','.join(keys)}")
        keys = [lookup[n] for n in names]
    out = []
    for key in keys:
        model = None
        if key in PRETRAINED:
            pretrained_path(key)                  # a missing file fails here, not mid-run
            model = PRETRAINED[key][1]
        out.append(Method(SHIPPED_NAMES[key], DetectorSpec(SHIPPED_NAMES[key], key), model))
    return out


def method_from_checkpoint(name: str, path: Path) -> Method:
    """A user's checkpoint: the model comes from its metadata, or from its keys (DR-SPAAM has a gate)."""
    model, _ = checkpoint_model(str(path))
    return Method(name, DetectorSpec(name, f"ckpt:{path}"), model)


def checkpoint_row_name(path: str) -> str:
    """A ``--ckpt PATH`` row's name: the checkpoint's ``name`` (``crowdsim-train`` writes it: ``"DR-AM"``,
    ``"DR-SPAAM (frozen gate)"``), else the file's stem."""
    from detector.runtime.checkpoint import CheckpointError, load_checkpoint     # (imports torch)

    if str(path).endswith(".onnx"):
        return Path(path).stem
    try:
        saved = load_checkpoint(path).get("name")
    except (CheckpointError, OSError) as e:
        raise UsageError(f"--ckpt = {path!r}: not NAME=PATH or a readable checkpoint PATH ({e})") from None
    return saved if isinstance(saved, str) and saved else Path(path).stem


def methods_from_options(detectors: Sequence[str], detector_args: Sequence[str]) -> list[Method]:
    """``--detector NAME=TARGET`` rows with their ``--detector-arg NAME:key=value`` keyword arguments."""
    named = [parse_detector_option(d) for d in detectors]
    kwargs: dict[str, dict[str, Any]] = {n: {} for n, _ in named}
    for text in detector_args:
        n, key, value = parse_detector_arg(text)
        if n not in kwargs:
            raise ValueError(f"--detector-arg {text!r}: no --detector named {n!r} (named: {', '.join(kwargs) or 'none'})")
        kwargs[n][key] = value
    if len(kwargs) != len(named):
        dup = sorted({n for n, _ in named if [m for m, _ in named].count(n) > 1})
        raise ValueError(f"--detector: the row name {dup[0]!r} is given twice")
    builtin_model = {k: PRETRAINED[k][1] for k in PRETRAINED}
    for n, t in named:
        try:
            resolve(t)              # an unknown name is bad input (exit 2); a broken plug-in fails its row
        except DetectorError as e:
            raise UsageError(f"--detector = {n + '=' + t!r}: {e}") from None
    return [Method(n, DetectorSpec(n, t, kwargs[n]), builtin_model.get(t)) for n, t in named]


def list_detectors() -> str:
    """The ``--list-detectors`` text: the built-in detectors, then the installed ``crowdsim.detectors`` plug-ins."""
    lines = ["built in:"] + [f"  {n:<20} {t}" for n, t in BUILTIN.items()]
    installed = installed_detectors()
    lines.append(f"installed plug-ins (entry points '{ENTRY_POINT_GROUP}'):")
    lines += [f"  {n:<20} {t}" for n, t in installed.items()] or ["  (none)"]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# running the detectors
# ----------------------------------------------------------------------------------------------
@dataclass(eq=False)
class Detections:
    """Detections of one method at one stride, for the scored scans of every sequence in order, and its speed.

    Filled scan by scan (:meth:`add`) by whoever runs the detector (:func:`run_method`); the bench's result
    records (:class:`benchmarks.bench.scoring.Result`) hold it once it is complete and never add to it.
    """

    xy: list = field(default_factory=list)       # per scored scan (K, 2)
    cls: list = field(default_factory=list)      # per scored scan (K,)
    calls: int = 0                               # scored detector calls
    seconds: float = 0.0                         # time in those calls (the whole call: cutout, network, grouping)
    links: list | None = None                    # per scored scan (K,) tracklet links, for detectors that give them

    def add(self, xy, cls, links=None):
        self.xy.append(np.asarray(xy, np.float64).reshape(-1, 2))
        self.cls.append(np.asarray(cls, np.float64).reshape(-1))
        if links is not None:
            if self.links is None:
                self.links = []
            self.links.append(np.asarray(links, np.int64).reshape(-1))

    @property
    def fps(self) -> float:
        """Scored scans a second of detector time (NaN when nothing was timed)."""
        return self.calls / self.seconds if self.seconds > 0 else float("nan")


def drow_context(method: Method, det: CheckedDetector) -> int:
    """The scans each annotated scan of the real DROW split is scored after (with it): DROW's own T, else
    :data:`detector.eval.cli.DEFAULT_CONTEXT`'s (the paper's 10 for DR-SPAAM, enough for any temporal detector)."""
    from detector.eval.cli import DEFAULT_CONTEXT

    return DEFAULT_CONTEXT.get(method.model, getattr(det.det, "num_scans", 10))


def scans_fed(seqs: Sequence[BenchSequence], stride: int, context: int, stateless: bool = False) -> int:
    """How many scans :func:`run_method` feeds a detector (a progress bar's total): a stateless one's scored scans;
    else every scan of each recording with ``context = 0``, each annotated scan with the scans before it at
    ``stride`` otherwise."""
    from detector.eval.streaming import context_rows

    if stateless:
        return sum(len(s.annotated_rows) for s in seqs)
    return sum(s.scans.shape[0] if context == 0 else
               sum(len(context_rows(int(r), stride, context)) for r in s.annotated_rows) for s in seqs)


def run_method(det, seqs: Sequence[BenchSequence], stride: int, context: int,
               tick: Callable[[int], None]) -> Detections:
    """Detections of ``det`` (a :mod:`detector.runtime.protocol` detector) on the annotated scans of every sequence
    at temporal ``stride``, through :func:`detector.eval.streaming.detect_recordings` (batched streams when the
    detector has them).

    ``context = 0``: the ``stride`` interleaved every-s-th streams of each sequence (simulated suite);
    ``context = K``: each annotated scan after the ``K - 1`` scans before it at ``stride`` (real DROW).
    Only the scored calls are timed: FPS is the cost of one scored scan in a stream.
    """
    from detector.eval.streaming import StreamTiming, detect_recordings

    timing = StreamTiming()
    per_seq = detect_recordings(det, seqs, stride=stride, context=context, timing=timing, tick=tick)
    out = Detections(calls=timing.calls, seconds=timing.seconds)
    for dets in per_seq:
        for d in dets:
            out.add(*d)
    return out


def execution_of(det) -> str | None:
    """A built network row's torch execution path as :class:`detector.Detector`'s ``execution`` argument takes it
    (``"module:1"``), so that another process (a ``--ray`` task) runs the very same path; None for other rows."""
    choice = getattr(getattr(det, "det", det), "execution", None)
    path, streams = getattr(choice, "path", None), getattr(choice, "streams_per_pass", None)
    return f"{path}:{streams}" if path in ("fast", "module") and streams else None
