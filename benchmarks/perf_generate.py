"""Throughput of ``crowdsim-generate``: scans per second with 1 and 2 local workers (and optionally Ray).

    python -m benchmarks.perf_generate [--recordings 4] [--scans 300] [--scenarios hall,aisle,corridor] [--ray]

Both runs generate the same data set into temporary folders (the bytes are compared: they must be
identical); the table gives wall-clock scans per second, scans per second per worker, the speed-up over
one worker measured in the same run, and where a worker's time goes (simulating vs writing the files).
"""
from __future__ import annotations

import argparse
import hashlib
import os
import tempfile
import time
from pathlib import Path

from crowdsim.generate import GenerateConfig, generate


def _hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "run_log.json"}


def _run(cfg: GenerateConfig, workers: int, backend: str, root: Path) -> dict:
    out = root / f"{backend}{workers}"
    t = time.perf_counter()
    res = generate(out, cfg, workers=workers, backend=backend, progress=False)
    wall = time.perf_counter() - t
    recs = res.run_log["recordings"]
    scans = sum(r["scans"] for r in recs)
    return {"label": f"{backend} x{workers}", "workers": workers, "wall": wall, "scans": scans,
            "sim": sum(r["simulate_s"] for r in recs), "write": sum(r["write_s"] for r in recs),
            "hashes": _hashes(out)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.perf_generate", description=__doc__.split("\n")[0])
    ap.add_argument("--recordings", type=int, default=4)
    ap.add_argument("--scans", type=int, default=300)
    ap.add_argument("--scenarios", default="hall,aisle,corridor")
    ap.add_argument("--ray", action="store_true", help="also time the Ray backend (2 CPUs; includes Ray's start-up)")
    args = ap.parse_args(argv)
    cfg = GenerateConfig(recordings=args.recordings, scans=args.scans, scenarios=tuple(args.scenarios.split(",")),
                         split=(1.0, 0.0, 0.0))
    print(f"{args.recordings} recordings x {args.scans} scans ({args.scenarios}), {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        runs = [_run(cfg, 1, "local", root), _run(cfg, 2, "local", root)]
        if args.ray:
            runs.append(_run(cfg, 2, "ray", root))
    base = runs[0]
    head = f"{'run':<10} {'wall s':>7} {'scans/s':>8} {'scans/s/worker':>15} {'speed-up':>9} {'sim ms/scan':>12} {'write ms/scan':>14} {'same bytes':>11}"
    print(head)
    print("-" * len(head))
    for r in runs:
        rate = r["scans"] / r["wall"]
        print(f"{r['label']:<10} {r['wall']:7.2f} {rate:8.0f} {rate / r['workers']:15.0f} "
              f"{base['wall'] / r['wall']:8.2f}x {1e3 * r['sim'] / r['scans']:12.2f} {1e3 * r['write'] / r['scans']:14.2f} "
              f"{str(r['hashes'] == base['hashes']):>11}")


if __name__ == "__main__":
    main()
