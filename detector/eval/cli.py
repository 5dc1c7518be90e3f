"""``crowdsim-eval``: score a detector checkpoint on a DROW-format split with the DROW protocol.

    crowdsim-eval DATA_DIR --split test --ckpt dr_spaam.pt --model DR-SPAAM --out results/
    crowdsim-eval DATA_DIR --ckpt drow5.pt --model DROW --stride 3 --out results/stride3
    crowdsim-eval DATA_DIR --ckpt dr_spaam.pt --tune-postprocess --trials 100 --out results/tuned

The streaming :class:`detector.Detector` runs over every recording. With temporal stride ``S``
(the paper's Table V: keep every S-th scan) and context ``K`` (``--context``), each annotated scan
``j`` is scored after a fresh sequence of the scans ``j - (K-1) S, ..., j - S, j`` (those that exist:
a recording's first annotated scans get fewer); this is the paper's protocol ("a temporal context of
10 past frames for each test scan", the default K for DR-SPAAM; DROW's default K is its T and
DROW3's 1). ``--context 0`` streams instead: the whole recording is fed in S interleaved sequences
(scans ``p, p + S, p + 2S, ...`` for each phase ``p``) and each annotated scan is scored with all of
its phase's previous scans as context, as a deployed detector would run.

Results: AP0.3, AP0.5, peak-F1 and EER (those two at 0.5 m, as in the paper) per recording and
overall (:mod:`detector.eval.evaluation`), printed as a table, written to ``OUT/results.json`` with the
precision-recall curves in ``OUT/curves.npz``, and plotted like the paper's Fig. 3 in
``OUT/pr_curve.png`` (0.5 m solid, 0.3 m dashed). ``--out`` is checked before the work: never the data set's
folder or inside it, never the checkpoint; an earlier run's files there are replaced only with ``--force``,
and a file of the same name that crowdsim-eval did not write never is. A run that fails leaves ``--out`` as it
found it.

``--tune-postprocess`` searches the DROW voting parameters (bin size, blur sigma, vote radius,
minimum score) with Optuna's seeded TPE sampler on the validation split (``--tune-split``),
maximising AP0.5 as the paper did with Hyperopt; the network runs once per split and every trial
only re-groups the cached predictions. The default voting configuration is always trial 0. The best
configuration is used on ``--split`` and written to the JSON under ``"postprocess"`` / ``"tuning"``.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from detector.eval.evaluation import EvalResult, evaluate_frames
from detector.eval.scored import ScoredRecording, read_scored
from detector.eval.streaming import RecordingPredictions, StreamTiming, detect_recordings, predict_recordings
from detector.data.jsonio import write_json_atomic
from detector.nets.postprocess import PostprocessConfig

__all__ = ["score_predictions", "tune_voting", "format_table", "plot_pr", "build_parser", "parse_args", "run", "main",
           "VOTING_BIN_SIZES"]

#: bin sizes the tuner may pick: each splits the default grid (30 m x 20 m) into whole bins
VOTING_BIN_SIZES = (0.05, 0.08, 0.1, 0.125, 0.2, 0.25)
DEFAULT_CONTEXT = {"DR-SPAAM": 10, "DROW3": 1}


# --------------------------------------------------------------------------------------------
# running the detector


def score_predictions(preds: Sequence[RecordingPredictions], detector, config: PostprocessConfig,
                      radii: Sequence[float] = (0.3, 0.5), frames_out: list | None = None
                      ) -> tuple[EvalResult, dict[str, EvalResult]]:
    """Group the cached predictions with ``config`` and evaluate overall and per recording (``frames_out``: gets
    every scored scan's ``(xy, cls)``, in order)."""
    per_rec: dict[str, list] = {}
    for rp in preds:
        frames = []
        for sp in rp.scans:
            xy, cls, _ = detector.postprocess_predictions(sp.scan, sp.pred_cls, sp.pred_reg, config)
            frames.append((xy, cls, sp.persons, sp.ignore))
        per_rec[rp.name] = frames
    if frames_out is not None:
        frames_out += [(f[0], f[1]) for frames in per_rec.values() for f in frames]
    overall = evaluate_frames([f for frames in per_rec.values() for f in frames], radii)
    return overall, {name: evaluate_frames(frames, radii) for name, frames in per_rec.items()}


# --------------------------------------------------------------------------------------------
# tuning the voting


def tune_voting(preds: Sequence[RecordingPredictions], detector, trials: int, seed: int = 0,
                base: PostprocessConfig | None = None) -> tuple[PostprocessConfig, dict[str, Any]]:
    """Optuna TPE search of the voting parameters maximising AP0.5 over ``preds``.

    Returns the best config and a JSON-ready summary (trials, best and default AP0.5, the search space).
    """
    import optuna

    base = dataclasses.replace(base or PostprocessConfig(), method="voting")
    space = {"bin_size": list(VOTING_BIN_SIZES), "blur_sigma": [0.0, 2.5], "vote_radius": [0.05, 0.6],
             "min_score": [1e-5, 0.5]}

    def config_of(params: dict[str, Any]) -> PostprocessConfig:
        return dataclasses.replace(base, bin_size=float(params["bin_size"]), blur_sigma=float(params["blur_sigma"]),
                                   vote_radius=float(params["vote_radius"]), min_score=float(params["min_score"]))

    def objective(trial: "optuna.Trial") -> float:
        params = {"bin_size": trial.suggest_categorical("bin_size", space["bin_size"]),
                  "blur_sigma": trial.suggest_float("blur_sigma", *space["blur_sigma"]),
                  "vote_radius": trial.suggest_float("vote_radius", *space["vote_radius"]),
                  "min_score": trial.suggest_float("min_score", *space["min_score"], log=True)}
        ap = score_predictions(preds, detector, config_of(params), radii=(0.5,))[0][0.5].ap
        return -1.0 if ap is None or math.isnan(ap) else float(ap)

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.TPESampler(seed=seed))
    default = PostprocessConfig(method="voting")
    study.enqueue_trial({"bin_size": default.bin_size, "blur_sigma": default.blur_sigma,
                         "vote_radius": default.vote_radius, "min_score": default.min_score})
    study.optimize(objective, n_trials=max(1, int(trials)))
    best = config_of(study.best_trial.params)
    summary = {"trials": len(study.trials), "seed": seed, "best_ap_0_5": float(study.best_value),
               "default_voting_ap_0_5": float(study.trials[0].value), "best_trial": study.best_trial.number,
               "best_params": dict(study.best_trial.params), "search_space": space}
    return best, summary


# --------------------------------------------------------------------------------------------
# output


def _fmt(v: float | None) -> str:
    return "   -  " if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:6.1f}"


def format_table(overall: EvalResult, per_rec: dict[str, EvalResult], counts: dict[str, int]) -> str:
    """A text table: per recording and overall AP0.3, AP0.5, peak-F1 and EER (0.5 m), in percent."""
    names = list(per_rec)
    w = max([len("recording"), len("overall")] + [len(n) for n in names])
    head = f"{'recording':<{w}}  {'scans':>6}  {'GT':>6}  {'AP0.3':>6}  {'AP0.5':>6}  {'p-F1':>6}  {'EER':>6}"
    lines = [head, "-" * len(head)]

    def row(name: str, res: EvalResult, n: int) -> str:
        r3, r5 = res[0.3], res[0.5]
        return (f"{name:<{w}}  {n:>6d}  {r5.num_gt:>6d}  {_fmt(r3.ap)}  {_fmt(r5.ap)}  {_fmt(r5.peak_f1)}  "
                f"{_fmt(r5.eer)}")

    for n in names:
        lines.append(row(n, per_rec[n], counts[n]))
    lines.append("-" * len(head))
    lines.append(row("overall", overall, sum(counts.values())))
    return "\n".join(lines)


def plot_pr(overall: EvalResult, path: Path, label: str) -> None:
    """Precision over recall at 0.5 m (solid) and 0.3 m (dashed), like the paper's Fig. 3."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 5), dpi=120)
    ax.plot([0, 1], [0, 1], color="gray", linestyle="--", linewidth=0.8)
    for radius, style in ((0.5, "-"), (0.3, "--")):
        r = overall[radius]
        c = r.curve
        if c.num_dets and c.num_gt:
            ax.plot(c.recalls, c.precisions, style, color="C0", linewidth=2 if style == "-" else 1.2,
                    label=f"{label} {radius:g} m (AP {100 * r.ap:.1f})")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("Recall")
    ax.set_ylabel("Precision")
    ax.grid(True, linewidth=0.3)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, format="png", metadata={"Software": PROG})    # how a later --force tells it is ours
    plt.close(fig)


# --------------------------------------------------------------------------------------------
# the command


PROG = "crowdsim-eval"
#: the largest value of each size-like option, checked before the work (the message gives it)
LIMITS = {
    "--stride": 1_000,          # 80 s between the scans of a DROW stream
    "--context": 1_000,         # scans per fresh sequence: each annotated scan costs this many network calls
    "--burn-in": 1_000_000,     # rows: crowdsim-generate's longest recording
    "--min-beams": 100_000,     # beams on one person: more than any scanner has
    "--trials": 100_000,
    "--seed": 2**32 - 1,        # the tuner's numpy seed
    "--num-scans": 100,         # DROW's T (the paper's: 5)
    "--window-size": 1_001,     # DR-SPAAM's attention window, in cutouts
}
#: the ``"format"`` of ``results.json``: how a later run tells an earlier run's file (``--force``) from a user's
FORMAT = f"{PROG}/1"


def build_parser() -> argparse.ArgumentParser:
    from detector.cli import ArgumentParser

    p = ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0].replace("``", ""))
    p.add_argument("data_dir", help="DROW-format dataset root")
    p.add_argument("--split", default="test", help="the split to score")
    p.add_argument("--ckpt", default=None, help="checkpoint ({'model_state': ...}: published or ours)")
    p.add_argument("--detector", default=None, metavar="[NAME=]TARGET",
                   help="instead of --ckpt, any detector (detector.runtime.protocol): package.module:factory, an installed "
                        "'crowdsim.detectors' entry point or a built-in name (DR-SPAAM, DROW3, DROW, legs)")
    p.add_argument("--detector-arg", action="append", default=[], metavar="NAME:key=value",
                   help="keyword argument of the --detector factory (value: a JSON literal, else a string)")
    p.add_argument("--model", default="DR-SPAAM", help="DR-SPAAM, DROW3 or DROW")
    p.add_argument("--num-scans", type=int, default=None, help="DROW: scans fused (default: checkpoint's, else 5)")
    p.add_argument("--window-size", type=int, default=None, help="DR-SPAAM window (default: checkpoint's, else 17)")
    p.add_argument("--stride", type=int, default=1, help="temporal stride: use every S-th scan")
    p.add_argument("--context", type=int, default=None,
                   help="scans per fresh sequence, the scored one included; 0: stream whole recordings "
                        "(default: 10 DR-SPAAM, T for DROW, 1 DROW3)")
    p.add_argument("--burn-in", type=int, default=0,
                   help="annotated scans in each recording's first N rows are streamed but not scored (crowdsim-bench "
                        "burns in 4 x its largest stride: pass the same N, with --context 0, to get its AP)")
    p.add_argument("--min-beams", type=int, default=None,
                   help="persons hit by fewer beams are don't-care, from the crowdsim label sidecars (default: 3 "
                        "where every recording has one, as crowdsim-bench; 0 otherwise, e.g. real DROW: everyone "
                        "counts)")
    p.add_argument("--out", required=True, help="output folder (results.json, curves.npz, pr_curve.png)")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier crowdsim-eval run's results in --out (never files it did not write)")
    p.add_argument("--postprocess", choices=["nms", "voting"], default="nms", help="grouping (when not tuned)")
    p.add_argument("--tune-postprocess", action="store_true", help="tune the voting on --tune-split with Optuna")
    p.add_argument("--tune-split", default="val", help="the split the voting is tuned on")
    p.add_argument("--trials", type=int, default=50, help="tuning trials")
    p.add_argument("--seed", type=int, default=0, help="seed of the tuner")
    p.add_argument("--device", default="cpu", help="torch device: cpu or cuda")
    p.add_argument("--precision", choices=["float32", "bfloat16", "fp32", "bf16"], default="float32",
                   help="the network's arithmetic (bfloat16: autocast; fast only with bf16 units or a GPU)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _scan_period(rec) -> float:
    """Seconds between scans of a DROW-format recording (the median step of its times; DROW's 0.08 s without)."""
    t = np.asarray(rec.times, np.float64) if getattr(rec, "times", None) is not None else np.zeros(0)
    step = np.diff(t)
    step = step[np.isfinite(step) & (step > 0)]
    return float(np.median(step)) if step.size else 0.08


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse and check every option, the data set and the output folder, without loading a network.

    Raises:
        ValueError (UsageError, DatasetError): naming the option or the file and the value.
    """
    from detector.cli import (UsageError, check_input_file, check_int, check_not_input, check_output_dir,
                              check_replaceable)
    from detector.runtime.modelfile import canonical_model_name
    from detector.runtime.detector import parse_device
    from detector.data.drow import list_recordings
    from detector.data.manifest import check_dataset

    a = build_parser().parse_args(argv)
    if (a.ckpt is None) == (a.detector is None):
        raise UsageError("give exactly one of --ckpt CKPT and --detector [NAME=]TARGET")
    if a.detector is None and a.detector_arg:
        raise UsageError("--detector-arg needs --detector")
    if a.detector is not None and a.tune_postprocess:
        raise UsageError("--tune-postprocess re-groups a network's cached raw predictions: it needs --ckpt, "
                         "not --detector")
    try:
        a.model = canonical_model_name(a.model)
    except ValueError as e:
        raise UsageError(f"--model = {a.model!r}: {e}") from None
    check_int("--stride", a.stride, lo=1, hi=LIMITS["--stride"])
    check_int("--burn-in", a.burn_in, lo=0, hi=LIMITS["--burn-in"])
    if a.min_beams is not None:
        check_int("--min-beams", a.min_beams, lo=0, hi=LIMITS["--min-beams"])
    check_int("--trials", a.trials, lo=1, hi=LIMITS["--trials"])
    check_int("--seed", a.seed, lo=0, hi=LIMITS["--seed"])
    for opt, v in (("--num-scans", a.num_scans), ("--window-size", a.window_size)):
        if v is not None:
            check_int(opt, v, lo=1, hi=LIMITS[opt])
    if a.context is not None:
        check_int("--context", a.context, lo=0, hi=LIMITS["--context"])
    try:
        parse_device(a.device)
    except ValueError as e:
        raise UsageError(f"--device = {a.device!r}: {e}") from None
    if a.ckpt is not None:
        check_input_file("--ckpt", a.ckpt)
    else:
        from detector.runtime.protocol import DetectorError, parse_detector_arg, parse_detector_option, resolve

        name, target = parse_detector_option(a.detector)
        try:
            resolve(target)         # an unknown name is bad input; a plug-in that fails to build is exit 1
        except DetectorError as e:
            raise UsageError(f"--detector = {a.detector!r}: {e}") from None
        for text in a.detector_arg:
            if parse_detector_arg(text)[0] != name:
                raise UsageError(f"--detector-arg = {text!r}: the detector is named {name!r}")
    root = Path(a.data_dir)
    if not root.is_dir():
        raise UsageError(f"DATA_DIR = {a.data_dir!r}: no such folder")
    splits = [a.split] + ([a.tune_split] if a.tune_postprocess else [])
    check_dataset(root, splits)    # first: an unfinished or damaged generated data set says what is missing
    for opt, split in zip(("--split", "--tune-split"), splits):
        if not (root / split).is_dir() or not list_recordings(root / split):
            raise UsageError(f"{opt} = {split!r}: no recordings (*.bag.csv) in {root / split}")
    check_output_dir("--out", a.out)
    check_not_input("--out", a.out, [a.ckpt] if a.ckpt is not None else [], folders=[root])
    for name, ours in _output_files().items():
        f = Path(a.out) / name
        check_not_input("--out", f, [a.ckpt] if a.ckpt is not None else [])
        check_replaceable("--out", f, force=a.force, ours=ours, prog=PROG)
    return a


def _ours_npz(p: Path) -> bool:
    """``curves.npz`` as :func:`_write_outputs` writes it: precision, recall and threshold arrays per radius."""
    with np.load(p, allow_pickle=False) as z:
        names = set(z.files)
    return bool(names) and all(re.fullmatch(r"r\d+_(precisions|recalls|thresholds)", n) for n in names)


def _ours_png(p: Path) -> bool:
    """``pr_curve.png`` as :func:`plot_pr` writes it: a PNG whose ``Software`` text names crowdsim-eval."""
    from PIL import Image

    with Image.open(p) as im:
        return im.format == "PNG" and str(im.info.get("Software", "")).startswith(PROG)


def _ours_csv(p: Path) -> bool:
    """``breakdown.csv`` as :func:`detector.eval.breakdown.write_breakdown_csv` writes it: its header line."""
    from detector.eval.breakdown import BREAKDOWN_KEYS

    with open(p, encoding="utf-8", newline="") as f:
        return f.readline().rstrip("\r\n") == ",".join(BREAKDOWN_KEYS)


def _output_files() -> dict[str, Any]:
    """The files of ``--out``, each with how to tell an earlier run's (replaced with ``--force``) from a user's."""
    from detector.cli import json_written_by

    return {"results.json": json_written_by(PROG), "curves.npz": _ours_npz, "pr_curve.png": _ours_png,
            "breakdown.csv": _ours_csv}


def run(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """``crowdsim-eval`` as a function; returns the JSON dict it writes. A failure (Ctrl-C included) removes
    what it started writing in ``--out`` (and the folder, if it made it)."""
    from detector.cli import Outputs

    a = parse_args(argv)
    with Outputs() as made:
        made.probe("--out", Path(a.out) / "results.json")     # a folder that cannot take the files: before the work
        return _evaluate(a, made)


def _evaluate(a: argparse.Namespace, made) -> dict[str, Any]:
    """:func:`run` once the options are checked and ``--out`` is probed."""
    from detector.cli import torch_summary
    from detector.runtime.detector import Detector
    from detector.data.drow import laser_phi, list_recordings

    model = a.model
    root, out = Path(a.data_dir), Path(a.out)
    recs, min_beams = _scored_recordings(a, list_recordings(root / a.split), a.split)
    if a.detector is not None:
        return _run_protocol(a, root, out, recs, min_beams, made)
    num_beams = recs[0].scans.shape[1]
    det = Detector(a.ckpt, model=model, num_scans=a.num_scans, window_size=a.window_size, device=a.device,
                   beam_angles=laser_phi(num_beams), precision=a.precision)
    context = a.context if a.context is not None else DEFAULT_CONTEXT.get(model, det.num_scans)
    progress = not a.no_progress
    t0 = time.perf_counter()
    precision = str(det.dtype).replace("torch.", "")
    print(f"{PROG}: {det.name} ({Path(a.ckpt).name}) in {precision} on {torch_summary(det.device)}; "
          f"{root / a.split}: {len(recs)} recordings; stride {a.stride}, context {context}, burn-in {a.burn_in}, "
          f"{_rule(min_beams)}, "
          f"{'voting tuned on ' + a.tune_split if a.tune_postprocess else a.postprocess}", flush=True)

    config = PostprocessConfig(method=a.postprocess)
    tuning = None
    if a.tune_postprocess:
        val_recs = _scored_recordings(a, list_recordings(root / a.tune_split), a.tune_split)[0]
        val_preds = predict_recordings(det, val_recs, a.stride, context, progress, a.tune_split)
        config, tuning = tune_voting(val_preds, det, a.trials, seed=a.seed)
        tuning["split"] = a.tune_split
        print(f"tuned voting on {a.tune_split} ({tuning['trials']} trials): AP0.5 {100 * tuning['best_ap_0_5']:.1f} "
              f"(default voting {100 * tuning['default_voting_ap_0_5']:.1f}) with {tuning['best_params']}")

    preds = predict_recordings(det, recs, a.stride, context, progress, a.split)
    frames: list = []
    overall, per_rec = score_predictions(preds, det, config, frames_out=frames)
    counts = {rp.name: len(rp.scans) for rp in preds}
    table = format_table(overall, per_rec, counts)
    print(f"{det.name} on {root / a.split}: stride {a.stride}, context {context}, {config.method}")
    print(table)

    result = {
        "format": FORMAT, "model": model, "ckpt": str(a.ckpt), "data_dir": str(root), "split": a.split, "stride": a.stride,
        "context": context, "burn_in": a.burn_in, "min_beams": min_beams,
        "num_scans": det.num_scans, "window_size": det.window_size,
        "precision": precision, "device": str(det.device),
        "postprocess": dataclasses.asdict(config), "tuning": tuning,
        "num_recordings": len(preds), "num_annotated_scans": sum(counts.values()),
        "overall": overall.to_dict(),
        "recordings": {n: {"num_annotated_scans": counts[n], **r.to_dict()} for n, r in per_rec.items()},
        "seconds": time.perf_counter() - t0,
    }
    result["breakdown"] = _breakdown(a, recs, frames, overall, det.name, out)
    _write_outputs(out, result, overall, model, made)
    return result


class _DetectorFailed(Exception):
    """The --detector could not be built or failed on a scan (exit status 1, not a usage error)."""


def _rule(min_beams: int) -> str:
    return f"persons hit by fewer than {min_beams} beams don't care" if min_beams else "every person counts"


def _scored_recordings(a, paths: list, split: str) -> tuple[list[ScoredRecording], int]:
    """The split's recordings with what a score counts (:mod:`detector.eval.scored`: ``--burn-in``, and
    ``--min-beams``' don't-care persons), and the ``--min-beams`` rule applied.

    Raises:
        UsageError: ``--min-beams`` > 0 on recordings without the crowdsim label sidecar's beam counts.
    """
    from detector.cli import UsageError
    from detector.eval.evaluation import DEFAULT_MIN_BEAMS
    from detector.eval.scored import dont_care

    recs = read_scored(paths, burn_in=a.burn_in)
    missing = [r.name for r in recs if r.beams is None]
    min_beams = a.min_beams if a.min_beams is not None else (0 if missing else DEFAULT_MIN_BEAMS)
    if min_beams and missing:
        raise UsageError(f"--min-beams = {min_beams}: {split}/{missing[0]}.bag has no crowdsim label sidecar with "
                         f"beam counts ({len(missing)} of {len(recs)} recordings); --min-beams 0 counts everyone")
    if not any(len(r.rows) for r in recs):
        raise UsageError(f"--burn-in = {a.burn_in}: no annotated scan of {split} is left to score")
    recs = [dataclasses.replace(r, ignore=[dont_care(b, len(p), min_beams) for b, p in zip(r.beams, r.persons)])
            if min_beams else r for r in recs]
    return recs, min_beams


def _run_protocol(a, root: Path, out: Path, recs: list, min_beams: int, made) -> dict[str, Any]:
    """``crowdsim-eval --detector``: any :mod:`detector.runtime.protocol` detector, its detections scored directly."""
    from detector.data.drow import laser_phi
    from detector.runtime.protocol import DetectorError, DetectorSpec, parse_detector_arg, parse_detector_option, resolve

    name, target = parse_detector_option(a.detector)
    resolve(target)
    kwargs: dict[str, Any] = {}
    for text in a.detector_arg:
        n, key, value = parse_detector_arg(text)
        if n != name:
            raise ValueError(f"--detector-arg {text!r}: the detector is named {name!r}")
        kwargs[key] = value
    spec = DetectorSpec(name, target, kwargs)
    network = target in ("DR-SPAAM", "DROW3", "DROW") or target.startswith("ckpt:")
    extra = {"precision": a.precision, "device": a.device} if network else {}
    if a.context is not None and a.context < 0:
        raise ValueError(f"--context {a.context} must be >= 0")
    t0 = time.perf_counter()
    timing = StreamTiming()
    try:
        det = spec.build(laser_phi(recs[0].scans.shape[1]), _scan_period(recs[0]), **extra)
        # default context: DROW's own T, else the paper's 10 scans (enough for any temporal detector)
        context = a.context if a.context is not None else DEFAULT_CONTEXT.get(target, getattr(det.det, "num_scans", 10))
        dets = detect_recordings(det, recs, a.stride, context, timing=timing)
    except DetectorError as e:
        raise _DetectorFailed(str(e)) from e
    per_rec = {rec.name: evaluate_frames([(xy, sc, rec.persons[i], rec.ignore[i]) for i, (xy, sc) in enumerate(d)])
               for rec, d in zip(recs, dets)}
    overall = evaluate_frames([(xy, sc, rec.persons[i], rec.ignore[i]) for rec, d in zip(recs, dets)
                               for i, (xy, sc) in enumerate(d)])
    counts = {rec.name: len(d) for rec, d in zip(recs, dets)}
    print(f"{name} ({resolve(target)}) on {root / a.split}: stride {a.stride}, context {context}, burn-in "
          f"{a.burn_in}, {_rule(min_beams)}")
    print(format_table(overall, per_rec, counts))
    result = {
        "format": FORMAT, "model": name, "detector": resolve(target), "detector_args": kwargs, "ckpt": None, "data_dir": str(root),
        "split": a.split, "stride": a.stride, "context": context, "burn_in": a.burn_in, "min_beams": min_beams,
        "num_recordings": len(recs), "num_annotated_scans": sum(counts.values()),
        "fps": timing.calls / timing.seconds if timing.seconds > 0 else None,
        "overall": overall.to_dict(),
        "recordings": {n: {"num_annotated_scans": counts[n], **r.to_dict()} for n, r in per_rec.items()},
        "seconds": time.perf_counter() - t0,
    }
    result["breakdown"] = _breakdown(a, recs, [f for d in dets for f in d], overall, name, out)
    _write_outputs(out, result, overall, name, made)
    return result


#: the breakdowns' bootstrap: crowdsim-bench's default resamples and seed, so both give the same intervals
BREAKDOWN_RESAMPLES, BREAKDOWN_SEED = 1000, 0


def _breakdown(a, recs: Sequence[ScoredRecording], frames: list, overall: EvalResult, name: str,
               out: Path) -> list[dict] | None:
    """On a simulated folder (crowdsim label sidecars with the per-agent truth): the exact-truth breakdowns of
    :mod:`detector.eval.breakdown`, the same as crowdsim-bench's for the same folder, detector, stride, burn-in and
    don't-care rule, printed in summary; the rows go to results.json and ``OUT/breakdown.csv``. None elsewhere
    (real DROW)."""
    from detector.data.drow import laser_phi
    from detector.eval.breakdown import Run, Scored, breakdown_rows, format_breakdown
    from detector.eval.intervals import resample_counts

    if not recs or any(r.truth is None for r in recs):
        return None
    view = Scored(a.split, recs, [p for r in recs for p in r.persons], [g for r in recs for g in r.ignore],
                  np.concatenate([np.full(len(r.persons), k, np.int64) for k, r in enumerate(recs)]))
    run = Run(name, a.stride, [np.asarray(f[0], np.float64).reshape(-1, 2) for f in frames],
              [np.asarray(f[1], np.float64).reshape(-1) for f in frames], overall[0.5].curve)
    counts = resample_counts(len(recs), BREAKDOWN_RESAMPLES, BREAKDOWN_SEED)
    rows, _, _ = breakdown_rows(view, [run], [a.stride], counts, laser_phi(recs[0].scans.shape[1]), simulated=True)
    print(format_breakdown(rows))
    return rows


def _write_outputs(out: Path, result: dict[str, Any], overall: EvalResult, label: str, made) -> None:
    """The files, each written to a temporary and renamed (so a replaced file is the old or the new one),
    ``results.json`` last; ``made`` (:class:`detector.cli.Outputs`) removes the new ones if this fails."""
    made.folder(out)
    curves = {}
    for r in overall.results:
        tag = f"r{r.radius:g}".replace(".", "")
        curves.update({f"{tag}_precisions": r.curve.precisions, f"{tag}_recalls": r.curve.recalls,
                       f"{tag}_thresholds": r.curve.thresholds})
    tmps = {name: out / f".{name}.{os.getpid()}.tmp" for name in ("curves.npz", "pr_curve.png")}
    try:
        with open(tmps["curves.npz"], "wb") as f:
            np.savez_compressed(f, **curves)
        plot_pr(overall, tmps["pr_curve.png"], label)
        for name, tmp in tmps.items():
            os.replace(tmp, made.add(out / name))
        if result.get("breakdown"):              # a simulated folder: the exact-truth breakdowns (atomic too)
            from detector.eval.breakdown import write_breakdown_csv

            write_breakdown_csv(made.add(out / "breakdown.csv"), result["breakdown"])
        else:                                    # an earlier run's (checked ours under --force): never left stale
            (out / "breakdown.csv").unlink(missing_ok=True)
        write_json_atomic(made.add(out / "results.json"), result)
    finally:
        for tmp in tmps.values():
            tmp.unlink(missing_ok=True)
    extra = f", {out / 'breakdown.csv'}" if result.get("breakdown") else ""
    print(f"wrote {out / 'results.json'}, {out / 'curves.npz'}, {out / 'pr_curve.png'}{extra}")


def main(argv: Sequence[str] | None = None) -> int:
    from detector.cli import run_main

    def body(argv) -> int:
        try:
            run(argv)
        except _DetectorFailed as e:          # the detector itself failed: not a usage error
            print(f"{PROG}: {e}", file=sys.stderr)
            return 1
        return 0

    return run_main(PROG, body, argv, interrupted="nothing was written to --out")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
