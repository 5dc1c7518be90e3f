"""What a bench suite's design buys: the width of the paired stride intervals against recordings, scans per
recording and CPU time, measured on a pool of recordings (never on the bench's own suite).

Run: ``python -m benchmarks.suite_design POOL [--strides 1,3] [--designs 12x40,16x40,...] [--bootstrap 400]
[--seed 0] [--min-beams 3] [--methods DR-SPAAM,DROW3,DROW,legs] [--json out.json]``

``POOL`` is a folder made by ``crowdsim-generate --annotate all`` (a design study's own seed). Every method
streams every recording of the pool once at each stride, exactly as ``crowdsim-bench`` streams them
(:func:`benchmarks.bench.methods.run_method`). Streams are causal (a detection depends only on the scans
before it), so a design of R recordings of S scans is scored on the detections of the pool's first R
recordings at rows below S, with the bench's one burn-in (:func:`benchmarks.bench.suite.burn_in_for`), and
its intervals are the bench's own (:func:`benchmarks.bench.scoring.bootstrap_samples`,
:func:`benchmarks.bench.scoring.paired_differences`). The printout gives, per design, the widest paired interval
of every network row's "stride s - stride 1" and of every pair of network rows at stride 1 (AP0.5 points), and the
design's
cost from the per-pass times measured here (the passes a design makes: a stateful detector streams every scan
at every stride, a stateless one only its scored scans, once).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Sequence

import numpy as np

from benchmarks.bench.methods import Detections, default_methods, run_method
from benchmarks.bench.scoring import Dataset, Result, bootstrap_samples, paired_differences, score
from benchmarks.bench.suite import BenchSequence, burn_in_for, default_cache_dir, open_suite, suite_sequences
from crowdsim.sensor.scanner import get_scanner
from detector.cli import parse_int_list
from detector.eval.evaluation import DEFAULT_MIN_BEAMS
from detector.runtime.protocol import is_stateless

PROG = "benchmarks.suite_design"
NETWORKS = ("DR-SPAAM", "DROW3", "DROW (T=5)")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("pool", help="a folder made by crowdsim-generate --annotate all")
    p.add_argument("--strides", default="1,3")
    p.add_argument("--designs", default="8x40,12x40,16x40,16x28,16x52,16x64",
                   help="RxS: the first R recordings, their first S scans")
    p.add_argument("--methods", default=None, help="shipped detectors (default: all)")
    p.add_argument("--bootstrap", type=int, default=400)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--min-beams", type=int, default=DEFAULT_MIN_BEAMS)
    p.add_argument("--json", default=None)
    return p


def subset(seqs: Sequence[BenchSequence], dets: Detections, recordings: int, scans: int):
    """The first ``recordings`` sequences cut to their first ``scans`` rows, and the detections on their scored
    rows (in the bench's order)."""
    keep, out = [], []
    pos = 0
    for k, s in enumerate(seqs):
        n = len(s.annotated_rows)
        if k < recordings:
            m = s.annotated_rows < scans
            keep += [pos + i for i in np.flatnonzero(m)]
            out.append(BenchSequence(s.name, s.scans[:scans], s.seqs[:scans], s.annotated_rows[m],
                                     [p for p, x in zip(s.persons, m) if x],
                                     None if s.beams is None else [b for b, x in zip(s.beams, m) if x]))
        pos += n
    return out, Detections([dets.xy[i] for i in keep], [dets.cls[i] for i in keep])


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    strides = sorted(set(parse_int_list("--strides", args.strides, lo=1)))
    designs = [tuple(int(v) for v in d.split("x")) for d in args.designs.split(",")]
    burn_in = burn_in_for(strides)
    suite, seqs = suite_sequences(open_suite(args.pool), default_cache_dir(), max_scans=None, burn_in=burn_in,
                                  progress=False)
    scanner = get_scanner("drow")
    methods = default_methods(None if args.methods is None else args.methods.split(","))
    runs: dict[tuple[str, int], Detections] = {}
    per_pass: dict[str, float] = {}
    stateless: dict[str, bool] = {}
    for m in methods:
        det = m.build("float32", "cpu", scanner.beam_angles(), scanner.scan_period)
        stateless[m.name] = is_stateless(det)
        for stride in strides:
            if stateless[m.name] and (m.name, strides[0]) in runs:
                runs[(m.name, stride)] = runs[(m.name, strides[0])]
                continue
            t0 = time.perf_counter()
            runs[(m.name, stride)] = run_method(det, seqs, stride, 0, lambda n: None)
            wall = time.perf_counter() - t0
            passes = sum(len(s.annotated_rows) if stateless[m.name] else s.scans.shape[0] for s in seqs)
            per_pass[m.name] = wall / passes
            print(f"{PROG}: {m.name} stride {stride}: {wall:.1f} s, {1000 * wall / passes:.1f} ms a pass",
                  file=sys.stderr, flush=True)
    table = []
    for r, s in designs:
        results, data = [], None
        for (name, stride), dets in runs.items():
            sub, sub_dets = subset(seqs, dets, r, s)
            data = data or Dataset.of("sim", sub, True, args.min_beams)
            m = next(x for x in methods if x.name == name)
            results.append(Result("sim", stride, m, sub_dets, score(sub_dets, data.gt)))
        samples = bootstrap_samples(results, [data], args.bootstrap, args.seed)
        diffs = paired_differences(results, [data], strides, samples)
        widths = {d["difference"]: d["hi"] - d["lo"] for d in diffs
                  if d["lo"] is not None and any(d["difference"].startswith(n) for n in NETWORKS)
                  and (("stride" in d["difference"] and not stateless.get(d["difference"].split(":")[0], False))
                       or (d["stride"] == 1 and sum(n in d["difference"] for n in NETWORKS) == 2))}
        cost = sum(per_pass[n] * (r * s * len(strides) if not stateless[n] else r * max(s - burn_in, 0))
                   for n in per_pass)
        table.append({"recordings": r, "scans": s, "scored": data.gt.num_frames, "counted": data.gt.num_counted,
                      "widths": widths, "cost_s": cost})
        print(f"{r:>3} x {s:<3} scored {data.gt.num_frames:>4}  counted {data.gt.num_counted:>5}  "
              f"cost {cost:6.0f} s  " + "  ".join(f"{k}: {100 * v:.1f}" for k, v in widths.items()), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"pool": args.pool, "strides": strides, "burn_in": burn_in, "per_pass_s": per_pass,
                       "designs": table}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
