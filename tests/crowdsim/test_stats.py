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
    write_recording(tmp_path / "ds" / "train", "a", np.arange(30), np.arange(30) * 0.08, r, None, [])
    out = tmp_path / "s.json"
    assert stats.main([str(tmp_path / "ds"), "--json", str(out), "--no-progress"]) == 0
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


# --- issue 26: inputs never damaged, outputs checked before the work, messages that name the line ----------
def _dataset(root, name="a", S=30):
    r = np.full((S, 8), 4.0)
    odo = np.column_stack([np.arange(S), np.arange(S) * 0.08, np.zeros(S), np.zeros(S), np.zeros(S)])
    write_recording(root / "train", name, np.arange(S), np.arange(S) * 0.08, r, None, [], odometry=odo)
    return root


def _one_line(capsys, *needles):
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("crowdsim-stats: error: "), err
    for n in needles:
        assert n in lines[0], lines[0]
    return out


def _tree(root):
    return {str(p.relative_to(root)): p.read_bytes() if p.is_file() else None for p in root.rglob("*")}


@pytest.mark.parametrize("how", ["same", "dotdot", "symlink", "hardlink", "other_odom2"])
def test_json_never_replaces_an_input(tmp_path, capsys, how):
    """Issue 26 class 1: --json DATA/train/<rec>.bag.csv replaced the scans it had just read; any existing file
    was accepted, another data set's .odom2 included."""
    data, other = _dataset(tmp_path / "d"), _dataset(tmp_path / "other", "b")
    csv = data / "train" / "a.bag.csv"
    target = {"same": csv, "dotdot": data / "train" / ".." / "train" / "a.bag.csv",
              "symlink": tmp_path / "link.json", "hardlink": tmp_path / "hard.json",
              "other_odom2": other / "train" / "b.bag.odom2"}[how]
    if how == "symlink":
        target.symlink_to(csv)
    if how == "hardlink":
        import os

        os.link(csv, target)
    before = _tree(tmp_path)
    for force in ([], ["--force"]):
        assert stats.main([str(data), "--json", str(target), "--no-progress", *force]) == 2
        out = _one_line(capsys, "--json")
        assert out == ""                                       # refused before any work: no table
    assert _tree(tmp_path) == before


def test_json_inside_an_input_folder_is_refused(tmp_path, capsys):
    data = _dataset(tmp_path / "d")
    for path, given in ((data / "s.json", data), (data / "train" / "s.json", data / "train" / "a.bag.csv"),
                        (data / "s.json", data / "train" / "a.bag")):
        assert stats.main([str(given), "--json", str(path), "--no-progress"]) == 2
        _one_line(capsys, "--json", "lies inside the input data set folder")
    assert not list(tmp_path.rglob("s.json"))


def test_json_replaces_only_its_own_with_force(tmp_path, capsys):
    """Issue 26 class 7: --json replaced any existing file. An earlier --json of this command is replaced with
    --force; anything else never."""
    data = _dataset(tmp_path / "d")
    out = tmp_path / "s.json"
    assert stats.main([str(data), "--json", str(out), "--no-progress"]) == 0
    assert json.loads(out.read_text())["format"] == "crowdsim-stats/1"
    capsys.readouterr()
    assert stats.main([str(data), "--json", str(out), "--no-progress"]) == 2
    _one_line(capsys, "exists (an earlier output of crowdsim-stats); --force replaces it")
    assert stats.main([str(data), "--json", str(out), "--no-progress", "--force"]) == 0
    capsys.readouterr()
    mine = tmp_path / "mine.json"
    mine.write_text('{"format": "crowdsim-eval/1"}')
    assert stats.main([str(data), "--json", str(mine), "--no-progress", "--force"]) == 2
    _one_line(capsys, "was not written by crowdsim-stats", "not even with --force")
    assert mine.read_text() == '{"format": "crowdsim-eval/1"}'


def test_json_folders_are_made_and_checked_before_the_work(tmp_path, capsys):
    """Issue 26 class 8: --json into a missing folder printed the whole table, then failed naming a temporary
    file. A missing folder is made (as every output's is); one that cannot be is refused before the work."""
    data = _dataset(tmp_path / "d")
    assert stats.main([str(data), "--json", str(tmp_path / "new" / "sub" / "s.json"), "--no-progress"]) == 0
    assert json.loads((tmp_path / "new" / "sub" / "s.json").read_text())["statistics"]["counts"]["scans"] == 30
    capsys.readouterr()
    (tmp_path / "file").write_text("x")
    for bad, why in ((tmp_path / "file" / "s.json", "is a file, not a folder"),
                     ("/proc/crowdsim-stats-test.json", "cannot be written")):
        assert stats.main([str(data), "--json", str(bad), "--no-progress"]) == 2
        assert _one_line(capsys, "--json", why) == ""          # nothing printed: the table comes after the write
    # a failure of the work removes the folders the check made
    (data / "train" / "a.bag.csv").write_text("0,0.0,1,2\n1,x,1,2\n")
    assert stats.main([str(data), "--json", str(tmp_path / "made" / "s.json"), "--no-progress"]) == 2
    _one_line(capsys, "a.bag.csv: line 2")
    assert not (tmp_path / "made").exists()


@pytest.mark.parametrize("block", [4096, 1 << 24])
@pytest.mark.parametrize("bad, needle", [
    ("{s},{t},1,2,x,4,5,6,7,8", "line {line}: field 5 = 'x': not a number"),
    ("{s},{t},1,2,3", "line {line}: 5 fields, line 1 has 10"),
    ("{s},{t},1,2,3,4,5,6,7,8,9", "line {line}: 11 fields, line 1 has 10"),
])
def test_a_malformed_line_is_named_by_its_number(tmp_path, capsys, monkeypatch, block, bad, needle):
    """Issue 26 class 10: an error in the first block said "in the first 16777216 bytes", not the line."""
    monkeypatch.setattr(stats, "BLOCK_BYTES", block)
    S = 300
    write_recording(tmp_path, "a", np.arange(S), np.arange(S) * 0.08, np.full((S, 8), 4.0), None, [])
    csv = tmp_path / "a.bag.csv"
    lines = csv.read_text().splitlines()
    k = 250                                                       # line 251: past the first 4096-byte block
    lines[k] = bad.format(s=k, t=k * 0.08)
    csv.write_text("\n".join(lines) + "\n")
    assert stats.main([str(csv), "--no-progress"]) == 2
    _one_line(capsys, str(csv), needle.format(line=k + 1))


@pytest.mark.parametrize("seqs, needle", [
    ([0, 1, 2, 2, 4], "line 4: seq 2 after 2: seqs must increase"),
    ([0, 1, 5, 3, 6], "line 4: seq 3 after 5: seqs must increase"),
])
def test_repeated_or_out_of_order_seqs_are_refused_in_the_csv(tmp_path, capsys, seqs, needle):
    """Issue 26 classes 10 and 11: a duplicate seq was blamed on the .wp, and out-of-order seqs (which train
    and bench refuse) were read."""
    write_recording(tmp_path, "a", np.arange(5), np.arange(5) * 0.08, np.full((5, 4), 3.0), None, [])
    csv = tmp_path / "a.bag.csv"
    rows = [line.split(",", 1)[1] for line in csv.read_text().splitlines()]
    csv.write_text("".join(f"{s},{r}\n" for s, r in zip(seqs, rows)))
    assert stats.main([str(tmp_path), "--no-progress"]) == 2
    _one_line(capsys, "a.bag.csv: " + needle)


def test_a_non_integer_seq_is_refused(tmp_path, capsys):
    write_recording(tmp_path, "a", np.arange(3), np.arange(3) * 0.08, np.full((3, 4), 3.0), None, [])
    csv = tmp_path / "a.bag.csv"
    csv.write_text(csv.read_text().replace("\n1,", "\n1.5,", 1))
    assert stats.main([str(tmp_path), "--no-progress"]) == 2
    _one_line(capsys, "a.bag.csv: line 2: seq = 1.5: not a whole number")


def test_a_recording_reached_twice_is_refused(tmp_path, capsys):
    """Issue 26 class 11: a root given twice (or a root and its split) was counted twice."""
    data = _dataset(tmp_path / "d")
    for argv in ([data, data], [data, data / "train"], [data / "train" / "a.bag.csv", data / "train" / "a.bag"]):
        assert stats.main([*map(str, argv), "--no-progress"]) == 2
        _one_line(capsys, "a.bag.csv: reached twice", "give every recording once")
    with pytest.raises(stats.StatsError, match="reached twice"):
        stats.dataset_stats([data, data])
