"""Scans per second of the training-free leg detector (detector.runtime.legs) on one core, beside DROW3 in the same run.

Run: ``.venv/bin/python -m benchmarks.perf_legs [--scans 200] [--rounds 5] [--json out.json]``

The scans are a simulated stream (``crowdsim.testing.scenario_stream("hall", seed=3)``: walls, pillars, a crowd),
450 beams each. Every round times the leg detector over all scans, then the shipped DROW3 (PyTorch float32, one
torch thread: its whole call, cutout to NMS) over the first tenth of them, interleaved round by round; medians.
Goal: at least 1,000 scans/s for the leg detector on one core.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def measure(num_scans: int = 200, rounds: int = 5, warmup: int = 5) -> dict[str, float]:
    """``{"legs_scans_per_s", "drow3_scans_per_s", "ratio"}``: medians over ``rounds`` interleaved rounds."""
    import torch

    from crowdsim.sensor.scanner import get_scanner
    from crowdsim.testing import scenario_stream
    from detector.runtime.legs import LegDetector
    from detector.pretrained import load_pretrained

    torch.set_num_threads(1)
    scans = np.stack([s.ranges for s, _ in scenario_stream("hall", seed=3, num_scans=num_scans)])
    legs = LegDetector(get_scanner("drow").beam_angles())
    drow3 = load_pretrained("DROW3", precision="float32")
    few = scans[:max(1, num_scans // 10)]
    for s in scans[:warmup]:
        legs(s)
        drow3(s)
    t_legs, t_net = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for s in scans:
            legs(s)
        t_legs.append((time.perf_counter() - t0) / len(scans))
        t0 = time.perf_counter()
        for s in few:
            drow3(s)
        t_net.append((time.perf_counter() - t0) / len(few))
    a, b = float(np.median(t_legs)), float(np.median(t_net))
    return {"legs_scans_per_s": 1.0 / a, "drow3_scans_per_s": 1.0 / b, "ratio": b / a, "scans": len(scans),
            "rounds": rounds}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    r = measure(a.scans, a.rounds)
    print(f"leg detector: {r['legs_scans_per_s']:,.0f} scans/s on one core "
          f"({1e3 / r['legs_scans_per_s']:.2f} ms per scan); DROW3 float32, 1 thread: {r['drow3_scans_per_s']:.1f} "
          f"scans/s; x{r['ratio']:.0f}")
    print(f"goal >= 1,000 scans/s: {'MET' if r['legs_scans_per_s'] >= 1000 else 'MISSED'}")
    if a.json:
        Path(a.json).write_text(json.dumps(r, indent=2) + "\n")
    return r


if __name__ == "__main__":
    main()
