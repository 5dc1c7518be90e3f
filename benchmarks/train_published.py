"""The published DR-SPAAM recipe, exactly, on a GPU (SPEC section 6), with its timings.

Run (on a machine with CUDA; the data: ``crowdsim-generate DATA --annotate all`` or the real DROW set)::

    .venv/bin/python -m benchmarks.train_published DATA --out runs/published.pt --device cuda

The recipe: DR-SPAAM from scratch, T = 10 scans per sample, attention window 11, whole scans (no crop),
40 epochs, Adam with amsgrad, the learning rate decayed exponentially from 1e-3 to 1e-6 over the run,
batches of 8, left-right flips; validated at each epoch's end on ``DATA/val`` (streamed, as the bench
runs it). It is ``crowdsim-train`` with these options (printed before it starts), so it checkpoints,
resumes (``--resume``) and refuses bad input like any run. On a CPU it is the published step at
published size: 4-5 s per step on 2 cores (``benchmarks/perf_train.py``), about 40 hours for 40 epochs of
DROW's 24,000 training samples; ``--max-steps`` stops early (the CPU test runs two steps).

Prints, and writes to ``<out>.timing.json``: the device, the median and p10-p90 step time (the first
step, with CUDA's warm-up, left out), steps per second, and the projected time of the whole run.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

PUBLISHED = ("--model", "DR-SPAAM", "--num-scans", "10", "--window-size", "11", "--crop-points", "0",
             "--epochs", "40", "--lr-start", "1e-3", "--lr-end", "1e-6", "--batch-size", "8", "--flip-prob", "0.5",
             "--precision", "fp32")


def recipe_argv(data: str, out: str, device: str, extra: list[str]) -> list[str]:
    """``crowdsim-train``'s command line of the published recipe (``extra`` appended: e.g. ``--max-steps``)."""
    return [data, "--out", out, "--device", device, *PUBLISHED, *extra]


def main(argv=None) -> int:
    from detector.train import trainer as T
    from detector.cli import run_main

    def body(argv) -> int:
        p = argparse.ArgumentParser(prog="python -m benchmarks.train_published",
                                    description=__doc__.split("\n\n")[0])
        p.add_argument("data", help="DROW-format data set root (train/ and val/)")
        p.add_argument("--out", default="runs/published.pt", help="checkpoint path (also .best.pt, .final.pt)")
        p.add_argument("--device", default="cuda", help="torch device (cuda; cpu for a smoke run)")
        p.add_argument("--max-steps", type=int, default=None, help="stop after this many steps (resumable)")
        p.add_argument("--resume", action="store_true", help="continue --out")
        p.add_argument("--workers", type=int, default=4, help="DataLoader worker processes")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
        a = p.parse_args(argv)
        extra = ["--workers", str(a.workers)]
        if a.max_steps is not None:
            extra += ["--max-steps", str(a.max_steps)]
        if a.resume:
            extra.append("--resume")
        if a.no_progress:
            extra.append("--no-progress")
        cmd = recipe_argv(a.data, a.out, a.device, extra)
        print("published recipe: crowdsim-train " + " ".join(cmd), file=sys.stderr)
        args = T.parse_args(cmd)
        marks = [time.perf_counter()]
        res = T.train(args, step_callback=lambda step, loss: marks.append(time.perf_counter()))
        steps = np.diff(marks)
        timed = steps[1:] if len(steps) > 1 else steps
        report = {"device": _device_name(args.device), "recipe": list(PUBLISHED), "status": res["status"],
                  "steps_run": int(len(steps)), "total_steps": res["total_steps"],
                  "step_seconds_median": float(np.median(timed)) if len(timed) else None,
                  "step_seconds_p10_p90": [float(np.percentile(timed, 10)), float(np.percentile(timed, 90))]
                  if len(timed) else None}
        if report["step_seconds_median"]:
            report["steps_per_second"] = 1.0 / report["step_seconds_median"]
            report["projected_hours"] = res["total_steps"] * report["step_seconds_median"] / 3600.0
        path = Path(a.out).with_name(Path(a.out).stem + ".timing.json")
        path.write_text(json.dumps(report, indent=2) + "\n")
        print(f"published recipe on {report['device']}: {report['steps_run']} steps, median "
              f"{report['step_seconds_median']:.3f} s per step; the whole run ({res['total_steps']} steps) "
              f"~{report.get('projected_hours', float('nan')):.1f} h; {path}", file=sys.stderr)
        return 130 if res["status"] == "interrupted" else 0

    return run_main("train_published", body, argv)


def _device_name(device: str) -> str:
    import torch

    if device.startswith("cuda") and torch.cuda.is_available():
        return torch.cuda.get_device_name(torch.device(device))
    from detector.cli import torch_summary

    return torch_summary(torch.device(device))


if __name__ == "__main__":
    sys.exit(main())
