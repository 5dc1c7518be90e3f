"""Speed of the DROW format module: writing and reading one recording, against ``np.genfromtxt``.

    python -m benchmarks.perf_drow [--scans 5000] [--beams 450] [--repeat 3]

``np.genfromtxt`` (the published loaders' way of reading the ``.csv``) is the baseline, timed in the
same run on the same file; the read-back is checked to be exact.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from detector.data.drow import read_recording, write_recording


def _best(f, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return min(times)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.perf_drow", description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=5000)
    ap.add_argument("--beams", type=int, default=450)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    s, n = args.scans, args.beams
    scans = np.round(rng.uniform(0.3, 29.96, (s, n)), 2).astype(np.float32)  # 1 cm like the S300
    scans[:, ::7] = rng.uniform(0.3, 29.96, (s, len(range(0, n, 7)))).astype(np.float32)  # and arbitrary floats
    seqs = np.arange(s, dtype=np.int64) * 2 + 100
    times = np.arange(s) * 0.08
    ann = seqs[::20]
    persons = [rng.uniform([0.5, -1.9], [15, 1.9], (rng.integers(0, 6), 2)) for _ in ann]
    with tempfile.TemporaryDirectory() as d:
        t_write = _best(lambda: write_recording(d, "bench", seqs, times, scans, {"persons": persons}, ann), args.repeat)
        csv = Path(d) / "bench.bag.csv"
        t_read = _best(lambda: read_recording(csv), args.repeat)
        t_gen = _best(lambda: np.genfromtxt(csv, delimiter=","), args.repeat)
        rec = read_recording(csv)
        if not (np.array_equal(rec.scans, scans) and np.array_equal(rec.times, times)):
            raise SystemExit("read-back differs from what was written")
        mb = csv.stat().st_size / 1e6
    print(f"{s} scans x {n} beams, csv {mb:.1f} MB, best of {args.repeat}:")
    print(f"  write_recording          {t_write * 1e3:8.1f} ms  ({s / t_write:9.0f} scans/s)")
    print(f"  read_recording           {t_read * 1e3:8.1f} ms  ({s / t_read:9.0f} scans/s)")
    print(f"  baseline np.genfromtxt   {t_gen * 1e3:8.1f} ms  (csv only; read_recording is {t_gen / t_read:.1f}x faster)")
    return {"write_s": t_write, "read_s": t_read, "genfromtxt_s": t_gen}


if __name__ == "__main__":
    main()
