"""How many recordings a bench suite needs for AP0.5 intervals of a given width, and what the bench costs then.

Run: ``python -m benchmarks.suite_size [--suite large] [--methods DROW3,legs] [--target 2] [--bootstrap 400]
[--seed 0] [--cost-methods DR-SPAAM,DROW3,DROW,legs] [--cost-recordings 2] [--strides 1,2,3,4,5] [--json out.json]``

Why: the bench's intervals are a cluster bootstrap over recordings (:mod:`detector.eval.intervals`), and on
DROW-like scenes (about one person a scan) they are wide. The issue asks for a suite whose AP0.5 intervals
lie within 2 points either side; this script measures how large that suite is, instead of guessing.

Method:

* Every ``--methods`` detector runs once on ``--suite`` at stride 1, exactly as in ``crowdsim-bench``
  (:func:`benchmarks.bench.methods.run_method`, :func:`benchmarks.bench.scoring.score`; persons hit by fewer than
  ``--min-beams`` beams are don't-care).
* The spread of a suite of ``n`` recordings of the same kind of scenes is estimated by the m-out-of-n
  bootstrap: ``n`` of the suite's ``G`` recordings drawn with replacement (``n`` may exceed ``G``), every
  draw scored exactly as the bench scores a resample (:func:`detector.eval.intervals.bootstrap_scores`). The
  half-width "either side" is ``max(AP - lo, hi - AP)`` of the 95 % percentile interval.
* Sizes are tried by doubling from ``G / 4`` until every sizing method is within ``--target`` points, then
  bisected to 5 %. Beside each measured half-width the script prints the square-root law's
  ``c / sqrt(n)`` fitted to all sizes tried, a check that the search is not chasing bootstrap noise.
* The estimate is only as good as the ``G`` recordings it resamples: their mix of scenes stands for the
  suite's. With ``G = 120`` (the large suite) the spread between recordings is well sampled.

Cost: every ``--cost-methods`` detector streams the first ``--cost-recordings`` recordings at stride 1
(wall time, the scans it is fed and the ones scored). A detector that depends on the current scan alone
is scored once for all strides; any other once per stride (at stride s its streams still cover every
scan). The bench on ``n`` recordings at ``--strides`` then costs about ``n / cost-recordings`` times the
measured walls, summed. The printout says so, with the figures it used.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from benchmarks.bench.methods import Detections, Method, default_methods, run_method
from benchmarks.bench.scoring import ScoredTruth, detection_recordings, score, scored_truth
from benchmarks.bench.suite import burn_in_for, default_cache_dir, open_suite, suite_sequences
from crowdsim.sensor.scanner import get_scanner
from detector.eval.evaluation import DEFAULT_MIN_BEAMS
from detector.runtime.protocol import is_stateless

PROG = "benchmarks.suite_size"


def half_width(est: float, samples: np.ndarray) -> float:
    """``max(est - lo, hi - est)`` of the 95 % percentile interval of ``samples``, in the same units."""
    s = samples[np.isfinite(samples)]
    if not s.size:
        return math.nan
    lo, hi = np.quantile(s, [0.025, 0.975])
    return float(max(est - lo, hi - est))


def draws(num_recordings: int, n: int, num_resamples: int, seed: int) -> np.ndarray:
    """``(B, G)`` counts: ``n`` recordings drawn with replacement from ``G`` in each of ``B`` resamples, seeded
    by ``(seed, n)``: the same draws for a size, whatever sizes were tried before."""
    from detector.eval.intervals import resample_counts

    return resample_counts(num_recordings, num_resamples, [seed, n], draws=n)


class Sizer:
    """The AP0.5 half-width of a suite of ``n`` recordings, for one method's detections on the suite."""

    def __init__(self, res, dets: Detections, gt: ScoredTruth):
        self.counted = gt.counted_per_recording()
        self.group = detection_recordings(dets, gt.recording)
        self.curve = res[0.5].curve
        self.ap = float(res[0.5].ap)
        self.num_recordings = gt.num_recordings

    def __call__(self, n: int, num_resamples: int, seed: int) -> float:
        from detector.eval.intervals import bootstrap_scores

        counts = draws(self.num_recordings, n, num_resamples, seed)
        return 100.0 * half_width(self.ap, bootstrap_scores(self.curve, self.group, self.counted, counts)[:, 0])


def search(width, num_recordings: int, target: float) -> tuple[int | None, dict[int, float]]:
    """The smallest tried ``n`` whose ``width(n) <= target`` (doubling from ``G / 4``, then bisection to 5 %),
    and every width measured. ``width`` is the largest half-width over the sizing methods."""
    tried: dict[int, float] = {}
    n, limit = max(2, num_recordings // 4), 1 << 20
    while True:
        tried[n] = width(n)
        if tried[n] <= target:
            break
        if n >= limit:
            return None, tried
        n *= 2
    hi = n
    lo = max((k for k in tried if tried[k] > target), default=1)
    while hi - lo > max(1, round(0.05 * hi)):
        mid = (lo + hi) // 2
        tried[mid] = width(mid)
        lo, hi = (lo, mid) if tried[mid] <= target else (mid, hi)
    return hi, dict(sorted(tried.items()))


def sqrt_law(tried: dict[int, float]) -> float:
    """``c`` of the least-squares fit ``width = c / sqrt(n)`` over the sizes tried."""
    n = np.array(list(tried), float)
    w = np.array(list(tried.values()))
    x = 1.0 / np.sqrt(n)
    return float((x @ w) / (x @ x))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"python -m {PROG}", description=__doc__.split("\n\n")[0])
    p.add_argument("--suite", default="large", help="a built-in suite or a crowdsim-generate --annotate all folder")
    p.add_argument("--methods", default="DROW3,legs", help="shipped detectors whose intervals size the suite")
    p.add_argument("--cost-methods", default="DR-SPAAM,DROW3,DROW,legs",
                   help="shipped detectors whose bench cost is measured ('' for none)")
    p.add_argument("--cost-recordings", type=int, default=2, help="recordings streamed to measure the cost")
    p.add_argument("--strides", default="1,2,3,4,5", help="the strides of the bench whose cost is estimated")
    p.add_argument("--target", type=float, default=2.0, help="AP0.5 points either side of the estimate")
    p.add_argument("--bootstrap", type=int, default=400, help="resamples per size tried")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--min-beams", type=int, default=DEFAULT_MIN_BEAMS)
    p.add_argument("--burn-in", type=int, default=burn_in_for(range(1, 6)),
                   help="unscored first scans of each recording (default: the bench's for --strides 1,2,3,4,5)")
    p.add_argument("--cache", type=Path, default=None, help="the bench's suite cache (default: its own)")
    p.add_argument("--json", type=Path, default=None, help="write the figures here too")
    return p


def _names(text: str) -> list[str]:
    return [m.strip() for m in text.split(",") if m.strip()]


def _run_one(m: Method, seqs, gt: ScoredTruth, beam_angles, scan_period):
    """``m`` streamed over ``seqs`` at stride 1 and scored against their ground truth ``gt`` as the bench does:
    (detector, detections, scores, wall s)."""
    det = m.build("float32", "cpu", beam_angles, scan_period)
    t0 = time.perf_counter()
    dets = run_method(det, seqs, 1, 0, lambda k: None)
    wall = time.perf_counter() - t0
    return det, dets, score(dets, gt), wall


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Every option checked (one line naming the option and value otherwise); adds ``strides`` (sorted ints)
    and the shipped ``sizing`` and ``costing`` methods."""
    from detector.cli import UsageError, check_int, check_output_file

    args = _parser().parse_args(argv)
    for opt in ("cost_recordings", "bootstrap", "seed", "min_beams", "burn_in"):
        check_int("--" + opt.replace("_", "-"), getattr(args, opt), lo=1 if opt in ("cost_recordings",
                                                                                 "bootstrap") else 0)
    if not (args.target > 0):
        raise UsageError(f"--target = {args.target}: must be > 0 (AP0.5 points)")
    text = args.strides
    try:
        args.strides = sorted({int(s) for s in _names(text)})
    except ValueError:
        args.strides = []
    if not args.strides or args.strides[0] < 1:
        raise UsageError(f"--strides = {text!r}: positive integers, e.g. 1,2,3,4,5")
    if args.json is not None:
        check_output_file("--json", args.json, suffix=".json")
    args.sizing = default_methods(_names(args.methods))
    args.costing = default_methods(_names(args.cost_methods)) if args.cost_methods else []
    return args


def measure_widths(seqs, args, beam_angles, scan_period) -> dict:
    """Each sizing method run once, then the size search: ``{"methods": {name: figures}, "recordings_needed":
    n or None, "recordings_needed_by_sqrt_law": {name: n}}``, printed as it goes."""
    G = len(seqs)
    gt = scored_truth(seqs, args.min_beams)
    sizers, out = {}, {"methods": {}}
    for m in args.sizing:
        _, dets, res, wall = _run_one(m, seqs, gt, beam_angles, scan_period)
        sizers[m.name] = Sizer(res, dets, gt)
        full = sizers[m.name](G, args.bootstrap, args.seed)
        print(f"  {m.name}: AP0.5 {100 * sizers[m.name].ap:.1f} on the suite, +-{full:.1f} at its {G} "
              f"recordings ({wall:.0f} s)", flush=True)
        out["methods"][m.name] = {"ap_0.5": sizers[m.name].ap, "half_width_at_suite": full, "wall_s": wall}
    per_method: dict[str, dict[int, float]] = {name: {} for name in sizers}

    def width(n: int) -> float:
        for name, sizer in sizers.items():
            per_method[name][n] = sizer(n, args.bootstrap, args.seed)
        return max(per_method[name][n] for name in sizers)

    n_star, tried = search(width, G, args.target)
    fits = {name: sqrt_law(per_method[name]) for name in sizers}
    law = {name: math.ceil((fits[name] / args.target) ** 2) for name in sizers}
    print("\nrecordings  " + "  ".join(f"{name:>22}" for name in sizers))
    for n in tried:
        cells = [f"+-{per_method[name][n]:.2f} (law {fits[name] / math.sqrt(n):.2f})" for name in sizers]
        print(f"{n:10d}  " + "  ".join(f"{c:>22}" for c in cells))
    print("the square-root law fitted to the sizes tried: " + ", ".join(
        f"{name} c = {fits[name]:.1f} -> {law[name]} recordings" for name in sizers))
    for name in sizers:
        out["methods"][name]["half_width"] = {str(n): w for n, w in per_method[name].items()}
        out["methods"][name]["sqrt_law_c"] = fits[name]
    out["recordings_needed"], out["recordings_needed_by_sqrt_law"] = n_star, law
    scored = sum(len(s.annotated_rows) for s in seqs)
    if n_star is None:
        print(f"\nno size up to {max(tried)} recordings reaches +-{args.target:g}")
    else:
        print(f"\n{n_star} recordings of {scored / G:.0f} scored scans each reach AP0.5 +-{args.target:g} points "
              f"for every sizing method ({n_star / G:.1f}x this suite)")
    return out


def measure_cost(seqs, args, n_star: int | None, beam_angles, scan_period) -> dict:
    """Each costing method streamed over the first ``--cost-recordings`` recordings; the bench's cost on
    ``n_star`` recordings at ``--strides`` from it, printed."""
    import torch

    sub = seqs[:args.cost_recordings]
    print(f"\ncost, measured on {len(sub)} recordings at stride 1 (float32, cpu, {torch.get_num_threads()} "
          "torch threads):")
    out, total, gt = {}, 0.0, scored_truth(sub, args.min_beams)
    for m in args.costing:
        det, _, _, wall = _run_one(m, sub, gt, beam_angles, scan_period)
        once = is_stateless(det)
        per_rec, runs = wall / len(sub), 1 if once else len(args.strides)
        est = None if n_star is None else per_rec * n_star * runs
        total += est or 0.0
        out[m.name] = {"wall_s_per_recording_per_stride": per_rec, "stateless": once, "estimate_s": est}
        print(f"  {m.name}: {per_rec:.2f} s a recording"
              + (" (scored once for all strides)" if once else f" per stride, x{runs} strides")
              + ("" if est is None else f" -> {est / 3600:.2f} h on {n_star} recordings"))
    if n_star is not None:
        out["total_s"] = total
        print(f"  the bench at strides {','.join(map(str, args.strides))} on {n_star} recordings: about "
              f"{total / 3600:.1f} h (simulating the suite not included)")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    from detector.cli import run_main
    from detector.data.jsonio import write_json_atomic

    def body(argv) -> int:
        args = parse_args(argv)
        suite, seqs = suite_sequences(open_suite(args.suite), args.cache or default_cache_dir(),
                                      max_scans=None, burn_in=args.burn_in, progress=False)
        scanner = get_scanner("drow")
        angles, period = scanner.beam_angles(), scanner.scan_period
        scored = sum(len(s.annotated_rows) for s in seqs)
        print(f"{PROG}: {suite.label()}: {len(seqs)} recordings, {scored} scored scans; sizing on "
              f"{', '.join(m.name for m in args.sizing)} at stride 1 (>= {args.min_beams} beams counted), "
              f"{args.bootstrap} resamples a size, seed {args.seed}; target AP0.5 +-{args.target:g} points",
              flush=True)
        out = {"suite": suite.label(), "recordings": len(seqs), "scored_scans": scored, "target": args.target,
               "bootstrap": args.bootstrap, "seed": args.seed, "min_beams": args.min_beams,
               **measure_widths(seqs, args, angles, period)}
        out["cost"] = measure_cost(seqs, args, out["recordings_needed"], angles, period) if args.costing else {}
        if args.json is not None:
            write_json_atomic(args.json, out)
        return 0

    return run_main(PROG, body, argv)


if __name__ == "__main__":
    sys.exit(main())
