"""crowdsim-stats: every statistic of REALISM.md, checked against a plain whole-array reading of the same
definitions and against a recording made by hand, streamed in blocks smaller than one recording."""
from __future__ import annotations

import json

import numpy as np
import pytest

from crowdsim import stats
from detector.data.drow import write_recording


def reference(recordings):
    """The definitions of REALISM.md on whole arrays: ``recordings`` is a list of (times, ranges, ann, odo)."""
    inv_all = long_ = flick = 0
    readings = pairs = big = triples = spikes = steps = 0
    changes, shares, rates = [], [], []
    for times, r, _, _ in recordings:
        r = r.astype(np.float32).astype(np.float64)               # what the .csv holds
        valid = (r > 0) & (r < 29.95) & np.isfinite(r)
        readings += r.size
        inv_all += int((~valid).sum())
        for beam in (~valid).T:                                   # runs of invalid scans, per beam
            n = 0
            for v in list(beam) + [False]:
                if v:
                    n += 1
                elif n:
                    long_ += n if n >= 26 else 0
                    flick += n if n <= 2 else 0
                    n = 0
        a, b = r[:-1], r[1:]
        ok = valid[:-1] & valid[1:] & (a < 10)
        d = np.abs(b - a)[ok]
        changes.append(d)
        pairs += d.size
        big += int((d > 0.5).sum())
        shares.append(float((d > 0.5).mean()))
        a, b, c = r[:-2], r[1:-1], r[2:]
        tri = valid[:-2] & valid[1:-1] & valid[2:]
        triples += int(tri.sum())
        jump = np.abs(b - a) > 0.3
        spikes += int((tri & jump & (np.abs(c - b) > 0.3) & (np.abs(c - a) <= 0.1)).sum())
        steps += int((tri & jump & (np.abs(c - b) <= 0.1)).sum())
        t = times.astype(np.float64)
        rates.append((len(t) - 1) / (t[-1] - t[0]))
    d = np.sort(np.concatenate(changes))
    return {"invalid_share": inv_all / readings, "invalid_in_long_runs": long_ / inv_all,
            "invalid_flickers": flick / inv_all, "spikes_per_valid_triple": spikes / triples,
            "steps_per_valid_triple": steps / triples, "changes_over_0p5m_under_10m": big / pairs,
            "changes_over_0p5m_range": [min(shares), max(shares)], "median": d[(d.size + 1) // 2 - 1],
            "scan_rate_hz": float(np.mean(rates))}


def random_recording(rng, S, N):
    """Ranges with small jitter, jumps, spikes, steps and invalid runs of every length."""
    base = rng.uniform(0.5, 14.0, N)
    r = base + rng.normal(0, 0.01, (S, N))
    jumps = rng.random((S, N)) < 0.02
    r[jumps] += rng.choice([-0.45, 0.6, 2.0], size=int(jumps.sum()))
    steps = rng.random((S, N)) < 0.005                                     # A-B-B: a lasting change
    for s, n in zip(*np.nonzero(steps)):
        r[s:, n] += 0.8
    for _ in range(N // 2):                                                # invalid runs of 1 .. 60 scans
        n, s, k = rng.integers(N), rng.integers(S), rng.integers(1, 60)
        r[s:s + k, n] = 29.96
    r[rng.random((S, N)) < 0.01] = 29.99
    r = np.clip(r, 0.05, 29.99)
    times = np.arange(S) / 12.5 + rng.uniform(0, 0.01, S)
    return times, r


def test_streamed_statistics_match_the_definitions_on_whole_arrays(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    recs = []
    for k in range(3):
        S, N = (300, 200, 150)[k], 40
        times, r = random_recording(rng, S, N)
        ann_seqs = np.arange(0, S, 10)
        persons = [rng.uniform([0.5, -2], [16, 2], (rng.integers(0, 3), 2)) for _ in ann_seqs]
        walkers = [rng.uniform([0.5, -2], [16, 2], (rng.integers(0, 2), 2)) for _ in ann_seqs]
        odo = np.column_stack([np.arange(S), times, np.cumsum(rng.normal(0, 0.003, S)),
                               np.cumsum(rng.normal(0, 0.003, S)), np.zeros(S)])
        write_recording(tmp_path / "test", f"rec{k}", np.arange(S), times, r,
                        {"persons": persons, "walkers": walkers}, ann_seqs, odometry=odo)
        recs.append((times, r, (persons, walkers), odo))
    monkeypatch.setattr(stats, "BLOCK_BYTES", 4096)                # many blocks per recording
    got = stats.dataset_stats([tmp_path]).summary()
    want = reference(recs)
    for key in ("invalid_share", "invalid_in_long_runs", "invalid_flickers", "spikes_per_valid_triple",
                "steps_per_valid_triple", "changes_over_0p5m_under_10m", "scan_rate_hz"):
        assert got[key] == pytest.approx(want[key], rel=1e-12, abs=1e-15), key
    np.testing.assert_allclose(got["changes_over_0p5m_range"], want["changes_over_0p5m_range"], rtol=1e-12)
    assert got["median_jitter_under_10m_mm"] == pytest.approx(want["median"] * 1000, abs=0.051)
    assert got["spikes_per_valid_triple"] > 0 and got["steps_per_valid_triple"] > 0
    assert 0 < got["invalid_in_long_runs"] < 1 and 0 < got["invalid_flickers"] < 1
    # annotations and odometry
    n_ann = sum(len(p) for _, _, (ps, _), _ in recs for p in ps)
    n_wa = sum(len(p) for _, _, (_, ws), _ in recs for p in ws)
    a_scans = sum(len(ps) for _, _, (ps, _), _ in recs)
    assert got["persons_per_annotated_scan"] == pytest.approx(n_ann / a_scans)
    assert got["aid_users_per_annotated_scan"] == pytest.approx(n_wa / a_scans)
    pts = np.concatenate([np.concatenate(ps + ws).reshape(-1, 2) for _, _, (ps, ws), _ in recs])
    assert got["annotations_beyond_10m"] == pytest.approx(float(np.mean(pts[:, 0] > 10)), abs=1e-6)
    steps = np.concatenate([np.hypot(np.diff(o[:, 2]), np.diff(o[:, 3])) for *_, o in recs])
    assert got["odometry_per_scan_cm"] == pytest.approx(100 * steps.mean(), rel=1e-5)
    # the same numbers whatever the block size
    monkeypatch.setattr(stats, "BLOCK_BYTES", 1 << 24)
    assert stats.dataset_stats([tmp_path]).summary() == got


def test_a_recording_made_by_hand(tmp_path):
    S, N = 40, 4
    r = np.full((S, N), 5.0)
    r[0:30, 1] = 29.96                   # one run of 30 scans (long)
    r[[10, 20], 2] = 29.96               # two flickers of one scan
    r[5, 3] = 8.0                        # a spike: 5, 8, 5
    r[30:, 0] = 5.5                      # a step of 0.5 m (not over 0.5: not a big change; a step A-B-B)
    write_recording(tmp_path, "hand", np.arange(S), np.arange(S) * 0.08, r, None, [])
    s = stats.dataset_stats([tmp_path / "hand.bag"]).summary()
    assert s["invalid_share"] == pytest.approx(32 / 160)
    assert s["invalid_in_long_runs"] == pytest.approx(30 / 32)
    assert s["invalid_flickers"] == pytest.approx(2 / 32)
    # valid triples: beam 0: 38, beam 1: 8 (scans 30..39), beam 2: 40 - 2 - 6 = 32 ... by count
    valid = r < 29.95
    tri = int((valid[:-2] & valid[1:-1] & valid[2:]).sum())
    assert s["spikes_per_valid_triple"] == pytest.approx(1 / tri)
    assert s["steps_per_valid_triple"] == pytest.approx(2 / tri)   # the 0.5 m step, and 8 -> 5 -> 5
    assert s["median_jitter_under_10m_mm"] == 0.0
    assert s["scan_rate_hz"] == pytest.approx(12.5)
    assert s["annotated_scan_share"] == 0.0 and s["persons_per_annotated_scan"] is None


def test_the_command_prints_the_table_beside_drow_v2_and_writes_json(tmp_path, capsys):
    r = np.full((30, 8), 4.0)
    r[:, 0] = 29.96
    write_recording(tmp_path / "train", "a", np.arange(30), np.arange(30) * 0.08, r, None, [])
    out = tmp_path / "s.json"
    assert stats.main([str(tmp_path), "--json", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "no-return readings" in text and "12.5 %" in text and "11.98 %" in text
    data = json.loads(out.read_text())
    assert data["statistics"]["invalid_share"] == pytest.approx(1 / 8)
    assert data["drow_v2"]["invalid_share"] == 0.1198


@pytest.mark.parametrize("bad", ["missing", "empty_dir", "json_dir"])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, bad):
    (tmp_path / "empty").mkdir()
    write_recording(tmp_path / "ok", "a", np.arange(3), np.arange(3) * 0.08, np.ones((3, 4)), None, [])
    argv = {"missing": [str(tmp_path / "nope")], "empty_dir": [str(tmp_path / "empty")],
            "json_dir": [str(tmp_path / "ok"), "--json", str(tmp_path)]}[bad]
    assert stats.main(argv + ["--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("crowdsim-stats: error:")


def test_a_malformed_line_names_the_file(tmp_path, capsys):
    write_recording(tmp_path, "a", np.arange(3), np.arange(3) * 0.08, np.ones((3, 4)), None, [])
    csv = tmp_path / "a.bag.csv"
    csv.write_text(csv.read_text() + "3,0.24,1,2,x,4\n")
    assert stats.main([str(tmp_path), "--no-progress"]) == 2
    assert str(csv) in capsys.readouterr().err
