"""The DROW data format (write / read / errors / sidecars); the training samples: test_samples.py."""
from __future__ import annotations

import ast
import json
import os
from pathlib import Path

import numpy as np
import pytest

from detector.data import drow
from detector.data.drow import (PointLists, Recording, laser_phi, list_recordings, read_recording, read_sidecar,
                                read_split, write_recording)


# ----------------------------------------------------------------------------------------------
# helpers: a small recording with known content
# ----------------------------------------------------------------------------------------------
def make_recording(seed: int = 0, s: int = 30, n: int = 12, every: int = 5, first_seq: int = 7):
    rng = np.random.default_rng(seed)
    seqs = first_seq + 3 * np.arange(s, dtype=np.int64)
    times = np.arange(s) * 0.08 + rng.uniform(0, 1e-3, s)
    scans = np.round(rng.uniform(0.2, 29.96, (s, n)), 2).astype(np.float32)
    scans[:, 1] = rng.uniform(0.0, 30.0, s).astype(np.float32)      # arbitrary float32s
    scans[0, :6] = np.float32([0.0, 29.96, 1e-7, 123456.79, np.nextafter(np.float32(2.35), np.float32(3)), 3.4e-38])
    ann_rows = np.arange(0, s, every)
    ann_seqs = seqs[ann_rows]
    ann = {
        "persons": [rng.uniform([0.3, -1.9], [12, 1.9], (int(rng.integers(0, 4)), 2)) for _ in ann_rows],
        "walkers": [rng.uniform([0.3, -1.9], [12, 1.9], (int(rng.integers(0, 2)), 2)) for _ in ann_rows],
        "wheelchairs": [np.zeros((0, 2)) for _ in ann_rows],
    }
    ann["persons"][1] = np.zeros((0, 2))
    odo = np.column_stack([seqs, times, rng.normal(size=(s, 3))])
    return dict(seqs=seqs, times=times, scans=scans, annotations=ann, annotated_seqs=ann_seqs, odometry=odo)


def write_made(directory, name="rec", **kw):
    r = make_recording(**kw)
    return write_recording(directory, name, r["seqs"], r["times"], r["scans"], r["annotations"], r["annotated_seqs"],
                           odometry=r["odometry"]), r


def write_text(path: Path, text: str) -> None:
    path.write_text(text)


# ----------------------------------------------------------------------------------------------
# round trip and file layout
# ----------------------------------------------------------------------------------------------
def test_round_trip_exact(tmp_path):
    prefix, r = write_made(tmp_path / "train")
    assert prefix == tmp_path / "train" / "rec.bag"
    rec = read_recording(prefix)
    assert rec.name == "rec" and rec.path == prefix
    assert rec.seqs.dtype == np.int64 and rec.times.dtype == np.float64 and rec.scans.dtype == np.float32
    assert np.array_equal(rec.seqs, r["seqs"])
    assert np.array_equal(rec.times, r["times"])
    assert np.array_equal(rec.scans, r["scans"])
    assert np.array_equal(rec.annotated_seqs, r["annotated_seqs"])
    assert np.array_equal(rec.odometry, r["odometry"])
    for cls in ("persons", "walkers", "wheelchairs"):
        got = getattr(rec, cls)
        assert len(got) == len(r["annotated_seqs"])
        for a, b in zip(got, r["annotations"][cls]):
            assert a.shape == (len(b), 2) and np.array_equal(a, b)
    assert np.array_equal(rec.scans[rec.annotation_index()], r["scans"][::5])
    assert rec.annotations(2)["persons"] is not None and rec.row_of(int(r["seqs"][3])) == 3
    # the same file read by a csv path, and a second write/read gives an equal recording
    assert read_recording(Path(f"{prefix}.csv")) == rec
    rec.write(tmp_path / "again")
    assert read_recording(tmp_path / "again" / "rec.bag") == rec
    assert not rec.scans.flags.writeable


def test_what_drow_readers_read_back(tmp_path):
    """The published loaders parse the csv as float64 (genfromtxt) and cast to float32: exact too."""
    prefix, r = write_made(tmp_path)
    table = np.genfromtxt(f"{prefix}.csv", delimiter=",")
    assert np.array_equal(table[:, 2:].astype(np.float32), r["scans"])
    assert np.array_equal(table[:, 0].astype(np.int64), r["seqs"])
    # short decimals: a 1 cm range is written as such
    line = Path(f"{prefix}.csv").read_text().splitlines()[3].split(",")
    assert len(line) == 2 + 12
    assert all(len(v.partition(".")[2]) <= 2 for j, v in enumerate(line[2:]) if j != 1), line


@pytest.mark.parametrize("seed", [1, 2])
def test_random_float32_round_trip(tmp_path, seed):
    rng = np.random.default_rng(seed)
    scans = np.concatenate([
        rng.uniform(0, 30, (40, 50)).astype(np.float32),
        (rng.uniform(0, 1, (40, 50)) ** 6).astype(np.float32),                          # small values
        rng.integers(0, 2**31, (40, 50), dtype=np.uint32).view(np.float32).reshape(40, 50),  # any bit pattern
    ])
    scans = np.where(np.isfinite(scans), np.abs(scans), 1.0).astype(np.float32)
    seqs = np.arange(len(scans))
    write_recording(tmp_path, "r", seqs, np.zeros(len(scans)), scans, None, None)
    assert np.array_equal(read_recording(tmp_path / "r.bag").scans, scans)


def test_file_formats(tmp_path):
    prefix, r = write_made(tmp_path)
    csv = Path(f"{prefix}.csv").read_text().splitlines()
    assert len(csv) == 30 and csv[0].startswith("7,")
    wp = Path(f"{prefix}.wp").read_text().splitlines()
    assert len(wp) == 6
    seq, tail = wp[1].split(",", 1)
    assert seq == str(r["annotated_seqs"][1]) and tail == "[]"
    seq, tail = wp[0].split(",", 1)
    assert np.array_equal(np.array(json.loads(tail)).reshape(-1, 2), r["annotations"]["persons"][0])
    wa = Path(f"{prefix}.wa").read_text().splitlines()
    wc = Path(f"{prefix}.wc").read_text().splitlines()
    assert [ln.split(",")[0] for ln in wa] == [ln.split(",")[0] for ln in wc] == [ln.split(",")[0] for ln in wp]
    assert all(ln.endswith(",[]") for ln in wc)
    odo = np.loadtxt(f"{prefix}.odom2", delimiter=",")
    assert odo.shape == (30, 5)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"rec.bag.{s}" for s in ("csv", "odom2", "wa", "wc", "wp")]


def test_any_number_of_beams_no_annotations_no_odometry(tmp_path):
    scans = np.arange(3 * 541, dtype=np.float32).reshape(3, 541) / 100
    write_recording(tmp_path, "full.bag", [1, 2, 3], [0.0, 0.08, 0.16], scans, None, None)
    rec = read_recording(tmp_path / "full.bag.csv")
    assert rec.num_beams == 541 and rec.num_annotated == 0 and rec.odometry is None
    assert np.array_equal(rec.scans, scans)
    assert Path(tmp_path / "full.bag.wp").read_text() == ""
    # a recording without any annotation files reads as un-annotated
    for s in ("wp", "wa", "wc"):
        os.unlink(tmp_path / f"full.bag.{s}")
    assert read_recording(tmp_path / "full.bag").num_annotated == 0


def test_csv_written_last_atomically(tmp_path, monkeypatch):
    order = []
    real_replace = os.replace

    def spy(src, dst):
        order.append(Path(dst).name)
        assert Path(src).name.startswith(".") and Path(src).parent == Path(dst).parent
        return real_replace(src, dst)

    monkeypatch.setattr(drow.os, "replace", spy)
    write_made(tmp_path)
    assert order[-1] == "rec.bag.csv" and len(order) == 5
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_failed_write_leaves_no_csv_and_no_temporaries(tmp_path, monkeypatch):
    write_made(tmp_path)                                       # an old complete version
    real_replace = os.replace
    calls = []

    def failing(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise OSError("disk full")
        return real_replace(src, dst)

    monkeypatch.setattr(drow.os, "replace", failing)
    with pytest.raises(OSError, match="disk full"):
        write_made(tmp_path, seed=5)
    assert not (tmp_path / "rec.bag.csv").exists()           # incomplete: not listed
    assert list_recordings(tmp_path) == []
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_overwrite(tmp_path):
    write_made(tmp_path, seed=0)
    _, r = write_made(tmp_path, seed=3, s=10)
    rec = read_recording(tmp_path / "rec.bag")
    assert rec.num_scans == 10 and np.array_equal(rec.scans, r["scans"])


def test_list_and_read_split(tmp_path):
    for name in ("b", "a", "c"):
        write_made(tmp_path / "val", name=name, seed=ord(name))
    (tmp_path / "val" / ".x.bag.csv.123.tmp").write_text("junk")
    (tmp_path / "val" / "notes.txt").write_text("junk")
    paths = list_recordings(tmp_path / "val")
    assert [p.name for p in paths] == ["a.bag.csv", "b.bag.csv", "c.bag.csv"]
    recs = read_split(tmp_path, "val")
    assert [r.name for r in recs] == ["a", "b", "c"]
    with pytest.raises(ValueError, match="not a directory"):
        list_recordings(tmp_path / "test")


def test_write_validation(tmp_path):
    r = make_recording()
    args = (r["seqs"], r["times"], r["scans"])
    with pytest.raises(ValueError, match="not greater"):
        write_recording(tmp_path, "x", r["seqs"][::-1], r["times"], r["scans"], None, None)
    bad = r["scans"].copy()
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match=r"scans\[2, 3\]"):
        write_recording(tmp_path, "x", r["seqs"], r["times"], bad, None, None)
    bad[2, 3] = -1
    with pytest.raises(ValueError, match="non-negative"):
        write_recording(tmp_path, "x", r["seqs"], r["times"], bad, None, None)
    with pytest.raises(ValueError, match="lists for"):
        write_recording(tmp_path, "x", *args, {"persons": r["annotations"]["persons"][:2]}, r["annotated_seqs"])
    with pytest.raises(ValueError, match="not one of the scan seqs"):
        write_recording(tmp_path, "x", *args, None, [1000])
    with pytest.raises(ValueError, match="unknown or repeated"):
        write_recording(tmp_path, "x", *args, {"dogs": []}, [])
    with pytest.raises(ValueError, match="reserved"):
        write_recording(tmp_path, "x", *args, None, None, extra_suffixes={"wp": b""})
    assert list(tmp_path.iterdir()) == []
    # 'wp' alias and missing classes
    write_recording(tmp_path, "y", *args, {"wp": r["annotations"]["persons"]}, r["annotated_seqs"])
    rec = read_recording(tmp_path / "y.bag")
    assert rec.persons == PointLists.from_arrays(r["annotations"]["persons"])
    assert rec.walkers.counts().sum() == 0 and len(rec.walkers) == 6


# ----------------------------------------------------------------------------------------------
# reading errors: file, 1-based line, value
# ----------------------------------------------------------------------------------------------
def _prefix_with(tmp_path, fname_suffix: str, edit) -> Path:
    prefix, _ = write_made(tmp_path)
    p = Path(f"{prefix}.{fname_suffix}")
    lines = p.read_text().splitlines()
    edit(lines)
    p.write_text("\n".join(lines) + "\n")
    return prefix


def _set_field(lines, i, j, value):
    parts = lines[i].split(",")
    parts[j] = value
    lines[i] = ",".join(parts)


@pytest.mark.parametrize("edit, pattern", [
    (lambda ls: ls.__setitem__(3, ls[3] + ",1.0"), r"rec\.bag\.csv: line 4: expected 14 .*got 15"),
    (lambda ls: ls.__setitem__(4, ",".join(ls[4].split(",")[:-1])), r"rec\.bag\.csv: line 5: expected 14 .*got 13"),
    (lambda ls: _set_field(ls, 6, 5, "abc"), r"rec\.bag\.csv: line 7: not a number: 'abc'"),
    (lambda ls: _set_field(ls, 6, 5, ""), r"rec\.bag\.csv: line 7: not a number: ''"),
    (lambda ls: _set_field(ls, 8, 4, "nan"), r"rec\.bag\.csv: line 9: non-finite range r_2: nan"),
    (lambda ls: _set_field(ls, 8, 1, "inf"), r"rec\.bag\.csv: line 9: non-finite time: inf"),
    (lambda ls: _set_field(ls, 9, 13, "-0.5"), r"rec\.bag\.csv: line 10: negative range r_11: -0.5"),
    (lambda ls: _set_field(ls, 10, 0, "10"), r"rec\.bag\.csv: line 11: seq is not greater than the previous seq 34: 10"),
    (lambda ls: _set_field(ls, 10, 0, "34"), r"rec\.bag\.csv: line 11: seq is not greater than the previous seq 34: 34"),
    (lambda ls: _set_field(ls, 2, 0, "13.5"), r"rec\.bag\.csv: line 3: seq is not an integer: 13.5"),
    (lambda ls: ls.insert(5, ""), r"rec\.bag\.csv: line 6: empty line"),
    (lambda ls: ls.__setitem__(0, "7,0.0,1.0"), r"rec\.bag\.csv: line 2: expected 3 "),
])
def test_csv_errors(tmp_path, edit, pattern):
    prefix = _prefix_with(tmp_path, "csv", edit)
    with pytest.raises(ValueError, match=pattern):
        read_recording(prefix)


@pytest.mark.parametrize("suffix, edit, pattern", [
    # a different seq in one annotation file
    ("wa", lambda ls: ls.__setitem__(2, "30," + ls[2].split(",", 1)[1]),
     r"rec\.bag\.wa: line 3: seq differs from rec\.bag\.wp line 3 \(seq 37\): 30"),
    # a different order
    ("wc", lambda ls: ls.__setitem__(slice(1, 3), [ls[2], ls[1]]), r"rec\.bag\.wc: line 3: seq is not greater than the previous seq 37: 22"),
    # one line fewer
    ("wc", lambda ls: ls.pop(), r"rec\.bag\.wp: line 6: seq has no line in rec\.bag\.wc \(5 lines there\): 82"),
    # one line more in .wp, whose seq is not even in the csv
    ("wp", lambda ls: ls.append("200,[]"), r"rec\.bag\.wp: line 7: seq has no line in rec\.bag\.wa"),
    ("wp", lambda ls: ls.__setitem__(1, "23,[[1.0, 2.0]]"), r"rec\.bag\.wa: line 2: seq differs"),
    ("wp", lambda ls: ls.__setitem__(2, "37,[[1.0, 2.0, 3.0]]"), r"rec\.bag\.wp: line 3: expected a JSON list of \[r, phi\]"),
    ("wp", lambda ls: ls.__setitem__(2, "37,[[1.0, 2.0]"), r"rec\.bag\.wp: line 3: not a JSON list: '\[\[1.0, 2.0\]'"),
    ("wp", lambda ls: ls.__setitem__(2, "37,[[NaN, 2.0]]"), r"rec\.bag\.wp: line 3: non-finite annotation"),
    ("wp", lambda ls: ls.__setitem__(2, "37,[[-1.0, 2.0]]"), r"rec\.bag\.wp: line 3: negative annotation range: -1.0"),
    ("wp", lambda ls: ls.__setitem__(2, "x7,[]"), r"rec\.bag\.wp: line 3: seq is not an integer: 'x7'"),
    ("wp", lambda ls: ls.__setitem__(2, "37"), r"rec\.bag\.wp: line 3: expected 'seq,\[\[r, phi\], ...\]'"),
])
def test_annotation_errors(tmp_path, suffix, edit, pattern):
    prefix = _prefix_with(tmp_path, suffix, edit)
    with pytest.raises(ValueError, match=pattern):
        read_recording(prefix)


def test_annotated_seq_missing_from_csv(tmp_path):
    prefix, r = write_made(tmp_path)
    # the 4th annotated seq (rows 15) is removed from the csv
    p = Path(f"{prefix}.csv")
    lines = p.read_text().splitlines()
    del lines[15]
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"rec\.bag\.wp: line 4: seq is not a scan of rec\.bag\.csv: 52"):
        read_recording(prefix)


def test_missing_some_annotation_files_and_odometry_errors(tmp_path):
    prefix, _ = write_made(tmp_path)
    odo = Path(f"{prefix}.odom2")
    lines = odo.read_text().splitlines()
    lines[3] = "16,0.1,0.2,0.3"
    odo.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"rec\.bag\.odom2: line 4: expected 5"):
        read_recording(prefix)
    odo.unlink()
    os.unlink(f"{prefix}.wc")
    with pytest.raises(ValueError, match=r"annotation file\(s\) missing: .*rec\.bag\.wc"):
        read_recording(prefix)
    with pytest.raises(ValueError, match="no such recording"):
        read_recording(tmp_path / "nothing.bag")


# ----------------------------------------------------------------------------------------------
# sidecars
# ----------------------------------------------------------------------------------------------
def test_sidecars(tmp_path):
    r = make_recording()
    labels = {"beam_object": np.arange(30 * 12).reshape(30, 12) % 5 - 1, "beam_part": np.ones((30, 12), np.int8)}
    prefix = write_recording(tmp_path, "rec", r["seqs"], r["times"], r["scans"], r["annotations"], r["annotated_seqs"],
                             extra_suffixes={"labels.npz": labels, ".meta.json": '{"scanner": "drow"}',
                                             "raw.bin": b"\x00\x01"})
    got = read_sidecar(prefix, "labels.npz")
    assert set(got) == set(labels) and all(np.array_equal(got[k], v) and got[k].dtype == v.dtype
                                           for k, v in labels.items())
    assert json.loads(read_sidecar(prefix, "meta.json")) == {"scanner": "drow"}
    assert read_sidecar(f"{prefix}.csv", "raw.bin") == b"\x00\x01"
    assert read_sidecar(prefix, "labels.npz", raw=True)[:2] == b"PK"
    assert (tmp_path / "rec.bag.labels.npz").exists()
    # DROW readers only see their five files
    assert [p.name for p in list_recordings(tmp_path)] == ["rec.bag.csv"]
    assert read_recording(prefix).num_scans == 30
    with pytest.raises(ValueError, match="cannot read sidecar"):
        read_sidecar(prefix, "other.npz")
    with pytest.raises(ValueError, match="reserved"):
        read_sidecar(prefix, "csv")


def test_laser_phi_matches_scanner_spec():
    from crowdsim.sensor.scanner import PRESETS

    for spec in PRESETS.values():
        phi = laser_phi(spec.num_beams, spec.angle_increment)
        assert np.array_equal(phi, spec.beam_angles())
        assert np.array_equal(phi[::-1], -phi)
    assert np.isclose(np.degrees(laser_phi(450)[0]), -112.25)


def test_recording_validation():
    r = make_recording()
    kw = dict(name="x", seqs=r["seqs"], times=r["times"], scans=r["scans"], annotated_seqs=[7],
              persons=[np.zeros((0, 2))], walkers=[np.zeros((0, 2))], wheelchairs=[np.zeros((0, 2))])
    assert Recording(**kw).num_annotated == 1
    with pytest.raises(ValueError, match="not a scan seq"):
        Recording(**{**kw, "annotated_seqs": [8]})
    with pytest.raises(ValueError, match="lists for"):
        Recording(**{**kw, "persons": []})
    with pytest.raises(ValueError, match="strictly ascending"):
        Recording(**{**kw, "seqs": r["seqs"][::-1]})


def test_the_format_does_not_depend_on_training_targets():
    """The file format imports nothing of the networks (the training samples, detector.data.samples, do)."""
    tree = ast.parse(Path(drow.__file__).read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert not [m for m in imported if m.startswith(("detector.nets", "detector.train", "torch"))]


def test_perf_drow_benchmark_runs_and_checks_round_trip(capsys):
    from benchmarks.perf_drow import main

    res = main(["--scans", "40", "--beams", "30", "--repeat", "1"])
    assert set(res) == {"write_s", "read_s", "genfromtxt_s"} and all(v > 0 for v in res.values())
    assert "read_recording" in capsys.readouterr().out
