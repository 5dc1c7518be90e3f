"""crowdsim-eval (detector.eval.cli): scores, outputs, voting tuning (its streaming protocol: test_streaming.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dettrain_data import write_dataset
from detector.eval import cli as eval_cli
from detector.runtime.detector import Detector
from detector.data.drow import list_recordings
from detector.data.samples import DrowSamples
from detector.eval.streaming import ScanPrediction, RecordingPredictions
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
