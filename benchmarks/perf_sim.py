"""Simulator throughput: scans per second of the simulated SICK S300, against the number of pedestrians.

Run single-core, as the figures are meant (numpy must not spread over threads)::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 .venv/bin/python -m benchmarks.perf_sim
    OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.perf_sim --quick      # fewer repeats

Scanner part (this file's first section): a room of 20 m x 12 m with 30 wall segments (4 outer walls,
5 boxes, 6 free walls), P persons = 2P leg circles (radius 5-7 cm, random velocities of a walking
person's legs, up to about 3 m/s for a swing leg) at random places, the DROW preset scanner near the
middle of the room, moving and turning. Compared, per configuration:

- ``numpy``: ``crowdsim.scanner.measure`` (exact raycast, labels, and with the DROW preset's noise and
  quantisation; mixed pixels on/off, time skew on/off);
- ``pymunk``: the oracle, 450 x ``space.segment_query_first`` with static shapes and the laser
  ShapeFilter, plus the label lookup (no skew: pymunk sees one state of the world at a time). With skew,
  pymunk needs the legs moved and reindexed before each beam: measured on one scene only (it is slow).

Sections are functions returning rows (dicts), printed by :func:`print_table`; :func:`main` runs them.
World/env figures belong in further ``bench_*`` functions added to ``SECTIONS``.
"""
from __future__ import annotations

import argparse
import math
import os
import time
from typing import Callable, Iterable

import numpy as np

from crowdsim.ground_truth import NO_OBJECT, Part
from crowdsim.raycast import polygon_edges
from crowdsim.scanner import ScannerSpec, SweepGeometry, measure, sweep_rays

ROOM_W, ROOM_H = 20.0, 12.0

# pymunk categories as in STACK.md
WALL_CAT, LEG_CAT, LASER_CAT = 0x1, 0x2, 0x10


# --- scenes --------------------------------------------------------------------------------------
def room_walls(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """30 wall segments: outer walls (4), 5 boxes (20 edges), 6 free-standing walls."""
    a, b = polygon_edges(np.array([[0, 0], [ROOM_W, 0], [ROOM_W, ROOM_H], [0, ROOM_H]], float))
    seg_a, seg_b = [a], [b]
    for _ in range(5):
        c = rng.uniform([2, 2], [ROOM_W - 2, ROOM_H - 2])
        w, h = rng.uniform(0.4, 1.5, 2)
        a, b = polygon_edges(c + np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2)
        seg_a.append(a)
        seg_b.append(b)
    p = rng.uniform([1, 1], [ROOM_W - 1, ROOM_H - 1], (6, 2))
    ang = rng.uniform(0, 2 * math.pi, 6)
    q = p + rng.uniform(0.5, 3.0, 6)[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
    seg_a.append(p)
    seg_b.append(np.clip(q, 0.1, [ROOM_W - 0.1, ROOM_H - 0.1]))
    return np.concatenate(seg_a), np.concatenate(seg_b)


def room_scene(seed: int, persons: int, *, moving_scanner: bool = True) -> SweepGeometry:
    """A room with ``persons`` two-legged people at random places (legs 8-30 cm apart)."""
    rng = np.random.default_rng(seed)
    seg_a, seg_b = room_walls(rng)
    pose = np.array([ROOM_W / 2 + rng.uniform(-1, 1), ROOM_H / 2 + rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi)])
    centers = rng.uniform([0.5, 0.5], [ROOM_W - 0.5, ROOM_H - 0.5], (persons, 2))
    # keep people off the scanner itself
    near = np.hypot(*(centers - pose[:2]).T) < 0.6
    centers[near] += 1.0
    heading = rng.uniform(-math.pi, math.pi, persons)
    side = np.stack([-np.sin(heading), np.cos(heading)], 1) * rng.uniform(0.04, 0.15, (persons, 1))
    legs = np.concatenate([centers + side, centers - side])           # left legs, then right legs
    speed = rng.uniform(0.0, 1.6, persons)
    walk = np.stack([np.cos(heading), np.sin(heading)], 1) * speed[:, None]
    swing = rng.random(persons) < 0.5                                  # one leg swings at ~2.3x body speed
    v_left = np.where(swing[:, None], 2.3 * walk, 0.0 * walk)
    v_right = np.where(swing[:, None], 0.0 * walk, 2.3 * walk)
    ids = np.arange(persons, dtype=np.int64)
    twist = (0.6, -0.3, 0.5) if moving_scanner else (0.0, 0.0, 0.0)
    return SweepGeometry(
        seg_a=seg_a, seg_b=seg_b, circ_center=legs, circ_velocity=np.concatenate([v_left, v_right]),
        circ_radius=rng.uniform(0.05, 0.07, 2 * persons), circ_object=np.concatenate([ids, ids]),
        circ_part=np.concatenate([np.full(persons, int(Part.LEFT_LEG)), np.full(persons, int(Part.RIGHT_LEG))]),
        scanner_pose=pose, scanner_twist=twist)


# --- the pymunk oracle ---------------------------------------------------------------------------
class PymunkLaser:
    """450 x ``segment_query_first`` on a pymunk space holding the walls (static) and the legs."""

    def __init__(self, geometry: SweepGeometry, kinematic_legs: bool = False):
        import pymunk

        self.pymunk = pymunk
        self.space = space = pymunk.Space()
        wall_filter = pymunk.ShapeFilter(categories=WALL_CAT)
        leg_filter = pymunk.ShapeFilter(categories=LEG_CAT, mask=LASER_CAT)
        self.laser_filter = pymunk.ShapeFilter(categories=LASER_CAT, mask=WALL_CAT | LEG_CAT)
        shapes = []
        for a, b in zip(geometry.seg_a.tolist(), geometry.seg_b.tolist()):
            s = pymunk.Segment(space.static_body, tuple(a), tuple(b), 0.0)
            s.filter = wall_filter
            shapes.append(s)
        self.bodies = []
        for c, r in zip(geometry.circ_center.tolist(), geometry.circ_radius.tolist()):
            if kinematic_legs:
                body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                body.position = tuple(c)
                s = pymunk.Circle(body, r)
                space.add(body)
                self.bodies.append(body)
            else:
                s = pymunk.Circle(space.static_body, r, tuple(c))
            s.filter = leg_filter
            shapes.append(s)
        space.add(*shapes)
        self.index = {s: i for i, s in enumerate(shapes)}
        self.geometry = geometry

    def scan(self, origins: np.ndarray, directions: np.ndarray, max_range: float) -> tuple[np.ndarray, np.ndarray]:
        """(t, hit) as ``crowdsim.raycast.cast_rays`` returns them (inf / -1 for no hit)."""
        B = origins.shape[0]
        t = np.full(B, np.inf)
        hit = np.full(B, -1, dtype=np.int64)
        q = self.space.segment_query_first
        index = self.index
        ends = origins + directions * max_range
        for j, (o, e) in enumerate(zip(origins.tolist(), ends.tolist())):
            info = q(tuple(o), tuple(e), 0.0, self.laser_filter)
            if info is not None:
                t[j] = info.alpha * max_range
                hit[j] = index[info.shape]
        return t, hit

    def scan_skewed(self, origins: np.ndarray, directions: np.ndarray, dt: np.ndarray,
                    max_range: float) -> tuple[np.ndarray, np.ndarray]:
        """Per beam: move every leg to where it is at that beam's time, reindex, query (kinematic legs)."""
        if not self.bodies:
            raise ValueError("PymunkLaser.scan_skewed needs kinematic_legs=True")
        B = origins.shape[0]
        t = np.full(B, np.inf)
        hit = np.full(B, -1, dtype=np.int64)
        c0 = self.geometry.circ_center
        v = self.geometry.circ_velocity
        ends = origins + directions * max_range
        for j in range(B):
            pos = (c0 + v * dt[j]).tolist()
            for body, p in zip(self.bodies, pos):
                body.position = tuple(p)
                self.space.reindex_shapes_for_body(body)
            info = self.space.segment_query_first(tuple(origins[j].tolist()), tuple(ends[j].tolist()), 0.0,
                                                  self.laser_filter)
            if info is not None:
                t[j] = info.alpha * max_range
                hit[j] = self.index[info.shape]
        return t, hit


def pymunk_labels(geometry: SweepGeometry, hit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    S = geometry.num_segments
    obj = np.concatenate([np.full(S, NO_OBJECT), geometry.circ_object, [NO_OBJECT]])[hit]
    part = np.concatenate([np.full(S, int(Part.WALL)), geometry.circ_part, [int(Part.NOTHING)]]).astype(np.int8)[hit]
    return obj, part


# --- timing helpers ------------------------------------------------------------------------------
def per_call(fn: Callable[[], object], min_time: float = 0.3, repeats: int = 5) -> tuple[float, float]:
    """Seconds per call, best of ``repeats`` runs of at least ``min_time`` s each: (wall clock, CPU time).

    On a shared machine the CPU time (``time.process_time``) is the steadier figure: it leaves out the
    time this process waited for a core (both still include cache contention).
    """
    fn()
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        el = time.perf_counter() - t0
        if el >= min_time / 4 or n >= 1 << 20:
            break
        n *= 2
    n = max(1, int(n * (min_time / max(el, 1e-9))))
    best_wall = best_cpu = math.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            fn()
        best_wall = min(best_wall, (time.perf_counter() - t0) / n)
        best_cpu = min(best_cpu, (time.process_time() - c0) / n)
    return best_wall, best_cpu


def _row(persons: int, method: str, variant: str, wall: float, cpu: float) -> dict:
    return {"section": "scanner", "persons": persons, "method": method, "variant": variant,
            "ms/scan": wall * 1e3, "scans/s": 1.0 / wall, "cpu ms/scan": cpu * 1e3, "cpu scans/s": 1.0 / cpu}


# --- sections ------------------------------------------------------------------------------------
def bench_scanner(quick: bool = False, persons_list: Iterable[int] = (10, 50, 200)) -> list[dict]:
    """Scans/s of ``measure`` and of the pymunk oracle against the number of pedestrians."""
    rows = []
    n_scenes = 3 if quick else 8
    min_time = 0.1 if quick else 0.3
    drow = ScannerSpec()
    variants = [("skew+mixed", drow),
                ("skew, no mixed", drow.replace(mixed_pixels=False)),
                ("no skew+mixed", drow.replace(time_skew=False)),
                ("no skew, no mixed", drow.replace(time_skew=False, mixed_pixels=False))]
    for persons in persons_list:
        scenes = [room_scene(100 + i, persons) for i in range(n_scenes)]
        rng = np.random.default_rng(0)
        for label, spec in variants:
            it = iter(range(1 << 62))
            fn = lambda: measure(spec, scenes[next(it) % n_scenes], 0.0, rng)  # noqa: E731
            rows.append(_row(persons, "numpy measure", label, *per_call(fn, min_time)))
        # pymunk oracle, no skew (static shapes), with labels
        lasers = [PymunkLaser(g) for g in scenes[: max(2, n_scenes // 4)]]
        spec = drow.replace(time_skew=False)
        rays = [sweep_rays(spec, g)[:2] for g in scenes[: len(lasers)]]
        it = iter(range(1 << 62))

        def oracle() -> None:
            k = next(it) % len(lasers)
            _, hit = lasers[k].scan(rays[k][0], rays[k][1], spec.max_range)
            pymunk_labels(lasers[k].geometry, hit)

        rows.append(_row(persons, "pymunk oracle", "no skew", *per_call(oracle, min_time, repeats=3)))
        # pymunk with skew: legs moved and reindexed per beam (one scan is enough to see the cost)
        g = scenes[0]
        kin = PymunkLaser(g, kinematic_legs=True)
        o, d, dt, _ = sweep_rays(drow, g)
        t0, c0 = time.perf_counter(), time.process_time()
        kin.scan_skewed(o, d, dt, drow.max_range)
        rows.append(_row(persons, "pymunk oracle", "skew (per-beam)", time.perf_counter() - t0,
                         time.process_time() - c0))
    return rows


# name -> function(quick: bool, persons_list: Iterable[int]) -> rows; world/env sections go here too
SECTIONS: dict[str, Callable[..., list[dict]]] = {"scanner": bench_scanner}


def print_table(rows: list[dict]) -> None:
    if not rows:
        return
    cols = list(rows[0].keys())
    fmt = {c: (lambda v: f"{v:.3f}" if isinstance(v, float) and v < 100 else
               (f"{v:.0f}" if isinstance(v, float) else str(v))) for c in cols}
    cells = [[fmt[c](r.get(c, "")) for c in cols] for r in rows]
    width = [max(len(c), *(len(x[i]) for x in cells)) for i, c in enumerate(cols)]
    print("  ".join(c.ljust(w) for c, w in zip(cols, width)))
    for x in cells:
        print("  ".join(v.ljust(w) for v, w in zip(x, width)))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer scenes and shorter timing runs")
    ap.add_argument("--sections", nargs="*", default=list(SECTIONS), choices=list(SECTIONS))
    ap.add_argument("--persons", nargs="*", type=int, default=[10, 50, 200], help="crowd sizes (scanner section)")
    args = ap.parse_args(argv)
    threads = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    print(f"# perf_sim: numpy {np.__version__}, threads env {threads}, cpu count {os.cpu_count()}, "
          f"load average {os.getloadavg()[0]:.2f}")
    if threads["OMP_NUM_THREADS"] != "1":
        print("# note: run with OMP_NUM_THREADS=1 for single-core figures")
    for name in args.sections:
        rows = SECTIONS[name](quick=args.quick, persons_list=args.persons)
        print(f"\n## {name}")
        print_table(rows)
        ratio_rows = [r for r in rows if r.get("method") == "numpy measure" and r.get("variant") == "skew+mixed"]
        for r in ratio_rows:
            base = [x for x in rows if x["persons"] == r["persons"] and x["method"] == "pymunk oracle"
                    and x["variant"] == "no skew"]
            if base:
                print(f"# {r['persons']:4d} persons: numpy skew+mixed runs {base[0]['cpu ms/scan'] / r['cpu ms/scan']:.2f}x "
                      f"as many scans/s (CPU time) as the pymunk oracle without skew")
    print(f"\n# load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
