"""crowdsim-bench's share of issue 26: a plug-in's SystemExit is a failed row, earlier results are replaced only with
--force (a user's files never), outputs are never inputs, size-like options are bounded before any work."""
from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.bench import cli as bench
from sim_folders import simulated_folder


class Quits:
    def __init__(self, beam_angles, scan_period, **kw):
        pass

    def reset(self):
        pass

    def __call__(self, ranges):
        raise SystemExit(0)


def make_quitter(beam_angles, scan_period, **kw):
    return Quits(beam_angles, scan_period)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return simulated_folder(tmp_path_factory.mktemp("safe") / "data", 1, 8, seed=2)


def _run(folder, out, *extra):
    return bench.main(["--strides", "1", "--suite", str(folder), "--methods", "legs", "--bootstrap", "0",
                       "--out", str(out), "--quiet", *extra])


def test_a_plugin_that_raises_system_exit_is_a_failed_row(folder, tmp_path, capsys):
    assert _run(folder, tmp_path / "o", "--detector", f"q={__name__}:make_quitter") == 1
    rows = {r["method"]: r for r in json.loads((tmp_path / "o" / "results.json").read_text())["results"]}
    assert rows["q"]["status"] == "failed" and "SystemExit" in rows["q"]["error"]
    assert rows["legs"]["status"] == "ok"                              # the other rows still ran
    assert "detector 'q'" in capsys.readouterr().err


def test_earlier_results_are_replaced_only_with_force_and_a_users_never(folder, tmp_path, capsys):
    out = tmp_path / "o"
    assert _run(folder, out) == 0
    before = (out / "results.json").read_bytes()
    assert _run(folder, out) == 2
    assert "--force replaces it" in capsys.readouterr().err and (out / "results.json").read_bytes() == before
    assert _run(folder, out, "--force") == 0
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "results.json").write_text('{"my": "notes"}')
    assert _run(folder, mine, "--force") == 2
    assert "never replaced" in capsys.readouterr().err
    assert (mine / "results.json").read_text() == '{"my": "notes"}'
    assert _run(folder, out, "--force", "--detections", str(out / "d.parquet")) == 0
    assert _run(folder, out, "--force", "--detections", str(out / "d.parquet")) == 0    # its own file: replaced


@pytest.mark.parametrize("argv, why", [
    (["--strides", "1,99999999999999999999"], "--strides"),
    (["--stride", "5000"], "--stride"),
    (["--bootstrap", "99999999999999"], "--bootstrap"),
    (["--recordings", "10000000"], "--recordings"),
])
def test_size_like_options_are_bounded_before_any_work(tmp_path, capsys, argv, why):
    assert bench.main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert why in err and "crowdsim-bench:" in err and not (tmp_path / "o").exists()


def test_out_inside_the_suite_folder_is_refused(folder, capsys):
    assert _run(folder, folder / "test" / "out") == 2
    assert "lies inside the input data set folder" in capsys.readouterr().err
    np.testing.assert_equal((folder / "test" / "out").exists(), False)
