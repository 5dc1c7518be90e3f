"""What writing an MCAP bag adds to the simulation loop of ``crowdsim-sim --scenario hall --seconds 30``.

    python -m benchmarks.perf_mcap [--scenario hall] [--seconds 30] [--rounds 3]

Two identical worlds (same scenario, scanner and seed) are stepped side by side, scan by scan (which one goes
first alternating), so that both see the same machine load: one only simulates (the baseline, ``World.step``), the other simulates and writes
every scan to a bag (:class:`crowdsim.io.ros2.McapBagFile`, the writer ``crowdsim-sim --mcap`` uses, into a
temporary folder). Start-up (building the worlds, opening the bag) is excluded; closing the bag (the last
chunk, the summary, the rename) is included. Prints both loop times, the writing time, the overhead (the loop
with the bag over the loop without, minus one: it includes the two worlds' own timing noise) and the writing
time over the loop without the bag, per round and their medians; the issue's budget is 20 %.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path


def measure_overhead(scenario: str = "hall", seconds: float = 30.0, seed: int = 0, folder: str | Path | None = None
                     ) -> dict[str, float]:
    """One round: the simulation loop with and without the bag. Returns seconds and the overhead ratio."""
    from crowdsim.env import make_world
    from crowdsim.io.ros2 import McapBagFile

    base = make_world(scenario, "drow", seed=seed)
    rec = make_world(scenario, "drow", seed=seed)
    steps = max(1, int(round(seconds / base.scanner.scan_period)))
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        path = Path(tmp) / "run.mcap"
        bag = McapBagFile(path, rec, {"scenario": scenario, "seed": str(seed)})
        t_sim = t_rec = t_write = 0.0
        for k in range(steps):
            # which world steps first alternates: the second runs on caches the first just warmed
            if k % 2:
                t0 = time.perf_counter()
                scan, gt = rec.step()
                t1 = time.perf_counter()
                bag.write_world(rec, scan, gt)
                t2 = time.perf_counter()
                base.step()
                t3 = time.perf_counter()
                t_rec, t_write, t_sim = t_rec + t1 - t0, t_write + t2 - t1, t_sim + t3 - t2
            else:
                t0 = time.perf_counter()
                base.step()
                t1 = time.perf_counter()
                scan, gt = rec.step()
                t2 = time.perf_counter()
                bag.write_world(rec, scan, gt)
                t3 = time.perf_counter()
                t_sim, t_rec, t_write = t_sim + t1 - t0, t_rec + t2 - t1, t_write + t3 - t2
        t0 = time.perf_counter()
        bag.close()
        t_write += time.perf_counter() - t0
        size = path.stat().st_size
    return {"steps": steps, "loop_s": t_sim, "loop_with_bag_s": t_rec + t_write, "write_s": t_write,
            "overhead": (t_rec + t_write) / t_sim - 1.0, "write_share": t_write / t_sim, "bag_bytes": size}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenario", default="hall")
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args(argv)
    rows = []
    print(f"{'round':>5}  {'scans':>5}  {'loop s':>7}  {'with bag s':>10}  {'writing s':>9}  {'overhead':>8}  "
          f"{'writing/loop':>12}  {'bag MB':>6}")
    for k in range(args.rounds):
        r = measure_overhead(args.scenario, args.seconds, seed=k)
        rows.append(r)
        print(f"{k:>5}  {r['steps']:>5}  {r['loop_s']:7.3f}  {r['loop_with_bag_s']:10.3f}  {r['write_s']:9.3f}  "
              f"{100 * r['overhead']:7.1f}%  {100 * r['write_share']:11.1f}%  {r['bag_bytes'] / 1e6:6.2f}")
    med = statistics.median(r["overhead"] for r in rows)
    share = statistics.median(r["write_share"] for r in rows)
    per = statistics.median(r["write_s"] / r["steps"] for r in rows)
    print(f"median overhead {100 * med:.1f}%, writing/loop {100 * share:.1f}% ({1e6 * per:.0f} us per scan); "
          f"budget 20%")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
