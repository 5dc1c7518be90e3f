"""The person-detector protocol: what ``crowdsim-bench``, ``crowdsim-eval`` and ``crowdsim.testing`` run.

Any object with these methods is a detector here (numpy in, numpy out; no base class to inherit)::

    class MyDetector:
        def reset(self) -> None: ...                  # a new, unrelated sequence starts
        def __call__(self, ranges):                   # ranges (N,) float metres, beam 0 rightmost
            return xy, scores                         # xy (K, 2) laser frame (x forward, y left), scores (K,)

    def make_detector(*, beam_angles, scan_period, **kwargs) -> MyDetector: ...   # the factory

* ``__call__`` returns a tuple whose first two items are ``xy (K, 2)`` and ``scores (K,)`` (higher is more
  confident), finite, in the laser frame of crowdsim's conventions (SPEC section 2: x forward, y left,
  metres, at the scan's reference time). A longer tuple is accepted, so :class:`detector.Detector`'s
  ``(dets_xy, dets_cls, instance_mask)`` fits; the extra items are ignored.
* ``reset()``: the next scan starts a new sequence that has nothing to do with the previous one.
* optional ``observe(ranges)``: a scan that is seen but not scored (context before a scored scan, or
  the unscored scans of a stream). Afterwards the detector must be in the state ``__call__`` would have
  left it in. Without it, the runner calls ``__call__`` and drops the result. :class:`detector.Detector`
  has it, so DROW3 and DROW run no network on unscored scans. FPS counts scored scans only.
* optional ``detect_streams(ranges (B, N), slots (B,), new (B,), scored (B,))``: several independent
  streams in one call (the models-and-verdicts issue's batched call; see :class:`StreamBatcher`). Runners
  use it when a detector has it, and must get the same detections as from the one-stream calls. A detector
  whose ``detect_streams`` is no faster than the one-stream calls may say so with ``batched = False``
  (:class:`detector.Detector` under ONNX Runtime); runners then use the one-stream calls.

The factory gets the scanner's ``beam_angles`` ((N,) float64 radians, increasing, beam 0 rightmost:
:meth:`crowdsim.sensor.scanner.ScannerSpec.beam_angles`) and ``scan_period`` (seconds between delivered scans
at stride 1: 0.08 for DROW's S300), plus the user's keyword arguments (``--detector-arg``).

Naming a detector (:func:`resolve`), the same everywhere (bench, eval, the pytest plugin):

* ``"package.module:factory"``: imported and called;
* a name: a built-in (:data:`BUILTIN`: the shipped networks ``DR-SPAAM``, ``DROW3``, ``DROW`` and the
  training-free ``legs``), else an installed package's entry point in the group :data:`ENTRY_POINT_GROUP`
  (``crowdsim.detectors``), e.g. in its ``pyproject.toml``::

      [project.entry-points."crowdsim.detectors"]
      my-detector = "my_package.detector:make_detector"

* a checkpoint file (``--ckpt``): :func:`checkpoint_factory` (DR-SPAAM, DROW3 or DROW, model from its
  metadata or its keys).

:class:`CheckedDetector` wraps any of them for a runner: it checks every output (shape, finiteness) and
turns whatever goes wrong into a :class:`DetectorError` that names the detector and the scan.

What a plug-in raises is its failure, whatever it is: any exception out of its import, factory, ``reset``,
``__call__``, ``observe`` or ``detect_streams`` (or out of the arrays it returns), ``BaseException`` included
(``SystemExit(0)``, ``GeneratorExit``, a ``KeyboardInterrupt`` of its own making), becomes a
:class:`DetectorError`: a failed row, never a silent exit. The one exception is the user's Ctrl-C, which
still interrupts the run as anywhere else: a ``KeyboardInterrupt`` passes through when a SIGINT reached the
process during the plug-in's call. To tell the two apart, the first wrapper replaces Python's default SIGINT
handler (in the main thread, and only where it is still the default) by one that counts the signals and then
does what the default does (raise ``KeyboardInterrupt``). Where another SIGINT handler is installed, the two
cannot be told apart and every ``KeyboardInterrupt`` passes through as the user's.

This module is numpy-only; a checkpoint factory imports torch when it is called.
"""
from __future__ import annotations

import importlib
import json
import re
import signal
import threading
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Protocol, Sequence, runtime_checkable

import numpy as np

from detector.runtime.modelfile import checkpoint_model

__all__ = ["PersonDetector", "ObservingDetector", "StreamBatcher", "DetectorFactory", "DetectorError",
           "DetectorSpec", "CheckedDetector", "ENTRY_POINT_GROUP", "BUILTIN", "resolve", "load_factory",
           "build", "installed_detectors", "parse_detector_option", "parse_detector_arg", "parse_value",
           "checkpoint_factory", "check_output", "is_stateless", "STATELESS_ATTRIBUTE"]

ENTRY_POINT_GROUP = "crowdsim.detectors"

#: the detectors that come with crowdsim, by name: factory paths (resolved like a plug-in's)
BUILTIN: dict[str, str] = {
    "DR-SPAAM": "detector.pretrained:dr_spaam",
    "DROW3": "detector.pretrained:drow3",
    "DROW": "detector.pretrained:drow5",
    "legs": "detector.runtime.legs:make_detector",
}


# ----------------------------------------------------------------------------------------------
# the protocol
# ----------------------------------------------------------------------------------------------
@runtime_checkable
class PersonDetector(Protocol):
    """A streaming person detector: ``reset()`` and ``__call__(ranges (N,)) -> (xy (K, 2), scores (K,), ...)``."""

    def reset(self) -> None:
        """Forget the sequence: the next scan starts a new, unrelated one."""

    def __call__(self, ranges: np.ndarray) -> tuple:
        """Detect persons in the next scan of the sequence; ``(xy (K, 2), scores (K,))`` first."""


#: A detector may say that its detections depend on the current scan alone with a ``stateless = True``
#: attribute (optional; absent means False). Runners may then skip the scans they do not score, and the
#: bench scores it once for all strides (the scored scans are the same at every stride).
STATELESS_ATTRIBUTE = "stateless"


def is_stateless(det: Any) -> bool:
    """Whether ``det`` declares ``stateless = True`` (see :data:`STATELESS_ATTRIBUTE`)."""
    return getattr(det, STATELESS_ATTRIBUTE, False) is True


@runtime_checkable
class ObservingDetector(PersonDetector, Protocol):
    """A detector that can advance its sequence by a scan without detecting (cheaper than a call)."""

    def observe(self, ranges: np.ndarray) -> None:
        """Advance the sequence by one unscored scan; the state afterwards is that of ``__call__``."""


@runtime_checkable
class StreamBatcher(Protocol):
    """The batched-streams call: one scan from each of several independent streams per call.

    ``detect_streams(ranges, slots, new, scored) -> list`` with

    * ``ranges (B, N)``: row ``b`` is the next scan of the stream held in slot ``slots[b]``;
    * ``slots (B,)`` int64, distinct, ``>= 0``: each slot holds one stream's own state (DR-SPAAM's
      template, DROW's last scans). Slots missing from a call keep their state;
    * ``new (B,)`` bool: slot ``slots[b]`` starts a new, unrelated stream with this scan (what ``reset()``
      does for a single stream), so the runner can reuse a slot once its stream has ended;
    * ``scored (B,)`` bool: ``False`` rows are observed only (``observe``), ``True`` rows detected.

    Returns ``B`` entries: ``(xy (K, 2), scores (K,), ...)`` for scored rows, ``None`` for the others. The
    detections must equal those of running each stream alone (``reset``, ``observe``, ``__call__``).
    ``reset()`` empties every slot.
    """

    def detect_streams(self, ranges: np.ndarray, slots: np.ndarray, new: np.ndarray,
                       scored: np.ndarray) -> list:
        """Advance several streams by one scan each; see the class docstring."""


#: ``factory(*, beam_angles (N,) float64 rad, scan_period s, **kwargs) -> PersonDetector``
DetectorFactory = Callable[..., PersonDetector]


class DetectorError(ValueError):
    """A detector could not be loaded or built, or misbehaved on a scan; the message names it."""


# ----------------------------------------------------------------------------------------------
# a plug-in's own BaseException versus the user's Ctrl-C (see the module docstring)
# ----------------------------------------------------------------------------------------------
_sigints = 0            # SIGINTs delivered while _count_sigint was the handler


def _count_sigint(signum: int, frame: Any) -> None:
    """Python's default SIGINT handler (raise ``KeyboardInterrupt``), counting the signal first."""
    global _sigints
    _sigints += 1
    signal.default_int_handler(signum, frame)


def _watch_sigint() -> int:
    """Install :func:`_count_sigint` where Python's default handler is (main thread only); the count so far."""
    if threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _count_sigint)
    return _sigints


def _raised(e: BaseException) -> str:
    """``"RuntimeError: why"``, ``"SystemExit(0)"``, ``"GeneratorExit"``: what a plug-in raised, in one line."""
    if isinstance(e, SystemExit):
        return f"SystemExit({e.code!r}) (a plug-in must not exit the runner)"
    return f"{type(e).__name__}: {e}" if str(e) else type(e).__name__


def _users_interrupt(e: BaseException, sigints_before: int) -> bool:
    """Whether ``e``, raised out of a plug-in since the count was ``sigints_before``, is the user's Ctrl-C: a
    ``KeyboardInterrupt`` with a SIGINT delivered meanwhile (or with a SIGINT handler not ours: cannot tell)."""
    if not isinstance(e, KeyboardInterrupt):
        return False
    return signal.getsignal(signal.SIGINT) is not _count_sigint or _sigints != sigints_before


# ----------------------------------------------------------------------------------------------
# naming and loading
# ----------------------------------------------------------------------------------------------
_IMPORT_PATH = re.compile(r"^[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*$")


@dataclass(frozen=True)
class DetectorSpec:
    """A named detector: a row's ``name``, the ``target`` it comes from and the keyword arguments of its factory.

    ``target`` is ``"package.module:factory"``, a built-in or entry-point name, or ``"ckpt:PATH"``.
    """

    name: str
    target: str
    kwargs: Mapping[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        for f in ("name", "target"):
            v = getattr(self, f)
            if not isinstance(v, str):
                raise TypeError(f"DetectorSpec: field {f} = {v!r}: must be a str")
            if not v.strip():
                raise ValueError(f"DetectorSpec: field {f} = {v!r}: must not be empty")
        if not isinstance(self.kwargs, Mapping):
            raise TypeError(f"DetectorSpec: field kwargs = {self.kwargs!r}: must be a mapping")

    def factory(self) -> DetectorFactory:
        """The factory this spec names (imports it); :class:`DetectorError` naming the spec if it cannot."""
        return load_factory(self.target, self.name)

    def build(self, beam_angles: np.ndarray, scan_period: float, **extra: Any) -> "CheckedDetector":
        """Build the detector for a scanner and wrap it in a :class:`CheckedDetector`."""
        return build(self, beam_angles, scan_period, **extra)


def installed_detectors() -> dict[str, str]:
    """Entry points of the group ``crowdsim.detectors`` of every installed package: name -> ``module:attr``."""
    from importlib.metadata import entry_points

    return {ep.name: ep.value for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name)}


def resolve(target: str) -> str:
    """The import path (``module:attr``) or ``ckpt:PATH`` a target names: built-in, entry point or as given."""
    if target.startswith("ckpt:"):
        return target
    if target in BUILTIN:
        return BUILTIN[target]
    if _IMPORT_PATH.match(target):
        return target
    installed = installed_detectors()
    if target in installed:
        return installed[target]
    known = sorted(BUILTIN) + sorted(installed)
    raise DetectorError(f"detector {target!r}: not package.module:factory, a built-in or an installed "
                        f"'{ENTRY_POINT_GROUP}' entry point; known names: {', '.join(known)}")


def load_factory(target: str, name: str | None = None) -> DetectorFactory:
    """Import the factory a target names (see :func:`resolve`); any import failure is a :class:`DetectorError`."""
    who = f"detector {name!r}" if name is not None and name != target else f"detector {target!r}"
    path = resolve(target)
    if path.startswith("ckpt:"):
        return checkpoint_factory(path[len("ckpt:"):])
    module_name, _, attr = path.partition(":")
    before = _watch_sigint()
    try:
        obj: Any = importlib.import_module(module_name)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except BaseException as e:  # noqa: BLE001 - a plug-in may fail to import in any way (sys.exit too); name it
        if _users_interrupt(e, before):
            raise
        raise DetectorError(f"{who}: cannot load {path}: {_raised(e)}") from e
    if not callable(obj):
        raise DetectorError(f"{who}: {path} is a {type(obj).__name__}, not a factory")
    return obj


def build(spec: DetectorSpec, beam_angles: np.ndarray, scan_period: float, **extra: Any) -> "CheckedDetector":
    """``factory(beam_angles=..., scan_period=..., **spec.kwargs, **extra)`` wrapped in :class:`CheckedDetector`.

    ``extra`` (e.g. a runner's ``precision``/``device`` for the shipped networks) never overrides the user's
    own ``spec.kwargs``.
    """
    factory = spec.factory()
    kwargs = {**extra, **dict(spec.kwargs)}
    before = _watch_sigint()
    try:
        det = factory(beam_angles=np.asarray(beam_angles, np.float64).copy(), scan_period=float(scan_period),
                      **kwargs)
    except BaseException as e:  # noqa: BLE001 - a plug-in may fail in any way (SystemExit too); name it
        if _users_interrupt(e, before):
            raise
        raise DetectorError(f"detector {spec.name!r}: its factory {resolve(spec.target)} failed: "
                            f"{_raised(e)}") from e
    try:
        missing = [m for m in ("reset", "__call__") if not callable(getattr(det, m, None))]
    except BaseException as e:  # noqa: BLE001 - a property of the plug-in's
        if _users_interrupt(e, before):
            raise
        raise DetectorError(f"detector {spec.name!r}: its {type(det).__name__}'s attributes raised "
                            f"{_raised(e)}") from e
    if missing:
        raise DetectorError(f"detector {spec.name!r}: its factory returned a {type(det).__name__} without "
                            f"{' and '.join(missing)}()")
    return CheckedDetector(det, spec.name, len(beam_angles))


def parse_detector_option(text: str, option: str = "--detector") -> tuple[str, str]:
    """``"NAME=TARGET"`` -> ``(NAME, TARGET)``; a bare ``"TARGET"`` names its row after itself."""
    name, sep, target = text.partition("=")
    if not sep:
        name, target = text, text
    name, target = name.strip(), target.strip()
    if not name or not target:
        raise DetectorError(f"{option} {text!r}: expected NAME=package.module:factory, NAME=ENTRY_POINT or a name")
    return name, target


def parse_value(text: str) -> Any:
    """A ``--detector-arg`` value: a JSON literal (``3``, ``0.5``, ``true``, ``null``, ``[1, 2]``, ``"x"``), else the string."""
    try:
        return json.loads(text)
    except ValueError:
        return text


def parse_detector_arg(text: str, option: str = "--detector-arg") -> tuple[str, str, Any]:
    """``"NAME:key=value"`` -> ``(NAME, key, value)``, the value parsed by :func:`parse_value`."""
    head, sep, value = text.partition("=")
    name, colon, key = head.rpartition(":")
    if not sep or not colon or not name.strip() or not key.strip().isidentifier():
        raise DetectorError(f"{option} {text!r}: expected NAME:key=value (key a Python identifier)")
    return name.strip(), key.strip(), parse_value(value)


def checkpoint_factory(path: str) -> DetectorFactory:
    """A factory building :class:`detector.Detector` from a checkpoint file (DR-SPAAM, DROW3 or DROW)."""

    def make(*, beam_angles: np.ndarray, scan_period: float, **kwargs: Any):
        from detector.runtime.detector import Detector

        del scan_period             # the networks see scans, not times
        model, defaults = checkpoint_model(path)
        if str(path).endswith(".onnx"):     # an exported model runs its own precision on the CPU (detector.runtime.onnx)
            kwargs = {k: v for k, v in kwargs.items() if k not in ("precision", "device")}
        return Detector(path, model=model, beam_angles=beam_angles, **{**defaults, **kwargs})

    make.__name__ = make.__qualname__ = f"checkpoint_factory({path!r})"
    return make


# ----------------------------------------------------------------------------------------------
# the checked wrapper a runner uses
# ----------------------------------------------------------------------------------------------
def check_output(out: Any, who: str) -> tuple[np.ndarray, np.ndarray]:
    """``(xy (K, 2) float64, scores (K,) float64)`` from a detector's return value, or :class:`DetectorError`."""
    if not isinstance(out, tuple) or len(out) < 2:
        what = f"a tuple of {len(out)}" if isinstance(out, tuple) else f"a {type(out).__name__}"
        raise DetectorError(f"{who}: returned {what}, expected a tuple (xy (K, 2), scores (K,), ...)")
    try:
        xy = np.asarray(out[0], dtype=np.float64)
        scores = np.asarray(out[1], dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DetectorError(f"{who}: returned non-numeric detections: {e}") from None
    if xy.size == 0 and scores.size == 0:
        return np.zeros((0, 2)), np.zeros(0)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise DetectorError(f"{who}: returned xy of shape {xy.shape}, expected (K, 2)")
    if scores.shape != (xy.shape[0],):
        raise DetectorError(f"{who}: returned scores of shape {scores.shape} for {xy.shape[0]} detections, "
                            f"expected ({xy.shape[0]},)")
    for what, a in (("xy", xy), ("scores", scores)):
        bad = ~np.isfinite(a)
        if bad.any():
            raise DetectorError(f"{who}: returned {int(bad.sum())} non-finite value(s) in {what} "
                                f"(first {float(a.reshape(-1)[np.flatnonzero(bad.reshape(-1))[0]])})")
    return xy, scores


class CheckedDetector:
    """A detector as a runner sees it: every output checked, every failure a :class:`DetectorError` naming it.

    ``observe`` falls back to a call whose result is dropped; ``detect_streams`` is there only if the
    wrapped detector has it and does not say ``batched = False`` (:attr:`batched`). ``scans_fed`` counts
    the scans fed since the last reset, so an error says where in the stream it happened. Whatever the
    plug-in raises, ``BaseException`` included, is a :class:`DetectorError`, but the user's Ctrl-C (see the
    module docstring).
    """

    def __init__(self, det: Any, name: str, num_beams: int) -> None:
        self.det, self.name, self.num_beams = det, str(name), int(num_beams)
        self.scans_fed = 0          # since the last reset, for the error messages
        _watch_sigint()

        def probe() -> None:
            # a detector may have detect_streams and still say that it gains nothing from it (batched = False)
            self.batched = (callable(getattr(det, "detect_streams", None))
                            and getattr(det, "batched", True) is not False)
            self.stateless = is_stateless(det)
            self._observe = getattr(det, "observe", None) if callable(getattr(det, "observe", None)) else None

        self._guard("its attributes", probe)

    def _where(self) -> str:
        return f"detector {self.name!r} at scan {self.scans_fed} of its stream"

    def _guard(self, what: str, fn: Callable[[], Any], where: str | None = None) -> Any:
        before = _sigints
        try:
            return fn()
        except DetectorError:
            raise
        except BaseException as e:  # noqa: BLE001 - a plug-in may fail in any way (SystemExit too); name it, where
            if _users_interrupt(e, before):
                raise
            raise DetectorError(f"{where or self._where()}: {what} raised {_raised(e)}") from e

    def reset(self) -> None:
        """Start a new, unrelated sequence."""
        self.scans_fed = 0
        self._guard("reset()", self.det.reset)

    def __call__(self, ranges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Detections of the next scan: ``(xy (K, 2) float64, scores (K,) float64)``, checked."""
        # the output's checks run plug-in code too (its arrays' __array__, __len__): guarded as well
        xy_scores = self._guard("__call__()", lambda: check_output(self.det(ranges), self._where()))
        self.scans_fed += 1
        return xy_scores

    def observe(self, ranges: np.ndarray) -> None:
        """Advance the sequence by an unscored scan (the detector's ``observe``, else a dropped call)."""
        if self._observe is not None:
            self._guard("observe()", lambda: self._observe(ranges))
        else:                       # the result is dropped, but a broken one is reported where it happens
            self._guard("__call__()", lambda: check_output(self.det(ranges), self._where()))
        self.scans_fed += 1

    def detect_streams(self, ranges: np.ndarray, slots: np.ndarray, new: np.ndarray,
                       scored: np.ndarray) -> list:
        """The wrapped detector's batched call (see :class:`StreamBatcher`), every scored entry checked."""
        if not self.batched:
            raise AttributeError(f"detector {self.name!r} has no detect_streams()")
        where = f"detector {self.name!r} in a batch of {len(slots)} streams"

        def run() -> list:
            out = self.det.detect_streams(ranges, slots, new, scored)
            if not isinstance(out, Sequence) or len(out) != len(slots):
                raise DetectorError(f"{where}: detect_streams() returned {type(out).__name__} "
                                    f"{'of ' + str(len(out)) if isinstance(out, Sequence) else ''}, expected "
                                    f"{len(slots)} entries")
            return [check_output(o, f"{where}, slot {int(s)}") if sc else None for o, s, sc in zip(out, slots, scored)]

        return self._guard("detect_streams()", run, where)

    def __repr__(self) -> str:
        return f"CheckedDetector({self.name!r}, {self.det!r})"
