"""The bench's detections on a Ray cluster (``crowdsim-bench --ray [ADDRESS]``): the same work as a local run,
sharded into (data set, method, stride, a few recordings) tasks and merged back in the local run's order.

Why the merged ``results.json`` equals a local run's: every stream of a recording starts with ``reset()``, so a
recording's detections do not depend on which other recordings run beside it, and each task pins torch to the
driver's thread count (float sums are grouped by the thread count, so equal counts give equal bits on the same
kind of CPU), and on the execution path the driver measured for the network (a task never measures its own:
:func:`benchmarks.bench.methods.execution_of`). The shipped networks then run as locally; a GPU task (``--device
cuda``, one GPU each through Ray's resources) batches its own recordings' streams, whose detections are those
of the streams run alone to float32 rounding (:meth:`detector.Detector.detect_streams`). Timings (FPS, walls)
are the tasks' own and differ between runs anyway.

Each task builds its detector from the row's :class:`benchmarks.bench.methods.Method` (a picklable name and
target: the shipped weights, a checkpoint path, a ``package.module:factory`` or an entry point), so on a
multi-node cluster the paths and packages must exist on every node; on a local cluster (``--ray`` without an
address) the workers get the driver's ``sys.path``.
"""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from typing import Sequence

from benchmarks.bench.methods import Detections, Method, run_method
from benchmarks.bench.suite import BenchSequence

#: recordings per task: enough for a GPU task's batched streams, small enough to spread a suite over workers
SHARD_RECORDINGS = 4


@dataclass(frozen=True)
class ShardOut:
    """One task's detections on its recordings (in order), its scored calls' time and wall, or why it failed."""

    detections: Detections | None
    wall_s: float
    error: str | None = None


def detect_shard(method: Method, precision: str, device: str, seqs: Sequence[BenchSequence], stride: int,
                 context: int, threads: int, execution: str | None = None, associations: bool = False) -> ShardOut:
    """A Ray task's work: build ``method``'s detector for the DROW scanner (on the driver's ``execution`` path) and
    stream ``seqs`` at ``stride``."""
    import torch

    from crowdsim.sensor.scanner import get_scanner
    from detector.runtime.protocol import DetectorError

    torch.set_num_threads(threads)
    scanner = get_scanner("drow")
    t0 = time.perf_counter()
    try:
        det = method.build(precision, device, scanner.beam_angles(), scanner.scan_period, execution, associations)
        dets = run_method(det, seqs, stride, context, lambda n: None)
    except DetectorError as e:
        return ShardOut(None, time.perf_counter() - t0, str(e))
    return ShardOut(dets, time.perf_counter() - t0)


def shards(seqs: Sequence[BenchSequence], size: int = SHARD_RECORDINGS) -> list[tuple[int, int]]:
    """``[(start, stop), ...]``: consecutive runs of ``size`` recordings covering ``seqs``."""
    return [(i, min(i + size, len(seqs))) for i in range(0, len(seqs), size)]


def merge(outs: Sequence[ShardOut]) -> ShardOut:
    """The shards of one (data set, method, stride), in recording order, as one local run's detections."""
    failed = [o.error for o in outs if o.error is not None]
    wall = sum(o.wall_s for o in outs)
    if failed:
        return ShardOut(None, wall, failed[0])
    out = Detections()
    for o in outs:
        out.xy += o.detections.xy
        out.cls += o.detections.cls
        if o.detections.links is not None:
            out.links = (out.links or []) + o.detections.links
        out.calls += o.detections.calls
        out.seconds += o.detections.seconds
    return ShardOut(out, wall)


class RayRunner:
    """Submits every shard at once (:meth:`submit`), then collects each (data set, method, stride) (:meth:`get`)."""

    def __init__(self, address: str | None, threads: int, device: str, associations: bool = False) -> None:
        try:
            import ray
        except ImportError:
            raise ValueError("--ray needs Ray: pip install 'crowdsim[ray]'") from None
        self.ray, self.threads, self.associations = ray, threads, associations
        self.started = False
        if not ray.is_initialized():
            kwargs = {"include_dashboard": False, "log_to_driver": False}
            if address:
                kwargs["address"] = address
            else:        # a local cluster: its workers import what the driver imports, from the same paths
                kwargs["runtime_env"] = {"env_vars": {"PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}}
            ray.init(**kwargs)
            self.started = True
        resources = {"num_cpus": threads} if device == "cpu" else {"num_cpus": 1, "num_gpus": 1}
        self.task = ray.remote(**resources)(detect_shard)
        self.pending: dict[tuple, list] = {}

    def submit(self, key: tuple, method: Method, precision: str, device: str, seqs: Sequence[BenchSequence],
               stride: int, context: int, execution: str | None = None) -> None:
        self.pending[key] = [self.task.remote(method, precision, device, list(seqs[a:b]), stride, context,
                                              self.threads, execution, self.associations)
                             for a, b in shards(seqs)]

    def get(self, key: tuple) -> ShardOut:
        refs = self.pending.pop(key)
        try:
            return merge(self.ray.get(refs))
        except self.ray.exceptions.RayError as e:      # a worker or node died: the row fails, others go on
            return ShardOut(None, 0.0, f"a Ray task failed ({type(e).__name__}: {e})")

    def close(self) -> None:
        for refs in self.pending.values():
            for r in refs:
                self.ray.cancel(r, force=True)
        self.pending.clear()
        if self.started:
            self.ray.shutdown()
