"""Detector.detect_streams (the batched call of detector.runtime.protocol.StreamBatcher) against its oracle: every stream run
alone, through reset / observe / __call__ of a Detector of its own.

Tolerance. With the torch backend the offsets and DR-SPAAM's templates come out bit-identical, the person
probabilities to float32 rounding: MKL's matrix-vector product for the one-output classification head sums a
product's last rows in another order, and in a batch a stream's last cutouts are no longer the product's last rows
(measured: at most 6e-8, one ulp, on a few of each stream's last 10 cutouts). Detections are compared exactly in
number, position and instance mask, and within SCORE_ATOL in score; on a tiny bench suite, the scores computed
from them (AP, peak-F1, EER) are identical. ONNX Runtime runs the rows one by one: exact there
(tests/detector/runtime/test_onnx.py::test_golden_dr_spaam_onnx_streams_its_template, where the model is exported anyway).

The scans are simulated (crowdsim.testing) and every 10th beam kept (45 beams): ten times cheaper, and 45 cutouts
still leave the head's last rows in the middle of a batch.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from crowdsim.testing import scenario_stream
from detector.runtime.detector import DROW_FOV_DEG, DROW_NUM_BEAMS, Detector, ScanError
from detector.data.drow import laser_phi
from detector.pretrained import PRETRAINED, load_pretrained
from detector.runtime.protocol import CheckedDetector

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SCORE_ATOL = 1e-6               # ~16 float32 ulps at 1; measured 6e-8
BEAM_STEP = 10
PHI = laser_phi(DROW_NUM_BEAMS, math.radians(DROW_FOV_DEG) / (DROW_NUM_BEAMS - 1))[::BEAM_STEP]


def _scans(scenario: str, seed: int, num_scans: int) -> np.ndarray:
    """``(num_scans, 45)`` simulated ranges."""
    return np.stack([s.ranges[::BEAM_STEP] for s, _ in scenario_stream(scenario, seed=seed, num_scans=num_scans)])


# The schedule: (slot, first call, scans, scored flags). Streams start at different calls and have different
# lengths; slot 0 is reused by the last stream once the second has ended, in a call where the other streams go on.
SCHEDULE = [(5, 0, ("crossing", 1, 7), [False, True, True, False, True, True, True]),
            (0, 1, ("hall", 2, 3), [True, False, True]),
            (2, 2, ("crossing", 3, 6), [False, False, True, True, False, True]),
            (0, 4, ("hall", 4, 4), [True, True, False, True])]


@pytest.fixture(scope="module")
def streams():
    return [(slot, start, _scans(*src), np.array(scored)) for slot, start, src, scored in SCHEDULE]


def run_alone(det: Detector, scans: np.ndarray, scored: np.ndarray) -> list:
    """The oracle: one stream from a reset; ``(xy, scores, mask)`` of scored scans, None for observed ones."""
    det.reset()
    out = []
    for scan, sc in zip(scans, scored):
        if sc:
            out.append(det(scan))
        else:
            det.observe(scan)
            out.append(None)
    return out


def run_batched(det: Detector, streams) -> list[list]:
    """All streams through ``detect_streams``, one call per time step; each stream's entries, in its order."""
    det.reset()
    got: list[list] = [[] for _ in streams]
    num_calls = max(start + len(scans) for _, start, scans, _ in streams)
    for c in range(num_calls):
        rows = [(k, c - start) for k, (_, start, scans, _) in enumerate(streams) if 0 <= c - start < len(scans)]
        ranges = np.stack([streams[k][2][t] for k, t in rows])
        slots = np.array([streams[k][0] for k, _ in rows])
        new = np.array([t == 0 for _, t in rows])
        scored = np.array([bool(streams[k][3][t]) for k, t in rows])
        for (k, _), entry in zip(rows, det.detect_streams(ranges, slots, new, scored)):
            got[k].append(entry)
    return got


def assert_same_detections(got: list, want: list) -> None:
    """Entry by entry: both None, or the same detections (scores within SCORE_ATOL)."""
    assert len(got) == len(want)
    for t, (g, w) in enumerate(zip(got, want)):
        assert (g is None) == (w is None), f"scan {t}: scored in one run only"
        if w is None:
            continue
        np.testing.assert_array_equal(g[0], w[0], err_msg=f"scan {t}: positions")
        np.testing.assert_array_equal(g[2], w[2], err_msg=f"scan {t}: instance mask")
        np.testing.assert_allclose(g[1], w[1], rtol=0, atol=SCORE_ATOL, err_msg=f"scan {t}: scores")


@pytest.fixture(scope="module")
def detectors():
    """Two Detectors per shipped model (45 beams): the oracle's and the batched one."""
    return {name: (load_pretrained(name, beam_angles=PHI), load_pretrained(name, beam_angles=PHI))
            for name in PRETRAINED}


# --- batched equals alone ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(PRETRAINED))
def test_interleaved_streams_give_the_detections_of_each_stream_alone(name, detectors, streams):
    alone, batched = detectors[name]
    got = run_batched(batched, streams)
    templates = {}
    for k, (slot, _, scans, scored) in enumerate(streams):
        assert_same_detections(got[k], run_alone(alone, scans, scored))
        if name == "DR-SPAAM":
            templates[slot] = alone.net.gate.memory          # slot 0: the later stream's
    assert sum(len(e[0]) for entries in got for e in entries if e is not None) > 0
    # DR-SPAAM's state itself is exact, not only its detections: batching may round the head's probabilities,
    # never the template carried to the next scan (the private per-slot store is read on purpose)
    for slot, want in templates.items():
        assert torch.equal(batched._slot_templates[slot], want)
        assert batched._slot_templates[slot].stride() == want.stride()     # the fast path's layout, kept


def test_drow_observed_rows_advance_the_buffer_without_running_the_network(detectors, streams, monkeypatch):
    _, det = detectors["DROW"]
    passes = []
    run = det._run_torch
    monkeypatch.setattr(det, "_run_torch", lambda cuts: passes.append(cuts.shape) or run(cuts))
    slot, _, scans, _ = streams[0]
    det.reset()
    det.detect_streams(scans[:3], np.array([1, 2, 3]), np.ones(3, bool), np.zeros(3, bool))
    assert passes == []                                   # observed only: no network, as observe()
    det.detect_streams(scans[3:6], np.array([1, 2, 3]), np.zeros(3, bool), np.array([True, False, True]))
    assert passes == [(2, len(PHI), 5, 56)]               # the two scored rows, one pass, T = 5


def test_one_stream_calls_and_slots_do_not_share_state(detectors, streams):
    alone, det = detectors["DR-SPAAM"]
    _, _, scans, _ = streams[2]
    want = run_alone(alone, scans, np.ones(len(scans), bool))
    det.reset()
    got = []
    for t, scan in enumerate(scans):              # the one-stream path, with a batched stream in between
        got.append(det(scan))
        det.detect_streams(scans[::-1][t:t + 1], np.array([7]), np.array([t == 0]), np.array([True]))
    assert_same_detections(got, want)
    for g, w in zip(got, want):                   # one stream alone: no batch, so bit for bit
        np.testing.assert_array_equal(g[1], w[1])


@pytest.mark.parametrize("name", ["DR-SPAAM", "DROW"])
def test_reset_and_new_start_a_slot_afresh(name, detectors, streams):
    alone, det = detectors[name]
    _, _, scans, _ = streams[0]
    first = run_alone(alone, scans[3:4], np.array([True]))
    one, yes, no = np.array([4]), np.array([True]), np.array([False])
    for s in scans[:3]:
        det.detect_streams(s[None], one, no, no)
    assert_same_detections(det.detect_streams(scans[3:4], one, yes, yes), first)         # new: the slot's past is gone
    det.detect_streams(scans[:1], one, no, no)
    det.reset()
    assert_same_detections(det.detect_streams(scans[3:4], one, no, yes), first)          # after reset(): every slot


def test_empty_call_returns_nothing(detectors):
    _, det = detectors["DROW3"]
    assert det.detect_streams(np.zeros((0, len(PHI))), np.zeros(0, np.int64), np.zeros(0, bool),
                              np.zeros(0, bool)) == []


# --- bad arguments -------------------------------------------------------------------------------------------
def _args(**change):
    args = dict(ranges=np.full((3, len(PHI)), 5.0), slots=np.array([0, 1, 2]), new=np.ones(3, bool),
                scored=np.ones(3, bool))
    args.update(change)
    return args


@pytest.mark.parametrize("change, error, pattern", [
    (dict(ranges=np.full((3, 7), 5.0)), ValueError, r"field ranges has shape \(3, 7\): must be \(B, 45\)"),
    (dict(ranges=np.full(45, 5.0)), ValueError, r"field ranges has shape \(45,\)"),
    (dict(slots=np.array([0, 1])), ValueError, r"field slots has shape \(2,\): must be \(3,\)"),
    (dict(slots=np.array([0, 4, 4])), ValueError, r"field slots = \[0, 4, 4\]: slot 4 appears 2 times"),
    (dict(slots=np.array([0, -1, 2])), ValueError, r"field slots\[1\] = -1: slots must be >= 0"),
    (dict(slots=np.array([0.0, 1.0, 2.0])), TypeError, r"field slots has dtype float64"),
    (dict(new=np.ones(2, bool)), ValueError, r"field new has shape \(2,\)"),
    (dict(scored=np.ones(3)), TypeError, r"field scored has dtype float64: must be a bool array of shape \(3,\)"),
])
def test_bad_arguments_raise_one_clear_error(detectors, change, error, pattern):
    _, det = detectors["DR-SPAAM"]
    with pytest.raises(error, match=r"^Detector.detect_streams: " + pattern):
        det.detect_streams(**_args(**change))


def test_bad_range_names_the_row_its_slot_and_the_beam(detectors):
    _, det = detectors["DROW"]
    ranges = np.full((3, len(PHI)), 5.0)
    ranges[1, 17] = np.nan
    with pytest.raises(ScanError, match=r"^Detector.detect_streams: row 1 \(slot 1\): scan beam 17 has range .*nan"):
        det.detect_streams(**_args(ranges=ranges))


# --- the runner: detect_recordings on a tiny bench suite -------------------------------------------------------
@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    """Three of the bench suite's recordings, first 9 scans (the first 3 not scored), every 10th beam."""
    from benchmarks.bench import suite as bench

    root = bench.ensure_suite(tmp_path_factory.mktemp("cache"), progress=False, say=lambda m: None)
    seqs = bench.load_sequences(root / "test", with_beams=True, max_scans=9, burn_in=3)
    return [bench.BenchSequence(s.name, s.scans[:, ::BEAM_STEP], s.seqs, s.annotated_rows, s.persons, s.beams)
            for s in seqs[:3]]


def test_detect_recordings_batched_scores_equal_the_per_call_scores(detectors, suite):
    """DR-SPAAM (the templates) at stride 3: 9 streams through 4 slots, so slots are reused (new) in calls where
    other streams go on. DROW's buffers get the same slot handling (the interleaved test above)."""
    from benchmarks.bench import methods, scoring
    from detector.eval.streaming import detect_recordings

    _, det = detectors["DR-SPAAM"]
    per_call, batched = CheckedDetector(det, "DR-SPAAM", len(PHI)), CheckedDetector(det, "DR-SPAAM", len(PHI))
    per_call.batched = False
    batched.batched = True            # on the CPU runners keep the one-stream calls (Detector.batched): force it
    assert not det.batched or det.device.type == "cuda"
    gt = scoring.scored_truth(suite, min_beams=3)
    results = []
    for runner, slots in ((per_call, 64), (batched, 4)):
        dets = methods.Detections()
        for per_seq in detect_recordings(runner, suite, stride=3, context=0, max_slots=slots):
            for xy, scores in per_seq:
                dets.add(xy, scores)
        results.append((dets, scoring.score(dets, gt)))
    (d1, r1), (d2, r2) = results
    assert r1[0.5].num_gt > 0 and sum(len(x) for x in d1.xy) > 0
    assert r2.to_dict() == r1.to_dict()                   # AP, peak-F1, EER at 0.3 and 0.5: identical
    for a, b, sa, sb in zip(d2.xy, d1.xy, d2.cls, d1.cls):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_allclose(sa, sb, rtol=0, atol=SCORE_ATOL)


# --- the timing script, smoke-tested at a tiny size ---------------------------------------------------------------
def test_perf_detector_batched_section_smoke():
    from benchmarks.perf_detector import GOLDEN, measure_batched

    with np.load(GOLDEN / "golden_io.npz") as f:
        scans, phi = f["scans"][:, ::BEAM_STEP], f["detector_scan_phi"][::BEAM_STEP]
    rows = measure_batched(["DROW3", "DR-SPAAM"], [1, 2], rounds=1, warmup=1, scans=scans, phi=phi)
    assert [(r["model"], r["streams"]) for r in rows] == [("DROW3", 1), ("DROW3", 2), ("DR-SPAAM", 1), ("DR-SPAAM", 2)]
    assert all(r["per_call_scans_per_s"] > 0 and r["batched_scans_per_s"] > 0 and r["ratio"] > 0 for r in rows)
