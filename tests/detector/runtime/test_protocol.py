"""detector.runtime.protocol: naming and loading detectors, the checked wrapper, the stream runner, and the
plug-in path end to end (the test package tests/plugin_pkg, installed by `make`, registered by entry point)."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from benchmarks.bench import cli as bench, suite
from detector.eval import cli as eval_cli
from detector.data.drow import laser_phi
from detector.eval.streaming import StreamTiming, detect_recordings
from detector.runtime.protocol import (BUILTIN, CheckedDetector, DetectorError, DetectorSpec, check_output,
                               installed_detectors, load_factory, parse_detector_arg, parse_detector_option,
                               parse_value, resolve)
from testpaths import GOLDEN

PLUGINS = {"test-blobs", "test-broken-import", "test-bad-shape", "test-nan-scores", "test-raises"}
BROKEN = ["test-broken-import", "test-bad-shape", "test-nan-scores", "test-raises"]
PHI = laser_phi(450)


# --- naming ---------------------------------------------------------------------------------------------
def test_option_and_argument_parsing():
    assert parse_detector_option("mine=pkg.mod:make") == ("mine", "pkg.mod:make")
    assert parse_detector_option("legs") == ("legs", "legs")
    assert parse_detector_arg("mine:threshold=0.25") == ("mine", "threshold", 0.25)
    assert parse_detector_arg("a:b:key=[1, 2]") == ("a:b", "key", [1, 2])       # the last colon splits
    assert [parse_value(v) for v in ("3", "true", "null", '"x"', "float16", "")] == [3, True, None, "x", "float16", ""]
    for bad in ("mine:=1", "mine=1", "nokey", ":k=1", "m:not-an-id=1"):
        with pytest.raises(DetectorError, match="NAME:key=value"):
            parse_detector_arg(bad)
    with pytest.raises(DetectorError, match="expected NAME="):
        parse_detector_option("=x")


def test_names_resolve_to_builtins_entry_points_and_import_paths():
    assert PLUGINS <= set(installed_detectors())
    assert resolve("legs") == BUILTIN["legs"] == "detector.runtime.legs:make_detector"
    assert resolve("test-blobs") == "crowdsim_test_plugin.blobs:make_detector"
    assert resolve("my.module:factory") == "my.module:factory"
    with pytest.raises(DetectorError, match="known names: .*legs.*test-blobs"):
        resolve("no-such-detector")


def test_import_failure_names_the_detector():
    with pytest.raises(DetectorError, match=r"detector 'x': cannot load crowdsim_test_plugin.broken_import:"
                                            r"make_detector: ModuleNotFoundError"):
        load_factory("test-broken-import", "x")
    with pytest.raises(DetectorError, match="cannot load no_such_module:make: ModuleNotFoundError"):
        load_factory("no_such_module:make")
    with pytest.raises(DetectorError, match="is a str, not a factory"):
        load_factory("detector.runtime.protocol:ENTRY_POINT_GROUP")


def test_factory_gets_the_scanner_and_the_user_arguments():
    det = DetectorSpec("b", "test-blobs", {"max_width": 0.3}).build(PHI, 0.08)
    assert isinstance(det, CheckedDetector) and det.det.max_width == 0.3
    np.testing.assert_array_equal(det.det.cos, np.cos(PHI))
    with pytest.raises(DetectorError, match=r"detector 'b': its factory .* failed: TypeError"):
        DetectorSpec("b", "test-blobs", {"no_such_arg": 1}).build(PHI, 0.08)


# --- the checked wrapper ----------------------------------------------------------------------------------
def test_output_checks():
    xy, sc = check_output((np.ones((2, 2), np.float32), [0.5, 0.7], "extra"), "d")    # a longer tuple is fine
    assert xy.dtype == np.float64 and sc.tolist() == [0.5, 0.7]
    assert check_output(([], []), "d")[0].shape == (0, 2)
    for out, msg in [(np.zeros((2, 2)), "returned a ndarray"), ((np.zeros((2, 2)),), "a tuple of 1"),
                     ((np.zeros((2, 3)), np.zeros(2)), r"xy of shape \(2, 3\)"),
                     ((np.zeros((2, 2)), np.zeros(3)), r"scores of shape \(3,\) for 2"),
                     ((np.zeros((1, 2)), np.array([np.nan])), "non-finite value.* in scores"),
                     ((np.array([[np.inf, 0.0]]), np.ones(1)), "non-finite value.* in xy")]:
        with pytest.raises(DetectorError, match=msg):
            check_output(out, "d")


def test_wrapper_counts_scans_and_names_the_failure():
    det = DetectorSpec("r", "test-raises").build(PHI, 0.08)
    assert not det.batched and det._observe is None
    scan = np.full(450, 5.0)
    scan[200:204] = 2.0                      # one narrow blob: one detection
    det.observe(scan)                        # no observe(): a call whose result is dropped
    first = det(scan)
    assert len(first[0]) == 1
    det(scan)
    with pytest.raises(DetectorError, match=r"detector 'r' at scan 3 of its stream: __call__\(\) raised "
                                            r"RuntimeError: internal buffer overflow"):
        det(scan)
    # reset() starts a new stream, in the wrapper and in the plug-in: its first three scans work again, with
    # the detections of a fresh stream, and the fourth fails again, counted from the reset
    det.reset()
    assert det.scans_fed == 0
    for k in range(3):
        xy, scores = det(scan)
        np.testing.assert_array_equal(xy, first[0])
        np.testing.assert_array_equal(scores, first[1])
    assert det.scans_fed == 3
    with pytest.raises(DetectorError, match=r"detector 'r' at scan 3 of its stream"):
        det(scan)


class _Mine(BaseException):
    """A plug-in's own BaseException subclass."""


#: what a plug-in may raise that is not an Exception (issue 26 class 4): each must be that plug-in's failure
BASE_EXCEPTIONS = [SystemExit(0), SystemExit(None), GeneratorExit(), KeyboardInterrupt(), _Mine("boom")]


class Hostile:
    """A detector that raises ``exc`` from ``where``: one of its methods, or the arrays it returns."""

    def __init__(self, exc: BaseException, where: str) -> None:
        self.exc, self.where = exc, where
        if where == "detect_streams":
            self.detect_streams = self._raise

    def _raise(self, *args):
        raise self.exc

    def reset(self):
        if self.where == "reset":
            raise self.exc

    def observe(self, ranges):
        if self.where == "observe":
            raise self.exc

    def __call__(self, ranges):
        if self.where == "__call__":
            raise self.exc
        exc = self.exc

        class Poisoned:                       # np.asarray(xy) runs the plug-in's code too
            def __array__(self, *a, **k):
                raise exc

        return (Poisoned(), np.zeros(0)) if self.where == "output" else (np.zeros((0, 2)), np.zeros(0))


@pytest.mark.parametrize("exc", BASE_EXCEPTIONS, ids=lambda e: type(e).__name__ + repr(getattr(e, "code", "")))
@pytest.mark.parametrize("where", ["reset", "__call__", "observe", "output", "detect_streams"])
def test_any_base_exception_out_of_a_plugin_is_its_failure(exc, where):
    """SystemExit(0), GeneratorExit, a KeyboardInterrupt raised by the plug-in itself (no SIGINT), its own
    BaseException: a DetectorError naming the detector, the call and the scan, never an exit or a silent stop."""
    det = CheckedDetector(Hostile(exc, where), "h", 450)
    scan = np.full(450, 5.0)
    det.det.where = "nowhere"
    det(scan)                                  # a first scan that works
    det.det.where = where
    with pytest.raises(DetectorError) as e:
        {"reset": det.reset, "__call__": lambda: det(scan), "observe": lambda: det.observe(scan),
         "output": lambda: det(scan),
         "detect_streams": lambda: det.detect_streams(scan[None], np.zeros(1, np.int64), np.ones(1, bool),
                                                      np.ones(1, bool))}[where]()
    msg = str(e.value)
    call = {"output": "__call__", "reset": "reset"}.get(where, where)
    assert msg.startswith("detector 'h'") and f"{call}()" in msg and type(exc).__name__ in msg, msg
    assert ("in a batch of 1 streams" if where == "detect_streams" else
            "at scan 0" if where == "reset" else "at scan 1 of its stream") in msg, msg
    assert e.value.__cause__ is exc


@pytest.mark.parametrize("exc", BASE_EXCEPTIONS, ids=lambda e: type(e).__name__ + repr(getattr(e, "code", "")))
def test_base_exceptions_of_import_and_factory_are_failures(exc, monkeypatch):
    import sys
    import types

    def make(**kw):
        raise exc

    mod = types.ModuleType("hostile_factories")
    mod.make = make
    monkeypatch.setitem(sys.modules, "hostile_factories", mod)
    with pytest.raises(DetectorError, match=rf"detector 'h': its factory hostile_factories:make failed: "
                                            rf"{type(exc).__name__}"):
        DetectorSpec("h", "hostile_factories:make").build(PHI, 0.08)

    class Finder:                               # a module whose import raises it (sys.exit() at import time)
        def find_spec(self, name, path=None, target=None):
            if name != "hostile_at_import":
                return None
            import importlib.util

            return importlib.util.spec_from_loader(name, self)

        def create_module(self, spec):
            return None

        def exec_module(self, module):
            raise exc

    monkeypatch.setattr(sys, "meta_path", [Finder(), *sys.meta_path])
    with pytest.raises(DetectorError, match=rf"detector 'hostile_at_import:make': cannot load "
                                            rf"hostile_at_import:make: {type(exc).__name__}"):
        load_factory("hostile_at_import:make")


def test_the_users_ctrl_c_still_interrupts_a_plugin():
    """A KeyboardInterrupt with a SIGINT delivered during the plug-in's call is the user's: it passes through (the
    run stops as Ctrl-C stops it anywhere); so does every KeyboardInterrupt where a SIGINT handler not the
    wrapper's is installed (it cannot tell them apart)."""
    import os
    import signal
    import time

    class CtrlC:
        def reset(self):
            pass

        def __call__(self, ranges):
            os.kill(os.getpid(), signal.SIGINT)        # the user's Ctrl-C, while the plug-in runs
            time.sleep(5)                              # interrupted at once
            raise AssertionError("not interrupted")

    det = CheckedDetector(CtrlC(), "c", 450)
    assert signal.getsignal(signal.SIGINT).__name__ == "_count_sigint"
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        det(np.zeros(450))
    assert time.monotonic() - t0 < 4
    with pytest.raises(DetectorError, match="raised KeyboardInterrupt"):     # the plug-in's own, no signal
        CheckedDetector(Hostile(KeyboardInterrupt(), "__call__"), "k", 450)(np.zeros(450))

    def theirs(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, theirs)
    try:
        with pytest.raises(KeyboardInterrupt):
            CheckedDetector(Hostile(KeyboardInterrupt(), "__call__"), "k", 450)(np.zeros(450))
    finally:
        signal.signal(signal.SIGINT, previous)


# --- the stream runner: one stream at a time, or batched -----------------------------------------------------
class SlotRecorder:
    """A stateful protocol detector with the batched call: each slot keeps the rows it has seen since its
    stream began, and a scored scan's detection is (row, number of scans seen in the stream)."""

    def __init__(self, batched: bool):
        self.seen: dict[int, list[int]] = {}
        self.single: list[int] = []
        self.streams: list[list[int]] = []     # every stream's rows, as fed
        if batched:
            self.detect_streams = self._detect_streams

    def reset(self):
        self.seen, self.single = {}, []
        self.streams.append(self.single)

    def observe(self, scan):
        self.single.append(int(scan[0]))

    def __call__(self, scan):
        self.single.append(int(scan[0]))
        return np.array([[scan[0], len(self.single)]], np.float64), np.array([1.0])

    def _detect_streams(self, ranges, slots, new, scored):
        assert len(set(slots.tolist())) == len(slots)
        out = []
        for r, s, n, sc in zip(ranges, slots.tolist(), new, scored):
            if n:
                self.seen[s] = []
                self.streams.append(self.seen[s])
            self.seen[s].append(int(r[0]))
            out.append((np.array([[r[0], len(self.seen[s])]], np.float64), np.array([1.0])) if sc else None)
        return out


def _seqs():
    seqs = []
    for k, (n, rows) in enumerate([(23, [0, 3, 4, 9, 16, 22]), (9, [1, 8]), (14, list(range(14)))]):
        scans = np.tile(np.arange(n, dtype=np.float32)[:, None], (1, 4))       # scan k has range k
        seqs.append(suite.BenchSequence(f"s{k}", scans, np.arange(n), np.asarray(rows),
                                        [np.zeros((0, 2))] * len(rows), None))
    return seqs


@pytest.mark.parametrize("stride, context, slots", [(1, 0, 64), (3, 0, 2), (2, 4, 3), (1, 10, 1)])
def test_batched_streams_give_the_detections_of_one_stream_at_a_time(stride, context, slots):
    one, many = SlotRecorder(batched=False), SlotRecorder(batched=True)
    t1, t2 = StreamTiming(), StreamTiming()
    a = detect_recordings(one, _seqs(), stride, context, timing=t1)
    b = detect_recordings(many, _seqs(), stride, context, timing=t2, max_slots=slots)
    assert [[(xy.tolist(), sc.tolist()) for xy, sc in r] for r in a] == \
           [[(xy.tolist(), sc.tolist()) for xy, sc in r] for r in b]
    assert sorted(tuple(x) for x in one.streams if x) == sorted(tuple(x) for x in many.streams if x)
    assert t1.calls == t2.calls == sum(len(s.annotated_rows) for s in _seqs())


def test_leg_detector_batched_equals_single_on_the_suite_scans():
    from detector.runtime.legs import LegDetector

    scans = np.load(GOLDEN / "golden_io.npz")["scans"]
    seq = suite.BenchSequence("g", scans, np.arange(10), np.arange(2, 10), [np.zeros((0, 2))] * 8, None)
    det = LegDetector(PHI)
    single = CheckedDetector(det, "legs", 450)
    single.batched = False
    a = detect_recordings(single, [seq], 2, 0)
    b = detect_recordings(CheckedDetector(det, "legs", 450), [seq], 2, 0)
    assert len(a) == len(b) == 1 and len(a[0]) == len(b[0]) == 8               # one entry per annotated scan
    assert all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) for x, y in zip(a[0], b[0]))
    assert sum(len(x[0]) for x in a[0]) > 0


# --- the plug-ins end to end --------------------------------------------------------------------------------
def test_list_detectors_shows_builtins_and_the_installed_plugin(capsys):
    assert bench.main(["--list-detectors"]) == 0
    text = capsys.readouterr().out
    assert "legs" in text and "detector.runtime.legs:make_detector" in text
    assert "test-blobs" in text and "crowdsim_test_plugin.blobs:make_detector" in text


@pytest.fixture(scope="module")
def plugin_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("plugins")
    argv = ["--stride", "2", "--cache", str(tmp / "cache"), "--out", str(tmp / "out"), "--max-scans", "26",
            "--burn-in", "20", "--no-shipped", "--quiet", "--detector", "blobs=test-blobs",
            "--detector-arg", "blobs:max_width=0.4", "--detector", "legs"] + [f"--detector={b}" for b in BROKEN]
    return tmp, argv


def test_plugin_row_and_failed_rows(plugin_run, capsys):
    tmp, argv = plugin_run
    assert bench.main(argv) == 1                          # a detector failed
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    for b in BROKEN:                                      # one line naming each broken plug-in
        assert sum(f"detector '{b}'" in line for line in err) == 1, err
    assert any("ModuleNotFoundError" in line for line in err)
    assert any("xy of shape" in line and "(K, 2)" in line for line in err)
    assert any("non-finite" in line and "scores" in line for line in err)
    assert any("internal buffer overflow" in line and "at scan 3" in line for line in err)
    res = json.loads((tmp / "out" / "results.json").read_text())
    rows = {(r["stride"], r["method"]): r for r in res["results"]}
    for s in (1, 2):
        for ok in ("blobs", "legs"):                      # the other rows finished
            assert rows[(s, ok)]["status"] == "ok" and rows[(s, ok)]["ap_0.5"] > 0 and rows[(s, ok)]["fps"] > 0
        for b in BROKEN:
            assert rows[(s, b)]["status"] == "failed" and rows[(s, b)]["ap_0.5"] is None and b in rows[(s, b)]["error"]
    assert {m["name"]: m["kwargs"] for m in res["methods"]}["blobs"] == {"max_width": 0.4}
    with open(tmp / "out" / "results.csv") as f:
        csv_rows = list(csv.DictReader(f))
    assert {(r["method"], r["status"]) for r in csv_rows} == \
           {("blobs", "ok"), ("legs", "ok")} | {(b, "failed") for b in BROKEN}


def test_bad_detector_options_exit_2(tmp_path, capsys):
    base = ["--no-shipped", "--out", str(tmp_path), "--quiet"]
    for extra, msg in [(["--detector", "nonexistent-plugin"], "known names"),
                       (["--detector", "legs", "--detector-arg", "other:x=1"], "no --detector named 'other'"),
                       (["--detector", "a=legs", "--detector", "a=test-blobs"], "given twice"),
                       (["--detector", "legs", "--detector-arg", "legs=1"], "NAME:key=value")]:
        assert bench.main(base + extra) == 2
        assert msg in capsys.readouterr().err


def test_eval_cli_takes_a_detector(tmp_path, capsys):
    from dettrain_data import write_dataset

    data = write_dataset(tmp_path / "data", {"test": 1}, seed=3, num_scans=12)
    out = tmp_path / "out"
    assert eval_cli.main([str(data), "--detector", "legs", "--detector-arg", "legs:pair_distance=0.45",
                          "--out", str(out), "--no-progress"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["detector"] == "detector.runtime.legs:make_detector" and res["detector_args"] == {"pair_distance": 0.45}
    assert res["overall"]["0.5"]["ap"] > 0.5 and res["context"] == 10      # two persons, clear legs
    assert (out / "pr_curve.png").exists()
    kept = (out / "results.json").read_bytes()
    assert eval_cli.main([str(data), "--detector", "test-raises", "--out", str(out), "--no-progress",
                          "--force"]) == 1
    assert "detector 'test-raises'" in capsys.readouterr().err
    assert (out / "results.json").read_bytes() == kept           # a failed run replaces nothing
    assert eval_cli.main([str(data), "--detector", "legs", "--tune-postprocess", "--out", str(out)]) == 2
    assert "needs --ckpt" in capsys.readouterr().err
    assert eval_cli.main([str(data), "--out", str(out)]) == 2


def test_pytest_plugin_loads_a_detector_by_name(crowd_detector, crowd_stream, score_detections):
    stream = crowd_stream("corridor", seed=2, num_scans=8)
    for det in (crowd_detector("legs"), crowd_detector("test-blobs", max_width=0.4),
                crowd_detector("detector.runtime.legs:make_detector", nms_radius=0.5)):
        score = score_detections([det(s.ranges) for s in stream.scans], stream.truth, min_beams=3)
        assert score.num_detections > 0 and 0 <= score.ap <= 1
    with pytest.raises(DetectorError, match="test-bad-shape"):
        crowd_detector("test-bad-shape")(stream.scans[0].ranges)
    with pytest.raises(ValueError, match="exactly one"):
        crowd_detector()


def test_stateless_detectors_say_so():
    """DROW3 and the leg detector depend on the current scan alone (the bench scores them once for all
    strides); DR-SPAAM (template) and DROW (T=5) do not; a plug-in without the attribute is not."""
    from detector.runtime.detector import Detector
    from detector.data.drow import laser_phi
    from detector.runtime.legs import LegDetector
    from detector.runtime.protocol import CheckedDetector, is_stateless

    golden = GOLDEN
    assert Detector(golden / "golden_drow3_state.pt", model="DROW3").stateless is True
    assert Detector(golden / "golden_drow3_state.pt", model="DROW", num_scans=5).stateless is False
    assert Detector(golden / "golden_dr_spaam_state.pt", model="DR-SPAAM").stateless is False
    legs = LegDetector(laser_phi(450))
    assert is_stateless(legs) and CheckedDetector(legs, "legs", 450).stateless

    class Plain:
        def reset(self):
            pass

        def __call__(self, ranges):
            return np.zeros((0, 2)), np.zeros(0)

    assert not is_stateless(Plain()) and not CheckedDetector(Plain(), "p", 450).stateless
