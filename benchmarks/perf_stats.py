"""Speed and memory of ``crowdsim-stats`` on a DROW-sized data set.

    python -m benchmarks.perf_stats                       # 8 recordings x 10,000 scans (36 M readings)
    python -m benchmarks.perf_stats --recordings 4 --scans 2000

Writes a DROW-format data set of DROW-like ranges (walls with 1 cm jitter, legs passing, long runs of no
return, 29.96 m) into a temporary folder, then runs ``crowdsim-stats`` on it in a child process and reports
its scans/s (wall clock, the whole command) and its peak resident memory. The baseline, in the same run:
reading one of the recordings whole with ``numpy.loadtxt`` (what a plain script would do), as scans/s.
The issue's goal: the whole real DROW v2 (208.8 M readings, 464,000 scans) in under 2 GB at >= 20,000
scans/s; memory does not grow with the data set (only two scans of context and the running sums are kept).
"""
from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from detector.data.drow import write_recording


def drow_like(rng: np.random.Generator, scans: int, beams: int = 450) -> np.ndarray:
    """Ranges that look like a DROW recording to the statistics (not to a detector)."""
    base = rng.uniform(1.0, 12.0, beams)
    base[rng.random(beams) < 0.12] = 29.96                    # open space
    r = base + rng.normal(0.0, 0.01, (scans, beams))
    r[:, base == 29.96] = 29.96
    legs = rng.random((scans, beams)) < 0.01
    r[legs] = rng.uniform(0.5, 8.0, int(legs.sum()))
    return np.round(np.clip(r, 0.05, 29.96), 2)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.perf_stats", description=__doc__.split("\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--recordings", type=int, default=8)
    p.add_argument("--scans", type=int, default=10_000, help="scans per recording")
    p.add_argument("--keep", type=Path, default=None, help="write the data set here instead of a temporary folder")
    a = p.parse_args(argv)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        root = a.keep or Path(tmp)
        t0 = time.perf_counter()
        for k in range(a.recordings):
            r = drow_like(rng, a.scans)
            seqs = np.arange(a.scans)
            ann = seqs[::20]
            write_recording(root / "test", f"rec{k}", seqs, seqs * 0.0787, r,
                            {"persons": [rng.uniform([1, -1], [12, 1], (1, 2)) for _ in ann]}, ann,
                            odometry=np.column_stack([seqs, seqs * 0.0787, seqs * 0.003, np.zeros((a.scans, 2))]))
        size = sum(f.stat().st_size for f in (root / "test").glob("*.csv"))
        n = a.recordings * a.scans
        print(f"data set: {a.recordings} recordings x {a.scans:,} scans = {n:,} scans, {n * 450 / 1e6:.1f} M "
              f"readings, {size / 1e6:.0f} MB of .csv (written in {time.perf_counter() - t0:.1f} s)")
        # crowdsim-stats in a child process: its own peak memory
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "crowdsim.stats", str(root), "--no-progress"], check=True,
                       stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        # baseline: one recording read whole by numpy
        t0 = time.perf_counter()
        np.loadtxt(root / "test" / "rec0.bag.csv", delimiter=",")
        base = time.perf_counter() - t0
    print(f"crowdsim-stats: {n / wall:,.0f} scans/s ({wall:.1f} s for the whole command), peak resident "
          f"memory {peak / 1024:.0f} MB")
    print(f"baseline numpy.loadtxt (one recording, parsing only): {a.scans / base:,.0f} scans/s; crowdsim-stats "
          f"is {(n / wall) / (a.scans / base):.1f}x that, statistics included")
    goal = 20_000
    print(f"goal >= {goal:,} scans/s and < 2 GB: {'met' if n / wall >= goal and peak / 1024 < 2048 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
