"""Per-stage timings and frames per second of the streaming ``detector.Detector`` on the golden scans.

Run: ``.venv/bin/python -m benchmarks.perf_detector [--rounds 30] [--threads 2] [--no-bf16] [--no-onnx]
[--calib DATA] [--json out.json] [--batch-sizes 1,4,8,16] [--batch-rounds 5] [--batch-executions module,fast]
[--no-batched | --batched-only]``

For DROW3 and DR-SPAAM (w17), PyTorch float32 and bfloat16 and ONNX Runtime float32 and int8 (:mod:`detector.runtime.onnx`:
exported from the same weights at the start of the run; int8 calibrated on ``--calib``, a ``crowdsim-generate``
folder's val split, by default two small recordings generated here), on the CPU (and CUDA when available), it times,
per call on the golden 450-beam scans (fed in order, again and again, so DR-SPAAM's template stays warm):

* ``cutout``: scan checks + ``scans_to_cutout`` of the new scan;
* ``network``: the forward pass with sigmoid, results back on the host;
* ``nms`` and ``voting``: the two groupings of the same predictions;
* ``call``: a whole ``detector(scan)`` (cutout, network, NMS), timed on its own, and FPS = 1000 / call.

The variants run interleaved call by call (timings.md: this VM's jitter is +-25 %, so only
interleaved numbers compare). The in-run baseline is the same Detector with the network's module path forced
(``execution="module"``: ``nn.Conv1d`` / ``nn.BatchNorm1d`` per layer, the published layout), fp32; beside it the
fast path forced (``fp32 fast``) and the Detector's default (``fp32``, ``execution="auto"``: the path it measured
faster at start-up, :mod:`detector.runtime.execution`; the run prints what it chose and the figures it chose by,
and the network stage of the three side by side). Ratios are given against the baseline and against the
reference code's figures on the 2-core reference VM (shared/reference/timings.md: cutout 3.90 ms, DR-SPAAM
network 147 ms, DROW3 network 166 ms, NMS 1.18 ms, voting 2.65 ms, whole call DR-SPAAM 161.85 ms / DROW3
148.36 ms); those were measured on
another machine (with AMX), so they compare only roughly. Goals (2 cores): DR-SPAAM fp32 call at least
1.3x faster than 161.85 ms, bf16 under 50 ms; on a CPU without bf16 units, the int8 ONNX network at least 1.5x
faster than PyTorch float32 (the network stage, the same run).

Batched streams (``Detector.detect_streams``, :class:`detector.runtime.protocol.StreamBatcher`): for B = 1, 4, 8, 16
independent streams of the golden scans (stream b starts at scan b), scans per second of B one-stream Detectors
called in turn (the per-call path: ``det(scan)``, each with its own template or scan buffer) against one Detector
advancing all B streams in one ``detect_streams`` call, every row scored; DROW3, DROW (T=5, on the DROW3 golden
weights, the same network) and DR-SPAAM, float32 on the CPU, for each execution path of ``--batch-executions``
(forced ``module`` and ``fast`` by default; ``auto``: the Detector's own choice). The two ways alternate round by
round (one round: every stream advances by one scan), and the ratio is batched / per-call throughput of the same
run. Whether the Detector batches by default (``Detector.batched``) is printed with its execution choice.
"""
from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from detector.runtime.detector import Detector
from detector.nets.postprocess import PostprocessConfig

GOLDEN = Path(__file__).resolve().parent.parent / "tests" / "golden"
STATE = {"DROW3": GOLDEN / "golden_drow3_state.pt", "DR-SPAAM": GOLDEN / "golden_dr_spaam_state.pt"}
REF = {"cutout": 3.90, "nms": 1.18, "voting": 2.65,
       "network": {"DR-SPAAM": 147.05, "DROW3": 166.49}, "call": {"DR-SPAAM": 161.85, "DROW3": 148.36}}
STAGES = ("cutout", "network", "nms", "voting", "call")
NMS, VOTING = PostprocessConfig(method="nms"), PostprocessConfig(method="voting")


def cpu_flags() -> set[str]:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def time_stages(det: Detector, scan: np.ndarray) -> dict[str, float]:
    """One staged call (cutout, network, nms, voting) and one whole call; seconds."""
    dev = det.device
    out = {}
    t0 = time.perf_counter()
    s = det.check_scan(scan)
    ct = det.make_cutout(s)
    t1 = time.perf_counter()
    cls, reg = det.run_network(ct)      # ends with .cpu(): synchronises a CUDA device
    sync(dev)
    t2 = time.perf_counter()
    det.postprocess_predictions(s, cls, reg, NMS)
    t3 = time.perf_counter()
    det.postprocess_predictions(s, cls, reg, VOTING)
    t4 = time.perf_counter()
    out.update(cutout=t1 - t0, network=t2 - t1, nms=t3 - t2, voting=t4 - t3)
    t5 = time.perf_counter()
    det(scan)
    sync(dev)
    out["call"] = time.perf_counter() - t5
    return out


def _golden_detector(model: str, phi: np.ndarray, execution: str = "auto") -> Detector:
    """The golden-weights Detector of ``model``; DROW (T=5) runs the DROW3 network on five scans."""
    if model == "DROW":
        return Detector(STATE["DROW3"], model="DROW", num_scans=5, beam_angles=phi, execution=execution)
    return Detector(STATE[model], model=model, beam_angles=phi, execution=execution)


def measure_batched(models, batch_sizes, rounds: int, warmup: int, scans: np.ndarray, phi: np.ndarray,
                    executions=("auto",)) -> list[dict]:
    """Scans per second of B streams, per call and batched (see the module docstring); one row per model,
    execution (``Detector(execution=...)``) and B, in that order."""
    rows = []
    for model, how, B in [(m, h, b) for m in models for h in executions for b in batch_sizes]:
        singles = [_golden_detector(model, phi, how) for _ in range(B)]
        batched = _golden_detector(model, phi, how)
        slots, scored = np.arange(B), np.ones(B, bool)
        spent = {"per-call": 0.0, "batched": 0.0}
        for r in range(warmup + rounds):
            batch = scans[(np.arange(B) + r) % len(scans)]           # (B, N): stream b at scan b + r
            t0 = time.perf_counter()
            for det, scan in zip(singles, batch):
                det(scan)
            t1 = time.perf_counter()
            batched.detect_streams(batch, slots, np.full(B, r == 0), scored)
            t2 = time.perf_counter()
            if r >= warmup:
                spent["per-call"] += t1 - t0
                spent["batched"] += t2 - t1
        per_call, fused = B * rounds / spent["per-call"], B * rounds / spent["batched"]
        rows.append({"model": model, "execution": how, "path": batched.execution.path, "streams": B,
                     "per_call_scans_per_s": per_call, "batched_scans_per_s": fused, "ratio": fused / per_call})
    return rows


def print_batched(rows: list[dict], rounds: int, choices: dict[str, str] | None = None) -> None:
    """The batched-streams table: scans/s of both ways and their ratio (interleaved), and both against the first
    execution's per-call figure of the same model and B (``vs 1st``: measured in turn, not interleaved, so only
    roughly comparable); then each model's default choice."""
    print(f"\nbatched streams: scans/s over {rounds} alternating rounds (float32, cpu, every row scored)")
    print(f"{'model':<10}  {'execution':<9}  {'B':>3}  {'per-call':>9}  {'batched':>9}  {'ratio':>6}  {'vs 1st':>13}")
    first: dict[tuple[str, int], float] = {}
    for r in rows:
        ref = first.setdefault((r["model"], r["streams"]), r["per_call_scans_per_s"])
        print(f"{r['model']:<10}  {r['execution']:<9}  {r['streams']:>3}  {r['per_call_scans_per_s']:9.1f}  "
              f"{r['batched_scans_per_s']:9.1f}  x{r['ratio']:5.2f}  "
              f"x{r['per_call_scans_per_s'] / ref:4.2f} x{r['batched_scans_per_s'] / ref:4.2f}")
    for model, what in (choices or {}).items():
        print(f"  {model} default (execution='auto'): {what}")


def print_paths(med: dict, chosen: dict[str, str], models, devices) -> None:
    """The network stage of each model's fp32 variants: module path, fast path and the default's choice, as
    ratios against the module path of the same run and device (x > 1: faster)."""
    print("\nexecution paths, network stage, median ms (x: module path / this, > 1 faster):")
    for model in models:
        for dev in devices:
            module = med[f"{model} {dev} fp32 {'baseline' if dev == 'cpu' else 'module'}"]["network"]
            fast, auto = med[f"{model} {dev} fp32 fast"]["network"], med[f"{model} {dev} fp32"]["network"]
            print(f"  {model} {dev}: module {module:.1f}, fast {fast:.1f} (x{module / fast:.2f}), default {auto:.1f} "
                  f"(x{module / auto:.2f}): {chosen[f'{model} {dev} fp32']}")


def export_onnx_variants(models, calib: str | None) -> dict[str, dict[str, Path]]:
    """ONNX float32 and int8 files of the golden weights, in a temporary folder kept for the run."""
    import tempfile

    from detector.runtime.export import export_onnx, quantize_int8, stream_scans

    tmp = Path(tempfile.mkdtemp(prefix="perf_detector_onnx_"))
    if calib is None:                 # generated validation data, never the bench suite
        from crowdsim.generate import GenerateConfig, generate

        calib = tmp / "calib"
        generate(calib, GenerateConfig(recordings=2, scans=60, scenarios=("hall", "crossing"), split=(0, 1, 0),
                                       annotate="drow", seed=77), progress=False)
    streams = stream_scans(calib, "val", max_scans=32)      # timing does not depend on the calibration
    out = {}
    for model in models:
        fp32 = export_onnx(STATE[model], tmp / f"{model}.onnx", model=model)
        out[model] = {"fp32": fp32, "int8": quantize_int8(fp32, tmp / f"{model}_int8.onnx", streams)}
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=30, help="timed rounds (each variant once per round)")
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2, help="torch intra-op threads (reference: 2)")
    ap.add_argument("--no-bf16", action="store_true", help="skip bfloat16 (slow on CPUs without bf16 units)")
    ap.add_argument("--no-cuda", action="store_true")
    ap.add_argument("--models", default="DROW3,DR-SPAAM")
    ap.add_argument("--no-onnx", action="store_true", help="skip the ONNX Runtime variants")
    ap.add_argument("--calib", default=None, help="int8 calibration data: a crowdsim-generate folder (val split)")
    ap.add_argument("--json", default=None, help="write the medians here")
    ap.add_argument("--batch-sizes", default="1,4,8,16", help="streams per batched call (batched-streams section)")
    ap.add_argument("--batch-rounds", type=int, default=5, help="timed rounds of the batched-streams section")
    ap.add_argument("--batch-models", default="DROW3,DROW,DR-SPAAM", help="models of the batched-streams section")
    ap.add_argument("--batch-executions", default="module,fast",
                    help="Detector(execution=...) values of the batched-streams section (auto: the default's choice)")
    section = ap.add_mutually_exclusive_group()
    section.add_argument("--no-batched", action="store_true", help="skip the batched-streams section")
    section.add_argument("--batched-only", action="store_true", help="run the batched-streams section only")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore", message="Detector: precision='bfloat16'", category=RuntimeWarning)
    with np.load(GOLDEN / "golden_io.npz") as f:
        scans, phi = f["scans"], f["detector_scan_phi"]
    if args.batched_only:
        return {"threads": torch.get_num_threads(), "batched": _batched_section(args, scans, phi)}

    flags = cpu_flags()
    bf16_hw = sorted(flags & {"avx512_bf16", "amx_bf16", "amx_tile"})
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; CPU bf16 units: "
          f"{', '.join(bf16_hw) if bf16_hw else 'none (bf16 is emulated: expect it slower than fp32)'}")
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() and not args.no_cuda else [])
    precisions = ["float32"] + ([] if args.no_bf16 else ["bfloat16"])
    variants: dict[str, Detector] = {}
    onnx_files = {} if args.no_onnx else export_onnx_variants(args.models.split(","), args.calib)
    for model in args.models.split(","):
        for dev in devices:
            # both paths forced (the CPU's module path is the baseline), then the Detector's own choice ("auto")
            for label, how in ((("baseline" if dev == "cpu" else "module"), "module"), ("fast", "fast")):
                variants[f"{model} {dev} fp32 {label}"] = Detector(STATE[model], model=model, beam_angles=phi,
                                                                   device=dev, execution=how)
            for p in precisions:
                variants[f"{model} {dev} {'fp32' if p == 'float32' else 'bf16'}"] = \
                    Detector(STATE[model], model=model, beam_angles=phi, device=dev, precision=p)
        for tag, path in onnx_files.get(model, {}).items():
            variants[f"{model} cpu ort-{tag}"] = Detector(path, beam_angles=phi)
    chosen = {k: str(det.execution) for k, det in variants.items()}     # "auto" measures here, before the timing

    times = {k: {s: [] for s in STAGES} for k in variants}
    for r in range(args.warmup + args.rounds):
        scan = scans[r % len(scans)]
        for k, det in variants.items():
            t = time_stages(det, scan)
            if r >= args.warmup:
                for s in STAGES:
                    times[k][s].append(t[s])

    med = {k: {s: float(np.median(v[s]) * 1e3) for s in STAGES} for k, v in times.items()}
    p90 = {k: {s: float(np.percentile(v[s], 90) * 1e3) for s in STAGES} for k, v in times.items()}
    w = max(len(k) for k in variants)
    print(f"\nmedian ms over {args.rounds} interleaved rounds (p90 of the whole call in brackets)")
    print(f"{'variant':<{w}}  {'cutout':>7}  {'network':>8}  {'nms':>6}  {'voting':>7}  {'call':>8} {'(p90)':>9}"
          f"  {'FPS':>6}  {'vs ref':>7}  {'vs base':>7}")
    for k in variants:
        m = med[k]
        model = k.split()[0]
        base = med.get(f"{model} cpu fp32 baseline")
        print(f"{k:<{w}}  {m['cutout']:7.2f}  {m['network']:8.2f}  {m['nms']:6.2f}  {m['voting']:7.2f}  "
              f"{m['call']:8.2f} ({p90[k]['call']:7.2f})  {1e3 / m['call']:6.1f}  "
              f"x{REF['call'][model] / m['call']:5.2f}  " + (f"x{base['call'] / m['call']:5.2f}" if base else ""))
    print(f"{'reference (timings.md)':<{w}}  {REF['cutout']:7.2f}  {'147/166':>8}  {REF['nms']:6.2f}  "
          f"{REF['voting']:7.2f}  {'162/148':>8}")

    print_paths(med, chosen, args.models.split(","), devices)

    print("\nstage ratios vs the reference code (x > 1: ours faster):")
    for k in variants:
        model, m = k.split()[0], med[k]
        print(f"  {k:<{w}}  cutout x{REF['cutout'] / m['cutout']:.1f}  network x{REF['network'][model] / m['network']:.2f}"
              f"  nms x{REF['nms'] / m['nms']:.2f}  voting x{REF['voting'] / m['voting']:.2f}")

    goals = {}
    if "DR-SPAAM cpu fp32" in med:
        c = med["DR-SPAAM cpu fp32"]["call"]
        goals["dr_spaam_fp32_call_ms"] = c
        goals["dr_spaam_fp32_goal_met"] = REF["call"]["DR-SPAAM"] / c >= 1.3
        print(f"\ngoal DR-SPAAM fp32 call <= {REF['call']['DR-SPAAM'] / 1.3:.1f} ms (1.3x the reference): "
              f"{c:.1f} ms, x{REF['call']['DR-SPAAM'] / c:.2f} -> {'MET' if goals['dr_spaam_fp32_goal_met'] else 'MISSED'}")
    if "DR-SPAAM cpu bf16" in med:
        c = med["DR-SPAAM cpu bf16"]["call"]
        goals["dr_spaam_bf16_call_ms"] = c
        goals["dr_spaam_bf16_goal_met"] = c < 50.0
        print(f"goal DR-SPAAM bf16 call < 50 ms: {c:.1f} ms -> {'MET' if c < 50 else 'MISSED'}"
              + ("" if bf16_hw else " (this CPU has no bf16 units)"))
    for model in args.models.split(","):
        key = f"{model} cpu ort-int8"
        if key in med:
            r = med[f"{model} cpu fp32"]["network"] / med[key]["network"]
            rc = med[f"{model} cpu fp32"]["call"] / med[key]["call"]
            goals[f"{model}_int8_vs_fp32_network"] = r
            goals[f"{model}_int8_vs_fp32_call"] = rc
            print(f"goal {model} int8 (ONNX Runtime) network >= 1.5x PyTorch fp32: x{r:.2f} (whole call x{rc:.2f}) -> "
                  f"{'MET' if r >= 1.5 else 'MISSED'}" + ("" if not bf16_hw else " (this CPU has bf16 units)"))
    result = {"threads": torch.get_num_threads(), "rounds": args.rounds, "cpu_bf16_units": bf16_hw,
              "median_ms": med, "p90_ms": p90, "reference_ms": REF, "goals": goals, "execution": chosen}
    if not args.no_batched:
        result["batched"] = _batched_section(args, scans, phi)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return result


def _batched_section(args, scans: np.ndarray, phi: np.ndarray) -> list[dict]:
    """Measure and print the batched-streams section; its rows also go to ``--json``."""
    sizes = [int(b) for b in args.batch_sizes.split(",")]
    models = args.batch_models.split(",")
    rows = measure_batched(models, sizes, args.batch_rounds, 1, scans, phi, args.batch_executions.split(","))
    defaults = {m: _golden_detector(m, phi) for m in models}
    print_batched(rows, args.batch_rounds, {m: f"{d.execution} -> Detector.batched {d.batched}"
                                            for m, d in defaults.items()})
    if args.json and args.batched_only:
        Path(args.json).write_text(json.dumps({"batched": rows}, indent=2) + "\n")
    return rows


if __name__ == "__main__":
    main()
