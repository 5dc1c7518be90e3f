"""Tune the leg detector's parameters (:class:`detector.runtime.legs.LegParams`) with Optuna on a validation split.

Run (the commands that produced the shipped defaults, :data:`detector.runtime.legs.TUNED_WITH`)::

    crowdsim-generate data/legs --recordings 8 --scans 200 --split 0,1,0 --annotate all --robot mixed \\
        --scenarios hall,corridor,crossing,doorway,aisle --min-beams 0 --seed 5 --workers 1
    python -m benchmarks.tune_legs data/legs --split val --trials 200 --seed 0 [--json out.json]

Never point it at the bench suite: the suite is for scoring, and tuning on it would tune to it. The
objective is the bench's own: AP0.5 of the DROW protocol over every annotated scan of the split, persons
hit by fewer than ``--min-beams`` beams (default 3, as ``crowdsim-bench``) don't-care. Optuna's seeded TPE
sampler searches :data:`detector.runtime.legs.SEARCH_SPACE`; trial 0 is :data:`START` (fixed, so that rerunning the command
gives the same result whatever the current defaults). Single-threaded and deterministic for a given seed and data.
It prints the best AP0.5, that of trial 0 and of the current defaults, and the fields to paste into ``LegParams``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.bench.methods import Detections
from benchmarks.bench.scoring import ScoredTruth, score, scored_truth
from benchmarks.bench.suite import load_sequences
from crowdsim.sensor.scanner import get_scanner
from detector.runtime.legs import SEARCH_SPACE, LegParams, detect_legs


def objective_data(root: Path, split: str, min_beams: int):
    """The split's recordings, their annotated scans and the bench's ground truth of them."""
    seqs = load_sequences(root / split, with_beams=True)
    scans = [s.scans[s.annotated_rows] for s in seqs]
    return seqs, np.concatenate(scans), scored_truth(seqs, min_beams)


def ap_of(params: LegParams, scans: np.ndarray, gt: ScoredTruth, phi: np.ndarray, radius: float = 0.5) -> float:
    """AP at ``radius`` of the leg detector with ``params`` on ``scans (S, N)`` against ``gt``."""
    cos, sin, inc = np.cos(phi), np.sin(phi), float((phi[-1] - phi[0]) / (phi.size - 1))
    dets = Detections()
    for s in scans:
        dets.add(*detect_legs(s, cos, sin, inc, params))
    res = score(dets, gt)[radius].ap
    return -1.0 if res is None or math.isnan(res) else float(res)


#: trial 0 of every study, fixed here (not the current defaults) so that the command's result does not depend on
#: the defaults it produced: physically reasoned starting values (SPEC section 4; see LegParams)
START = {"jump_distance": 0.15, "min_leg_width": 0.02, "max_leg_width": 0.22, "leg_width": 0.12, "width_sigma": 0.06,
         "leg_curvature": 0.3, "curvature_sigma": 0.3, "max_concavity": 0.1, "sparse_weight": 0.3,
         "occluded_weight": 0.5, "center_offset": 0.045, "pair_distance": 0.5, "single_weight": 0.4,
         "max_blob_width": 0.32, "blob_weight": 0.4, "nms_radius": 0.4}


def tune(scans: np.ndarray, gt, phi: np.ndarray, trials: int, seed: int = 0):
    """Optuna TPE over :data:`SEARCH_SPACE` from :data:`START`; returns ``(best LegParams, study)``."""
    import optuna

    defaults = LegParams()

    def params_of(values: dict) -> LegParams:
        return dataclasses.replace(defaults, **values)

    def objective(trial: "optuna.Trial") -> float:
        values = {k: trial.suggest_float(k, lo, hi) for k, (lo, hi) in SEARCH_SPACE.items()}
        try:
            p = params_of(values)
        except ValueError:                  # an inconsistent combination (e.g. widths out of order)
            return -1.0
        return ap_of(p, scans, gt, phi)

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.TPESampler(seed=seed))
    study.enqueue_trial({k: START[k] for k in SEARCH_SPACE})
    def progress(study, trial) -> None:
        if (trial.number + 1) % 20 == 0:
            print(f"  trial {trial.number + 1}: best AP0.5 {100 * study.best_value:.2f}", flush=True)

    study.optimize(objective, n_trials=max(1, int(trials)), callbacks=[progress])
    return params_of(study.best_trial.params), study


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.tune_legs", description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path, help="a crowdsim-generate folder (annotate all)")
    ap.add_argument("--split", default="val")
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--min-beams", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None, help="write the best parameters and scores here")
    a = ap.parse_args(argv)
    if a.trials < 1 or a.min_beams < 0:
        print(f"tune_legs: error: --trials {a.trials} must be >= 1 and --min-beams {a.min_beams} >= 0", file=sys.stderr)
        return 2
    if "bench" in a.data.parts or "suite-v" in str(a.data):
        print(f"tune_legs: error: {a.data}: looks like the bench suite; tune on a validation split", file=sys.stderr)
        return 2
    try:
        seqs, scans, gt = objective_data(a.data, a.split, a.min_beams)
    except (ValueError, OSError) as e:
        print(f"tune_legs: error: {e}", file=sys.stderr)
        return 2
    phi = get_scanner("drow").beam_angles()
    if scans.shape[1] != phi.size:
        print(f"tune_legs: error: {a.data}: scans have {scans.shape[1]} beams, the DROW scanner {phi.size}", file=sys.stderr)
        return 2
    print(f"{len(seqs)} recordings, {len(scans)} annotated scans, {gt.num_counted} counted persons "
          f"(min beams {a.min_beams}); {a.trials} trials, seed {a.seed}")
    t0 = time.perf_counter()
    best, study = tune(scans, gt, phi, a.trials, a.seed)
    start_ap, default_ap = study.trials[0].value, ap_of(LegParams(), scans, gt, phi)
    print(f"best AP0.5 {100 * study.best_value:.2f} (trial {study.best_trial.number}; trial 0 {100 * start_ap:.2f}, "
          f"current defaults {100 * default_ap:.2f}) in {time.perf_counter() - t0:.0f} s; "
          f"AP0.3 {100 * ap_of(best, scans, gt, phi, 0.3):.2f}")
    changed = {k: round(v, 4) for k, v in best.to_dict().items() if v != getattr(LegParams(), k)}
    print("LegParams fields:", ", ".join(f"{k} = {v}" for k, v in changed.items()))
    if a.json:
        a.json.write_text(json.dumps({"best_ap_0.5": study.best_value, "start_ap_0.5": start_ap,
                                      "default_ap_0.5": default_ap,
                                      "trials": len(study.trials), "seed": a.seed, "params": best.to_dict(),
                                      "rounded": changed}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
