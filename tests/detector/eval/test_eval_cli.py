"""crowdsim-eval (detector.eval.cli): streaming protocol, scores, outputs, voting tuning."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dettrain_data import write_dataset
from detector.eval import cli as eval_cli
from detector.runtime.detector import Detector
from detector.data.drow import read_recording, list_recordings
from detector.data.samples import DrowSamples
from detector.eval.streaming import ScanPrediction, RecordingPredictions, context_rows, predict_recording
from detector.eval.evaluation import evaluate_frames
from detector.eval.cli import score_predictions
from detector.nets.postprocess import PostprocessConfig
from testpaths import GOLDEN

DROW3 = GOLDEN / "golden_drow3_state.pt"
DR_SPAAM = GOLDEN / "golden_dr_spaam_state.pt"


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("evaldata"), {"val": 1, "test": 2}, seed=3, num_scans=20)


def test_context_rows():
    assert context_rows(10, 3, 4) == [1, 4, 7, 10]
    assert context_rows(4, 3, 4) == [1, 4]
    assert context_rows(0, 1, 10) == [0]
    assert context_rows(7, 1, 1) == [7]


class FeedRecorder:
    """A stand-in detector that logs what it is fed."""

    def __init__(self):
        self.log = []            # ("reset",) / ("observe", row) / ("predict", row)

    def reset(self):
        self.log.append(("reset",))

    def check_scan(self, scan):
        return np.asarray(scan, np.float32)

    def observe(self, scan):
        self.log.append(("observe", int(scan[0])))

    def predict(self, scan):
        self.log.append(("predict", int(scan[0])))
        return np.zeros(len(scan), np.float32), np.zeros((len(scan), 2), np.float32)


def _row_tagged_recording(tmp_path, num_scans=23, annotated=(0, 3, 4, 9, 16, 22)):
    from detector.data.drow import write_recording
    scans = np.full((num_scans, 8), 5.0, np.float32)
    scans[:, 0] = np.arange(num_scans)                         # beam 0 carries the row number
    seqs = np.arange(num_scans) + 100
    ann = [np.zeros((0, 2))] * len(annotated)
    write_recording(tmp_path, "tagged", seqs, np.arange(num_scans) * 0.08, scans, {"persons": ann},
                    seqs[list(annotated)])
    return read_recording(tmp_path / "tagged.bag.csv"), list(annotated)


@pytest.mark.parametrize("stride, context", [(1, 1), (1, 4), (2, 3), (3, 10)])
def test_each_annotated_scan_gets_fresh_context_at_stride(tmp_path, stride, context):
    rec, annotated = _row_tagged_recording(tmp_path)
    fake = FeedRecorder()
    preds = predict_recording(fake, rec, stride=stride, context=context)
    assert [p.row for p in preds.scans] == annotated
    expected = []
    for j in annotated:
        rows = [r for r in range(j - (context - 1) * stride, j + 1, stride) if r >= 0]
        expected += [("reset",)] + [("observe", r) for r in rows[:-1]] + [("predict", j)]
    assert fake.log == expected


@pytest.mark.parametrize("stride", [1, 2, 3])
def test_streaming_context_zero_runs_phase_sequences(tmp_path, stride):
    rec, annotated = _row_tagged_recording(tmp_path)
    fake = FeedRecorder()
    preds = predict_recording(fake, rec, stride=stride, context=0)
    assert [p.row for p in preds.scans] == annotated
    # split the log into sequences at each reset
    seqs, cur = [], None
    for e in fake.log:
        if e == ("reset",):
            cur = []
            seqs.append(cur)
        else:
            cur.append(e)
    phases = sorted({j % stride for j in annotated})
    assert len(seqs) == len(phases)
    for p, s in zip(phases, seqs):
        last = max(j for j in annotated if j % stride == p)
        assert [r for _, r in s] == list(range(p, last + 1, stride))      # every scan of the phase, in order
        assert {r for k, r in s if k == "predict"} == {j for j in annotated if j % stride == p}


def test_oracle_predictions_score_near_one(data):
    """Predictions equal to the training targets put NMS detections on the persons: AP ~ 1."""
    samples = DrowSamples(data, "test")
    det = Detector(DROW3, model="DROW3", beam_angles=samples[0].phi)
    by_rec = {}
    for i in range(len(samples)):
        s = samples[i]
        sp = ScanPrediction(row=s.row, seq=s.seq, scan=s.scans[-1], pred_cls=s.target_cls.astype(np.float32),
                            pred_reg=s.target_reg, persons=s.persons)
        by_rec.setdefault(s.recording, []).append(sp)
    preds = [RecordingPredictions(k, tuple(v)) for k, v in by_rec.items()]
    overall, per_rec = score_predictions(preds, det, PostprocessConfig())
    num_gt = sum(len(p.persons) for r in preds for p in r.scans)
    assert overall[0.5].num_gt == num_gt
    # the first TP has precision 1 at recall 1/G; the trapezoid runs from there to recall 1
    assert overall[0.5].ap == pytest.approx(1 - 1 / num_gt, abs=1e-6)
    assert overall[0.3].ap == pytest.approx(1 - 1 / num_gt, abs=1e-6)
    assert overall[0.5].peak_f1 == pytest.approx(1.0, abs=1e-6)
    assert set(per_rec) == set(by_rec)
    # and with shuffled scores it gets worse
    rng = np.random.default_rng(0)
    worse = [RecordingPredictions(r.name, tuple(
        ScanPrediction(p.row, p.seq, p.scan, rng.random(len(p.scan)).astype(np.float32), p.pred_reg, p.persons)
        for p in r.scans)) for r in preds]
    assert score_predictions(worse, det, PostprocessConfig())[0][0.5].ap < 0.5


def test_evaluate_frames_matches_evaluate():
    from detector.eval.evaluation import evaluate
    frames = [(np.array([[1.0, 0.0], [3.0, 3.0]]), np.array([0.9, 0.2]), np.array([[1.0, 0.1]])),
              (np.zeros((0, 2)), np.zeros(0), np.array([[2.0, 0.0]]))]
    res = evaluate_frames(frames)
    gt = np.array([[np.cos(0.1), np.sin(0.1)], [2.0, 0.0]])
    ref = evaluate(np.array([[1.0, 0.0], [3.0, 3.0]]), np.array([0.9, 0.2]), np.array([0, 0]), gt,
                   np.array([0, 1]))
    assert res.to_dict() == ref.to_dict()


def test_cli_end_to_end(data, tmp_path, capsys):
    out = tmp_path / "res"
    rc = eval_cli.main([str(data), "--split", "test", "--ckpt", str(DROW3), "--model", "DROW3", "--out", str(out),
                        "--no-progress"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert res["model"] == "DROW3" and res["split"] == "test" and res["context"] == 1 and res["stride"] == 1
    assert set(res["overall"]) == {"0.3", "0.5"}
    for r in ("0.3", "0.5"):
        assert set(res["overall"][r]) >= {"ap", "peak_f1", "eer", "num_gt"}
        assert 0.0 <= res["overall"][r]["ap"] <= 1.0
    names = [p.name[: -len(".bag.csv")] for p in list_recordings(data / "test")]
    assert sorted(res["recordings"]) == sorted(names)
    assert res["num_annotated_scans"] == 20
    assert res["postprocess"]["method"] == "nms" and res["tuning"] is None
    assert (out / "pr_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with np.load(out / "curves.npz") as z:
        assert set(z.files) == {f"r{t}_{k}" for t in ("03", "05") for k in ("precisions", "recalls", "thresholds")}
    text = capsys.readouterr().out
    assert "AP0.5" in text and "overall" in text and all(n in text for n in names)


def test_cli_dr_spaam_stride_and_voting(data, tmp_path):
    out = tmp_path / "res"
    rc = eval_cli.main([str(data), "--split", "val", "--ckpt", str(DR_SPAAM), "--model", "DR-SPAAM",
                        "--stride", "2", "--context", "2", "--postprocess", "voting", "--out", str(out),
                        "--no-progress"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert res["stride"] == 2 and res["context"] == 2 and res["window_size"] == 17
    assert res["postprocess"]["method"] == "voting"


def test_cli_tune_postprocess(data, tmp_path):
    out = tmp_path / "tuned"
    rc = eval_cli.main([str(data), "--split", "test", "--ckpt", str(DROW3), "--model", "DROW3", "--out", str(out),
                        "--tune-postprocess", "--trials", "4", "--no-progress"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    t = res["tuning"]
    assert t["trials"] == 4 and t["split"] == "val"
    assert t["best_ap_0_5"] >= t["default_voting_ap_0_5"]
    pp = res["postprocess"]
    assert pp["method"] == "voting"
    assert pp["bin_size"] == t["best_params"]["bin_size"] and pp["vote_radius"] == t["best_params"]["vote_radius"]
    assert pp["bin_size"] in eval_cli.VOTING_BIN_SIZES


def test_cli_errors(data, tmp_path, capsys):
    assert eval_cli.main([str(data), "--split", "train", "--ckpt", str(DROW3), "--model", "DROW3",
                          "--out", str(tmp_path)]) == 2
    assert "no recordings" in capsys.readouterr().err
    assert eval_cli.main([str(data), "--ckpt", str(DROW3), "--model", "DR-SPAAM", "--out", str(tmp_path)]) == 2
    assert "missing keys" in capsys.readouterr().err
