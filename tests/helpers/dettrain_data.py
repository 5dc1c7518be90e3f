"""A tiny synthetic DROW dataset for the training / evaluation CLI tests (not a test module).

Each recording: a room (circular wall at 6-9 m with a bump), 2 persons made of two leg circles
(radius 6 cm, 20 cm apart) walking across the scanner's view, ray-cast analytically, 1 cm noise,
ranges rounded to 1 cm like the S300. Every 2nd scan is annotated with the persons' centres.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from detector.data.drow import laser_phi, write_recording

NUM_BEAMS = 450


def _raycast(phi: np.ndarray, circles: np.ndarray, wall: np.ndarray) -> np.ndarray:
    """Nearest hit along each beam of circles (k, 3: x, y, radius), else the wall range."""
    d = np.stack([np.cos(phi), np.sin(phi)], axis=1)                  # (N, 2)
    c, a = circles[:, :2], circles[:, 2]
    proj = d @ c.T                                                   # (N, k)
    disc = proj ** 2 - (c ** 2).sum(1)[None] + a[None] ** 2
    t = proj - np.sqrt(np.maximum(disc, 0.0))
    t = np.where((disc >= 0) & (t > 0), t, np.inf)
    return np.minimum(t.min(axis=1), wall)


def make_recording(rng: np.random.Generator, num_scans: int = 30, num_persons: int = 2):
    phi = laser_phi(NUM_BEAMS)
    wall = 6.0 + 3.0 * np.abs(np.sin(2.0 * phi + rng.uniform(0, np.pi)))
    start = np.stack([rng.uniform(1.5, 5.0, num_persons), rng.uniform(-3.0, 3.0, num_persons)], axis=1)
    vel = rng.uniform(-0.06, 0.06, (num_persons, 2))
    scans, persons = [], []
    for t in range(num_scans):
        centre = start + t * vel                                     # (P, 2)
        heading = np.arctan2(vel[:, 1], vel[:, 0]) + np.pi / 2
        swing = 0.1 * np.sin(0.5 * t + np.arange(num_persons))
        off = np.stack([np.cos(heading), np.sin(heading)], axis=1) * 0.1
        fwd = np.stack([-np.sin(heading), np.cos(heading)], axis=1) * swing[:, None]
        legs = np.concatenate([centre + off + fwd, centre - off - fwd])
        circles = np.concatenate([legs, np.full((len(legs), 1), 0.06)], axis=1)
        r = _raycast(phi, circles, wall) + rng.normal(0, 0.01, NUM_BEAMS)
        r[rng.random(NUM_BEAMS) < 0.01] = 29.99
        scans.append(np.round(np.clip(r, 0.01, 29.99), 2))
        persons.append(np.stack([np.hypot(centre[:, 0], centre[:, 1]), np.arctan2(centre[:, 1], centre[:, 0])], 1))
    seqs = np.arange(num_scans) * 3 + 1000
    times = np.arange(num_scans) * 0.08
    ann = np.arange(0, num_scans, 2)
    return seqs, times, np.asarray(scans, np.float32), [persons[i] for i in ann], seqs[ann]


def write_dataset(root: Path, splits: dict[str, int] | None = None, seed: int = 0, num_scans: int = 30) -> Path:
    """Write ``{split: number of recordings}`` (default train 2, val 1, test 1) under ``root``."""
    splits = {"train": 2, "val": 1, "test": 1} if splits is None else splits
    rng = np.random.default_rng(seed)
    for split, n in splits.items():
        for i in range(n):
            seqs, times, scans, persons, ann = make_recording(rng, num_scans=num_scans)
            write_recording(root / split, f"synth_{split}_{i}", seqs, times, scans, {"persons": persons}, ann)
    return root
