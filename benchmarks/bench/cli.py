"""``crowdsim-bench``: sampling-rate robustness of person detectors against exact ground truth.

    crowdsim-bench --stride 3                 # stride 1 and 3 on the default suite (DROW-like scenes)
    crowdsim-bench --strides 1,2,3,4,5        # the paper's Table V
    crowdsim-bench --stride 3 --suite large   # tighter intervals (see SUITES); --suite crowd: the crowd presets
    crowdsim-bench --stride 3 --suite data/my_scenes   # your own: crowdsim-generate data/my_scenes --annotate all
    crowdsim-bench --stride 3 --drow-dir ~/data/DROW-v2     # ... beside the real DROW test split
    crowdsim-bench --stride 3 --ckpt mine=runs/dr_spaam.pt  # add your own checkpoint (or .onnx model) as a row
    crowdsim-bench --stride 3 --detector mine=my_pkg.det:make --detector-arg mine:threshold=0.3   # any detector
    crowdsim-bench --list-detectors                          # built-ins and installed crowdsim.detectors plug-ins
    crowdsim-bench --stride 3 --detections dets.parquet      # every detection and person with its exact attributes
    crowdsim-bench --stride 3 --precision int8               # ONNX Runtime's int8 networks (about 3x faster)
    crowdsim-bench --strides 1,3 --suite large --recordings 200 --ray   # a prefix of the large suite, on Ray
    crowdsim-bench --stride 3 --track --tracks tracks/      # tracking: HOTA, AssA, IDF1, velocity error (suite track)

What it measures (the paper's Table V, on simulated data): a scanner running at 1/s of its rate
delivers every s-th scan. For each stride s the detectors see exactly that stream:

* the simulated suite has every scan labelled from the exact ground truth: a built-in suite (``--suite``
  ``default``, ``large`` or ``crowd``: :data:`benchmarks.bench.suite.SUITES`, simulated once with
  ``crowdsim-generate`` and cached on disk) or a folder a user made with ``crowdsim-generate --annotate all``
  (:func:`benchmarks.bench.suite.open_suite`), read and scored the same way
  (:func:`benchmarks.bench.suite.suite_sequences`). At stride s each recording splits into the s
  interleaved streams with offsets 0..s-1, which together cover every scan once, so the *same* scans
  are scored at every stride, each in the every-s-th stream that ends at it. DR-SPAAM carries its
  template along the stream, DROW3 sees single scans, DROW (T=5) the last five scans of the stream.
  Each recording is burned in once, at the largest stride run: its first ``4 x max(strides)`` scans
  (:func:`benchmarks.bench.suite.burn_in_for`) are streamed but never scored, at any stride, so that every
  scored scan has four earlier scans in its stream at every stride; every scan after them is scored.
* the real DROW test split (``--drow-dir``) is annotated sparsely, so each annotated scan is scored
  with the scans before it at stride s as its context (:data:`detector.eval.cli.DEFAULT_CONTEXT` scans,
  or DROW's own T: enough to fill DROW's buffer and to warm DR-SPAAM's template), as the paper did.

Scoring is the DROW protocol (:mod:`detector.eval.evaluation`) at 0.3 m and 0.5 m. Persons hit by fewer
than ``--min-beams`` beams cannot be seen at all; they are "don't care" through the evaluation's
ignore mask (never missed, and a detection on them is neither right nor wrong). ``--min-beams 0`` is
the plain DROW rule where everyone counts. Real DROW has no beam counts, so there everyone counts.
As in DROW's person evaluation, only persons are ground truth: walker and wheelchair users are
neither targets nor don't-care (the shipped detectors are trained to leave them out).

Every row is a :mod:`detector.runtime.protocol` detector (the shipped networks and the leg detector included), run
through :func:`detector.eval.streaming.detect_recordings`: ``reset()`` per stream, ``observe()`` for unscored
scans, ``__call__`` for scored ones, or the batched ``detect_streams`` when the detector has it. FPS is scored
scans per second of detector time (the whole call: cutout, network, post-processing); context and unscored
scans are not timed. A detector that fails (import, factory, a wrong or non-finite output, an exception) is
reported in one line, its rows are marked ``"status": "failed"`` and the exit status is 1.

Where and why (:mod:`benchmarks.bench.breakdown`): for every result, recall at the method's peak-F1 threshold
and AP0.5 by bins of the simulator's exact truth (distance, beams, occlusion, speed and activity, company,
the motion between two scans of the stream at that stride, the robot's motion), with intervals on the same
resamples, and the false positives by what the beams around them hit; a summary of the bins where the
methods differ most is printed, everything is in ``results.json`` and ``breakdown.csv``, and ``--detections
FILE.parquet`` writes every scored detection and person with these attributes.

Outputs in ``--out``: ``results.json``, ``results.csv``, ``breakdown.csv``, ``pr_stride<s>.png``
(precision-recall at 0.5 m, one curve per method), ``recall_by_distance.png`` and ``recall_by_motion.png``
(one line per method and stride, with intervals), and with ``--rerun FILE.rrd`` a recording of the scans,
the ground truth and every method's detections.

Tracking (``--track``, :mod:`benchmarks.bench.tracking`): every method's detections are tracked by the
tracking-by-detection baseline (:mod:`detector.track.kalman`: a constant-velocity Kalman filter per person,
Hungarian assignment, ``dt`` the stream's real time between scans) on every stream and scored against the
simulator's exact identities and velocities by ``trackeval`` (HOTA, DetA, AssA, LocA, MOTA, IDF1, ID switches)
and the velocity error, with intervals over recordings and paired differences from stride 1; ``tracking_hota.png``
plots HOTA against stride. Tracks need streams of many scans: without ``--suite`` it runs on the built-in
``track`` suite (12 recordings of 48 scans: 12 scored scans in each stream at stride 3, where the default
suite's streams hold 6 or 7). ``--tracks DIR`` writes every stream's tracks and ground truth as CSV.

``--backend onnxruntime`` runs the network rows with ONNX Runtime (float32), ``--precision int8`` its int8
models (calibrated on a small data set of their own), rows marked ``[onnx]`` / ``[int8]``. ``--ray
[ADDRESS]`` shards the detectors' work over a Ray cluster (:mod:`benchmarks.bench.cluster`); the merged
results equal a local run's.

The modules, each importing only those above it: :mod:`benchmarks.bench.suite` (the suites and the
recordings they stream), :mod:`benchmarks.bench.methods` (the rows and their detections),
:mod:`benchmarks.bench.cluster` (the same detections on Ray), :mod:`benchmarks.bench.scoring` (ground truth,
scores, intervals), :mod:`benchmarks.bench.breakdown` (the scores by the exact truth),
:mod:`benchmarks.bench.outputs` (the printout and the files) and this one (the command line, and the run:
:func:`_run`).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Sequence

from tqdm import tqdm

from benchmarks.bench.methods import (BACKENDS, CALIBRATION_SCANS, PRECISIONS, Method, checkpoint_row_name,
                                      default_methods, drow_context, execution_of, list_detectors,
                                      method_from_checkpoint, methods_from_options, onnx_method, run_method, scans_fed)
from benchmarks.bench.outputs import (breakdown_plot_path, format_differences, format_table, format_times, header,
                                      plot_path, plot_pr, record_rerun, result_row, results_info, row_label,
                                      side_by_side, write_detections, write_results)
from detector.eval.breakdown import format_breakdown, plot_breakdown, write_breakdown_csv
from benchmarks.bench.scoring import Dataset, Result, bootstrap_samples, paired_differences, score, score_intervals
from benchmarks.bench.suite import (BURN_IN_PER_STRIDE, DEFAULT_SUITE, MIN_RECORDINGS, PROG, SUITES, Suite,
                                    burn_in_for, default_cache_dir, first_recordings, load_sequences, note,
                                    open_suite, suite_sequences)
from crowdsim.sensor.scanner import get_scanner
from detector.cli import (ArgumentParser, UsageError, check_int, check_new_output_file, check_not_input,
                          check_output_dir, check_replaceable, json_written_by, parse_int_list, run_main)
from detector.data.manifest import check_dataset
from detector.eval.evaluation import DEFAULT_MIN_BEAMS
from detector.runtime.protocol import ENTRY_POINT_GROUP, CheckedDetector, DetectorError, is_stateless
from detector.track.kalman import TrackerConfig
from benchmarks.bench.tracking import (can_track, format_tracking, plot_hota, track_result, tracking_differences,
                                       tracking_rows, write_tracks)

#: the built-in suite of ``--track`` without ``--suite``
TRACK_SUITE = "track"
#: the marker file of a ``--tracks`` folder (what ``--force`` may replace)
TRACKS_MARKER = ".crowdsim-bench-tracks"


# ----------------------------------------------------------------------------------------------
# the command line
# ----------------------------------------------------------------------------------------------
def _suite_help() -> str:
    return ("the simulated recordings to score (every scan after --burn-in, at every stride). A built-in suite, "
            "simulated once into --cache: " + "; ".join(s.describe() for s in SUITES.values())
            + ". Or a folder made by crowdsim-generate --annotate all (your own scenes): its root (with "
            "manifest.json: every recording its manifest lists, all splits) or one split folder (that split's), "
            "streamed and scored exactly like a built-in suite; refused if unfinished or altered, not --annotate "
            f"all, or not the DROW scanner's beams and rate; fewer than {MIN_RECORDINGS} recordings: a warning "
            f"(wide intervals). Default: {DEFAULT_SUITE}")


#: the largest value of each size-like option, checked before any work (one line naming the option and the bound)
LIMITS = {"--stride": 1_000, "--bootstrap": 100_000, "--seed": 2**32 - 1, "--burn-in": 1_000_000,
          "--min-beams": 100_000, "--recordings": 1_000_000, "--max-scans": 1_000_000, "--threads": 1_024}
#: the files a run writes into --out; any of them there means an earlier run's folder (or a user's)
OUT_FILES = ("results.json", "results.csv", "breakdown.csv")
#: the ``"format"`` of results.json: how a later run tells an earlier run's folder (``--force``) from a user's
FORMAT = f"{PROG}/1"


def _parser() -> argparse.ArgumentParser:
    """The options. ``--strides``, ``--suite`` and ``--methods`` keep their text in ``strides_text``,
    ``suite_text`` and ``methods_text``; :func:`parse_args` adds what they mean."""
    p = ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0].replace("``", ""))
    p.add_argument("--stride", type=int, default=3, help="temporal stride to test (stride 1 is always added)")
    p.add_argument("--strides", dest="strides_text", metavar="STRIDES", default=None,
                   help="comma-separated strides, e.g. 1,2,3,4,5 (overrides --stride)")
    p.add_argument("--out", type=Path, default=Path("bench_out"), help="folder for results.json/.csv and plots")
    p.add_argument("--suite", dest="suite_text", default=None, metavar="NAME_OR_PATH", help=_suite_help())
    p.add_argument("--cache", type=Path, default=None,
                   help="where the built-in suites are cached (default: $CROWDSIM_CACHE, else ~/.cache/crowdsim)")
    p.add_argument("--min-beams", type=int, default=DEFAULT_MIN_BEAMS,
                   help="persons hit by fewer beams are don't-care (0: the plain DROW rule, everyone counts)")
    p.add_argument("--drow-dir", type=Path, default=None, help="real DROW data set root (its --drow-split is scored)")
    p.add_argument("--drow-split", default="test", help="the split of --drow-dir to score")
    p.add_argument("--no-sim", action="store_true", help="skip the simulated suite (only with --drow-dir)")
    p.add_argument("--ckpt", action="append", default=[], metavar="[NAME=]PATH",
                   help="add a checkpoint as a row (without NAME: the name in its metadata, e.g. DR-AM)")
    p.add_argument("--detector", action="append", default=[], metavar="NAME=TARGET",
                   help="add any detector as a row: TARGET is package.module:factory, an installed "
                        f"'{ENTRY_POINT_GROUP}' entry point or a built-in name (see --list-detectors)")
    p.add_argument("--detector-arg", action="append", default=[], metavar="NAME:key=value",
                   help="keyword argument of --detector NAME's factory (value: a JSON literal, else a string)")
    p.add_argument("--list-detectors", action="store_true", help="list the built-in and installed detectors and exit")
    p.add_argument("--methods", dest="methods_text", metavar="METHODS", default=None,
                   help="comma-separated subset of the shipped detectors: DR-SPAAM,DROW3,DROW,legs")
    p.add_argument("--no-shipped", action="store_true", help="run only the --ckpt / --detector rows")
    p.add_argument("--precision", choices=PRECISIONS, default="float32",
                   help="the networks' arithmetic; bfloat16 rows are marked [bf16] and differ from float32's by a "
                        "few tenths of a point (fast only with bf16 units: AMX / AVX512-BF16, or a GPU); int8 rows "
                        "(marked [int8]) run ONNX Runtime's statically quantized networks, calibrated on "
                        f"{CALIBRATION_SCANS} scans of a small generated data set of their own, about 3x faster on "
                        "CPUs with VNNI for a few tenths of AP")
    p.add_argument("--backend", choices=BACKENDS, default=None,
                   help="what runs the networks: torch, or ONNX Runtime on the CPU (each checkpoint exported once "
                        "into --cache; rows marked [onnx]). Default: torch; onnxruntime with --precision int8")
    p.add_argument("--device", default="cpu", help="torch device: cpu or cuda")
    p.add_argument("--rerun", type=Path, default=None, metavar="FILE.rrd", help="record scans, truth and detections")
    p.add_argument("--burn-in", type=int, default=None,
                   help="the suite (built-in or a folder): the first scans of each recording are streamed but "
                        f"not scored, the same at every stride (default: {BURN_IN_PER_STRIDE} x the largest stride, "
                        "so that every scored scan has four earlier scans in its stream at every stride)")
    p.add_argument("--recordings", type=int, default=None, metavar="N",
                   help="score only the suite's first N recordings (a built-in suite's are the same files as the "
                        "whole suite's first N: reproducible prefixes of --suite large)")
    p.add_argument("--detections", type=Path, default=None, metavar="FILE.parquet",
                   help="write every scored detection and every ground-truth person with the breakdowns' "
                        "attributes (distance, beams, occlusion, speed, motion between scans, ...) to a Parquet "
                        "file, one row each, for every method and stride")
    p.add_argument("--max-scans", type=int, default=None,
                   help="use only the first N scans of each sequence (quick smoke runs; not the benchmark)")
    p.add_argument("--bootstrap", type=int, default=1000, metavar="N",
                   help="resamples of the recordings for the 95 %% intervals of every score and of the paired "
                        "differences (0: none)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap resamples (the same intervals every run)")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="shard the detectors' work (recordings x methods x strides) over a Ray cluster: ADDRESS of "
                        "a running one (e.g. ray://head:10001 or auto), or none to start a local one; each task "
                        "pins torch to --threads, with --device cuda one GPU each; the results equal a local run's")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads of the networks (here and in every --ray task; default: torch's own, this "
                        "machine's cores)")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier crowdsim-bench run's outputs (--out's files, --detections, --rerun); "
                        "files crowdsim-bench did not write are never replaced")
    p.add_argument("--track", action="store_true",
                   help="also track every method's detections (Kalman filter + Hungarian assignment, "
                        "detector.track) and score the tracks against the exact identities and velocities: HOTA, "
                        "DetA, AssA, IDF1, ID switches, velocity error, per stride with intervals. Tracks need long "
                        "streams: without --suite this runs on the built-in 'track' suite (12 recordings x 48 "
                        "scans, 12 scored scans a stream at stride 3; the default suite's streams hold 6-7)")
    p.add_argument("--tracks", type=Path, default=None, metavar="DIR",
                   help="with --track: write every stream's tracks and its ground truth as CSV files "
                        "(frame,id,x,y,vx,vy,score; DIR/<method>/s<stride>/ and DIR/truth/s<stride>/)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse and check every option, checkpoint and output path, without simulating or scoring anything.

    Adds ``strides`` (sorted list), ``methods`` (:class:`benchmarks.bench.methods.Method` rows) and ``suite``
    (the :class:`benchmarks.bench.suite.Suite` opened from ``--suite``, once; None with ``--no-sim``) to the
    namespace.

    Raises:
        ValueError (UsageError, CheckpointError, DatasetError): naming the option or file and the value.
    """
    from detector.runtime.detector import parse_device         # (imports torch)

    args = _parser().parse_args(argv)
    if args.list_detectors:                  # nothing else is checked: the list is printed and that is all
        return args
    args.strides = _parse_strides(args)
    if args.burn_in is None:
        args.burn_in = burn_in_for(args.strides)
    if args.recordings is not None:
        check_int("--recordings", args.recordings, lo=1, hi=LIMITS["--recordings"])
    _set_threads(args)
    for opt in ("min_beams", "bootstrap", "seed", "burn_in"):
        name = "--" + opt.replace("_", "-")
        check_int(name, getattr(args, opt), lo=0, hi=LIMITS[name])
    if args.max_scans is not None:
        check_int("--max-scans", args.max_scans, lo=1, hi=LIMITS["--max-scans"])
        if not args.no_sim and args.burn_in >= args.max_scans:
            raise UsageError(f"--burn-in = {args.burn_in} with --max-scans = {args.max_scans}: no scan would be "
                             "scored (the first --burn-in scans of each recording are not)")
    if args.no_sim and args.drow_dir is None:
        raise UsageError("--no-sim needs --drow-dir (there would be nothing to score)")
    if args.drow_dir is not None and not (args.drow_dir / args.drow_split).is_dir():
        raise UsageError(f"--drow-dir = {str(args.drow_dir)!r}: no folder {args.drow_split!r} in it (--drow-split)")
    if args.no_sim and args.suite_text is not None:
        raise UsageError(f"--suite = {args.suite_text!r} with --no-sim: --no-sim skips the suite")
    if args.tracks is not None and not args.track:
        raise UsageError(f"--tracks = {str(args.tracks)!r} needs --track")
    if args.track and args.no_sim:
        raise UsageError("--track with --no-sim: only the simulated suite has identities to score tracks against")
    default_suite = TRACK_SUITE if args.track else DEFAULT_SUITE
    args.suite = None if args.no_sim else first_recordings(
        open_suite(default_suite if args.suite_text is None else args.suite_text), args.recordings)
    try:
        parse_device(args.device)
    except ValueError as e:
        raise UsageError(f"--device = {args.device!r}: {e}") from None
    _check_backend(args)
    _check_outputs(args)
    args.methods = _methods(args)
    return args


def _check_outputs(args) -> None:
    """Every output path before the work: none is an input or inside an input data set (the suite's folder,
    ``--drow-dir``, a ``--ckpt``), and an existing one is replaced only when an earlier crowdsim-bench run wrote it
    and ``--force`` is given (:mod:`detector.cli`'s rules)."""
    from crowdsim.io.recording import written_by_crowdsim

    folders = [p for p in ((args.suite.root if args.suite is not None else None), args.drow_dir) if p is not None]
    inputs = [c.partition("=")[2] or c for c in args.ckpt]
    out = check_output_dir("--out", args.out)
    check_not_input("--out", out, inputs, folders=folders)
    ours = json_written_by(PROG)
    there = [n for n in OUT_FILES if os.path.lexists(out / n)]
    if there:
        check_replaceable("--out", out / "results.json", force=args.force, ours=ours, prog=PROG)
        if not os.path.lexists(out / "results.json"):
            raise UsageError(f"--out = {str(out)!r}: holds {there[0]} that crowdsim-bench did not write (no "
                             "results.json beside it): it is never replaced; choose another folder")
    if args.cache is not None:
        check_output_dir("--cache", args.cache)
    if args.tracks is not None:
        tracks = check_output_dir("--tracks", args.tracks)
        check_not_input("--tracks", tracks, inputs, folders=folders)
        if tracks.exists() and any(tracks.iterdir()) and not (args.force and _tracks_are_ours(tracks)):
            raise UsageError(f"--tracks = {str(args.tracks)!r}: not empty" + (
                "" if args.force else "; --force replaces an earlier crowdsim-bench --tracks folder") +
                (" and it holds files crowdsim-bench --tracks did not write" if args.force else ""))
    for opt, path, suffix, probe in (("--rerun", args.rerun, ".rrd", written_by_crowdsim),
                                     ("--detections", args.detections, ".parquet", _parquet_is_ours)):
        if path is not None:
            check_new_output_file(opt, path, suffix=suffix, inputs=inputs, folders=folders, force=args.force,
                                  ours=probe, prog=PROG)


def _tracks_are_ours(folder: Path) -> bool:
    """An earlier ``--tracks`` folder: its marker file and, besides it, only folders of CSV files."""
    if not (folder / TRACKS_MARKER).is_file():
        return False
    return all(p.is_dir() or p.suffix == ".csv" or p.name == TRACKS_MARKER for p in folder.rglob("*"))


def _parquet_is_ours(path: Path) -> bool:
    import pyarrow.parquet as pq

    meta = pq.read_schema(path).metadata or {}
    return meta.get(b"format", b"").decode(errors="replace").startswith(f"{PROG}/")


def _set_threads(args) -> None:
    """``--threads``: torch's intra-op threads here (and in every ``--ray`` task); default: torch's own count."""
    import torch

    if args.threads is None:
        args.threads = torch.get_num_threads()
    check_int("--threads", args.threads, lo=1, hi=LIMITS["--threads"])
    torch.set_num_threads(args.threads)


def _check_backend(args) -> None:
    """``--precision int8`` runs ONNX Runtime; ONNX Runtime runs float32 or int8 on the CPU."""
    if args.precision == "int8":
        if args.backend == "torch":
            raise UsageError("--precision = 'int8' with --backend = 'torch': int8 networks run on onnxruntime")
        args.backend = "onnxruntime"
    elif args.backend is None:
        args.backend = "torch"
    if args.backend == "onnxruntime":
        if args.precision == "bfloat16":
            raise UsageError("--precision = 'bfloat16' with --backend = 'onnxruntime': ONNX Runtime runs float32 "
                             "or int8")
        if args.device != "cpu":
            raise UsageError(f"--device = {args.device!r} with --backend = 'onnxruntime': it runs on the CPU")
        from detector.runtime.onnx import require_extra

        for module in ("onnx", "onnxscript", "onnxruntime"):
            try:
                require_extra(module)
            except ImportError as err:
                raise UsageError(f"--backend = 'onnxruntime': {err}") from None


def _parse_strides(args) -> list[int]:
    if args.strides_text is not None:
        strides = parse_int_list("--strides", args.strides_text, lo=1)
        for v in strides:
            check_int("--strides", v, lo=1, hi=LIMITS["--stride"])
    else:
        strides = [1, check_int("--stride", args.stride, lo=1, hi=LIMITS["--stride"])]
    return sorted(set(strides))


def _methods(args) -> list[Method]:
    """The rows, in order: the shipped detectors (or ``--methods``' subset), then ``--ckpt``, then ``--detector``."""
    if args.no_shipped:
        if args.methods_text is not None:
            raise UsageError(f"--methods = {args.methods_text!r}: chooses shipped models, but --no-shipped leaves "
                             "them out")
        methods = []
    else:
        names = None if args.methods_text is None else [m.strip() for m in args.methods_text.split(",") if m.strip()]
        if names == []:
            raise UsageError(f"--methods = {args.methods_text!r}: names no model; shipped detectors: "
                             "DR-SPAAM,DROW3,DROW,legs")
        methods = default_methods(names)
    for spec in args.ckpt:
        name, sep, path = spec.partition("=")
        if not sep and spec:                 # PATH alone: the row is named by the checkpoint's metadata
            name, path = checkpoint_row_name(spec), spec
        if not name or not path:
            raise UsageError(f"--ckpt = {spec!r}: expected NAME=PATH or PATH")
        methods.append(method_from_checkpoint(name, Path(path)))
    methods += methods_from_options(args.detector, args.detector_arg)
    if not methods:
        raise UsageError("no detectors to run: --no-shipped and no --ckpt NAME=PATH or --detector NAME=TARGET")
    names = [m.name for m in methods]
    if len(set(names)) != len(names):
        raise UsageError(f"two rows are named {sorted({n for n in names if names.count(n) > 1})[0]!r}: "
                         "give each --ckpt / --detector its own NAME")
    return methods


def main(argv: Sequence[str] | None = None) -> int:
    def body(argv) -> int:
        args = parse_args(argv)
        if args.list_detectors:
            print(list_detectors())
            return 0
        return _run(args)

    return run_main(PROG, body, argv, interrupted="nothing was written to --out; the simulated suite stays cached")


# ----------------------------------------------------------------------------------------------
# the run: suite -> recordings -> one result per (data, stride, method) -> intervals -> outputs
# ----------------------------------------------------------------------------------------------
def _run(args) -> int:
    """The bench, top to bottom; returns the exit status (1 when a detector failed)."""
    t_start = time.perf_counter()
    suite, sim = _suite_data(args)
    t_data = time.perf_counter() - t_start
    datasets = _checked([d for d in (sim, _drow_data(args)) if d is not None], args)
    print(header(suite, datasets, min_beams=args.min_beams, strides=args.strides, num_methods=len(args.methods),
                 precision=args.precision, device=args.device, backend=args.backend, burn_in=args.burn_in), flush=True)
    results, failed = _results(args, datasets)
    scored = [r for r in results if r.ok and r.method.name not in failed]   # its method never failed
    samples = bootstrap_samples(scored, datasets, args.bootstrap, args.seed) if args.bootstrap else {}
    differences = paired_differences(scored, datasets, args.strides, samples) if args.bootstrap else []
    rows = _rows(args, suite, datasets, results, samples)
    breakdown, det_columns = _breakdowns(args, datasets, scored)
    t_track = time.perf_counter()
    tracking = _tracking(args, datasets, scored) if args.track else None
    t_track = time.perf_counter() - t_track
    args.out.mkdir(parents=True, exist_ok=True)
    _print_tables(args, suite, datasets, rows, differences)
    if breakdown:
        print("\n" + format_breakdown(breakdown))
    if tracking is not None:
        print("\n" + format_tracking(tracking["rows"], tracking["differences"], TrackerConfig()))
    wall_s = {"data": t_data, "methods": _walls(args, results), "total": time.perf_counter() - t_start}
    if tracking is not None:
        wall_s["tracking"] = t_track
    print("\n" + format_times(wall_s))
    _write(args, suite, datasets, results, scored, rows, differences, failed, wall_s, breakdown, det_columns,
           tracking)
    if failed:
        note(f"{len(failed)} detector(s) failed: {', '.join(failed)} (rows marked failed)")
        return 1
    return 0


def _suite_data(args) -> tuple[Suite | None, Dataset | None]:
    """The suite (opened by :func:`parse_args`) with its root, and its recordings as the data set ``"sim"``
    (a built-in suite simulated into the cache first if needed); (None, None) with ``--no-sim``."""
    suite = args.suite
    if suite is None:
        return None, None
    if suite.builtin is None and suite.num_recordings < MIN_RECORDINGS:
        note(f"warning: {suite.label()} has {suite.num_recordings} recordings, fewer than {MIN_RECORDINGS}: its "
             "intervals over recordings are wide")
    suite, seqs = suite_sequences(suite, args.cache or default_cache_dir(), max_scans=args.max_scans,
                                  burn_in=args.burn_in, progress=not args.quiet)
    return suite, Dataset.of("sim", seqs, True, args.min_beams)


def _drow_data(args) -> Dataset | None:
    """``--drow-dir``'s split as the data set ``"DROW <split>"`` (no beam counts: everyone counts), else None."""
    if args.drow_dir is None:
        return None
    check_dataset(args.drow_dir, [args.drow_split])
    seqs = load_sequences(args.drow_dir / args.drow_split, with_beams=False, max_scans=args.max_scans)
    return Dataset.of(f"DROW {args.drow_split}", seqs, False, args.min_beams)


def _checked(datasets: list[Dataset], args) -> tuple[Dataset, ...]:
    """The data sets to score, refused when one has no scan to score."""
    for data in datasets:
        if not data.gt.num_frames:
            raise ValueError(f"{data.name}: no annotated scan to score (--burn-in = {args.burn_in}, "
                             f"--max-scans = {args.max_scans}; its recordings have "
                             f"{max(s.scans.shape[0] for s in data.seqs)} scans at most)")
    return tuple(datasets)


def _results(args, datasets: Sequence[Dataset]) -> tuple[list[Result], dict[str, str]]:
    """One :class:`Result` per (data set, stride, method), in that order, and ``{method: why}`` of the
    detectors that failed, in the order they did.

    One detector per method; every stream starts with its ``reset()``. A detector that cannot be built or
    fails on a scan is reported in one line and its later results are failed too; the others still run. A
    stateless detector (:func:`detector.runtime.protocol.is_stateless`) is run once per data set: the same
    scans are scored at every stride, so its first result stands for every stride.
    """
    detectors, failed, built = _detectors(args)
    runner = None
    if args.ray is not None:
        from benchmarks.bench.cluster import RayRunner

        runner = RayRunner(args.ray or None, args.threads, args.device, associations=args.track)
    try:
        if runner is not None:                  # every shard at once: the cluster's workers stay busy
            for data in datasets:
                for i, stride in enumerate(args.strides):
                    for m in args.methods:
                        if m.name not in failed and (i == 0 or not is_stateless(detectors[m.name])):
                            context = 0 if data.simulated else drow_context(m, detectors[m.name])
                            runner.submit((data.name, stride, m.name), built[m.name], args.precision, args.device,
                                          data.seqs, stride, context, execution_of(detectors[m.name]))
        results = [r for data in datasets for r in _data_results(args, data, detectors, failed, runner)]
    finally:
        if runner is not None:
            runner.close()
    return results, failed


def _data_results(args, data: Dataset, detectors: dict, failed: dict[str, str], runner) -> list[Result]:
    """:func:`_results` on one data set: here, or collected from the cluster's shards."""
    results = []
    once: dict[str, Result] = {}
    for stride in args.strides:
        for m in args.methods:
            if m.name in failed:
                result = Result(data.name, stride, m, error=failed[m.name])
            elif m.name in once:
                result = dataclasses.replace(once[m.name], stride=stride, wall_s=0.0)
            else:
                if runner is None:
                    result = _detect(detectors[m.name], m, data, stride, quiet=args.quiet)
                else:
                    out = runner.get((data.name, stride, m.name))
                    result = Result(data.name, stride, m, error=out.error) if out.error else \
                        Result(data.name, stride, m, out.detections, score(out.detections, data.gt), out.wall_s)
                if not result.ok:
                    failed[m.name] = result.error
                    note(result.error)
                elif is_stateless(detectors[m.name]):
                    once[m.name] = result
            results.append(result)
    return results


def _detectors(args) -> tuple[dict[str, CheckedDetector], dict[str, str], dict[str, Method]]:
    """Each method's detector for the DROW scanner (the simulated suite and DROW both use the S300 as DROW
    recorded it; the scanner spec is the one source of its beam angles and scan period), why the others could not
    be built, and the rows as built (``--backend onnxruntime``: the exported model's)."""
    scanner = get_scanner("drow")
    beam_angles = scanner.beam_angles()
    detectors, failed, built = {}, {}, {}
    calibration = None
    for m in args.methods:
        try:
            if args.backend == "onnxruntime" and m.model is not None:
                calibration = calibration or _calibration(args)
                m = onnx_method(m, args.precision, args.cache or default_cache_dir(), calibration)
            detectors[m.name] = m.build(args.precision, args.device, beam_angles, scanner.scan_period,
                                        **({"associations": True} if args.track else {}))
            built[m.name] = m
        except DetectorError as e:
            failed[m.name] = str(e)
            note(str(e))
    paths = [f"{name}: {getattr(d.det, 'execution')}" for name, d in detectors.items()
             if getattr(getattr(d, "det", None), "execution", None) is not None]
    if paths:                                  # what ran: each network's path, measured here (or ONNX Runtime)
        print("networks: " + "; ".join(paths), flush=True)
    return detectors, failed, built


def _calibration(args):
    """``--precision int8``'s calibration streams, read once when first needed: :data:`CALIBRATION_SCANS` scans of
    the calibration data set (:data:`benchmarks.bench.suite.CALIBRATION_SUITE`, simulated into the cache once),
    never of the suite being scored."""
    from benchmarks.bench.suite import CALIBRATION_SUITE, ensure_suite
    from detector.runtime.export import stream_scans

    cached: list = []

    def streams() -> list:
        if not cached:
            root = ensure_suite(args.cache or default_cache_dir(), CALIBRATION_SUITE, progress=not args.quiet)
            cached.extend(stream_scans(root, "test", max_scans=CALIBRATION_SCANS))
        return cached

    return streams


def _detect(det: CheckedDetector, m: Method, data: Dataset, stride: int, quiet: bool) -> Result:
    """``det`` streamed over ``data`` at ``stride`` (the suite: its every-s-th streams; real DROW: each annotated
    scan after its context), scored; or the failed result of a :class:`DetectorError`."""
    context = 0 if data.simulated else drow_context(m, det)
    t0 = time.perf_counter()
    try:
        with tqdm(total=scans_fed(data.seqs, stride, context, is_stateless(det)), desc=f"{data.name} s={stride} {m.name}", unit="scan",
                  disable=quiet, leave=False, file=sys.stderr) as bar:
            dets = run_method(det, data.seqs, stride, context, bar.update)
    except DetectorError as e:
        return Result(data.name, stride, m, error=str(e))
    wall = time.perf_counter() - t0
    return Result(data.name, stride, m, dets, score(dets, data.gt), wall)


def _breakdowns(args, datasets: Sequence[Dataset], scored: Sequence[Result]) -> tuple[list[dict], list[dict]]:
    """The exact-truth breakdowns of every scored result (:mod:`detector.eval.breakdown`: recall and AP0.5 by bin
    with intervals on the bench's own resamples, false positives by cause), as breakdown.csv's rows, and with
    ``--detections`` every result's detection and person rows."""
    from detector.eval.breakdown import Run, Scored, breakdown_rows, detection_rows
    from detector.eval.intervals import resample_counts

    beam_angles = get_scanner("drow").beam_angles()
    rows, columns = [], []
    for data in datasets:
        gt = data.gt
        view = Scored(data.name, data.seqs, gt.persons, gt.ignore, gt.recording)
        runs = {}                                          # a stateless detector's one result, every stride
        for r in (r for r in scored if r.data == data.name):
            runs[r.key] = Run(r.method.name, r.stride, r.detections.xy, r.detections.cls, r.scores[0.5].curve)
        counts = resample_counts(len(data.seqs), args.bootstrap, args.seed) if args.bootstrap else None
        got, table, thresholds = breakdown_rows(view, list(runs.values()), args.strides, counts, beam_angles,
                                                data.simulated)
        rows += got
        if args.detections is not None:
            columns += [detection_rows(run, view, table, thresholds[id(run)], beam_angles) for run in runs.values()]
    return rows, columns


def _tracking(args, datasets: Sequence[Dataset], scored: Sequence[Result]) -> dict:
    """``--track``: every scored result of the simulated suite tracked and scored (:mod:`benchmarks.bench.tracking`),
    as results.json's ``tracking``; the runs themselves under ``"runs"`` (for ``--tracks``, not written to JSON)."""
    from detector.eval.intervals import resample_counts

    config = TrackerConfig()
    tracklet_config = dataclasses.replace(config, association="tracklets")
    period = get_scanner("drow").scan_period
    runs = []
    for data in datasets:
        why = can_track(data)
        if why is not None:
            if data.simulated:
                note(f"--track: {why}")
            continue
        counts = resample_counts(len(data.seqs), args.bootstrap, args.seed) if args.bootstrap else None
        mine = []
        for r in (r for r in scored if r.data == data.name):
            mine.append(track_result(r, data, config, period))
            if r.detections.links is not None:           # DR-SPAAM's own tracklets, from the same detections
                mine.append(track_result(r, data, tracklet_config, period, name=f"{r.method.name} tracklets"))
        runs.append((mine, counts))
    rows = [row for mine, counts in runs for row in tracking_rows(mine, counts)]
    diffs = [d for mine, counts in runs for d in tracking_differences(mine, counts)]
    return {"tracker": {"name": "Kalman (constant velocity) + Hungarian", **dataclasses.asdict(config)},
            "scan_period_s": period, "rows": rows, "differences": diffs,
            "runs": [r for mine, _ in runs for r in mine]}


def _rows(args, suite: Suite | None, datasets: Sequence[Dataset], results: Sequence[Result],
          samples: dict) -> list[dict]:
    """The table's rows, one per result, with the intervals of those that were resampled."""
    ignored = {d.name: d.gt.num_ignored for d in datasets}
    return [result_row(r, precision=args.precision, backend=args.backend, suite=suite, num_ignored=ignored[r.data],
                       intervals=score_intervals(r, samples[r.key]) if r.key in samples else None) for r in results]


def _walls(args, results: Sequence[Result]) -> dict[str, float]:
    """Each method's wall time streaming its detector, every scan it was fed (unscored ones too)."""
    return {m.name: sum((r.wall_s for r in results if r.method.name == m.name), 0.0) for m in args.methods}


def _print_tables(args, suite: Suite | None, datasets: Sequence[Dataset], rows: list[dict],
                  differences: list[dict]) -> None:
    """The table, the paired differences, and the data sets side by side (with --drow-dir beside the suite)."""
    print(format_table(rows))
    if differences:
        print("\n" + format_differences(differences, suite, datasets, args.bootstrap, args.seed))
    if len(datasets) > 1:
        print("\n" + side_by_side(rows, [d.name for d in datasets]))


def _write(args, suite: Suite | None, datasets: Sequence[Dataset], results: Sequence[Result],
           scored: Sequence[Result], rows: list[dict], differences: list[dict], failed: dict[str, str],
           wall_s: dict, breakdown: list[dict], det_columns: list[dict], tracking: dict | None = None) -> None:
    """The files in ``--out`` (results.json with the breakdowns, results.csv, breakdown.csv, one precision-recall
    plot per data set and stride, recall against distance and against the motion between scans per data set),
    ``--detections`` and the ``--rerun`` recording (the first data set's, the detectors that never failed)."""
    info = {"format": FORMAT, **results_info(args, suite, datasets, failed, rows, differences, wall_s)}
    info["breakdown"] = breakdown
    if tracking is not None:
        info["tracking"] = {k: v for k, v in tracking.items() if k != "runs"}
        for data in datasets:
            if any(r["data"] == data.name for r in tracking["rows"]):
                plot_hota(args.out / ("tracking_hota.png" if data.name == "sim" else
                                      f"tracking_hota_{data.name.replace(' ', '_')}.png"), tracking["rows"], data.name)
        if args.tracks is not None:
            args.tracks.mkdir(parents=True, exist_ok=True)
            (args.tracks / TRACKS_MARKER).write_text(f"{PROG} --tracks\n")
            files = write_tracks(args.tracks, tracking["runs"])
            print(f"wrote {files} track and ground-truth files to {args.tracks}/")
    write_results(args.out, info, rows)
    write_breakdown_csv(args.out / "breakdown.csv", breakdown)
    for data in datasets:
        for attribute in ("distance", "motion"):
            plot_breakdown(breakdown_plot_path(args.out, data.name, attribute), breakdown, attribute, data.name)
    if args.detections is not None:
        write_detections(args.detections, det_columns)
    for data in datasets:
        for stride in args.strides:
            plot_pr(plot_path(args.out, data.name, stride), stride,
                    {row_label(r.method, args.precision, args.backend): r.scores for r in results
                     if r.ok and r.data == data.name and r.stride == stride}, data.name)
    if args.rerun is not None:
        record_rerun(args.rerun, datasets[0], [r for r in scored if r.data == datasets[0].name])
    print(f"\nwrote {args.out / 'results.json'}, results.csv, breakdown.csv, "
          f"{len(args.strides) * len(datasets)} precision-recall plots and the recall plots to {args.out}/"
          + (f"; every detection and person to {args.detections}" if args.detections is not None else ""))


if __name__ == "__main__":
    sys.exit(main())
