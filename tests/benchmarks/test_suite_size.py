"""benchmarks.suite_size: the search for a suite's size, its resampling, and the command end to end."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from benchmarks import suite_size

from benchmarks.bench import suite as suites


def test_search_finds_the_smallest_size_within_five_percent():
    """On a width that follows the square-root law exactly, the search lands on (c / target)^2 to 5 %, every
    size it returns meets the target, and the fitted law gives c back."""
    calls = []

    def width(n):
        calls.append(n)
        return 20.0 / math.sqrt(n)

    n, tried = suite_size.search(width, 120, 2.0)
    assert 100 <= n <= 105 and tried[n] <= 2.0
    assert all(w > 2.0 for k, w in tried.items() if k < 100)
    assert len(calls) == len(set(calls)) == len(tried)                  # no size measured twice
    assert suite_size.sqrt_law(tried) == pytest.approx(20.0)


def test_search_gives_up_when_no_size_reaches_the_target():
    n, tried = suite_size.search(lambda n: 5.0, 8, 2.0)
    assert n is None and max(tried) >= 1 << 20


def test_draws_are_n_recordings_and_the_same_for_a_size_whatever_came_before():
    a = suite_size.draws(12, 50, 30, seed=3)
    assert a.shape == (30, 12) and (a.sum(axis=1) == 50).all()
    suite_size.draws(12, 7, 30, seed=3)
    assert (suite_size.draws(12, 50, 30, seed=3) == a).all()
    assert not (suite_size.draws(12, 50, 30, seed=4) == a).all()


def test_half_width_is_the_wider_side_of_the_percentile_interval():
    s = np.concatenate([np.linspace(0.4, 0.5, 500), np.linspace(0.5, 0.8, 500), [np.nan]])
    lo, hi = np.quantile(s[:-1], [0.025, 0.975])
    assert suite_size.half_width(0.5, s) == pytest.approx(max(0.5 - lo, hi - 0.5))
    assert math.isnan(suite_size.half_width(0.5, np.array([np.nan])))


@pytest.fixture(scope="module")
def small_folder(tmp_path_factory):
    from crowdsim.generate import generate

    root = tmp_path_factory.mktemp("sz") / "scenes"
    generate(root, suites.BuiltinSuite("s", "drow-like", 6, 6, 9, "tiny").config(), progress=False)
    return root


def test_command_sizes_and_costs_a_suite(small_folder, tmp_path, capsys):
    """End to end on a user's folder with the leg detector: the sizes tried, the size that reaches the
    target (widths shrink as the suite grows), the cost estimate, the same figures in --json."""
    out = tmp_path / "size.json"
    argv = ["--suite", str(small_folder), "--methods", "legs", "--cost-methods", "legs", "--burn-in", "2",
            "--target", "8", "--bootstrap", "60", "--json", str(out)]
    assert suite_size.main(argv) == 0
    text = capsys.readouterr().out
    res = json.loads(out.read_text())
    assert res["recordings"] == 6 and res["scored_scans"] == 24
    widths = {int(k): v for k, v in res["methods"]["legs"]["half_width"].items()}
    n = res["recordings_needed"]
    assert n is not None and widths[n] <= 8.0 and all(w > 8.0 for k, w in widths.items() if k < n)
    assert widths[max(widths)] < widths[min(widths)]
    assert res["recordings_needed_by_sqrt_law"]["legs"] == math.ceil((res["methods"]["legs"]["sqrt_law_c"] / 8) ** 2)
    assert f"{n} recordings of 4 scored scans each reach AP0.5 +-8 points" in text
    cost = res["cost"]["legs"]
    assert cost["stateless"] is True and cost["estimate_s"] == pytest.approx(
        cost["wall_s_per_recording_per_stride"] * n)
    assert suite_size.main(argv) == 0                                   # the same seed: the same figures
    capsys.readouterr()
    assert json.loads(out.read_text())["methods"]["legs"]["half_width"] == res["methods"]["legs"]["half_width"]


@pytest.mark.parametrize("argv, needle", [
    (["--target", "0"], "--target = 0.0"),
    (["--strides", "a,b"], "--strides = 'a,b'"),
    (["--bootstrap", "0"], "--bootstrap"),
])
def test_bad_options_are_one_line_exit_2(argv, needle, capsys):
    assert suite_size.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
