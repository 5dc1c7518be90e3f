"""crowdsim-bench --ray: a 2-worker local Ray cluster gives the local run's results.json (every score, interval,
difference, breakdown and, with --track, every tracking figure from the links the shards carry back; only the
timings differ)."""
from __future__ import annotations

import json

import pytest

from benchmarks.bench import cli as bench
from benchmarks.bench import cluster
from testpaths import GOLDEN
from sim_folders import simulated_folder

TIMINGS = {"fps", "wall_s", "ray"}


def _strip(obj):
    """results.json without what a run's clock (or the --ray option itself) decides."""
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in TIMINGS}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return simulated_folder(tmp_path_factory.mktemp("ray") / "data", 5, 20, seed=12, density=(2.0, 2.5))


def test_a_local_ray_cluster_gives_the_local_results(folder, tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")          # an optional extra ("crowdsim[ray]"), installed by `make`
    # Ray renices its workers to 15 (RayConfig worker_niceness): beside the other pytest worker they would get
    # almost no CPU and the test would crawl; the env override reaches the raylet and the workers it starts
    monkeypatch.setenv("RAY_worker_niceness", "0")
    common = ["--strides", "1,2", "--suite", str(folder), "--no-shipped", "--ckpt", f"d3={GOLDEN / 'golden_drow3_state.pt'}",
              "--ckpt", f"sp={GOLDEN / 'golden_dr_spaam_state.pt'}", "--detector", "legs=legs", "--threads", "1",
              "--bootstrap", "50", "--track", "--quiet"]
    assert bench.main([*common, "--out", str(tmp_path / "local")]) == 0
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)   # the 2-worker cluster
    try:
        assert bench.main([*common, "--ray", "--out", str(tmp_path / "ray")]) == 0
    finally:
        ray.shutdown()
    local = json.loads((tmp_path / "local" / "results.json").read_text())
    remote = json.loads((tmp_path / "ray" / "results.json").read_text())
    assert remote["ray"] == "local" and local["ray"] is None
    assert _strip(remote) == _strip(local)
    assert len(local["results"]) == 6 and all(r["status"] == "ok" for r in local["results"])
    rows = local["tracking"]["rows"]
    assert {(r["method"], r["stride"]) for r in rows} >= {(m, s) for m in ("d3", "sp", "legs") for s in (1, 2)}
    assert any(r["HOTA"] > 0 for r in rows)


def test_shards_cover_the_recordings_in_order():
    assert cluster.shards(list(range(10)), 4) == [(0, 4), (4, 8), (8, 10)]
    assert cluster.shards([], 4) == []
