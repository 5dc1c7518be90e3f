"""The bench's exact-truth breakdowns: every bin's persons counted again from the sidecars and annotations alone,
every bin's recall recomputed from ``--detections`` with an independent matching (scipy's maximum bipartite
matching), the false-positive causes on a scene built for them."""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy.optimize import linear_sum_assignment

from detector.eval import breakdown as bd
from benchmarks.bench import cli as bench
from sim_folders import simulated_folder

STRIDES = (1, 3)
BURN_IN = 4 * max(STRIDES)
MIN_BEAMS = 3


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    """A dense 3-recording folder scored by the leg detector (no network: fast), with --detections."""
    root = simulated_folder(tmp_path_factory.mktemp("bd") / "data", 3, 30, seed=41, density=(2.5, 3.0),
                            moving_fraction=0.5)
    out = root.parent / "out"
    code = bench.main(["--strides", ",".join(map(str, STRIDES)), "--suite", str(root), "--methods", "legs",
                       "--bootstrap", "40", "--out", str(out), "--detections", str(out.parent / "d.parquet"),
                       "--quiet"])
    assert code == 0
    with open(out / "breakdown.csv") as f:
        rows = list(csv.DictReader(f))
    return root, rows, pq.read_table(out.parent / "d.parquet").to_pylist()


def _sidecar_persons(root: Path, stride: int) -> list[dict]:
    """The scored persons straight from the files: the .wp annotations' persons, their sidecar records."""
    out = []
    for npz in sorted((root / "test").glob("*.labels.npz")):
        side = np.load(npz)
        person = side["agent_class"] == 0
        for seq in side["annotated_seqs"][side["annotated_seqs"] >= BURN_IN]:
            for i in np.flatnonzero(person & side["agent_written"] & (side["agent_seq"] == seq)):
                prev = np.flatnonzero(person & (side["agent_seq"] == seq - stride) & (side["agent_id"] == side["agent_id"][i]))
                pose_a, pose_b = side["scanner_pose"][seq - stride], side["scanner_pose"][seq]
                out.append({"r": side["agent_rphi"][i, 0], "beams": side["agent_beams"][i],
                            "occluded": side["agent_occluded"][i], "speed": np.hypot(*side["agent_velocity"][i]),
                            "walking": bool(side["agent_walking"][i]), "group": side["agent_group"][i],
                            "motion": np.hypot(*(side["agent_xy"][i] - side["agent_xy"][prev[0]])) if prev.size
                            else math.nan,
                            "robot": bool(np.hypot(*(pose_b[:2] - pose_a[:2])) > 0.01
                                          or abs(pose_b[2] - pose_a[2]) > 0.01)})
    return out


def _bin_of(p: dict, attribute: str) -> str | None:
    """The bin names of benchmarks.bench.breakdown, decided here from the raw values by hand."""
    if attribute == "distance":
        edges = [0, 2, 4, 6, 8, 10]
        k = max(i for i, e in enumerate(edges) if p["r"] >= e)
        return f"[{edges[k]}, {edges[k + 1]})" if k < 5 else ">= 10"
    if attribute == "beams":
        b = p["beams"]
        return "[0, 5)" if b < 5 else "[5, 10)" if b < 10 else "[10, 20)" if b < 20 else ">= 20"
    if attribute == "occluded":
        o = p["occluded"]
        if math.isnan(o):
            return None
        return "none" if o == 0 else "up to 25 %" if o <= 0.25 else "25-50 %" if o <= 0.5 else "over 50 %"
    if attribute == "speed":
        if not p["walking"] or p["speed"] < 0.1:
            return "standing"
        return "walking < 0.8" if p["speed"] < 0.8 else "walking 0.8-1.2" if p["speed"] < 1.2 else "walking >= 1.2"
    if attribute == "group":
        return "in a group" if p["group"] >= 0 else "alone"
    if attribute == "motion":
        m = p["motion"]
        if math.isnan(m):
            return None
        edges = [0, 0.05, 0.1, 0.2, 0.4]
        k = max(i for i, e in enumerate(edges) if m >= e)
        return f"[{edges[k]:g}, {edges[k + 1]:g})" if k < 4 else ">= 0.4"
    if attribute == "robot":
        return "moving" if p["robot"] else "parked"
    raise KeyError(attribute)


@pytest.mark.parametrize("stride", STRIDES)
def test_counts_per_bin_equal_a_count_from_the_sidecars(bench_run, stride):
    root, rows, _ = bench_run
    persons = [p for p in _sidecar_persons(root, stride) if p["beams"] >= MIN_BEAMS]
    assert len(persons) > 100                                       # a dense enough scene to mean something
    ours = {(r["attribute"], r["bin"]): int(r["persons"]) for r in rows
            if r["stride"] == str(stride) and r["attribute"] != "false positive cause"}
    splits = 0
    for attribute in ("distance", "beams", "occluded", "speed", "group", "motion", "robot"):
        expected: dict[str, int] = {}
        for p in persons:
            b = _bin_of(p, attribute)
            if b is not None:
                expected[b] = expected.get(b, 0) + 1
        got = {b: n for (a, b), n in ours.items() if a == attribute and n}
        assert got == expected, attribute
        splits += len(got) >= 2
    assert splits >= 6                                              # the attributes really split the persons


def _max_matching(dets: np.ndarray, persons: np.ndarray, radius: float = 0.5) -> int:
    """The size of a maximum one-to-one matching within ``radius``: the assignment of most pairs."""
    if not len(dets) or not len(persons):
        return 0
    d = np.hypot(*(dets[:, None, :] - persons[None, :, :]).transpose(2, 0, 1))
    ok = d <= radius
    r, c = linear_sum_assignment(-ok.astype(float))
    return int(ok[r, c].sum())


def test_recall_per_bin_equals_a_recomputation_from_the_detections_file(bench_run):
    root, rows, table = bench_run
    checked = 0
    for row in rows:
        if row["attribute"] == "false positive cause" or not int(row["persons"]):
            continue
        stride, threshold = int(row["stride"]), float(row["threshold"])
        mine = [t for t in table if t["stride"] == stride and t["method"] == row["method"]]
        persons = [t for t in mine if t["kind"] == "person" and t["counted"]]
        inbin = [p for p in persons if _bin_of({**p, "group": -1 if not p["in_group"] else 0,
                                                "robot": p["robot_moving"],
                                                "motion": math.nan if p["motion"] is None else p["motion"],
                                                "occluded": math.nan if p["occluded"] is None else p["occluded"]},
                                               row["attribute"]) == row["bin"]]
        assert len(inbin) == int(row["persons"])
        hits = 0
        for rec, r in {(p["recording"], p["row"]) for p in inbin}:
            d = np.array([[t["x"], t["y"]] for t in mine if t["kind"] == "detection" and t["recording"] == rec
                          and t["row"] == r and np.float32(t["score"]) >= np.float32(threshold)]).reshape(-1, 2)
            g = np.array([[p["x"], p["y"]] for p in inbin if p["recording"] == rec and p["row"] == r])
            hits += _max_matching(d, g)
        assert hits / len(inbin) == pytest.approx(float(row["recall"]), abs=1e-12), (row["attribute"], row["bin"])
        checked += 1
    assert checked > 20


def test_detections_file_holds_every_scored_detection_and_person(bench_run):
    root, rows, table = bench_run
    dets = [t for t in table if t["kind"] == "detection"]
    assert dets and all(t["score"] is not None for t in dets)
    fps = [t for t in dets if t["fp_cause"] is not None]
    assert fps and all(t["true_positive"] is False and t["above_threshold"] for t in fps)
    causes = [r for r in rows if r["attribute"] == "false positive cause" and r["stride"] == "1"]
    assert sum(int(r["false_positives"]) for r in causes) == sum(1 for t in fps if t["stride"] == 1)


def test_fp_cause_names_what_the_beams_around_a_detection_hit():
    from benchmarks.bench.suite import BenchSequence
    from detector.data.sidecar import SceneTruth

    angles = np.deg2rad(np.linspace(-10, 10, 41))
    n = angles.size
    ranges = np.full(n, 29.96, np.float32)
    obj, part, ret = np.full(n, -1, np.int32), np.zeros(n, np.int8), np.full(n, 1, np.int8)
    ranges[5:9], ret[5:9], part[5:9] = 3.0, 0, 1               # a wall patch at -8 deg, 3 m
    ranges[20:23], ret[20:23], obj[20:23], part[20:23] = 4.0, 0, 7, 2   # agent 7's leg straight ahead, 4 m
    ret[30:41] = 3                                             # glass on the left: nothing came back
    truth = SceneTruth(None, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((1, 3)),
                       obj[None], part[None], ret[None], {7: 0})
    seq = BenchSequence("s", ranges[None], np.zeros(1, np.int64), np.zeros(1, np.int64), [np.zeros((0, 2))], None,
                        truth)
    at = lambda deg, r: np.array([r * math.cos(math.radians(deg)), r * math.sin(math.radians(deg))])  # noqa: E731
    assert bd.FP_CAUSES[bd.fp_cause(seq, 0, at(0.0, 4.1), angles)] == "person beyond 0.5 m"
    assert bd.FP_CAUSES[bd.fp_cause(seq, 0, at(-7.5, 3.0), angles)] == "wall or furniture"
    assert bd.FP_CAUSES[bd.fp_cause(seq, 0, at(8.0, 6.0), angles)] == "no return (glass)"
    truth.agent_class[7] = 1                                   # the same leg, now a walker user's
    assert bd.FP_CAUSES[bd.fp_cause(seq, 0, at(0.0, 4.1), angles)] == "walking aid or wheelchair"
