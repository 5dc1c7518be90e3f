"""benchmarks.perf_sim: every section runs with tiny sizes and returns numbers (no timing assertions)."""
from __future__ import annotations

import math
import shutil

import pytest

from benchmarks import perf_sim
from testpaths import REPO

ROOT = REPO


def _numbers(rows, keys):
    assert rows, "a section returned no rows"
    for r in rows:
        for k in keys:
            v = r[k]
            assert isinstance(v, (int, float)) and math.isfinite(v) and v > 0, (k, r)


def test_laser_section_tiny():
    rows, notes = perf_sim.bench_laser(persons_list=(2,), n_scenes=1, min_time=0.002, repeats=1)
    _numbers(rows, ["ms/scan", "scans/s", "cpu ms/scan", "cpu scans/s"])
    got = {(r["method"], r["variant"]) for r in rows}
    assert {("numpy measure", v) for v in ("skew+echoes+refl.", "skew, no echoes", "no skew+echoes+refl.",
                                           "no skew, no echoes")} <= got
    assert {("pymunk oracle", "no skew"), ("pymunk oracle", "skew (per-beam)")} <= got
    assert any("pymunk oracle" in n for n in notes)


def test_laser_section_against_a_baseline_directory(tmp_path):
    # the current files as the baseline: its rows appear and its scans are bitwise the same
    for name in perf_sim._BASELINE_MODULES:
        shutil.copy(ROOT / "crowdsim" / "sensor" / f"{name}.py", tmp_path / f"{name}.py")
    rows, notes = perf_sim.bench_laser(persons_list=(2,), n_scenes=1, min_time=0.002, repeats=1,
                                       pymunk_skew=False, baseline=str(tmp_path))
    _numbers(rows, ["scans/s", "cpu scans/s"])
    assert sum(r["method"].startswith("baseline") for r in rows) == 4
    equal = [n for n in notes if "bitwise equal" in n]
    assert len(equal) == 4 and all(n.endswith("yes") for n in equal)
    assert sum("the scans/s of the baseline" in n for n in notes) == 4
    # the loaded modules are the copies, not the current ones
    base = perf_sim.load_baseline(tmp_path)
    assert base.measure.__module__.endswith("_measurement") and base.measure is not perf_sim.measure
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no raycast.py"):
        perf_sim.load_baseline(tmp_path / "empty")
    with pytest.raises(ValueError, match="neither a directory nor a git revision"):
        perf_sim.load_baseline("no-such-revision-xyz")


def test_world_section_tiny_and_skips_what_a_preset_cannot_place():
    rows, notes = perf_sim.bench_world(persons_list=(2,), scenarios=("crossing",), min_time=0.002, repeats=1)
    _numbers(rows, ["advance steps/s", "step steps/s", "cpu advance ms", "cpu step ms", "x real time", "build ms"])
    assert rows[0]["scenario"] == "crossing" and rows[0]["persons"] == 2
    assert 0 < rows[0]["laser share"] < 1
    rows, notes = perf_sim.bench_world(persons_list=(500,), scenarios=("aisle",), min_time=0.002, repeats=1)
    assert rows == [] and "skipped" in notes[0]


def test_world_baseline_is_timed_in_children_over_the_same_stretch():
    rows, notes = perf_sim.bench_world(persons_list=(2,), scenarios=("crossing",), min_time=0.002, repeats=1,
                                       baseline="HEAD", rounds=2)
    r = rows[0]
    _numbers([r], ["cpu step ms (child)", "baseline cpu step ms"])
    assert r["change lo %"] <= r["change %"] <= r["change hi %"]
    assert any("at HEAD (CPU, 2 rounds" in n for n in notes)
    assert any(n.startswith("slowest against HEAD: crossing 2 pedestrians") for n in notes)
    with pytest.raises(ValueError, match="not a git revision"):
        perf_sim.WorldChild.from_git("no-such-revision-xyz")


def test_paired_ratio_median_and_interval():
    assert perf_sim.paired_ratio([2.0, 4.0, 6.0], [2.0, 4.0, 6.0]) == (1.0, 1.0, 1.0)
    med, lo, hi = perf_sim.paired_ratio([1.0, 1.1, 1.2, 1.3, 1.4], [1.0] * 5)
    assert med == pytest.approx(1.2) and 1.0 <= lo < med < hi <= 1.4
    assert perf_sim.paired_ratio([1.0, 1.1, 1.2, 1.3, 1.4], [1.0] * 5) == (med, lo, hi)   # fixed seed


def test_env_section_tiny_all_modes():
    rows, notes = perf_sim.bench_env(persons=2, steps=6, num_envs=2)
    _numbers(rows, ["steps/s", "cpu ms/step", "x real time", "env steps"])
    assert [r["mode"] for r in rows] == ["CrowdEnv", "gymnasium.make", "make_vec sync x2", "make_vec async x2"]
    assert sum("of one CrowdEnv" in n for n in notes) == 3
    with pytest.raises(ValueError, match="unknown mode"):
        perf_sim.bench_env(persons=2, steps=2, modes=("threads",))


def test_memory_section_tiny_with_tracemalloc():
    # a negative threshold forces the tracemalloc branch
    rows, notes = perf_sim.bench_memory(steps=20, every=10, persons=2, threshold_mb=-1.0, trace_steps=3, top=3)
    assert [r["steps"] for r in rows] == [10, 20]
    _numbers(rows, ["rss MB", "steps/s", "cpu steps/s"])
    assert rows[0]["since first MB"] == 0.0
    assert "GROWING" in notes[0] and notes[1].startswith("tracemalloc") and len(notes) >= 3
    assert perf_sim.rss_mb() > 1.0


def test_main_runs_a_section_and_rejects_unknown_ones(capsys):
    out = perf_sim.main(["--sections", "memory", "--memory-steps", "4"])
    assert set(out) == {"memory"}
    text = capsys.readouterr().out
    assert "## memory" in text and "rss MB" in text
    assert perf_sim._sections(["scanner,world", "env"]) == ["laser", "world", "env"]
    with pytest.raises(SystemExit):
        perf_sim._sections(["laser,bogus"])
