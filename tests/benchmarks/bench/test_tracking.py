"""``crowdsim-bench --track`` and ``--tracks``: the files it writes, scored again with ``trackeval``'s metrics directly
(and an independent don't-care step and velocity matching), give the figures of its results.json; its resampled
figures are trackeval's combination of the resampled sequences; its options are checked before any work."""
from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from benchmarks.bench import cli as bench
from benchmarks.bench.tracking import TrackRun, TrackSequence, resampled, estimate
from detector.cli import UsageError
from detector.track.scoring import TrackFrame, combine, score_sequences, summary
from sim_folders import simulated_folder


@pytest.fixture(scope="module")
def track_run(tmp_path_factory):
    """Three dense recordings of 36 scans (half with a moving robot), the leg detector (fast), strides 1 and 3."""
    root = simulated_folder(tmp_path_factory.mktemp("trk") / "data", 3, 36, seed=43, density=(2.5, 3.0),
                            moving_fraction=0.5)
    out, tracks = root.parent / "out", root.parent / "tracks"
    code = bench.main(["--strides", "1,3", "--suite", str(root), "--methods", "legs", "--bootstrap", "40",
                       "--out", str(out), "--track", "--tracks", str(tracks), "--quiet"])
    assert code == 0
    return json.loads((out / "results.json").read_text()), tracks, out


def _read(path: Path) -> dict[int, np.ndarray]:
    rows: dict[int, list] = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            rows.setdefault(int(r["frame"]), []).append([float(r[k]) for k in ("id", "x", "y", "vx", "vy", "score")])
    return {k: np.array(v) for k, v in rows.items()}


def _score_files(truth: Path, tracks: Path):
    """One stream's files scored with trackeval's metrics directly: per frame, tracks assigned (Hungarian, similarity
    max(0, 1 - d / 0.5)) to a don't-care person (truth score 0) are dropped, then those persons; identities mapped
    to 0..n-1; velocity errors of tracks assigned to counted persons within 0.5 m (the most summed similarity)."""
    from trackeval.metrics import CLEAR, HOTA, Identity

    gt, tr = _read(truth), _read(tracks) if tracks.exists() else {}
    frames = sorted(set(gt) | set(tr))
    per = []
    vel = []
    for fr in frames:
        g = gt.get(fr, np.zeros((0, 6)))
        t = tr.get(fr, np.zeros((0, 6)))
        d = np.linalg.norm(g[:, None, 1:3] - t[None, :, 1:3], axis=-1)
        sim = np.maximum(0, 1 - d / 0.5)
        keep_t = np.ones(len(t), bool)
        if len(g) and len(t):
            r, c = linear_sum_assignment(-sim)
            ok = sim[r, c] > 0
            keep_t[c[ok & (g[r, 5] == 0)]] = False
        g, t = g[g[:, 5] == 1], t[keep_t]
        per.append((g, t))
        if len(g) and len(t):
            d = np.linalg.norm(g[:, None, 1:3] - t[None, :, 1:3], axis=-1)
            r, c = linear_sum_assignment(np.maximum(0, 1 - d / 0.5), maximize=True)
            ok = d[r, c] < 0.5
            vel += list(np.linalg.norm(t[c[ok], 3:5] - g[r[ok], 3:5], axis=1))
    gid = np.unique(np.concatenate([g[:, 0] for g, _ in per] + [np.zeros(0)]))
    tid = np.unique(np.concatenate([t[:, 0] for _, t in per] + [np.zeros(0)]))
    data = {"num_timesteps": len(per), "num_gt_ids": len(gid), "num_tracker_ids": len(tid),
            "gt_ids": [np.searchsorted(gid, g[:, 0]) for g, _ in per],
            "tracker_ids": [np.searchsorted(tid, t[:, 0]) for _, t in per],
            "similarity_scores": [np.maximum(0, 1 - np.linalg.norm(g[:, None, 1:3] - t[None, :, 1:3], axis=-1) / 0.5)
                                  for g, t in per]}
    data["num_gt_dets"] = sum(len(x) for x in data["gt_ids"])
    data["num_tracker_dets"] = sum(len(x) for x in data["tracker_ids"])
    cfg = {"THRESHOLD": 1e-9, "PRINT_CONFIG": False}
    ms = {"HOTA": HOTA(), "CLEAR": CLEAR(cfg), "Identity": Identity(cfg)}
    return {k: m.eval_sequence(data) for k, m in ms.items()}, vel, ms


def test_tracks_files_scored_with_trackeval_give_the_benchs_figures(track_run):
    info, tracks, _ = track_run
    rows = {(r["stride"], r["method"]): r for r in info["tracking"]["rows"]}
    assert set(rows) == {(1, "legs"), (3, "legs")}
    for stride in (1, 3):
        truth_files = sorted((tracks / "truth" / f"s{stride}").glob("*.csv"))
        assert len(truth_files) == 3 * stride                      # every stream of every recording
        res, vel, ms = {}, [], None
        for i, tf in enumerate(truth_files):
            r, v, ms = _score_files(tf, tracks / "legs" / f"s{stride}" / tf.name)
            res[str(i)] = r
            vel += v
        comb = {k: m.combine_sequences({s: res[s][k] for s in res}) for k, m in ms.items()}
        row = rows[(stride, "legs")]
        assert row["HOTA"] == pytest.approx(100 * np.mean(comb["HOTA"]["HOTA"]), abs=1e-9)
        assert row["AssA"] == pytest.approx(100 * np.mean(comb["HOTA"]["AssA"]), abs=1e-9)
        assert row["DetA"] == pytest.approx(100 * np.mean(comb["HOTA"]["DetA"]), abs=1e-9)
        assert row["IDF1"] == pytest.approx(100 * comb["Identity"]["IDF1"], abs=1e-9)
        assert row["MOTA"] == pytest.approx(100 * comb["CLEAR"]["MOTA"], abs=1e-9)
        assert row["IDSW"] == comb["CLEAR"]["IDSW"]
        assert row["vel_pairs"] == len(vel) > 0
        assert row["vel_rmse"] == pytest.approx(float(np.sqrt(np.mean(np.square(vel)))), rel=1e-9)
        assert 0 < row["HOTA"] < 100 and row["HOTA_interval"][0] <= row["HOTA"] <= row["HOTA_interval"][1]


def test_the_run_reports_tracking_with_differences_and_its_cost(track_run):
    info, _, out = track_run
    t = info["tracking"]
    assert t["tracker"]["min_score"] == 0.7 and t["scan_period_s"] == pytest.approx(0.08)
    (d,) = t["differences"]
    assert d["stride"] == 3 and set(d) >= {"HOTA", "AssA", "DetA", "IDF1", "vel_rmse"}
    s3, s1 = ({r["stride"]: r for r in t["rows"]}[s] for s in (3, 1))
    assert d["HOTA"]["difference"] == pytest.approx(s3["HOTA"] - s1["HOTA"])
    assert info["wall_s"]["tracking"] > 0
    assert (out / "tracking_hota.png").stat().st_size > 1000


def _sequence(k: int, swap_at: int, n: int = 12) -> TrackSequence:
    ids = np.array([1, 2])
    frames = []
    for s in range(n):
        pos = np.array([[2.0 + 0.1 * s, 0.0], [5.0, 1.0 + 0.05 * s]])
        tid = [0, 1] if s < swap_at else [1, 0]
        shift = np.array([[0.05 * k, 0.0], [0.0, 0.02]])
        frames.append(TrackFrame.of(ids, pos, np.zeros((2, 2)), None, tid, pos + shift, np.full((2, 2), 0.1 * k)))
    return TrackSequence(k, f"r{k}", 0, tuple(range(n)), tuple(frames), ())


def test_resampled_figures_are_trackevals_combination_of_the_resample():
    """A resample drawing recording 0 twice and recording 2 once: its figures equal trackeval's combination of the
    multiset (HOTA, DetA, AssA, LocA, MOTA, IDF1, IDSW, velocity RMSE); the estimate is the whole set's."""
    seqs = [_sequence(0, 4), _sequence(1, 20), _sequence(2, 7)]
    run = TrackRun("sim", 1, "m", tuple(seqs), tuple(score_sequences([s.frames for s in seqs])))
    counts = np.array([[2, 0, 1], [1, 1, 1], [0, 3, 0]])
    got = resampled(run, counts)
    for b, c in enumerate(counts):
        multiset = [run.scores[g] for g in range(3) for _ in range(c[g])]
        ref = summary(combine(multiset))
        for f in ("HOTA", "DetA", "AssA", "LocA", "MOTA", "IDF1", "IDSW", "vel_rmse"):
            assert got[f][b] == pytest.approx(ref[f], rel=1e-12, abs=1e-12), (b, f)
    assert estimate(run) == summary(combine(list(run.scores)))


def test_track_options_are_checked_before_any_work(tmp_path):
    with pytest.raises(UsageError, match="--tracks .* needs --track"):
        bench.parse_args(["--tracks", str(tmp_path / "t"), "--out", str(tmp_path / "o")])
    (tmp_path / "test").mkdir()
    with pytest.raises(UsageError, match="--track with --no-sim"):
        bench.parse_args(["--track", "--no-sim", "--drow-dir", str(tmp_path), "--out", str(tmp_path / "o")])
    full = tmp_path / "full"
    full.mkdir()
    (full / "mine.txt").write_text("x")
    with pytest.raises(UsageError, match="--tracks = .*not empty"):
        bench.parse_args(["--track", "--tracks", str(full), "--out", str(tmp_path / "o")])
    args = bench.parse_args(["--track", "--out", str(tmp_path / "o")])
    assert args.suite.name == "track" and args.suite.builtin is not None
    assert re.search(r"--track\b", bench._parser().format_help())
