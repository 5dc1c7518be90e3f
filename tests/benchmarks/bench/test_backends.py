"""crowdsim-bench --backend onnxruntime / --precision int8 (the rows marked, close to float32's, the exported models
cached), and --recordings (a built-in suite's prefix is the same files as the whole suite's first recordings)."""
from __future__ import annotations

import json

import pytest

from benchmarks.bench import cli as bench
from benchmarks.bench import suite as suites
from detector.data.manifest import read_metadata
from sim_folders import simulated_folder


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return simulated_folder(tmp_path_factory.mktemp("onnx") / "data", 2, 14, seed=3, density=(2.0, 2.5))


def _rows(out):
    return {r["method"]: r for r in json.loads((out / "results.json").read_text())["results"]}


def test_onnx_and_int8_rows_are_marked_close_to_float32_and_cached(folder, tmp_path, capsys):
    common = ["--strides", "1", "--suite", str(folder), "--methods", "DROW3,legs", "--bootstrap", "0",
              "--cache", str(tmp_path / "cache"), "--quiet"]
    assert bench.main([*common, "--out", str(tmp_path / "f32")]) == 0
    assert bench.main([*common, "--backend", "onnxruntime", "--out", str(tmp_path / "onnx")]) == 0
    assert bench.main([*common, "--precision", "int8", "--out", str(tmp_path / "int8")]) == 0
    f32, onnx, int8 = _rows(tmp_path / "f32"), _rows(tmp_path / "onnx"), _rows(tmp_path / "int8")
    assert set(onnx) == {"DROW3 [onnx]", "legs"} and set(int8) == {"DROW3 [int8]", "legs"}
    assert onnx["DROW3 [onnx]"]["backend"] == "onnxruntime" and onnx["legs"]["backend"] is None
    assert abs(onnx["DROW3 [onnx]"]["ap_0.5"] - f32["DROW3"]["ap_0.5"]) < 1e-3        # float32 either way
    assert abs(int8["DROW3 [int8]"]["ap_0.5"] - f32["DROW3"]["ap_0.5"]) < 0.05         # a few points at most
    assert int8["legs"]["ap_0.5"] == f32["legs"]["ap_0.5"]                            # no network: untouched
    models = sorted((tmp_path / "cache" / "onnx").glob("*.onnx"))
    assert [m.name.split("-")[2] for m in models] == ["float32", "int8"]
    stamps = [m.stat().st_mtime_ns for m in models]
    assert bench.main([*common, "--precision", "int8", "--out", str(tmp_path / "again")]) == 0
    assert [m.stat().st_mtime_ns for m in models] == stamps                           # exported once
    assert _rows(tmp_path / "again")["DROW3 [int8]"]["ap_0.5"] == int8["DROW3 [int8]"]["ap_0.5"]
    assert "int8 networks on ONNX Runtime (cpu)" in capsys.readouterr().out


@pytest.mark.parametrize("argv, why", [
    (["--precision", "int8", "--backend", "torch"], "int8 networks run on onnxruntime"),
    (["--precision", "bfloat16", "--backend", "onnxruntime"], "ONNX Runtime runs float32 or int8"),
    (["--recordings", "0"], "--recordings"),
    (["--threads", "0"], "--threads"),
])
def test_bad_backend_options_exit_2(tmp_path, capsys, argv, why):
    assert bench.main([*argv, "--out", str(tmp_path / "o")]) == 2
    assert why in capsys.readouterr().err


def test_a_builtin_suites_first_recordings_are_the_whole_suites_first_files(tmp_path):
    whole = suites.BuiltinSuite("tiny", "drow-like", 3, 6, 77, "a test suite")
    part = whole.first(2)
    assert part.recordings == 2 and whole.first(5) is whole
    a = suites.ensure_suite(tmp_path, whole, progress=False, say=lambda m: None)
    b = suites.ensure_suite(tmp_path, part, progress=False, say=lambda m: None)
    assert a != b                                                       # cached apart
    files = lambda root: {(r["name"], tuple(sorted(r["files"].items()))) for r in read_metadata(root)[1]["recordings"]}  # noqa: E731
    assert files(b) < files(a) and len(files(b)) == 2


def test_recordings_takes_a_folders_first_recordings(folder, tmp_path):
    assert bench.main(["--strides", "1", "--suite", str(folder), "--methods", "legs", "--recordings", "1",
                       "--bootstrap", "0", "--out", str(tmp_path / "o"), "--quiet"]) == 0
    info = json.loads((tmp_path / "o" / "results.json").read_text())
    assert info["datasets"]["sim"]["sequences"] == 1 and info["suite"]["recordings"] == 1
