"""``crowdsim-sim``: run a scenario with its built-in robot controller, record it, summarise what the laser saw.

Example::

    crowdsim-sim --scenario hall --seconds 30 --rerun run.rrd --png scene.png
    crowdsim-sim --scenario hall --seconds 30 --mcap run.mcap      # a ROS 2 bag (crowdsim.io.ros2)
    crowdsim-sim --scenario hall --seconds 30 --track --mcap run.mcap --rerun run.rrd   # DR-SPAAM + tracker

``--track [DETECTOR]`` runs a detector (default DR-SPAAM; any name ``crowdsim-bench --detector`` takes) on every
scan and the tracking-by-detection baseline (:mod:`detector.track.kalman`, with the robot's odometry) on its
detections; the tracks go into the bag (``/tracks/markers``: ids and velocity arrows) and the rerun recording
(``tracks/<detector>``), and their HOTA, AssA, IDF1, ID switches and velocity error against the run's exact
identities are printed (persons hit by fewer than 3 beams don't-care, as in crowdsim-bench).

Bad input (unknown scenario or scanner, unreadable file, bad numbers, a run too long to hold) prints one line
naming the problem and exits with status 2, without a traceback, before the world is built or anything is
written. Outputs (``--rerun``, ``--png``, ``--mcap``): missing folders are made; an output is never the
scenario or scanner file; an existing file is replaced only when it is an earlier output of crowdsim (a
rerun recording of application ``crowdsim``, a PNG tagged ``Software: crowdsim``, a bag whose ``crowdsim``
metadata names this command) and ``--force`` is given. A failure removes what the run started writing; on
Ctrl-C the rerun recording so far is kept, closed and readable.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import uuid
from pathlib import Path
from typing import Sequence

import numpy as np

PROG = "crowdsim-sim"
MAX_SECONDS = 86_400.0          # one simulated day: 1.08 million DROW scans
MAX_SCANS = 2_000_000           # whatever the scanner's period: the per-scan summaries are held in memory
MAX_PEDESTRIANS = 1_000         # the presets hold tens


def _parser() -> argparse.ArgumentParser:
    from detector.cli import ArgumentParser

    p = ArgumentParser(prog=PROG, description=__doc__.split("\n")[0].replace("``", ""))
    p.add_argument("--scenario", default="hall",
                   help="scenario preset, a shipped example (lobby, care_aisle) or a scenario .toml/.json file")
    p.add_argument("--seconds", type=float, default=30.0, help=f"simulated seconds to run (at most {MAX_SECONDS:g})")
    p.add_argument("--scanner", default="drow", help="scanner preset (drow, s300_full, jrdb_like) or a .toml/.json file")
    p.add_argument("--pedestrians", type=int, default=None,
                   help=f"override the scenario's number of pedestrians (at most {MAX_PEDESTRIANS})")
    p.add_argument("--seed", type=int, default=0, help="random seed of the world")
    p.add_argument("--rerun", type=Path, default=None, metavar="RUN.rrd", help="write a rerun recording here")
    p.add_argument("--png", type=Path, default=None, metavar="SCENE.png", help="save a top-down image of the last scan")
    p.add_argument("--mcap", type=Path, default=None, metavar="RUN.mcap",
                   help="write a ROS 2 bag (LaserScan, odometry, TF, ground truth; see crowdsim.io.ros2) here")
    p.add_argument("--track", nargs="?", const="DR-SPAAM", default=None, metavar="DETECTOR",
                   help="run DETECTOR (default DR-SPAAM; legs, DROW3, DROW, a plug-in or package.module:factory) and "
                        "the Kalman tracker on every scan; tracks into --mcap / --rerun, scores printed")
    p.add_argument("--force", action="store_true", help="replace earlier outputs of crowdsim-sim")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def _rrd_is_ours(path: Path) -> bool:
    from crowdsim.io.recording import written_by_crowdsim

    return written_by_crowdsim(path)


def _png_is_ours(path: Path) -> bool:
    from PIL import Image

    with Image.open(path) as im:
        return str(getattr(im, "text", {}).get("Software", "")).startswith("crowdsim")


def _mcap_is_ours(path: Path) -> bool:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return any(m.name == "crowdsim" and m.metadata.get("command") == PROG
                   for m in make_reader(f).iter_metadata())


OUTPUTS = (("--rerun", "rerun", ".rrd", _rrd_is_ours), ("--png", "png", ".png", _png_is_ours),
           ("--mcap", "mcap", ".mcap", _mcap_is_ours))


def _input_files(args: argparse.Namespace) -> list[Path]:
    """The files the run reads (a scenario or scanner given as a file)."""
    return [Path(v) for v in (args.scenario, args.scanner) if Path(v).suffix in (".toml", ".json") or Path(v).is_file()]


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse and check every option and output path, without building a world or writing anything.

    Raises:
        UsageError: naming the option and the value.
    """
    from detector.cli import check_int, check_new_output_file, check_number

    args = _parser().parse_args(argv)
    check_number("--seconds", args.seconds, lo=0.0, hi=MAX_SECONDS, lo_open=True)
    if args.pedestrians is not None:
        check_int("--pedestrians", args.pedestrians, lo=0, hi=MAX_PEDESTRIANS)
    check_int("--seed", args.seed, lo=0)
    inputs = _input_files(args)
    for option, dest, suffix, ours in OUTPUTS:
        if getattr(args, dest) is not None:
            check_new_output_file(option, getattr(args, dest), suffix=suffix, inputs=inputs, force=args.force,
                                  ours=ours, prog=PROG)
    return args


def _num_scans(args: argparse.Namespace, scanner) -> int:
    """Scans of the run: ``--seconds`` over the scanner's period, bounded by :data:`MAX_SCANS`."""
    from detector.cli import UsageError

    steps = max(1, int(round(args.seconds / scanner.scan_period)))
    if steps > MAX_SCANS:
        raise UsageError(f"--seconds = {args.seconds:g}: {steps:,} scans of scanner {scanner.name!r} (one per "
                         f"{scanner.scan_period:g} s): must be <= {MAX_SCANS:,} scans")
    return steps


def _world(args: argparse.Namespace, scanner):
    """The world; a scenario that cannot hold ``--pedestrians`` names the option."""
    from crowdsim.errors import ScenarioError, not_text
    from crowdsim.scenes.presets import resolve_scenario
    from crowdsim.sim.world import World
    from detector.cli import UsageError

    try:
        scenario = resolve_scenario(args.scenario, args.seed, args.pedestrians)
    except UnicodeDecodeError as e:
        raise not_text(args.scenario, e) from None
    except ScenarioError as e:
        if args.pedestrians is None:
            raise
        resolve_scenario(args.scenario, args.seed)         # the scenario's own error first, if it has one
        raise UsageError(f"--pedestrians = {args.pedestrians}: {e}") from None
    return World(scenario, scanner=scanner, seed=args.seed)


class _Tracking:
    """``--track``: the detector, the tracker and the frames scored against the run's exact identities."""

    MIN_BEAMS = 3              # persons hit by fewer beams are don't-care, as crowdsim-bench's --min-beams default

    def __init__(self, target: str, scanner) -> None:
        from crowdsim.testing import load_detector
        from detector.cli import UsageError
        from detector.runtime.protocol import DetectorError
        from detector.track.kalman import Tracker

        try:
            self.det = load_detector(target, scanner=scanner, name=target)
        except (DetectorError, ValueError) as e:
            raise UsageError(f"--track = {target!r}: {e}") from None
        self.name, self.dt = target, float(scanner.scan_period)
        self.entity = "".join(ch if ch.isalnum() or ch in "_-." else "_" for ch in target) or "tracks"
        self.tracker = Tracker()
        self.frames: list = []

    def step(self, scan, gt, recorder=None):
        """Detect and track one scan (into ``recorder`` too, when given); its tracks, laser frame."""
        from detector.data.labels import AgentClass
        from detector.track.scoring import TrackFrame

        xy, scores = self.det(scan.ranges)
        tracks = self.tracker.step(xy, scores, self.dt, gt.odom_pose)
        if recorder is not None:
            recorder.log_tracks(self.entity, tracks.ids, *self.to_world(tracks, gt))
        person = gt.classes == int(AgentClass.PERSON)
        self.frames.append(TrackFrame.of(gt.ids[person], gt.centers[person], gt.velocities[person],
                                         gt.beam_hits[person] < self.MIN_BEAMS, tracks.ids, tracks.xy,
                                         tracks.velocity))
        return tracks

    @staticmethod
    def to_world(tracks, gt) -> tuple[np.ndarray, np.ndarray]:
        """Laser-frame tracks in the world frame (the true scanner pose: what the recording draws)."""
        x, y, th = gt.scanner_pose
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        return tracks.xy @ R.T + [x, y], tracks.velocity @ R.T

    def report(self) -> str:
        from detector.track.scoring import combine, score_sequence, summary

        s = summary(combine([score_sequence(self.frames)]))
        return (f"tracks of {self.name} (Kalman + Hungarian, defaults of detector.track.kalman), against the exact "
                f"identities (persons hit by fewer than {self.MIN_BEAMS} beams don't-care): HOTA {s['HOTA']:.1f}, "
                f"DetA {s['DetA']:.1f}, AssA {s['AssA']:.1f}, IDF1 {s['IDF1']:.1f}, {int(s['IDSW'])} ID switches, "
                f"velocity error RMSE {s['vel_rmse']:.2f} m/s (median {s['vel_median']:.2f}, "
                f"{int(s['vel_pairs'])} matches)")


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

    return run_main(PROG, _run, argv, interrupted="the rerun recording so far is closed and readable; a partial "
                                                   "--mcap is removed")


def _run(argv: Sequence[str] | None) -> int:
    args = parse_args(argv)

    from tqdm import tqdm

    from detector.data.labels import NO_OBJECT, AgentClass
    from crowdsim.sensor.scanner import get_scanner
    from detector.cli import Outputs

    scanner = get_scanner(args.scanner)
    steps = _num_scans(args, scanner)
    world = _world(args, scanner)
    scenario = world.scenario
    tracking = None if args.track is None else _Tracking(args.track, scanner)
    with Outputs() as made:
        for option, dest, _, _ in OUTPUTS:
            if getattr(args, dest) is not None:
                made.probe(option, getattr(args, dest))      # before the work: the folder can take it
        recorder = rrd_tmp = None
        if args.rerun is not None:
            from crowdsim.io.recording import SimRecorder

            # into a hidden temporary, renamed when closed: --rerun is the complete recording or untouched
            rrd_tmp = made.add(args.rerun.with_name(f".{args.rerun.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"))
            recorder = SimRecorder(rrd_tmp, fov=scanner.fov)
        bag = None
        if args.mcap is not None:
            from crowdsim.io.ros2 import McapBagFile

            bag = McapBagFile(made.add(args.mcap), world, {"scenario": str(args.scenario), "seed": str(args.seed),
                                                           "command": PROG}, tracks=tracking is not None)
        print(f"{PROG}: {getattr(scenario, 'name', args.scenario)} (seed {args.seed}, {len(scenario.pedestrians)} "
              f"pedestrians), scanner {scanner.name}, {steps} scans ({steps * scanner.scan_period:.2f} s)", flush=True)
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
                tracks = None if tracking is None else tracking.step(scan, gt, recorder)
                if bag is not None:
                    bag.write_world(world, scan, gt, tracks)
            if bag is not None:
                bag.close()        # complete: moved into place
        except KeyboardInterrupt:
            if recorder is not None:                       # what was recorded so far stays, closed and readable
                recorder.close()
                os.replace(rrd_tmp, made.add(args.rerun))
                made.keep(args.rerun)
                recorder = None
            raise
        finally:
            if recorder is not None:
                recorder.close()
            if bag is not None:
                bag.abort()        # a partial bag is removed (nothing to do after close)
        if recorder is not None:
            os.replace(rrd_tmp, made.add(args.rerun))
        wall = time.perf_counter() - t0
        if args.png is not None:
            from crowdsim.io.render import render_scene

            render_scene(world, scan, gt, path=made.add(args.png), annotate_image=True)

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
    if tracking is not None:
        print(tracking.report())
    if recorder is not None:
        print(f"rerun recording: {args.rerun}")
    if bag is not None:
        print(f"ROS 2 bag: {args.mcap} (ros2 bag play --clock {args.mcap}; or open it in Foxglove)")
    if args.png is not None:
        print(f"image of the last scan: {args.png}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
