"""Choose the tracker's defaults (:class:`detector.track.kalman.TrackerConfig`) on a validation split, never on a bench
suite (issue 25).

Run: ``python -m benchmarks.tune_tracker data/train/val [--detector DR-SPAAM | --ckpt FILE] [--max-scans 40]
[--json out.json]``

The detector streams every recording of the folder (a ``crowdsim-generate --annotate all`` split with its
sidecars: ``make models`` writes ``data/train/val``) at strides 1 and 3 once, as the bench streams them (burn-in
``4 x 3`` scans, every later scan scored); then every tracker configuration of the grid (``min_score`` x
``death_misses`` x ``gate_chi2`` x ``accel_std``) tracks those detections, scored as ``crowdsim-bench --track``
scores them. The objective is the mean of HOTA at strides 1 and 3 (a default has to serve both); the grid's
rows are printed best first, and the winner beside the current defaults.
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

GRID = {"min_score": (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9), "death_misses": (2, 3, 5), "gate_chi2": (5.99, 9.21, 13.8),
        "accel_std": (0.5, 1.0, 2.0, 4.0)}
STRIDES = (1, 3)


def main(argv=None) -> int:
    from benchmarks.bench.methods import default_methods, run_method
    from benchmarks.bench.scoring import Dataset, Result, score
    from benchmarks.bench.suite import burn_in_for, load_sequences
    from benchmarks.bench.tracking import estimate, track_result
    from crowdsim.sensor.scanner import get_scanner
    from detector.track.kalman import TrackerConfig

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("split", type=Path, help="a validation split folder (crowdsim-generate --annotate all, sidecars)")
    p.add_argument("--detector", default="DR-SPAAM", help="a shipped detector: DR-SPAAM, DROW3, DROW or legs")
    p.add_argument("--ckpt", type=Path, default=None, help="a checkpoint instead of a shipped detector")
    p.add_argument("--max-scans", type=int, default=40, help="the first N scans of each recording")
    p.add_argument("--json", type=Path, default=None, help="write the grid's rows here")
    a = p.parse_args(argv)
    scanner = get_scanner("drow")
    burn_in = burn_in_for(STRIDES)
    seqs = load_sequences(a.split, with_beams=True, max_scans=a.max_scans, burn_in=burn_in)
    data = Dataset.of("val", seqs, True, 3)
    if a.ckpt is not None:
        from benchmarks.bench.methods import checkpoint_row_name, method_from_checkpoint

        method = method_from_checkpoint(checkpoint_row_name(str(a.ckpt)), a.ckpt)
        a.detector = f"{method.name} ({a.ckpt})"
    else:
        (method,) = default_methods([a.detector])
    det = method.build("float32", "cpu", scanner.beam_angles(), scanner.scan_period)
    t0 = time.perf_counter()
    results = {}
    for s in STRIDES:
        dets = run_method(det, seqs, s, 0, lambda n: None)
        results[s] = Result(data.name, s, method, dets, score(dets, data.gt), 0.0)
    print(f"{a.detector} on {a.split} ({len(seqs)} recordings, {data.gt.num_frames} scored scans, strides "
          f"{STRIDES}): detections in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    rows = []
    keys = list(GRID)
    t0 = time.perf_counter()
    for values in itertools.product(*(GRID[k] for k in keys)):
        cfg = dataclasses.replace(TrackerConfig(), **dict(zip(keys, values)))
        hota = {s: estimate(track_result(results[s], data, cfg, scanner.scan_period))["HOTA"] for s in STRIDES}
        rows.append({**dict(zip(keys, values)), **{f"HOTA_s{s}": hota[s] for s in STRIDES},
                     "objective": float(np.mean(list(hota.values())))})
    rows.sort(key=lambda r: -r["objective"])
    print(f"{len(rows)} configurations tracked in {time.perf_counter() - t0:.0f} s; best first:")
    print("  " + "  ".join(f"{k:>12s}" for k in [*keys, *(f"HOTA_s{s}" for s in STRIDES), "objective"]))
    for r in rows[:12]:
        print("  " + "  ".join(f"{r[k]:12.3g}" for k in [*keys, *(f"HOTA_s{s}" for s in STRIDES), "objective"]))
    default = {k: getattr(TrackerConfig(), k) for k in keys}
    here = next((r for r in rows if all(r[k] == default[k] for k in keys)), None)
    if here is not None:
        print(f"the current defaults {default}: objective {here['objective']:.2f} "
              f"(rank {rows.index(here) + 1} of {len(rows)})")
    if a.json is not None:
        a.json.write_text(json.dumps({"detector": a.detector, "split": str(a.split), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
