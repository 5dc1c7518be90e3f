"""``crowdsim-sim``: run a scenario with its built-in robot controller, record it, summarise what the laser saw.

Example::

    crowdsim-sim --scenario hall --seconds 30 --rerun run.rrd --png scene.png
    crowdsim-sim --scenario hall --seconds 30 --mcap run.mcap      # a ROS 2 bag (crowdsim.io.ros2)

Bad input (unknown scenario or scanner, unreadable file, bad numbers) prints one line naming the problem
and exits with status 2, without a traceback.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

PROG = "crowdsim-sim"


def _parser() -> argparse.ArgumentParser:
    from detector.cli import ArgumentParser

    p = ArgumentParser(prog=PROG, description=__doc__.split("\n")[0].replace("``", ""))
    p.add_argument("--scenario", default="hall",
                   help="scenario preset, a shipped example (lobby, care_aisle) or a scenario .toml/.json file")
    p.add_argument("--seconds", type=float, default=30.0, help="simulated seconds to run")
    p.add_argument("--scanner", default="drow", help="scanner preset (drow, s300_full, jrdb_like) or a .toml/.json file")
    p.add_argument("--pedestrians", type=int, default=None, help="override the scenario's number of pedestrians")
    p.add_argument("--seed", type=int, default=0, help="random seed of the world")
    p.add_argument("--rerun", type=Path, default=None, metavar="RUN.rrd", help="write a rerun recording here")
    p.add_argument("--png", type=Path, default=None, metavar="SCENE.png", help="save a top-down image of the last scan")
    p.add_argument("--mcap", type=Path, default=None, metavar="RUN.mcap",
                   help="write a ROS 2 bag (LaserScan, odometry, TF, ground truth; see crowdsim.io.ros2) here")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse and check every option and output path, without building a world.

    Raises:
        UsageError: naming the option and the value.
    """
    from detector.cli import check_int, check_number, check_output_file

    args = _parser().parse_args(argv)
    check_number("--seconds", args.seconds, lo=0.0, lo_open=True)
    if args.pedestrians is not None:
        check_int("--pedestrians", args.pedestrians, lo=0)
    check_int("--seed", args.seed, lo=0)
    if args.rerun is not None:
        check_output_file("--rerun", args.rerun, suffix=".rrd")
    if args.png is not None:
        check_output_file("--png", args.png, suffix=".png")
    if args.mcap is not None:
        check_output_file("--mcap", args.mcap, suffix=".mcap")
    return args


def _summary_table(rows: list[tuple[str, np.ndarray]]) -> str:
    """A small aligned table: quantity, mean, min, max over scans."""
    head = ("per scan", "mean", "min", "max")
    body = [(name, f"{v.mean():.2f}", f"{v.min():g}", f"{v.max():g}") if v.size else (name, "-", "-", "-")
            for name, v in rows]
    w = [max(len(r[i]) for r in [head, *body]) for i in range(4)]
    line = lambda r: "  ".join([r[0].ljust(w[0])] + [c.rjust(w[i]) for i, c in enumerate(r[1:], 1)])  # noqa: E731
    return "\n".join([line(head), "  ".join("-" * x for x in w), *map(line, body)])


def main(argv: Sequence[str] | None = None) -> int:
    from detector.cli import run_main

    return run_main(PROG, _run, argv, interrupted="the rerun recording so far is closed and readable")


def _run(argv: Sequence[str] | None) -> int:
    args = parse_args(argv)

    from tqdm import tqdm

    from crowdsim.env import make_world
    from crowdsim.sensor.ground_truth import NO_OBJECT, AgentClass
    from crowdsim.sensor.scanner import get_scanner

    scanner = get_scanner(args.scanner)
    world = make_world(args.scenario, scanner, seed=args.seed, num_pedestrians=args.pedestrians)
    scenario = world.scenario

    steps = max(1, int(round(args.seconds / scanner.scan_period)))
    print(f"{PROG}: {getattr(scenario, 'name', args.scenario)} (seed {args.seed}, {len(scenario.pedestrians)} "
          f"pedestrians), scanner {scanner.name}, {steps} scans ({steps * scanner.scan_period:.2f} s)", flush=True)
    recorder = None
    if args.rerun is not None:
        from crowdsim.io.recording import SimRecorder

        recorder = SimRecorder(args.rerun, fov=scanner.fov)
    bag = None
    if args.mcap is not None:
        from crowdsim.io.ros2 import McapBagFile

        bag = McapBagFile(args.mcap, world, {"scenario": str(args.scenario), "seed": str(args.seed),
                                             "command": "crowdsim-sim"})
    in_view = np.zeros(steps, dtype=np.int64)
    persons_in_view = np.zeros(steps, dtype=np.int64)
    hit = np.zeros(steps, dtype=np.int64)
    beams_on = np.zeros(steps, dtype=np.int64)
    collisions = 0
    scan = gt = None
    t0 = time.perf_counter()
    sim_seconds = 0.0
    try:
        for k in tqdm(range(steps), desc=f"{PROG} {getattr(scenario, 'name', args.scenario)}", unit="scan",
                      disable=args.no_progress, file=sys.stderr):
            ts = time.perf_counter()
            scan, gt = world.step()
            sim_seconds += time.perf_counter() - ts
            view = gt.in_view(scanner.fov)
            in_view[k] = np.count_nonzero(view)
            persons_in_view[k] = np.count_nonzero(view & (gt.classes == int(AgentClass.PERSON)))
            hit[k] = np.count_nonzero(gt.beam_hits > 0)
            beams_on[k] = np.count_nonzero((gt.beam_object != NO_OBJECT) & (gt.beam_return == 0))
            collisions += bool(world.robot_collided)
            if recorder is not None:
                recorder.log_world(world, scan, gt)
            if bag is not None:
                bag.write_world(world, scan, gt)
        if bag is not None:
            bag.close()        # complete: moved into place
    finally:
        if recorder is not None:
            recorder.close()
        if bag is not None:
            bag.abort()        # a partial bag is removed (nothing to do after close)
    wall = time.perf_counter() - t0

    print(f"{steps} scans ({steps * scanner.scan_period:.2f} s simulated, scanner {scanner.name}, "
          f"{len(gt.ids)} agents): {steps / max(sim_seconds, 1e-12):.1f} scans/s simulated, "
          f"{steps / max(wall, 1e-12):.1f} scans/s including recording")
    print(_summary_table([
        ("persons in view (<= 15 m)", persons_in_view),
        ("agents in view (<= 15 m)", in_view),
        ("agents hit by >= 1 beam", hit),
        ("beams on people", beams_on),
    ]))
    print(f"robot collisions: {collisions} scan(s) with contact")
    if recorder is not None:
        print(f"rerun recording: {args.rerun}")
    if bag is not None:
        print(f"ROS 2 bag: {args.mcap} (ros2 bag play --clock {args.mcap}; or open it in Foxglove)")
    if args.png is not None:
        from crowdsim.io.render import render_scene

        render_scene(world, scan, gt, path=args.png, annotate_image=True)
        print(f"image of the last scan: {args.png}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
