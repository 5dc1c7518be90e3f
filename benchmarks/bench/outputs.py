"""What the bench shows and writes: the header line, the table, the paired differences, ``results.json``,
``results.csv``, the precision-recall plots and the rerun recording.

Every output is made from the run's :class:`benchmarks.bench.scoring.Result` records (one per data set,
stride and method) and the rows derived from them once (:func:`result_row`); nothing here scores anything.
"""
from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from benchmarks.bench.methods import Method, row_mark
from benchmarks.bench.scoring import IDENTICAL, RADII, Dataset, Result, num
from benchmarks.bench.suite import PROG, SUITE_VERSION, Suite
from detector.data import drow
from detector.data.jsonio import write_json_atomic
from detector.eval.intervals import Interval

OK, FAILED = "ok", "failed"
#: a row's keys, in the CSV's column order
ROW_KEYS = ("data", "suite", "stride", "method", "status", "precision", "backend", "fps", "calls", "scored_scans",
            "ap_0.3", "peak_f1_0.3", "eer_0.3", "ap_0.5", "peak_f1_0.5", "eer_0.5", "ap_0.3_lo", "ap_0.3_hi",
            "ap_0.5_lo", "ap_0.5_hi", "peak_f1_0.5_lo", "peak_f1_0.5_hi", "eer_0.5_lo", "eer_0.5_hi", "num_gt",
            "num_ignored", "num_dropped_0.5", "error")


# ----------------------------------------------------------------------------------------------
# rows
# ----------------------------------------------------------------------------------------------
def row_label(method: Method, precision: str, backend: str = "torch") -> str:
    """A row's method column: the method's name; a network row's marked ``[bf16]``, ``[onnx]`` or ``[int8]`` when
    it did not run in float32 on torch (:func:`benchmarks.bench.methods.row_mark`)."""
    return method.name + (row_mark(backend, precision) if method.model is not None else "")


def result_row(result: Result, *, precision: str, suite: Suite | None, num_ignored: int,
               intervals: dict[str, Interval] | None = None, backend: str = "torch") -> dict:
    """The table's / results.json's row of one result (:data:`ROW_KEYS`): its scores and speed with the
    intervals of those that have columns, or, for a failed one, no scores and the reason in ``error``."""
    row: dict[str, Any] = {k: None for k in ROW_KEYS}
    row.update({"data": result.data, "suite": suite.name if result.data == "sim" else None, "stride": result.stride,
                "method": row_label(result.method, precision, backend), "precision": precision,
                "backend": backend if result.method.model is not None else None})
    if not result.ok:
        row.update({"status": FAILED, "error": result.error})
        return row
    dets, res = result.detections, result.scores
    row.update({"status": OK, "fps": dets.fps, "calls": dets.calls, "scored_scans": len(dets.xy)})
    for r in RADII:
        d = res[r].to_dict()          # NaN (nobody to find) becomes None
        row[f"ap_{r}"], row[f"peak_f1_{r}"], row[f"eer_{r}"] = d["ap"], d["peak_f1"], d["eer"]
    row.update({"num_gt": res[0.5].num_gt, "num_ignored": num_ignored, "num_dropped_0.5": res[0.5].num_dropped})
    for key, iv in (intervals or {}).items():
        if f"{key}_lo" in row:
            row[f"{key}_lo"], row[f"{key}_hi"] = num(iv.lo), num(iv.hi)
    return row


# ----------------------------------------------------------------------------------------------
# the printout
# ----------------------------------------------------------------------------------------------
def header(suite: Suite | None, datasets: Sequence[Dataset], *, min_beams: int, strides: Sequence[int],
           num_methods: int, precision: str, device: str, backend: str = "torch", burn_in: int | None = None) -> str:
    """The opening line: what runs where, and on how much data (so a table is never read without it)."""
    from detector.cli import torch_summary

    parts = []
    for data in datasets:
        gt = data.gt
        size = (f"{len(data.seqs)} recordings, {data.num_scans:,} scans, {gt.num_frames:,} scored, "
                f"{gt.num_counted:,} of {gt.num_persons:,} persons counted")
        parts.append(f"{suite.label()} ({size}" + (f"; >= {min_beams} beams" if min_beams else "") + ")"
                     if data.simulated else f"{data.name} ({size})")
    runs = f"{precision} on {torch_summary(device)}" if backend == "torch" else \
        f"{precision} networks on ONNX Runtime (cpu), the rest on {torch_summary(device)}"
    return (f"{PROG}: {runs}; " + "; ".join(parts) + f"; strides {','.join(map(str, strides))}; {num_methods} methods"
            + (f"; the first {burn_in} scans of each recording burn-in" if burn_in and suite is not None else ""))


def _pct(v: float | None) -> str:
    """A score in percent, one decimal; "-" where there is none."""
    return "-" if v is None else f"{100 * v:.1f}"


def _aligned(head: list[str], body: list[list[str]], left: int) -> str:
    """``head``, a rule and ``body`` in columns: the first ``left`` columns left-aligned, the rest right-aligned."""
    w = [max(len(x[i]) for x in [head, *body]) for i in range(len(head))]

    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w[i]) if i < left else c.rjust(w[i]) for i, c in enumerate(cells))

    return "\n".join([line(head), "  ".join("-" * x for x in w), *map(line, body)])


def format_table(rows: list[dict]) -> str:
    ci = any(r.get("ap_0.5_lo") is not None for r in rows)
    head = ["data", "stride", "method", "AP0.3", "AP0.5"] + (["95 % interval"] if ci else []) + ["peak-F1", "EER",
                                                                                                 "FPS"]
    body = [[r["data"], str(r["stride"]), r["method"], _pct(r["ap_0.3"]), _pct(r["ap_0.5"])]
            + ([f"[{_pct(r['ap_0.5_lo'])}, {_pct(r['ap_0.5_hi'])}]" if r.get("ap_0.5_lo") is not None else "-"]
               if ci else [])
            + [_pct(r["peak_f1_0.5"]), _pct(r["eer_0.5"]), "FAILED" if r.get("status") == FAILED else f"{r['fps']:.1f}"]
            for r in rows]
    return _aligned(head, body, left=3)


def format_differences(diffs: list[dict], suite: Suite | None, datasets: Sequence[Dataset], resamples: int,
                       seed: int) -> str:
    pts = lambda v: "-" if v is None else f"{100 * v:+.1f}"  # noqa: E731
    n = ", ".join(f"{len(d.seqs)} recordings of {d.name}" + (f" ({suite.label()})" if d.name == "sim" else "")
                  for d in datasets)
    lines = [f"paired differences of AP0.5, 95 % bootstrap intervals ({resamples} resamples of the {n}, "
             f"seed {seed}); 'not resolved': the interval contains 0; 'identical': within {IDENTICAL:g} of 0 on "
             "every resample (the same detections)"]
    w = max(len(x["difference"]) for x in diffs)
    for x in diffs:
        verdict = "  identical" if x.get("identical") else ("" if x["resolved"] in (None, True) else "  not resolved")
        lines.append(f"{x['data']:<4}  s={x['stride']}  {x['difference']:<{w}}  {pts(x['estimate'])} "
                     f"[{pts(x['lo'])}, {pts(x['hi'])}]{verdict}")
    return "\n".join(lines)


def side_by_side(rows: list[dict], datas: list[str]) -> str:
    """AP0.5 and peak-F1 of every (stride, method) on each data set, in adjacent columns."""
    by = {(r["data"], r["stride"], r["method"]): r for r in rows}
    keys = sorted({(r["stride"], r["method"]) for r in rows}, key=lambda k: (k[0], [r["method"] for r in rows].index(k[1])))
    head = ["stride", "method"] + [f"{c} {d}" for d in datas for c in ("AP0.5", "F1")]
    body = []
    for stride, method in keys:
        cells = [str(stride), method]
        for d in datas:
            r = by.get((d, stride, method))
            cells += [_pct(r["ap_0.5"]), _pct(r["peak_f1_0.5"])] if r else ["-", "-"]
        body.append(cells)
    return _aligned(head, body, left=2)


def format_times(wall_s: dict[str, Any]) -> str:
    """The closing time line of ``{"data": s, "methods": {name: s}, "total": s}``: the suite, every method's
    streaming, and the rest."""
    t_data, walls, t_total = wall_s["data"], wall_s["methods"], wall_s["total"]
    t_track = wall_s.get("tracking")
    rest = t_total - t_data - sum(walls.values()) - (t_track or 0.0)
    return (f"time (wall): data {t_data:.1f} s; " + ", ".join(f"{n} {w:.1f} s" for n, w in walls.items())
            + ("" if t_track is None else f"; tracking {t_track:.1f} s ({100 * t_track / t_total:.1f} %)")
            + f"; the rest (loading the detectors, scoring, intervals) {rest:.1f} s; {t_total:.1f} s in all")


# ----------------------------------------------------------------------------------------------
# the files
# ----------------------------------------------------------------------------------------------
def results_info(args, suite: Suite | None, datasets: Sequence[Dataset], failed: dict[str, str], rows: list[dict],
                 differences: list[dict], wall_s: dict[str, Any]) -> dict:
    """results.json: the run's settings, suite, methods and data sets, every row and the paired differences."""
    builtin = suite is not None and suite.builtin is not None
    return {"suite": None if suite is None else {
                "name": suite.name, "builtin": builtin, "root": str(suite.root),
                "version": SUITE_VERSION if builtin else None, "recordings": suite.num_recordings},
            "suite_version": SUITE_VERSION if builtin else None,
            "strides": args.strides, "min_beams": args.min_beams, "burn_in": args.burn_in,
            "wall_s": wall_s,
            "bootstrap": {"resamples": args.bootstrap, "seed": args.seed, "level": 0.95, "unit": "recording"},
            "differences": differences,
            "precision": args.precision, "backend": args.backend, "device": args.device, "threads": args.threads,
            "ray": None if args.ray is None else (args.ray or "local"),
            "methods": [{"name": m.name, "model": m.model, "source": m.source, "kwargs": dict(m.spec.kwargs),
                         "status": FAILED if m.name in failed else OK, "error": failed.get(m.name)}
                        for m in args.methods],
            "datasets": {d.name: {"sequences": len(d.seqs), "scans": d.num_scans, "scored_scans": d.gt.num_frames,
                                  "persons": d.gt.num_persons} for d in datasets},
            "results": rows}


def write_results(out: Path, info: dict, rows: list[dict]) -> None:
    """``results.json`` and ``results.csv`` (one line a row, NaN as an empty cell), each written atomically."""
    write_json_atomic(out / "results.json", info)
    tmp = out / "results.csv.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(ROW_KEYS))
        w.writeheader()
        w.writerows([{k: ("" if isinstance(v, float) and not np.isfinite(v) else v) for k, v in r.items()}
                     for r in rows])
    os.replace(tmp, out / "results.csv")


def plot_path(out: Path, data: str, stride: int) -> Path:
    """``pr_stride<s>.png`` for the suite, ``pr_stride<s>_drow_test.png`` for real DROW's test split."""
    tag = "" if data == "sim" else "_" + data.replace(" ", "_").lower()
    return out / f"pr_stride{stride}{tag}.png"


def plot_pr(path: Path, stride: int, curves: dict[str, Any], data: str) -> None:
    """Precision-recall at 0.5 m, one curve per ``{row label: scores}``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4.2), dpi=120)
    for name, res in curves.items():
        r5 = res[0.5]
        ax.plot(r5.curve.recalls, r5.curve.precisions, label=f"{name} (AP0.5 {100 * r5.ap:.1f})")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_title(f"{data}, stride {stride}, association radius 0.5 m")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def record_rerun(path: Path, data: Dataset, results: Sequence[Result]) -> None:
    """Scored scans, ground truth and every result's detections on ``data`` (laser frame), one rerun frame a scan.

    Entities: ``laser/scan`` (points), ``laser/truth`` (persons: green counted, grey don't-care),
    ``detections/s<stride>/<method>`` (centres of detections scoring >= 0.5, label = score), in ``results``'
    order. Timeline ``frame``: the scored scans in turn.
    """
    import rerun as rr

    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("crowdsim-bench")
    rec.save(str(path))
    with rec:
        frame = 0
        for seq in data.seqs:
            phi = drow.laser_phi(seq.scans.shape[1])
            for i, row in enumerate(seq.annotated_rows):
                rec.set_time("frame", sequence=frame)
                r = seq.scans[row].astype(np.float64)
                rec.log("laser/scan", rr.Points2D(drow.rphi_to_xy(np.stack([r, phi], 1)), radii=0.02,
                                                  colors=[120, 120, 120]))
                xy, ignored = drow.rphi_to_xy(data.gt.persons[frame]), data.gt.ignore[frame]
                colors = np.where(ignored[:, None], [[150, 150, 150]], [[40, 170, 60]]).astype(np.uint8)
                rec.log("laser/truth", rr.Points2D(xy, radii=0.3 if len(xy) else None, colors=colors,
                                                   labels=["don't care" if g else "person" for g in ignored]))
                for res in results:
                    d = res.detections
                    keep = d.cls[frame] >= 0.5
                    rec.log(f"detections/s{res.stride}/{_entity(res.method.name)}",
                            rr.Points2D(d.xy[frame][keep], radii=0.08,
                                        labels=[f"{c:.2f}" for c in d.cls[frame][keep]]))
                frame += 1


def _entity(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


# ----------------------------------------------------------------------------------------------
# the breakdowns (benchmarks.bench.breakdown): their rows, the summary, breakdown.csv, the plots, --detections
# ----------------------------------------------------------------------------------------------
def breakdown_plot_path(out: Path, data: str, attribute: str) -> Path:
    """``recall_by_<attribute>.png`` for the suite, ``recall_by_<attribute>_drow_test.png`` for real DROW's."""
    tag = "" if data == "sim" else "_" + data.replace(" ", "_").lower()
    return out / f"recall_by_{attribute}{tag}.png"


def write_detections(path: Path, columns: list[dict[str, list]]) -> None:
    """``--detections``: every result's :func:`benchmarks.bench.breakdown.detection_rows` in one Parquet table,
    written atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from detector.eval.breakdown import ROW_COLUMNS

    types = {"kind": pa.string(), "data": pa.string(), "stride": pa.int32(), "method": pa.string(),
             "recording": pa.string(), "row": pa.int32(), "seq": pa.int64(), "x": pa.float64(), "y": pa.float64(),
             "r": pa.float64(), "phi": pa.float64(), "score": pa.float64(), "threshold": pa.float64(),
             "true_positive": pa.bool_(), "above_threshold": pa.bool_(), "fp_cause": pa.string(),
             "person_id": pa.int64(), "counted": pa.bool_(), "detected": pa.bool_(), "beams": pa.int32(),
             "occluded": pa.float64(), "speed": pa.float64(), "walking": pa.bool_(), "in_group": pa.bool_(),
             "motion": pa.float64(), "robot_moving": pa.bool_()}
    merged = {k: [v for c in columns for v in c[k]] for k in ROW_COLUMNS}
    table = pa.table({k: pa.array(merged[k], type=types[k]) for k in ROW_COLUMNS},
                     metadata={"format": f"{PROG}/1"})       # how a later --force run knows the file as its own
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)
