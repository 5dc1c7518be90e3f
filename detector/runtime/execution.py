"""Which execution path runs a torch network fastest on this machine: measured once per process, then cached.

:mod:`detector.nets.models` computes DROW3 / DROW and DR-SPAAM two ways that agree to float32 rounding: the module
path (``nn.Conv1d`` / ``nn.BatchNorm1d`` calls in ``(cutouts, C, L)`` layout, oneDNN's convolutions) and the fast
path (channels-last, BatchNorm folded, each conv unit three GEMMs; ``model.use_fast_path``). Which one is faster
depends on the CPU: the fast path was 1.8x faster on a 2-core AVX2 AMD EPYC, and is slower on a 2-core AMD EPYC with
AVX-512 (avx512_bf16, VNNI): DROW3 network 0.58x, DR-SPAAM 0.66x (``benchmarks/perf_detector.py``; the README's
"Performance"). Whether :meth:`detector.Detector.detect_streams` gains from running several streams in one pass
depends on the machine as well. So the :class:`~detector.Detector` does not assume: :func:`choose_execution` times
the candidates on a dummy batch and keeps the fastest per scan.

What is measured, per :class:`ExecutionKey` (model family, scans per cutout T, attention window, device, precision,
torch intra-op threads), on a network of the key's shapes with random weights (timing does not depend on their
values) and random cutouts of the DROW shape ``(B, 450, T, 56)``:

* on the CPU: the module path against the fast path, one stream a call (DR-SPAAM with a warm template); then the
  winner in passes of 2 streams against one stream a call timed beside them, doubled (4, 8, 16) while each
  doubling gains again. A batch is taken only when it is at least :data:`BATCH_MARGIN` faster per scan than one
  stream a call (and each doubling that much faster than the last): it holds B times the activations and delays
  every stream by the whole pass.
* on CUDA: both paths in passes of :data:`MAX_PASS_STREAMS` streams (batching is kept: it fills the GPU).
* bfloat16 on a CPU without bf16 units: nothing (the networks take the module path under that autocast anyway;
  ``models.cpu_has_bf16``), one stream a call.

Each candidate runs once to warm up (oneDNN primitives, folded weights), then the candidates alternate call by
call for up to 2 rounds (this VM's jitter is +-25 %: only interleaved numbers compare); the median per scan
counts. The whole key stops at :data:`BUDGET_S` seconds: the rounds and batch sizes that would pass it are left
out, and when not even one round fits after the warm-up (a loaded machine), the warm-up times decide. Ties go to
the module path and to one stream a call. Cost, measured on the 2-core AVX-512 EPYC (idle, 2 threads): DROW3
0.7-1.2 s, DR-SPAAM 1.3 s (both with one batch probe, passes of 2 streams, when the budget leaves room), DROW
T = 5 1.3 s (one round, no batch probe).

Forcing a path (tests, reproducible timings): ``Detector(..., execution=...)`` or the environment variable
``CROWDSIM_EXECUTION`` (:data:`EXECUTION_ENV`), with the same values: ``"auto"`` (measure; the default),
``"fast"``, ``"module"``, or ``"fast:B"`` / ``"module:B"`` for passes of ``B`` streams (``B = 1``: one stream a
call; passes hold at most :data:`MAX_PASS_STREAMS`; without ``:B`` the device's default: one stream a call on the
CPU, :data:`MAX_PASS_STREAMS` on CUDA). An explicit argument other than ``"auto"`` wins; the environment variable
replaces ``"auto"`` only. ONNX Runtime (``backend="onnxruntime"``) is unaffected: it runs the exported graph.

What the choice changes: the detections only to float32 rounding (tests/detector/runtime/test_execution.py, on the
golden scans and on simulated recordings: positions and scores within 1e-5; measured 2.1e-6 m and 1.2e-7). A
score moved by that much can still swap two detections that are as close in score, and so move an AP: on the
test's simulated set DROW3's AP0.3 is 0.278113 with the module path and 0.278091 with the fast path. Two processes
may also choose differently where the two paths are about as fast (a timing decides), so pin the path
(``CROWDSIM_EXECUTION``) where results must repeat to the last digit.

Only :func:`choose_execution` and :func:`measure_execution` import torch (``import detector`` stays light).
"""
from __future__ import annotations

import os
import statistics
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple, Optional

__all__ = ["EXECUTION_ENV", "PATHS", "MAX_PASS_STREAMS", "BATCH_MARGIN", "BUDGET_S", "MEASURE_NUM_BEAMS",
           "ExecutionKey", "ExecutionChoice", "parse_execution", "resolve_execution", "forced_choice",
           "choose_execution", "measure_execution", "cached_choices", "clear_cache"]

EXECUTION_ENV = "CROWDSIM_EXECUTION"
PATHS = ("fast", "module")
#: streams per network pass of ``Detector.detect_streams`` at most (and on CUDA): bounds the activations (DR-SPAAM
#: holds about 60 MB per 450-beam stream at its peak), while passes of 16 streams already fill a GPU
#: (``benchmarks/perf_detector.py``)
MAX_PASS_STREAMS = 16
#: a batched pass must be at least this much faster per scan than one stream a call to be chosen: this VM's jitter
#: is +-25 % (timings.md), so a smaller gain cannot be told from noise in two rounds, and a batch costs memory and
#: latency
BATCH_MARGIN = 1.25
#: seconds of measurement per key at most (rounds or batch sizes that would pass it are skipped)
BUDGET_S = 1.5
#: cutouts per scan of the dummy batch (the DROW SICK S300's 450 beams), ``M`` samples each
MEASURE_NUM_BEAMS = 450
_NUM_POINTS = 56
_MAX_ROUNDS = 2

_ALLOWED = "'auto', 'fast', 'module', or 'fast:B' / 'module:B' with B >= 1 streams per pass"


class ExecutionKey(NamedTuple):
    """What the fastest path depends on: the cache key of :func:`choose_execution`."""

    model: str                    # "DR-SPAAM" or "DROW" (DROW3 is DROW with T = 1: the same network)
    num_scans: int                # T, scans per cutout
    window_size: Optional[int]    # DR-SPAAM's attention window; None for DROW
    device: str                   # "cpu", "cuda:0", ...
    dtype: str                    # "float32" or "bfloat16"
    threads: int                  # torch intra-op threads


@dataclass(frozen=True)
class ExecutionChoice:
    """How a :class:`~detector.Detector` runs its network, and why.

    Fields:
        path: ``"fast"`` or ``"module"`` (:mod:`detector.nets.models`), or ``"onnxruntime"`` (the exported graph).
        streams_per_pass: streams per network pass when runners batch (:attr:`batched`); 1 = one stream a call.
        source: ``"measured"``, ``"argument"`` (``execution=``), ``"CROWDSIM_EXECUTION"``, or the rule that
            decided (``"rule: ..."``).
        ms_per_scan: the measured candidates, ``(label, milliseconds per scan)``: ``"module"``, ``"fast"``, then
            for each batch probed ``"module x2"`` (passes of 2 streams) and ``"module x1 beside x2"`` (one stream a
            call, timed in turn with them: the figure the batch is compared with), ...; empty when nothing was
            measured.
    """

    path: str
    streams_per_pass: int
    source: str
    ms_per_scan: tuple[tuple[str, float], ...] = ()

    @property
    def fast_path(self) -> bool:
        """The value of the network's ``use_fast_path``."""
        return self.path == "fast"

    @property
    def batched(self) -> bool:
        """Whether runners should feed several streams per call (``Detector.batched``)."""
        return self.streams_per_pass > 1

    def __str__(self) -> str:
        if self.path == "onnxruntime":
            return "ONNX Runtime (the exported graph; the torch execution paths do not apply)"
        calls = "one stream a call" if self.streams_per_pass == 1 else f"passes of {self.streams_per_pass} streams"
        if self.source == "measured":
            figures = ", ".join(f"{label} {ms:.1f}" for label, ms in self.ms_per_scan)
            why = f"measured, ms a scan: {figures}"
        elif self.source == "argument":
            why = "forced: execution argument"
        elif self.source == EXECUTION_ENV:
            why = f"forced: {EXECUTION_ENV}"
        else:
            why = self.source
        return f"{self.path} path, {calls} ({why})"


def parse_execution(value: Any, who: str = "execution") -> tuple[Optional[str], Optional[int]]:
    """``"auto"`` -> ``(None, None)``; ``"fast"`` -> ``("fast", None)``; ``"module:4"`` -> ``("module", 4)``.

    Raises:
        TypeError: ``value`` is not a string.
        ValueError: any other string; one line naming ``who`` and the allowed values.
    """
    if not isinstance(value, str):
        raise TypeError(f"{who} = {value!r}: must be a string ({_ALLOWED})")
    text = value.strip().lower()
    if text == "auto":
        return None, None
    path, sep, streams = text.partition(":")
    if path in PATHS and not sep:
        return path, None
    if path in PATHS and streams.isdigit() and int(streams) >= 1:
        return path, int(streams)
    raise ValueError(f"{who} = {value!r}: must be {_ALLOWED}")


def resolve_execution(execution: Any = "auto",
                      environ: Optional[dict] = None) -> tuple[Optional[str], Optional[int], str]:
    """The execution asked for: ``(path or None to measure, streams per pass or None, source)``.

    An ``execution`` other than ``"auto"`` wins (source ``"argument"``); else :data:`EXECUTION_ENV` when set and
    not empty (source ``"CROWDSIM_EXECUTION"``); else ``(None, None, "measured")``.

    Raises:
        ValueError, TypeError: a bad ``execution`` (:func:`parse_execution`) or a bad value of the variable.
    """
    path, streams = parse_execution(execution, "Detector: field execution")
    if path is not None:
        return path, streams, "argument"
    env = (os.environ if environ is None else environ).get(EXECUTION_ENV, "")
    if env.strip():
        path, streams = parse_execution(env, f"environment variable {EXECUTION_ENV}")
        if path is not None:
            return path, streams, EXECUTION_ENV
    return None, None, "measured"


def forced_choice(path: str, streams: Optional[int], source: str, device_type: str) -> ExecutionChoice:
    """The :class:`ExecutionChoice` of a forced path; ``streams`` None: the device's default (CUDA
    :data:`MAX_PASS_STREAMS`, else 1)."""
    if streams is None:
        streams = MAX_PASS_STREAMS if device_type == "cuda" else 1
    return ExecutionChoice(path, int(streams), source)


# --- measuring ------------------------------------------------------------------------------------------------
_CACHE: dict[ExecutionKey, ExecutionChoice] = {}
_LOCK = threading.Lock()


def cached_choices() -> dict[ExecutionKey, ExecutionChoice]:
    """A copy of this process's measured choices, by key."""
    with _LOCK:
        return dict(_CACHE)


def clear_cache() -> None:
    """Forget every measured choice (the next :func:`choose_execution` of each key measures again)."""
    with _LOCK:
        _CACHE.clear()


def choose_execution(key: ExecutionKey, *, budget_s: float = BUDGET_S) -> ExecutionChoice:
    """The fastest execution for ``key``: measured on the first call for that key in this process
    (:func:`measure_execution`), then from the cache. Thread-safe: concurrent first calls measure once."""
    with _LOCK:
        hit = _CACHE.get(key)
        if hit is None:
            hit = _CACHE[key] = measure_execution(key, budget_s=budget_s)
        return hit


def measure_execution(key: ExecutionKey, *, budget_s: float = BUDGET_S) -> ExecutionChoice:
    """Time the candidates for ``key`` (see the module docstring) and return the fastest; no cache.

    Leaves torch's global RNG as it found it (the dummy weights and cutouts come from a forked RNG and a local
    generator) and changes no thread setting; the measured ``torch.get_num_threads()`` must equal ``key.threads``.
    """
    import torch

    device = torch.device(key.device)
    dtype = {"float32": torch.float32, "bfloat16": torch.bfloat16}[key.dtype]
    if device.type == "cpu" and dtype == torch.bfloat16:
        from detector.nets.models import cpu_has_bf16

        if not cpu_has_bf16():
            return ExecutionChoice("module", 1, "rule: bf16 is emulated on this CPU, where the networks take the "
                                                "module path under autocast")
    if torch.get_num_threads() != key.threads:
        raise ValueError(f"measure_execution: key.threads = {key.threads}, but torch runs "
                         f"{torch.get_num_threads()} threads")
    deadline = time.perf_counter() + float(budget_s)
    bench = _Bench(key, device, dtype)
    first = MAX_PASS_STREAMS if device.type == "cuda" else 1
    med = bench.time({p: (p == "fast", first) for p in ("module", "fast")}, deadline)
    path = "fast" if med["fast"] < med["module"] else "module"
    figures = [(p, med[p]) for p in ("module", "fast")]
    streams = first
    if device.type == "cpu":
        best, B = 1.0, 2                                # best: batched / one-stream time per scan so far
        while B <= MAX_PASS_STREAMS and time.perf_counter() + 3 * (B + 1) * med[path] < deadline:
            label = f"{path} x{B}"
            got = bench.time({path: (path == "fast", 1), label: (path == "fast", B)}, deadline)
            figures += [(label, got[label]), (f"{path} x1 beside x{B}", got[path])]
            ratio = got[label] / got[path]              # against one stream a call timed beside it
            if ratio * BATCH_MARGIN > best:
                break                                   # not enough gain over the last size: stop doubling
            best, streams, B = ratio * BATCH_MARGIN, B, 2 * B
    return ExecutionChoice(path, streams, "measured", tuple((k, v * 1e3) for k, v in figures))


class _Bench:
    """A network of ``key``'s shapes with random weights, and timed calls of it on dummy cutouts."""

    def __init__(self, key: ExecutionKey, device, dtype) -> None:
        import torch

        from detector.runtime.modelfile import build_model

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(0)
            self.net = build_model(key.model, window_size=key.window_size or 17).to(device).eval()
        self.key, self.device, self.dtype = key, device, dtype
        self.gen = torch.Generator().manual_seed(0)
        self.templates: dict[tuple[bool, int], Any] = {}       # DR-SPAAM: each candidate's own warm template

    def _call(self, fast: bool, B: int) -> Callable[[], None]:
        import contextlib

        import torch

        x = (torch.rand(B, MEASURE_NUM_BEAMS, self.key.num_scans, _NUM_POINTS, generator=self.gen) * 2 - 1
             ).to(self.device)
        net, spaam = self.net, self.key.model == "DR-SPAAM"
        cast = (contextlib.nullcontext() if self.dtype == torch.float32
                else torch.autocast(device_type=self.device.type, dtype=self.dtype))

        def run() -> None:
            net.use_fast_path = fast
            with torch.inference_mode(), cast:
                if spaam:
                    net.gate.use_fast_path = fast
                    mem = self.templates.get((fast, B))
                    net.gate._memory = (torch.zeros(B, MEASURE_NUM_BEAMS, 256, (_NUM_POINTS // 2) // 2,
                                                    device=self.device) if mem is None else mem)
                    net(x, inference=True)
                    self.templates[(fast, B)] = net.gate._memory
                else:
                    net(x)
            if self.device.type == "cuda":
                torch.cuda.synchronize(self.device)
        return run

    def time(self, candidates: dict[str, tuple[bool, int]], deadline: float) -> dict[str, float]:
        """Median seconds per scan of each candidate ``label: (fast, B)``: one warm-up call each, then up to
        :data:`_MAX_ROUNDS` interleaved rounds, each only if it should end before ``deadline``; when none does
        (a loaded machine), the warm-up calls' times stand in."""
        calls = {label: self._call(*c) for label, c in candidates.items()}
        warm = self._round(calls)
        samples: dict[str, list[float]] = {label: [] for label in calls}
        last = sum(warm.values())
        for _ in range(_MAX_ROUNDS):
            if time.perf_counter() + last > deadline:
                break
            got = self._round(calls)
            for label, t in got.items():
                samples[label].append(t)
            last = sum(got.values())
        return {label: statistics.median(v or [warm[label]]) / candidates[label][1] for label, v in samples.items()}

    @staticmethod
    def _round(calls: dict[str, Callable[[], None]]) -> dict[str, float]:
        """Each call once, in turn: seconds by label."""
        out = {}
        for label, run in calls.items():
            t0 = time.perf_counter()
            run()
            out[label] = time.perf_counter() - t0
        return out
