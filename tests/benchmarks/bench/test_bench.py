"""crowdsim-bench: stream semantics, scoring against exact ground truth, outputs, real-DROW path."""
from __future__ import annotations

import csv
import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from benchmarks.bench import cli as bench
from benchmarks.bench import methods, outputs, scoring
from benchmarks.bench import suite as suites
from testpaths import GOLDEN

DROW3 = GOLDEN / "golden_drow3_state.pt"
SPAAM = GOLDEN / "golden_dr_spaam_state.pt"


class Recorder:
    """A protocol detector that remembers what it was fed (each scan k has range k) and detects at (k, 0)."""

    def __init__(self):
        self.calls: list[tuple[int, int, str]] = []   # (sequence number, scan, "observe" | "predict")
        self.resets = 0

    def reset(self):
        self.resets += 1

    def observe(self, scan):
        self.calls.append((self.resets, int(scan[0]), "observe"))

    def __call__(self, scan):
        self.calls.append((self.resets, int(scan[0]), "predict"))
        return np.array([[float(scan[0]), 0.0]]), np.array([0.9]), np.zeros(len(scan), np.int32)


def _seq(num_scans: int = 10, annotated=None) -> suites.BenchSequence:
    scans = np.tile(np.arange(num_scans, dtype=np.float32)[:, None], (1, 4))   # scan k has range k
    rows = np.arange(num_scans) if annotated is None else np.asarray(annotated)
    return suites.BenchSequence("s", scans, np.arange(num_scans), rows, [np.zeros((0, 2))] * len(rows), None)


def _streams(det):
    out = {}
    for seq_no, row, what in det.calls:
        out.setdefault(seq_no, []).append((row, what))
    return list(out.values())


@pytest.mark.parametrize("stride", [1, 2, 3, 4])
def test_streams_cover_every_scan_once_in_every_sth_streams(stride):
    det = Recorder()
    out = methods.run_method(det, [_seq(10)], stride, 0, lambda n: None)
    assert sorted(r for _, r, _ in det.calls) == list(range(10))    # every scan exactly once
    streams = _streams(det)
    assert len(streams) == stride                                     # one fresh stream per offset
    for offset, rows in enumerate(streams):
        assert rows == [(r, "predict") for r in range(offset, 10, stride)]   # every s-th scan, in order
    assert out.calls == 10
    assert [xy[0, 0] for xy in out.xy] == list(range(10))             # dets stored in scan order


def test_context_run_feeds_previous_scans_at_stride():
    det = Recorder()
    out = methods.run_method(det, [_seq(30, annotated=[2, 20])], 3, 5, lambda n: None)
    assert _streams(det) == [[(2, "predict")],                          # clipped at the start
                             [(8, "observe"), (11, "observe"), (14, "observe"), (17, "observe"), (20, "predict")]]
    assert len(out.xy) == 2 and out.calls == 2


def test_ground_truth_ignore_mask_from_beam_counts():
    seq = suites.BenchSequence("s", np.zeros((2, 4), np.float32), np.arange(2), np.array([0, 1]),
                               [np.array([[2.0, 0.0], [3.0, 0.5]]), np.array([[1.0, -0.5]])],
                               [np.array([5, 1]), np.array([0])])
    gt = scoring.scored_truth([seq], min_beams=3)
    assert [p.tolist() for p in gt.persons] == [[[2.0, 0.0], [3.0, 0.5]], [[1.0, -0.5]]]    # per scored scan
    assert [m.tolist() for m in gt.ignore] == [[False, True], [True]]
    assert gt.recording.tolist() == [0, 0] and gt.counted_per_recording().tolist() == [1]
    assert (gt.num_persons, gt.num_ignored, gt.num_counted) == (3, 2, 1)
    assert not any(m.any() for m in scoring.scored_truth([seq], min_beams=0).ignore)
    # scored in the laser frame: a detection at 3 (cos 0.5, sin 0.5) lies on the don't-care person (dropped),
    # one at (2, 0) on the counted one (a hit)
    dets = methods.Detections()
    dets.add([[3 * np.cos(0.5), 3 * np.sin(0.5)], [2.0, 0.0]], [0.9, 0.8])
    dets.add(np.zeros((0, 2)), np.zeros(0))
    res = scoring.score(dets, gt)
    assert res[0.3].num_gt == 1 and res[0.3].num_dropped == 1 and res[0.3].peak_f1 == 1.0
    assert res[0.3].curve.det_indices.tolist() == [1] and res[0.3].curve.is_tp.tolist() == [True]
    everyone = scoring.score(dets, scoring.scored_truth([seq], min_beams=0))
    assert everyone[0.3].num_gt == 3 and everyone[0.3].num_dropped == 0
    with pytest.raises(RuntimeError, match="1 scans with detections but 2 scored scans"):
        scoring.score(methods.Detections(xy=dets.xy[:1], cls=dets.cls[:1]), gt)


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    """One small real run: the cached suite, two published-format checkpoints, strides 1 and 2."""
    tmp = tmp_path_factory.mktemp("bench")
    cache, out = tmp / "cache", tmp / "out"
    argv = ["--stride", "2", "--cache", str(cache), "--out", str(out), "--max-scans", "3", "--burn-in", "2",
            "--no-shipped", "--ckpt", f"drow3={DROW3}", "--ckpt", f"spaam={SPAAM}", "--precision", "float32", "--quiet",
            "--rerun", str(tmp / "bench.rrd")]
    assert bench.main(argv) == 0
    return tmp, argv


def test_outputs_table_json_csv_plots(bench_run, capsys):
    tmp, _ = bench_run
    out = tmp / "out"
    res = json.loads((out / "results.json").read_text())
    rows = res["results"]
    assert {(r["stride"], r["method"]) for r in rows} == {(s, m) for s in (1, 2) for m in ("drow3", "spaam")}
    assert res["suite_version"] == suites.SUITE_VERSION
    assert res["suite"]["name"] == "default" and res["suite"]["recordings"] == suites.SUITES["default"].recordings
    assert {r["suite"] for r in rows} == {"default"}
    assert set(res["wall_s"]["methods"]) == {"drow3", "spaam"} and res["wall_s"]["total"] > 0
    for r in rows:
        for k in ("ap_0.3", "ap_0.5", "peak_f1_0.5", "eer_0.5"):
            assert 0.0 <= r[k] <= 1.0
        assert r["scored_scans"] == res["datasets"]["sim"]["scored_scans"]
        assert r["fps"] > 0
    # every score with its 95 % bootstrap interval over the recordings, and the paired differences
    assert res["bootstrap"] == {"resamples": 1000, "seed": 0, "level": 0.95, "unit": "recording"}
    for r in rows:
        for k in ("ap_0.3", "ap_0.5", "peak_f1_0.5", "eer_0.5"):
            assert r[f"{k}_lo"] <= r[k] + 1e-9 and r[k] <= r[f"{k}_hi"] + 1e-9, (k, r)
    diffs = {(d["stride"], d["difference"]): d for d in res["differences"]}
    assert set(diffs) == {(1, "drow3 - spaam"), (2, "drow3 - spaam"), (2, "drow3: stride 2 - stride 1"),
                          (2, "spaam: stride 2 - stride 1")}
    by = {(r["stride"], r["method"]): r for r in rows}
    d = diffs[(1, "drow3 - spaam")]
    assert d["estimate"] == pytest.approx(by[(1, "drow3")]["ap_0.5"] - by[(1, "spaam")]["ap_0.5"])
    assert d["lo"] <= d["estimate"] <= d["hi"] and d["resolved"] == (not d["lo"] <= 0 <= d["hi"])
    same = diffs[(2, "drow3: stride 2 - stride 1")]             # DROW3 sees one scan: the same detections
    assert same["estimate"] == same["lo"] == same["hi"] == 0.0
    with open(out / "results.csv") as f:
        got = list(csv.DictReader(f))
        assert len(got) == len(rows) and "ap_0.5_lo" in got[0]
    for s in (1, 2):
        assert (out / f"pr_stride{s}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_same_seed_same_numbers(bench_run, tmp_path):
    tmp, argv = bench_run
    first = json.loads((tmp / "out" / "results.json").read_text())["results"]
    argv = [a if a != str(tmp / "out") else str(tmp_path / "again") for a in argv]
    argv = argv[:-2]  # no second recording
    assert bench.main(argv) == 0
    again = json.loads((tmp_path / "again" / "results.json").read_text())["results"]
    strip = lambda rows: [{k: v for k, v in r.items() if k != "fps"} for r in rows]  # noqa: E731
    assert strip(first) == strip(again)


def test_rerun_recording_holds_scans_truth_and_detections(bench_run):
    from rerun.chunk import RrdReader

    tmp, _ = bench_run
    rows: dict[str, int] = {}
    for chunk in RrdReader(str(tmp / "bench.rrd")).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    res = json.loads((tmp / "out" / "results.json").read_text())
    n = res["datasets"]["sim"]["scored_scans"]
    assert rows["/laser/scan"] == n and rows["/laser/truth"] == n
    for s in (1, 2):
        for m in ("drow3", "spaam"):
            assert rows[f"/detections/s{s}/{m}"] == n


def test_side_by_side_table():
    rows = [{"data": d, "stride": s, "method": "m", "ap_0.5": ap, "peak_f1_0.5": 0.5}
            for d, s, ap in (("sim", 1, 0.8), ("DROW test", 1, 0.6), ("sim", 3, 0.7))]
    text = outputs.side_by_side(rows, ["sim", "DROW test"]).splitlines()
    assert text[0].split() == ["stride", "method", "AP0.5", "sim", "F1", "sim", "AP0.5", "DROW", "test", "F1",
                               "DROW", "test"]
    assert text[2].split() == ["1", "m", "80.0", "50.0", "60.0", "50.0"]
    assert text[3].split() == ["3", "m", "70.0", "50.0", "-", "-"]


def test_real_drow_split_beside_sim(tmp_path):
    """--drow-dir: a small DROW-format data set (made by crowdsim-generate, DROW's sparse labels)."""
    from crowdsim.generate import GenerateConfig, generate

    data = tmp_path / "drow"
    generate(data, GenerateConfig(recordings=1, scans=30, scenarios=("corridor",), split=(0, 0, 1),
                                  annotate="drow", seed=3), progress=False)
    out = tmp_path / "out"
    assert bench.main(["--strides", "1,3", "--no-sim", "--drow-dir", str(data), "--out", str(out),
                       "--no-shipped", "--ckpt", f"drow3={DROW3}", "--precision", "float32", "--quiet"]) == 0
    rows = json.loads((out / "results.json").read_text())["results"]
    assert {(r["data"], r["stride"]) for r in rows} == {("DROW test", 1), ("DROW test", 3)}
    assert all(r["scored_scans"] == 6 for r in rows)      # scans 0,5,...,25 of the first 100-scan batch
    assert (out / "pr_stride3_drow_test.png").exists()


@pytest.mark.parametrize("argv, msg", [
    (["--strides", "1,x"], "--strides"),
    (["--ckpt", "=nopath"], "NAME=PATH"),
    (["--ckpt", "nopath"], "NAME=PATH or"),                    # PATH alone: named by its metadata, must exist
    (["--no-sim"], "--drow-dir"),
    (["--min-beams", "-1", "--no-sim", "--drow-dir", "x"], "--min-beams"),
])
def test_bad_options_exit_2(argv, msg, capsys, tmp_path):
    assert bench.main(argv + ["--no-shipped", "--ckpt", f"a={DROW3}", "--out", str(tmp_path)]
                      if "NAME=PATH" not in msg else argv + ["--out", str(tmp_path)]) == 2
    assert msg in capsys.readouterr().err


def test_unknown_shipped_method_is_an_error(capsys, tmp_path):
    assert bench.main(["--methods", "DROW7", "--out", str(tmp_path)]) == 2
    assert "unknown" in capsys.readouterr().err


def test_checkpoint_model_inferred_from_keys():
    assert methods.method_from_checkpoint("x", SPAAM).model == "DR-SPAAM"
    assert methods.method_from_checkpoint("x", DROW3).model == "DROW3"


# --- the suites: built-in names, a user's folder -------------------------------------------------------------
def _one_error_line(capsys, rc: int, *needles: str) -> str:
    """The single stderr line of a refused run (exit 2), which must contain every needle."""
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("crowdsim-bench: error: "), (rc, err)
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def test_every_builtin_suite_has_at_least_12_recordings_every_scan_annotated():
    from crowdsim.generate import GenerateConfig, plan_recordings

    assert set(suites.SUITES) == {"default", "large", "crowd", "track"} and suites.DEFAULT_SUITE == "default"
    defaults = GenerateConfig()
    for name, suite in suites.SUITES.items():
        cfg = suites.suite_config(name)
        plans = plan_recordings(cfg)
        assert len(plans) == cfg.recordings == suite.recordings >= suites.MIN_RECORDINGS >= 12, name
        assert {p.split for p in plans} == {"test"} and cfg.annotate == "all", name
        assert cfg.scans > suites.burn_in_for(range(1, 6)), name       # scored scans even at strides 1-5
        if suite.scenes == "drow-like":                                 # crowdsim-generate's DROW-like defaults
            for f in ("scenarios", "robot", "scanner", "min_beams", "annotate_range"):
                assert getattr(cfg, f) == getattr(defaults, f), (name, f)
            assert cfg.moving_fraction == (defaults.moving_fraction if suite.moving_fraction is None
                                           else suite.moving_fraction), name
            want = defaults.randomisation if suite.density is None else \
                dataclasses.replace(defaults.randomisation, density=suite.density)
            assert cfg.randomisation == want, name                      # only the crowd size may differ
        else:
            assert set(cfg.scenarios) == {"hall", "corridor", "crossing", "doorway", "aisle"}
    from crowdsim.generate import parse_args as generate_args

    d = suites.SUITES["default"]                  # what the docstring promises: crowdsim-generate makes the same
    extra = (["--density", ",".join(map(str, d.density))] if d.density else []) + \
        (["--moving-fraction", str(d.moving_fraction)] if d.moving_fraction is not None else [])
    assert generate_args(["out", "--split", "0,0,1", "--annotate", "all", "--recordings", str(d.recordings),
                          "--scans", str(d.scans), "--seed", str(d.seed), *extra])[1] == suites.suite_config("default")
    dirs = {suites.suite_dir(Path("c"), n).name for n in suites.SUITES}
    assert len(dirs) == len(suites.SUITES) and all(f"-v{suites.SUITE_VERSION}-" in d for d in dirs)


def test_help_lists_the_suites(capsys):
    with pytest.raises(SystemExit) as e:
        bench.main(["--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for s in suites.SUITES.values():
        assert f"{s.name} ({s.recordings} " in text
    assert "--annotate all" in text and "fewer than 12 recordings: a warning" in text


TINY = suites.BuiltinSuite("default", "drow-like", 2, 4, 5, "tiny, for tests")
TINY_RUN = ["--strides", "1,2", "--burn-in", "2", "--quiet"]
TINY_METHODS = ["--methods", "legs", "--ckpt", f"spaam={SPAAM}"]


@pytest.fixture(scope="module")
def tiny_folder(tmp_path_factory):
    """TINY's recordings, made by crowdsim-generate as a user would (a folder outside the cache)."""
    from crowdsim.generate import generate

    root = tmp_path_factory.mktemp("mine") / "scenes"
    generate(root, TINY.config(), progress=False)
    return root


def test_suite_folder_is_scored_exactly_like_the_builtin_suite(tiny_folder, tmp_path, capsys, monkeypatch,
                                                              one_torch_thread):
    """The built-in path and --suite on the same recordings (a user's folder: its root, or its split folder):
    the same scans, streams, ground truth, scores and intervals (DR-SPAAM: its template across the stream)."""
    monkeypatch.setitem(suites.SUITES, "default", TINY)
    results = {}
    for key, suite, rows in (("builtin", [], TINY_METHODS), ("root", ["--suite", str(tiny_folder)], TINY_METHODS),
                             ("split", ["--suite", str(tiny_folder / "test")], ["--methods", "legs"])):
        capsys.readouterr()
        assert bench.main([*TINY_RUN, *rows, *suite, "--cache", str(tmp_path / "cache"),
                           "--out", str(tmp_path / key)]) == 0
        out, err = capsys.readouterr()
        results[key] = json.loads((tmp_path / key / "results.json").read_text())
        header = out.splitlines()[0]
        assert re.search(r"^time \(wall\): data \d+\.\d s; legs \d+\.\d s(, spaam \d+\.\d s)?; .* \d+\.\d s in all$",
                         out, re.M), out
        if key == "builtin":
            assert f"; suite default v{suites.SUITE_VERSION} (2 recordings, 8 scans, 4 scored, " in header
            assert "warning" not in err
        else:
            assert f"; suite {suite[1]} (2 recordings, 8 scans, 4 scored, " in header
            assert f"warning: suite {suite[1]} has 2 recordings, fewer than 12" in err
    cached = suites.suite_dir(tmp_path / "cache")
    assert [p.read_bytes() for p in sorted((cached / "test").iterdir())] == \
        [p.read_bytes() for p in sorted((tiny_folder / "test").iterdir())]       # the same data
    strip = lambda rows: [{k: v for k, v in r.items() if k not in ("fps", "suite")} for r in rows]  # noqa: E731
    base = results["builtin"]
    assert base["suite"] == {"name": "default", "builtin": True, "root": str(cached), "version": suites.SUITE_VERSION,
                             "recordings": 2}
    assert {r["suite"] for r in base["results"]} == {"default"}
    for key in ("root", "split"):
        res = results[key]
        rows = [r for r in base["results"] if key == "root" or r["method"] == "legs"]
        assert strip(res["results"]) == strip(rows)                             # every score and interval
        assert res["differences"] == [d for d in base["differences"] if key == "root"
                                                   or d["difference"].startswith("legs:")]
        assert res["datasets"] == base["datasets"]
        assert res["suite"]["builtin"] is False and res["suite"]["root"] == str(tiny_folder)
        assert res["suite_version"] is None and {r["suite"] for r in res["results"]} == {res["suite"]["name"]}
    with open(tmp_path / "root" / "results.csv") as f:
        assert {r["suite"] for r in csv.DictReader(f)} == {str(tiny_folder)}


def test_suite_folder_not_annotate_all_or_damaged_is_refused_in_one_line(tiny_folder, tmp_path, capsys):
    import shutil

    from crowdsim.generate import generate
    from detector.data.manifest import MANIFEST_FILE, PLAN_FILE

    run = [*TINY_RUN, *TINY_METHODS, "--cache", str(tmp_path / "cache"), "--out", str(tmp_path / "out")]
    sparse = tmp_path / "sparse"
    generate(sparse, TINY.config().__class__(**{**TINY.config().__dict__, "annotate": "drow"}), progress=False)
    _one_error_line(capsys, bench.main([*run, "--suite", str(sparse)]), str(sparse), "--annotate drow",
                    "not --annotate all")
    plain = tmp_path / "plain" / "test"
    shutil.copytree(tiny_folder / "test", plain)                                 # the files, no manifest
    _one_error_line(capsys, bench.main([*run, "--suite", str(plain)]), "not a data set made by crowdsim-generate")
    _one_error_line(capsys, bench.main([*run, "--suite", "nosuch"]), "neither a built-in suite (default, large, crowd, track)")
    damaged = tmp_path / "damaged"
    shutil.copytree(tiny_folder, damaged)
    victim = sorted((damaged / "test").glob("*.bag.wp"))[1]
    victim.write_bytes(victim.read_bytes()[:-5])
    for path in (damaged, damaged / "test"):
        _one_error_line(capsys, bench.main([*run, "--suite", str(path)]), "1 recording(s) are missing or damaged",
                        f"test/{victim.name[:-7]}: .bag.wp differs")
    unfinished = tmp_path / "unfinished"
    shutil.copytree(tiny_folder, unfinished)
    (unfinished / MANIFEST_FILE).rename(unfinished / PLAN_FILE)
    next((unfinished / "test").glob("*.bag.csv")).unlink()
    _one_error_line(capsys, bench.main([*run, "--suite", str(unfinished)]), "unfinished crowdsim-generate run")
    other = tmp_path / "s300"
    generate(other, TINY.config().__class__(**{**TINY.config().__dict__, "scanner": "s300_full", "scans": 2}),
             progress=False)
    _one_error_line(capsys, bench.main([*run, "--suite", str(other)]), "541-beam scanner", "450 beams")
    _one_error_line(capsys, bench.main([*run, "--suite", "crowd", "--no-sim", "--drow-dir", str(tiny_folder)]),
                    "--no-sim")
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()     # refused before any work
