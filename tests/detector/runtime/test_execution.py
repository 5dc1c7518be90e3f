"""detector.runtime.execution and the Detector's execution paths: the choice of path never changes the detections.

Oracles: the published implementation's detections on the golden scans (tests/golden/golden_io.npz, as in
test_detector.py) for every path, one stream a call and in batched passes; and, on a few simulated recordings
streamed with ``detect_recordings``, the detections and AP of the module path with one stream a call (the published
layout). Every path's detections agree within 1e-5 in position and score (measured: 2.1e-6 m and 1.2e-7).

The AP, though, is not always equal to 1e-6 between the fast and the module path: the two round differently, and
two detections whose scores are closer than that rounding can swap ranks. On the simulated set below DROW3's AP0.3
is 0.278113 with the module path and 0.278091 with the fast path (2.2e-5): a true and a false positive 9e-8 apart
in score change places. So the AP is tested in two parts: within AP_ATOL_PATHS as it comes, and to 1e-6 once the
ranking is the module path's (each detection given its module twin's score), which leaves only the positions to
differ. Batched passes of a path give that path's AP to 1e-6 as they come (their scores move by an ulp, measured
at most 6e-8, too little to reorder anything here).

The chooser is tested with its measurement replaced by a counter (never on timings); the real measurement runs
once, at a zero budget, for what it returns and what it leaves alone.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from crowdsim import AgentClass
from crowdsim.testing import scenario_stream
from detector.data.drow import laser_phi
from detector.eval.evaluation import evaluate, stack_frames
from detector.eval.streaming import detect_recordings
from detector.pretrained import load_pretrained
from detector.runtime import execution
from detector.runtime.detector import DROW_FOV_DEG, DROW_NUM_BEAMS, Detector
from detector.runtime.execution import EXECUTION_ENV, ExecutionChoice, ExecutionKey
from testpaths import GOLDEN

STATE = {"DR-SPAAM": GOLDEN / "golden_dr_spaam_state.pt", "DROW3": GOLDEN / "golden_drow3_state.pt"}
TAG = {"DR-SPAAM": "dr_spaam", "DROW3": "drow3"}
ATOL = 1e-5                     # positions (m) and scores: every path against the golden detections
AP_ATOL = 1e-6                  # the same ranking: batched vs one stream a call, or the module path's scores
AP_ATOL_PATHS = 1e-4            # fast vs module path as they come (measured 2.2e-5; see the module docstring)
FORCED = ("module", "fast", "module:2", "fast:2")    # ":2": passes of 2 streams (three streams: passes of 2 and 1)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(autouse=True)
def no_env(monkeypatch):
    """The tests set CROWDSIM_EXECUTION themselves; a value in the caller's environment must not leak in."""
    monkeypatch.delenv(EXECUTION_ENV, raising=False)


@pytest.fixture
def counted(monkeypatch):
    """An empty choice cache, and a stand-in measurement that counts its calls and returns ``choice[0]``."""
    monkeypatch.setattr(execution, "_CACHE", {})
    calls: list[ExecutionKey] = []
    choice = [ExecutionChoice("fast", 1, "measured", (("module", 2.0), ("fast", 1.0)))]

    def fake(key, budget_s=execution.BUDGET_S):
        calls.append(key)
        return choice[0]
    monkeypatch.setattr(execution, "measure_execution", fake)
    return calls, choice


def _golden_detector(golden_io, model: str, how: str) -> Detector:
    return Detector(STATE[model], model=model, beam_angles=golden_io["detector_scan_phi"], execution=how)


def assert_same_detections(got, want, atol: float = ATOL, what: str = "") -> None:
    """The same number of detections, each within ``atol`` of its nearest twin in position and score."""
    (xy, cls), (ref_xy, ref_cls) = got[:2], want[:2]
    assert xy.shape == ref_xy.shape, f"{what}: {len(xy)} detections, want {len(ref_xy)}"
    if len(xy) == 0:
        return
    d = np.linalg.norm(np.asarray(xy, np.float64)[:, None] - np.asarray(ref_xy, np.float64)[None], axis=2)
    perm = d.argmin(axis=1)
    assert len(set(perm.tolist())) == len(perm), f"{what}: two detections share a twin"
    np.testing.assert_allclose(xy, ref_xy[perm], rtol=0, atol=atol, err_msg=f"{what}: positions")
    np.testing.assert_allclose(cls, ref_cls[perm], rtol=0, atol=atol, err_msg=f"{what}: scores")


# --- every path: the golden detections -------------------------------------------------------------------------
@pytest.mark.parametrize("model", ["DR-SPAAM", "DROW3"])
def test_every_path_gives_the_golden_detections(golden_io, model):
    """One stream a call, module and fast path: every scan's detections agree, the last scan's with the golden."""
    scans, tag = golden_io["scans"], TAG[model]
    ref = (golden_io[f"detector_{tag}_dets_xy"], golden_io[f"detector_{tag}_dets_cls"])
    runs = {}
    for how in ("module", "fast"):
        det = _golden_detector(golden_io, model, how)
        assert det.net.use_fast_path is (how == "fast") and not det.batched
        runs[how] = [det(s) for s in scans]
        assert_same_detections(runs[how][-1], ref, what=f"{how} path, last scan vs golden")
    for t, (a, b) in enumerate(zip(runs["fast"], runs["module"])):
        assert_same_detections(a, b, what=f"scan {t}: fast vs module")


@pytest.mark.parametrize("model", ["DR-SPAAM", "DROW3"])
def test_batched_passes_give_the_one_stream_detections(golden_io, model):
    """Three streams of the golden scans 0-3, started at calls 0, 1 and 3 (DR-SPAAM: passes of new and of warm
    templates, in the same call too), through ``detect_streams`` in passes of 2: each stream's detections are those
    of the module path run alone (which the test above ties to the golden ones)."""
    scans = golden_io["scans"][:4]
    alone = _golden_detector(golden_io, model, "module")
    want = [alone(s) for s in scans]
    starts = (0, 1, 3)
    for how in ("module:2", "fast:2"):
        det = _golden_detector(golden_io, model, how)
        assert det.batched and det._pass_streams() == 2 and det.net.use_fast_path is how.startswith("fast")
        got: list[list] = [[] for _ in starts]
        for c in range(starts[-1] + len(scans)):
            rows = [(k, c - s) for k, s in enumerate(starts) if 0 <= c - s < len(scans)]
            out = det.detect_streams(np.stack([scans[t] for _, t in rows]), np.array([k for k, _ in rows]),
                                     np.array([t == 0 for _, t in rows]), np.ones(len(rows), bool))
            for (k, _), entry in zip(rows, out):
                got[k].append(entry)
        for k, stream in enumerate(got):
            for t, (g, w) in enumerate(zip(stream, want)):
                assert_same_detections(g, w, what=f"{how}: stream {k}, scan {t}")


# --- every path: the same AP on simulated recordings ------------------------------------------------------------
BEAM_STEP = 5                    # 90 of the 450 beams: five times cheaper, still a DROW-like scan
PHI = laser_phi(DROW_NUM_BEAMS, np.radians(DROW_FOV_DEG) / (DROW_NUM_BEAMS - 1))[::BEAM_STEP]


class _Recording:
    """A simulated recording as ``detect_recordings`` reads it (detector.eval.streaming.AnnotatedRecording), every
    scan annotated, with the visible persons' centres ``(P, 2)`` in the laser frame per scan."""

    def __init__(self, name: str, scans: np.ndarray, persons_xy: list) -> None:
        self.name, self.scans, self.persons_xy = name, scans, persons_xy          # scans (S, N) ranges
        self.seqs = np.arange(len(scans))
        self.persons = [np.stack([np.hypot(p[:, 0], p[:, 1]), np.arctan2(p[:, 1], p[:, 0])], axis=1)
                        for p in persons_xy]                                       # (r, phi), as DROW has them

    def annotation_index(self) -> np.ndarray:
        return np.arange(len(self.scans))


def _recording(scenario: str, seed: int, num_scans: int) -> _Recording:
    scans, persons = [], []
    for scan, gt in scenario_stream(scenario, seed=seed, num_scans=num_scans):
        scans.append(scan.ranges[::BEAM_STEP])
        keep = (gt.classes == AgentClass.PERSON) & (gt.beam_hits >= 3)
        persons.append(gt.centers[keep])
    return _Recording(f"{scenario}-{seed}", np.stack(scans), persons)


@pytest.fixture(scope="module")
def recordings():
    return [_recording("hall", 1, 10), _recording("crossing", 2, 10)]


def _ap(dets: list, recs) -> tuple[float, float]:
    """AP0.3 and AP0.5 of ``dets[r][k] = (xy, scores)`` against each recording's persons."""
    frames = [(xy, cls, rec.persons_xy[k]) for per_rec, rec in zip(dets, recs) for k, (xy, cls) in enumerate(per_rec)]
    res = evaluate(*stack_frames(frames)[:5], radii=(0.3, 0.5))
    return tuple(r.ap for r in res.results)


def _ranked_as(dets: list, base: list) -> list:
    """``dets`` with each detection in its ``base`` twin's place and with its score (twins: nearest positions)."""
    out = []
    for per, per_base in zip(dets, base):
        row = []
        for (xy, _), (bxy, bcls) in zip(per, per_base):
            twin = np.linalg.norm(bxy[:, None] - xy[None], axis=2).argmin(axis=1) if len(xy) else np.zeros(0, int)
            row.append((xy[twin], bcls))
        out.append(row)
    return out


@pytest.mark.parametrize("name", ["DR-SPAAM", "DROW3", "DROW"])
def test_detect_recordings_gives_the_same_ap_whatever_path(recordings, name):
    """The shipped models at stride 2, whole recordings streamed (context 0: two streams per recording, four in
    all), every forced path; batched ones through ``detect_recordings``' lockstep streams."""
    results = {}
    for how in FORCED:
        det = load_pretrained(name, beam_angles=PHI, execution=how)
        assert det.batched is how.endswith(":2")
        dets = detect_recordings(det, recordings, stride=2, context=0)
        results[how] = (dets, _ap(dets, recordings))
    base_dets, base_ap = results["module"]
    assert sum(len(xy) for per in base_dets for xy, _ in per) > 0 and base_ap[1] > 0
    for how, (dets, ap) in results.items():
        for r, (per, per_base) in enumerate(zip(dets, base_dets)):
            for k, (got, want) in enumerate(zip(per, per_base)):
                assert_same_detections(got, want, what=f"{name}, {how}: recording {r}, scan {k}")
        np.testing.assert_allclose(ap, base_ap, rtol=0, atol=AP_ATOL_PATHS, err_msg=f"{name}, {how}: AP0.3, AP0.5")
        np.testing.assert_allclose(_ap(_ranked_as(dets, base_dets), recordings), base_ap, rtol=0, atol=AP_ATOL,
                                   err_msg=f"{name}, {how}: AP0.3, AP0.5 with the module path's ranking")
        one_stream = results[how.removesuffix(":2")][1]
        np.testing.assert_allclose(ap, one_stream, rtol=0, atol=AP_ATOL, err_msg=f"{name}, {how}: vs one stream")


# --- the chooser: cached, forced, refused ------------------------------------------------------------------------
def _key(**kw) -> ExecutionKey:
    return ExecutionKey(**{**dict(model="DROW", num_scans=1, window_size=None, device="cpu", dtype="float32",
                                  threads=1), **kw})


def test_chooser_measures_once_per_key(counted):
    calls, _ = counted
    a = execution.choose_execution(_key())
    assert execution.choose_execution(_key()) is a and calls == [_key()]
    execution.choose_execution(_key(threads=2))
    execution.choose_execution(_key(model="DR-SPAAM", window_size=17))
    execution.choose_execution(_key(model="DR-SPAAM", window_size=17))
    assert calls == [_key(), _key(threads=2), _key(model="DR-SPAAM", window_size=17)]
    assert set(execution.cached_choices()) == set(calls)
    execution.clear_cache()
    execution.choose_execution(_key())
    assert len(calls) == 4


def test_detectors_share_one_measurement_on_first_use(golden_io, counted):
    """Auto: nothing is measured at construction; the first network run (or reading ``execution`` / ``batched``)
    measures once for all Detectors of the same key and applies the choice to the network."""
    calls, choice = counted
    a, b = (_golden_detector(golden_io, "DR-SPAAM", "auto") for _ in range(2))
    assert calls == []
    a(golden_io["scans"][0])
    assert calls == [ExecutionKey("DR-SPAAM", 1, 17, "cpu", "float32", torch.get_num_threads())]
    assert a.execution is choice[0] and a.net.use_fast_path and a.net.gate.use_fast_path
    assert not b.batched and b.net.use_fast_path and len(calls) == 1
    choice[0] = ExecutionChoice("module", 4, "measured")
    c = _golden_detector(golden_io, "DROW3", "auto")
    assert c.batched and c._pass_streams() == 4 and not c.net.use_fast_path
    assert len(calls) == 2 and calls[-1].model == "DROW" and calls[-1].window_size is None
    assert str(a.execution) == "fast path, one stream a call (measured, ms a scan: module 2.0, fast 1.0)"


@pytest.mark.parametrize("how", ["module", "fast"])
def test_a_forced_path_is_the_one_that_runs(golden_io, counted, how):
    calls, _ = counted
    det = _golden_detector(golden_io, "DROW3", how)
    ran = []
    real = det.net._front_fast
    det.net._front_fast = lambda *a, **k: ran.append(1) or real(*a, **k)
    det(golden_io["scans"][0])
    assert bool(ran) is (how == "fast") and det.net.use_fast_path is (how == "fast")
    assert det.execution == ExecutionChoice(how, 1, "argument") and calls == []


def test_the_environment_variable_replaces_auto_only(golden_io, counted, monkeypatch):
    calls, _ = counted
    monkeypatch.setenv(EXECUTION_ENV, "module:3")
    det = _golden_detector(golden_io, "DR-SPAAM", "auto")
    assert det.execution == ExecutionChoice("module", 3, EXECUTION_ENV)
    assert not det.net.use_fast_path and not det.net.gate.use_fast_path and det.batched
    assert str(det.execution) == "module path, passes of 3 streams (forced: CROWDSIM_EXECUTION)"
    assert _golden_detector(golden_io, "DR-SPAAM", "fast").execution == ExecutionChoice("fast", 1, "argument")
    monkeypatch.setenv(EXECUTION_ENV, " ")                  # empty: as if unset
    assert _golden_detector(golden_io, "DROW3", "auto").execution is counted[1][0] and len(calls) == 1


@pytest.mark.parametrize("value", ["bogus", "", "fast:0", "fast:x", "module:", "fast:-2", "modules", "auto:2"])
def test_a_bad_execution_is_refused_in_one_line(golden_io, value):
    with pytest.raises(ValueError, match=r"^Detector: field execution = .*: must be 'auto', 'fast', 'module', or "
                                         r"'fast:B' / 'module:B' with B >= 1 streams per pass$") as e:
        _golden_detector(golden_io, "DROW3", value)
    assert "\n" not in str(e.value)


def test_an_execution_that_is_not_a_string_is_a_type_error(golden_io):
    with pytest.raises(TypeError, match=r"^Detector: field execution = True: must be a string"):
        _golden_detector(golden_io, "DROW3", True)


def test_a_bad_environment_variable_is_refused_in_one_line(golden_io, monkeypatch):
    monkeypatch.setenv(EXECUTION_ENV, "quick")
    with pytest.raises(ValueError, match=r"^environment variable CROWDSIM_EXECUTION = 'quick': must be 'auto'.*pass$"):
        _golden_detector(golden_io, "DROW3", "auto")
    assert _golden_detector(golden_io, "DROW3", "module").execution.path == "module"    # the argument wins


def test_onnx_runtime_is_unaffected(golden_io, tmp_path, monkeypatch, counted):
    """The exported graph runs whatever CROWDSIM_EXECUTION says; a forced torch path is refused."""
    from detector.runtime.export import export_onnx

    path = export_onnx(STATE["DROW3"], tmp_path / "drow3.onnx", model="DROW3")
    monkeypatch.setenv(EXECUTION_ENV, "fast:4")
    det = Detector(path, beam_angles=golden_io["detector_scan_phi"])
    assert det.execution.path == "onnxruntime" and not det.batched and counted[0] == []
    assert str(det.execution).startswith("ONNX Runtime")
    with pytest.raises(ValueError, match=r"^Detector: field execution = 'fast': backend='onnxruntime' runs the "):
        Detector(path, beam_angles=golden_io["detector_scan_phi"], execution="fast")


def test_parse_execution():
    assert execution.parse_execution(" Auto ") == (None, None)
    assert execution.parse_execution("fast") == ("fast", None)
    assert execution.parse_execution("MODULE:16") == ("module", 16)
    assert execution.forced_choice("fast", None, "argument", "cuda").streams_per_pass == execution.MAX_PASS_STREAMS
    assert execution.forced_choice("fast", None, "argument", "cpu").streams_per_pass == 1


# --- the real measurement, once, at a zero budget ---------------------------------------------------------------
def test_measurement_returns_a_choice_and_leaves_the_rng_alone():
    """Budget 0: the warm-up calls decide (one 450-beam call per path); no timing is asserted."""
    key = _key(threads=torch.get_num_threads())
    rng = torch.random.get_rng_state()
    choice = execution.measure_execution(key, budget_s=0.0)
    assert torch.equal(torch.random.get_rng_state(), rng)
    assert choice.path in execution.PATHS and choice.streams_per_pass == 1 and choice.source == "measured"
    assert [label for label, _ in choice.ms_per_scan] == ["module", "fast"]
    assert all(ms > 0 for _, ms in choice.ms_per_scan)
    assert str(choice).startswith(f"{choice.path} path, one stream a call (measured, ms a scan: module ")
    with pytest.raises(ValueError, match="key.threads"):
        execution.measure_execution(key._replace(threads=key.threads + 1), budget_s=0.0)


# --- the timing script's printers, on made-up figures ------------------------------------------------------------
def test_perf_detector_prints_both_paths_and_the_choice(capsys):
    from benchmarks.perf_detector import print_batched, print_paths

    med = {"DROW3 cpu fp32 baseline": {"network": 64.0}, "DROW3 cpu fp32 fast": {"network": 112.0},
           "DROW3 cpu fp32": {"network": 64.0}}
    print_paths(med, {"DROW3 cpu fp32": "module path, one stream a call (...)"}, ["DROW3"], ["cpu"])
    rows = [{"model": "DROW3", "execution": how, "path": how, "streams": 4, "per_call_scans_per_s": per_call,
             "batched_scans_per_s": fused, "ratio": fused / per_call}
            for how, per_call, fused in (("module", 16.0, 12.0), ("fast", 8.0, 9.0))]
    print_batched(rows, 1, {"DROW3": "module path -> Detector.batched False"})
    out = capsys.readouterr().out
    assert "DROW3 cpu: module 64.0, fast 112.0 (x0.57), default 64.0 (x1.00): module path, one stream a call" in out
    assert "x 0.75  x1.00 x0.75" in out and "x 1.12  x0.50 x0.56" in out
    assert "DROW3 default (execution='auto'): module path -> Detector.batched False" in out
