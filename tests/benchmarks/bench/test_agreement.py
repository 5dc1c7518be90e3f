"""crowdsim-eval and crowdsim-bench agree: the same folder, detector, strides, burn-in and don't-care rule give the
same AP; a stateless detector is fed only its scored scans by both."""
from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.bench import cli as bench
from detector.eval import cli as evalcli
from detector.runtime.legs import LegDetector
from sim_folders import simulated_folder

CALLS = {"observe": 0, "call": 0}


class Stateful:
    """The leg detector, its scores lowered on a stream's first scans: the result depends on the stream."""

    def __init__(self, beam_angles, scan_period, **kw):
        self.legs = LegDetector(beam_angles)
        self.seen = 0

    def reset(self):
        self.seen = 0

    def observe(self, ranges):
        self.seen += 1

    def __call__(self, ranges):
        self.seen += 1
        xy, cls, *_ = self.legs(ranges)
        return xy, cls * (1.0 - 0.5 ** self.seen)


class CountingStateless:
    """A stateless detector that counts how it is fed."""

    stateless = True

    def __init__(self, beam_angles, scan_period, **kw):
        self.legs = LegDetector(beam_angles)

    def reset(self):
        pass

    def observe(self, ranges):
        CALLS["observe"] += 1

    def __call__(self, ranges):
        CALLS["call"] += 1
        xy, cls, *_ = self.legs(ranges)
        return xy, cls


def make_stateful(beam_angles, scan_period, **kw):
    return Stateful(beam_angles, scan_period, **kw)


def make_stateless(beam_angles, scan_period, **kw):
    return CountingStateless(beam_angles, scan_period, **kw)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return simulated_folder(tmp_path_factory.mktemp("agree") / "data", 3, 30, seed=8, density=(2.0, 2.5))


@pytest.mark.parametrize("min_beams", [3, 0])
def test_eval_and_bench_give_the_same_ap(folder, tmp_path, min_beams):
    target = f"{__name__}:make_stateful"
    assert bench.main(["--strides", "1,3", "--suite", str(folder), "--no-shipped", "--detector", f"mine={target}",
                       "--min-beams", str(min_beams), "--bootstrap", "0", "--out", str(tmp_path / "b"), "--quiet"]) == 0
    rows = {r["stride"]: r for r in json.loads((tmp_path / "b" / "results.json").read_text())["results"]}
    burn_in = json.loads((tmp_path / "b" / "results.json").read_text())["burn_in"]
    assert burn_in == 12
    for stride in (1, 3):
        res = evalcli.run([str(folder), "--split", "test", "--detector", f"mine={target}", "--stride", str(stride),
                           "--context", "0", "--burn-in", str(burn_in), "--min-beams", str(min_beams),
                           "--out", str(tmp_path / f"e{stride}"), "--no-progress"])
        assert res["overall"]["0.5"]["ap"] == rows[stride]["ap_0.5"]
        assert res["overall"]["0.3"]["ap"] == rows[stride]["ap_0.3"]
        assert res["overall"]["0.5"]["num_gt"] == rows[stride]["num_gt"]          # the same persons counted
        assert (rows[stride]["num_ignored"] > 0) == (min_beams > 0)
    assert rows[1]["ap_0.5"] != rows[3]["ap_0.5"]          # the stream matters: the strides really differ


def test_eval_feeds_a_stateless_detector_only_its_scored_scans(folder, tmp_path):
    CALLS.update(observe=0, call=0)
    res = evalcli.run([str(folder), "--split", "test", "--detector", f"s={__name__}:make_stateless", "--stride", "3",
                       "--burn-in", "12", "--out", str(tmp_path / "e"), "--no-progress"])
    assert CALLS["observe"] == 0
    assert CALLS["call"] == res["num_annotated_scans"] == 3 * (30 - 12)
    CALLS.update(observe=0, call=0)
    assert bench.main(["--strides", "1,3", "--suite", str(folder), "--no-shipped", "--detector",
                       f"s={__name__}:make_stateless", "--bootstrap", "0", "--out", str(tmp_path / "b"),
                       "--quiet"]) == 0
    assert CALLS == {"observe": 0, "call": 3 * (30 - 12)}           # once for both strides, scored scans only


def test_eval_refuses_min_beams_without_beam_counts(folder, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    for f in (copy / "test").glob("*.labels.npz"):
        f.unlink()
    (copy / "manifest.json").unlink()                           # a plain DROW folder now
    with pytest.raises(ValueError, match="--min-beams = 3: .* no crowdsim label sidecar"):
        evalcli.run([str(copy), "--split", "test", "--detector", "legs", "--min-beams", "3",
                     "--out", str(tmp_path / "e"), "--no-progress"])
    res = evalcli.run([str(copy), "--split", "test", "--detector", "legs", "--out", str(tmp_path / "e2"),
                       "--no-progress"])
    assert res["min_beams"] == 0                                # real-DROW-like data: everyone counts


def test_eval_refuses_a_recording_its_manifest_does_not_list(folder, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    src = sorted((copy / "test").glob("*.bag.csv"))[0]
    for f in (copy / "test").glob(src.name[: -len(".csv")] + ".*"):
        shutil.copy(f, f.with_name(f.name.replace(src.name[: -len(".bag.csv")], "stray")))
    with pytest.raises(ValueError, match="stray.bag.csv is not listed in its manifest.json"):
        evalcli.run([str(copy), "--split", "test", "--detector", "legs", "--out", str(tmp_path / "e"),
                     "--no-progress"])
    np.testing.assert_equal(len(list((copy / "test").glob("*.bag.csv"))), 4)


def test_eval_gives_the_benchs_breakdowns_on_a_simulated_folder(folder, tmp_path):
    import csv

    target = f"{__name__}:make_stateful"
    assert bench.main(["--strides", "1,3", "--suite", str(folder), "--no-shipped", "--detector", f"mine={target}",
                       "--out", str(tmp_path / "b"), "--quiet"]) == 0
    res = evalcli.run([str(folder), "--split", "test", "--detector", f"mine={target}", "--stride", "3",
                       "--context", "0", "--burn-in", "12", "--out", str(tmp_path / "e"), "--no-progress"])
    with open(tmp_path / "b" / "breakdown.csv") as f:
        ours = [r for r in csv.DictReader(f) if r["stride"] == "3"]
    with open(tmp_path / "e" / "breakdown.csv") as f:
        theirs = list(csv.DictReader(f))
    strip = lambda rows: [{k: v for k, v in r.items() if k != "data"} for r in rows]  # noqa: E731
    assert len(theirs) > 20 and strip(theirs) == strip(ours)          # every bin, interval and cause the same
    assert res["breakdown"] and {r["attribute"] for r in res["breakdown"]} >= {"distance", "motion"}


def test_eval_force_on_a_plain_folder_leaves_no_stale_breakdown(folder, tmp_path):
    """--force over a simulated folder's run with a plain DROW folder's: its breakdown.csv was left beside the new
    results.json (whose breakdown is empty), the old run's bins passing for the new run's."""
    import shutil

    out = tmp_path / "e"
    evalcli.run([str(folder), "--split", "test", "--detector", "legs", "--out", str(out), "--no-progress"])
    assert (out / "breakdown.csv").is_file()
    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    for f in (copy / "test").glob("*.labels.npz"):
        f.unlink()
    (copy / "manifest.json").unlink()                           # a plain DROW folder now
    res = evalcli.run([str(copy), "--split", "test", "--detector", "legs", "--out", str(out), "--force",
                       "--no-progress"])
    assert not res["breakdown"] and not (out / "breakdown.csv").exists()
    assert (out / "results.json").is_file() and (out / "curves.npz").is_file()
