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


# --- issue 26: nothing silently wrong (a plug-in's BaseException, --out's rules, bounded options) --------------
def _one_line(capsys, rc: int, status: int, *needles: str) -> str:
    """The single stderr line of a failed run (exit ``status``), which must contain every needle."""
    out, err = capsys.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == status and len(lines) == 1 and "Traceback" not in err, (rc, err)
    assert lines[0].startswith("crowdsim-eval: ") and all(n in lines[0] for n in needles), (needles, lines[0])
    return lines[0]


def _tree(root) -> dict:
    """Every file under ``root`` with its bytes (what a refused or failed run must leave as it was)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


class _Hostile:
    """A protocol detector whose third scored call raises what ``EXC`` holds (or sends itself a Ctrl-C)."""

    EXC: list = []

    def __init__(self, **kwargs) -> None:
        self.calls = 0

    def reset(self) -> None:
        pass

    def __call__(self, ranges):
        import os
        import signal
        import time

        self.calls += 1
        if self.calls == 3:
            if self.EXC[0] == "ctrl-c":
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(5)
            raise self.EXC[0]
        return np.zeros((0, 2)), np.zeros(0)


@pytest.fixture
def hostile(monkeypatch):
    """``--detector h=hostile_eval:make``; set ``hostile[0]`` to what its third call raises."""
    import sys
    import types

    mod = types.ModuleType("hostile_eval")
    mod.make = lambda **kw: _Hostile(**kw)
    monkeypatch.setitem(sys.modules, "hostile_eval", mod)
    monkeypatch.setattr(_Hostile, "EXC", [])
    return _Hostile.EXC


@pytest.mark.parametrize("exc", [SystemExit(0), SystemExit(None), GeneratorExit(), KeyboardInterrupt(),
                                 RuntimeError("bug")], ids=repr)
def test_any_exception_out_of_a_detector_is_exit_1_naming_it_and_nothing_written(data, tmp_path, capsys, hostile,
                                                                                   exc):
    """Issue 26 class 4: SystemExit(0) out of __call__ made crowdsim-eval exit 0 writing and printing nothing."""
    hostile.append(exc)
    out = tmp_path / "res"
    rc = eval_cli.main([str(data), "--detector", "h=hostile_eval:make", "--context", "1", "--out", str(out),
                        "--no-progress"])
    line = _one_line(capsys, rc, 1, "detector 'h' at scan 0 of its stream: __call__() raised", type(exc).__name__)
    assert "error" not in line.split(":")[1]      # a failed detector (1), not a usage error (2)
    assert not out.exists()


def test_the_users_ctrl_c_still_interrupts_eval(data, tmp_path, capsys, hostile):
    hostile.append("ctrl-c")
    out = tmp_path / "res"
    rc = eval_cli.main([str(data), "--detector", "h=hostile_eval:make", "--out", str(out), "--no-progress"])
    _, err = capsys.readouterr()
    assert rc == 130 and err.strip() == "crowdsim-eval: interrupted; nothing was written to --out", err
    assert not out.exists()


def _user_png(path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(1, 1))
    fig.savefig(path)
    plt.close(fig)


def test_out_replaces_an_earlier_run_only_with_force_and_a_users_file_never(data, tmp_path, capsys):
    """Issue 26 class 7: --out replaced an earlier run's results.json, or a user's own; checked before the work."""
    base = [str(data), "--detector", "legs", "--no-progress", "--out"]
    out = tmp_path / "res"
    assert eval_cli.main([*base, str(out)]) == 0
    assert json.loads((out / "results.json").read_text())["format"] == "crowdsim-eval/1"
    capsys.readouterr()
    before = _tree(out)
    rc = eval_cli.main([*base, str(out)])
    _one_line(capsys, rc, 2, f"--out = '{out / 'results.json'}': exists (an earlier output of crowdsim-eval); "
                             "--force replaces it")
    assert _tree(out) == before
    assert eval_cli.main([*base, str(out), "--force", "--stride", "2"]) == 0
    assert json.loads((out / "results.json").read_text())["stride"] == 2
    assert set(_tree(out)) == set(before)             # the same three files, replaced; no temporaries left
    # a user's own file of the same name: never replaced, not even with --force (each of the three)
    for name, write in (("results.json", lambda p: p.write_text('{"mine": 1}')),
                        ("curves.npz", lambda p: np.savez(p, x=np.zeros(3))),
                        ("pr_curve.png", _user_png), ("breakdown.csv", lambda p: p.write_text("my,table\n"))):
        mine = tmp_path / f"mine_{name}"
        mine.mkdir()
        write(mine / name)
        kept = _tree(mine)
        capsys.readouterr()
        rc = eval_cli.main([*base, str(mine), "--force"])
        _one_line(capsys, rc, 2, f"--out = '{mine / name}': exists and was not written by crowdsim-eval",
                  "not even with --force")
        assert _tree(mine) == kept


@pytest.mark.parametrize("where", [".", "test", "test/sub"])
def test_out_inside_the_data_set_is_refused(data, tmp_path, capsys, where):
    """Issue 26 class 7: --out could be the data split folder itself."""
    before = _tree(data)
    out = data / where
    rc = eval_cli.main([str(data), "--detector", "legs", "--no-progress", "--out", str(out), "--force"])
    _one_line(capsys, rc, 2, f"--out = '{out}': lies inside the input data set folder {data}")
    assert _tree(data) == before and (where != "test/sub" or not out.exists())


def test_a_failure_while_writing_leaves_nothing_half_written(data, tmp_path, capsys, monkeypatch):
    """Issue 26 class 8: every failure removes what the run started writing (and the folder it made); an earlier
    run's files, replaced with --force, are the old ones still."""
    def broken(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(eval_cli, "plot_pr", broken)
    out = tmp_path / "a" / "res"
    rc = eval_cli.main([str(data), "--detector", "legs", "--no-progress", "--out", str(out)])
    _one_line(capsys, rc, 2, "No space left on device")
    assert not (tmp_path / "a").exists()
    monkeypatch.undo()
    assert eval_cli.main([str(data), "--detector", "legs", "--no-progress", "--out", str(out)]) == 0
    before = _tree(out)
    monkeypatch.setattr(eval_cli, "plot_pr", broken)
    assert eval_cli.main([str(data), "--detector", "legs", "--no-progress", "--out", str(out), "--force",
                          "--stride", "2"]) == 2
    assert _tree(out) == before


@pytest.mark.parametrize("argv, needles", [
    (["--stride", "1e23"], ["argument --stride: invalid int value: '1e23'"]),
    (["--stride", "99999999999999999999"], ["--stride = 99999999999999999999: must be <= 1000"]),
    (["--context", "1000001"], ["--context = 1000001: must be <= 1000"]),
    (["--burn-in", "10000000000"], ["--burn-in = 10000000000: must be <= 1000000"]),
    (["--min-beams", "1000000"], ["--min-beams = 1000000: must be <= 100000"]),
    (["--trials", "1000000000"], ["--trials = 1000000000: must be <= 100000"]),
    (["--seed", str(2**32)], [f"--seed = {2**32}: must be <= {2**32 - 1}"]),
    (["--num-scans", "1000"], ["--num-scans = 1000: must be <= 100"]),
    (["--window-size", "99999"], ["--window-size = 99999: must be <= 1001"]),
])
def test_size_like_options_are_bounded_before_the_work(data, tmp_path, capsys, argv, needles):
    """Issue 26 class 11: crowdsim-eval --stride 1e23 and other sizes; the bound is in the message."""
    out = tmp_path / "res"
    rc = eval_cli.main([str(data), "--ckpt", str(DROW3), "--model", "DROW", "--out", str(out), *argv])
    _one_line(capsys, rc, 2, *needles)
    assert not out.exists()
