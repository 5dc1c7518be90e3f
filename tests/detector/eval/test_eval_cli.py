"""crowdsim-eval (detector.eval.cli): scores, outputs, voting tuning (its streaming protocol: test_streaming.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from dettrain_data import write_dataset
from detector.eval import cli as eval_cli
from detector.runtime.detector import Detector
from detector.data.drow import laser_phi, list_recordings, read_recording
from detector.data.samples import DrowSamples
from detector.eval.streaming import ScanPrediction, RecordingPredictions, predict_split
from detector.eval.cli import score_predictions
from detector.nets.postprocess import PostprocessConfig
from testpaths import GOLDEN

DROW3 = GOLDEN / "golden_drow3_state.pt"
DR_SPAAM = GOLDEN / "golden_dr_spaam_state.pt"


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("evaldata"), {"val": 1, "test": 2}, seed=3, num_scans=20)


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


def _spy_streams(monkeypatch, recs):
    """Record what every Detector is fed: a list of fresh streams, each ``[(recording, row, scored), ...]``."""
    rows = {np.asarray(scan, np.float32).tobytes(): (rec.name, row)
            for rec in recs for row, scan in enumerate(rec.scans)}
    streams: list[list] = []
    reset, observe, predict = Detector.reset, Detector.observe, Detector.predict

    def spy_reset(self):
        streams.append([])
        return reset(self)

    def spy_observe(self, scan):
        streams[-1].append((*rows[np.asarray(scan, np.float32).tobytes()], False))
        return observe(self, scan)

    def spy_predict(self, scan):
        streams[-1].append((*rows[np.asarray(scan, np.float32).tobytes()], True))
        return predict(self, scan)

    monkeypatch.setattr(Detector, "reset", spy_reset)
    monkeypatch.setattr(Detector, "observe", spy_observe)
    monkeypatch.setattr(Detector, "predict", spy_predict)
    return streams


def _scored(preds, det, method_or_config) -> dict:
    """The JSON form of the overall scores of cached predictions grouped with a config."""
    config = PostprocessConfig(method=method_or_config) if isinstance(method_or_config, str) else method_or_config
    return json.loads(json.dumps(score_predictions(preds, det, config)[0].to_dict()))


def test_cli_dr_spaam_stride_and_voting(data, tmp_path, monkeypatch):
    """--stride 2 --context 2: each annotated scan j is scored after a fresh sequence of the scans j - 2, j (j alone
    at the start), nothing else is fed; --postprocess voting: the scores are those of the voting, not of NMS."""
    recs = [read_recording(p) for p in list_recordings(data / "val")]
    streams = _spy_streams(monkeypatch, recs)
    out = tmp_path / "res"
    rc = eval_cli.main([str(data), "--split", "val", "--ckpt", str(DR_SPAAM), "--model", "DR-SPAAM",
                        "--stride", "2", "--context", "2", "--postprocess", "voting", "--out", str(out),
                        "--no-progress"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert res["stride"] == 2 and res["context"] == 2 and res["window_size"] == 17
    assert res["postprocess"]["method"] == "voting"
    # the stride took effect: the streams fed, written out by hand (stride 1 would feed j - 1, j)
    expected = [[(rec.name, j - 2, False)] * (j >= 2) + [(rec.name, j, True)]
                for rec in recs for j in rec.annotation_index().tolist()]
    assert [s for s in streams if s] == expected
    assert len(expected) == 10 and any(len(s) == 2 for s in expected)
    # the voting took effect: on these predictions voting and NMS give different detections, and the CLI's
    # scores are the voting's
    monkeypatch.undo()
    det = Detector(DR_SPAAM, model="DR-SPAAM", beam_angles=laser_phi(recs[0].num_beams))
    preds = predict_split(det, data, "val", stride=2, context=2, progress=False)
    voting, nms = _scored(preds, det, "voting"), _scored(preds, det, "nms")
    assert voting != nms and voting["0.5"]["num_dets"] != nms["0.5"]["num_dets"]
    assert res["overall"] == voting


def test_cli_tune_postprocess(data, tmp_path):
    out = tmp_path / "tuned"
    rc = eval_cli.main([str(data), "--split", "test", "--ckpt", str(DROW3), "--model", "DROW3", "--out", str(out),
                        "--tune-postprocess", "--trials", "4", "--no-progress"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    t = res["tuning"]
    assert t["trials"] == 4 and t["split"] == "val"
    pp = res["postprocess"]
    assert pp["method"] == "voting"
    assert pp["bin_size"] == t["best_params"]["bin_size"] and pp["vote_radius"] == t["best_params"]["vote_radius"]
    assert pp["bin_size"] in eval_cli.VOTING_BIN_SIZES
    # the reported numbers are reproduced from the cached predictions: trial 0 is the default voting, the best
    # trial's AP is its parameters' AP on the tuning split
    det = Detector(DROW3, model="DROW3", beam_angles=laser_phi(450))
    val = predict_split(det, data, "val", progress=False)
    default = PostprocessConfig(method="voting")
    best = PostprocessConfig(method="voting", **t["best_params"])
    assert t["default_voting_ap_0_5"] == _scored(val, det, default)["0.5"]["ap"]
    assert t["best_ap_0_5"] == _scored(val, det, best)["0.5"]["ap"]
    # on this data the search moves off the default (trial 2 of 4 wins, measured), so that the tuned
    # configuration, not the default, can be seen to score --split
    assert t["best_trial"] != 0 and t["best_ap_0_5"] > t["default_voting_ap_0_5"]
    test = predict_split(det, data, "test", progress=False)
    assert res["overall"] == _scored(test, det, best) != _scored(test, det, default)


def test_cli_errors(data, tmp_path, capsys):
    assert eval_cli.main([str(data), "--split", "train", "--ckpt", str(DROW3), "--model", "DROW3",
                          "--out", str(tmp_path)]) == 2
    assert "no recordings" in capsys.readouterr().err
    assert eval_cli.main([str(data), "--ckpt", str(DROW3), "--model", "DR-SPAAM", "--out", str(tmp_path)]) == 2
    assert "missing keys" in capsys.readouterr().err
