"""crowdsim-train (detector.train.trainer): loss goes down, runs are reproducible, resuming loses nothing."""
from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest
import torch

from dettrain_data import write_dataset
from detector.train import trainer as T
from detector.runtime.checkpoint import CheckpointError, load_checkpoint
from detector.nets.cutout import scans_to_cutout
from detector.runtime.detector import Detector
from detector.data.samples import DrowSamples
from detector.train.torch_data import DrowTorchDataset, collate_samples


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    # train: 2 recordings x 30 scans, every 2nd annotated -> 30 samples; val: 1 recording
    return write_dataset(tmp_path_factory.mktemp("traindata"), {"train": 2, "val": 1}, seed=1)


def args_for(data, out, *extra):
    return ["--no-progress", str(data), "--out", str(out), *extra]


DROW3_RUN = ("--model", "DROW3", "--batch-size", "8", "--crop-points", "16", "--epochs", "2",
             "--val-max-samples", "3", "--seed", "5")          # 4 steps per epoch, 8 in all
SPAAM_RUN = ("--model", "DR-SPAAM", "--num-scans", "2", "--batch-size", "4", "--crop-points", "16", "--epochs", "2",
             "--val-max-samples", "1", "--seed", "2")


def run(data, out, *extra, callback=None):
    return T.train(T.parse_args(args_for(data, out, *extra)), step_callback=callback)


def states_equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def uninterrupted(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("full") / "drow3.pt"
    res = run(data, out, *DROW3_RUN)
    return res, out


# --- schedule, data -----------------------------------------------------------------------------

def test_lr_schedule():
    lrs = [T.lr_at(s, 100, 1e-3, 1e-6) for s in range(100)]
    assert lrs[0] == pytest.approx(1e-3) and lrs[-1] == pytest.approx(1e-6)
    assert all(a > b for a, b in zip(lrs, lrs[1:]))
    np.testing.assert_allclose(np.diff(np.log(lrs)), np.log(1e-3) / 99)     # exponential, per step


def test_items_crop_same_window_across_frames_and_are_deterministic(data):
    samples = DrowSamples(data, "train", num_scans=3)
    base = DrowTorchDataset(samples)
    items = T.SampleItems(base, seed=4, crop_points=40, flip_prob=0.5)
    flips = []
    for idx in range(8):
        it = items[(0, idx)]
        again = items[(0, idx)]
        assert torch.equal(it["input"], again["input"]) and it["flipped"] == again["flipped"]
        flips.append(it["flipped"])
        full = base.item_from_sample(samples[idx], flip=it["flipped"])
        assert it["input"].shape == (40, 3, 56)
        # find the window: the same offset for every frame and for the targets
        starts = [s for s in range(450 - 40 + 1) if torch.equal(full["input"][s:s + 40], it["input"])]
        assert len(starts) >= 1
        s = starts[0]
        assert torch.equal(full["target_cls"][s:s + 40], it["target_cls"])
        assert torch.equal(full["target_reg"][s:s + 40], it["target_reg"])
    assert 0 < sum(flips) < 8                                               # both kinds drawn
    assert any(items[(1, i)]["flipped"] != items[(0, i)]["flipped"] or
               not torch.equal(items[(1, i)]["input"], items[(0, i)]["input"]) for i in range(8))
    # the batches cover every sample once per epoch, in an epoch-dependent order
    b0, b1 = T.epoch_batches(30, 8, 4, 0), T.epoch_batches(30, 8, 4, 1)
    assert sorted(i for b in b0 for _, i in b) == list(range(30)) and [len(b) for b in b0] == [8, 8, 8, 6]
    assert b0 != b1


def test_flipped_item_is_mirror_cutout(data):
    samples = DrowSamples(data, "train", num_scans=1)
    base = DrowTorchDataset(samples)
    s = samples[0]
    it = base.item_from_sample(s, flip=True)
    ct = scans_to_cutout(s.scans[:, ::-1].copy(), s.phi)
    np.testing.assert_array_equal(it["input"].numpy(), ct)


# --- training mechanics -------------------------------------------------------------------------

def test_training_lowers_the_loss(data, tmp_path):
    """A few steps at lr ~1e-3 lower the (eval-mode) loss on a fixed batch."""
    samples = DrowSamples(data, "train", num_scans=1)
    base = DrowTorchDataset(samples)
    batch = collate_samples([base.item_from_sample(samples[i]) for i in range(0, 30, 6)])

    def loss_of(state):
        net = T.build_model("DROW3")
        net.load_state_dict(state)
        net.eval()
        with torch.no_grad():
            logits, reg = net(batch["input"])
            return float(T.detection_loss(logits, reg, batch["target_cls"], batch["target_reg"])[0])

    out = tmp_path / "a.pt"
    opts = ("--model", "DROW3", "--batch-size", "4", "--crop-points", "32", "--epochs", "50", "--seed", "0",
            "--val-max-samples", "1")
    res0 = run(data, out, *opts, "--max-steps", "1")
    before = loss_of(load_checkpoint(out)["model_state"])
    res = run(data, out, *opts, "--max-steps", "12", "--resume")
    after = loss_of(load_checkpoint(out)["model_state"])
    print("eval loss before / after", before, after)
    assert res0["status"] == "max_steps" and res["global_step"] == 12
    assert after < 0.7 * before, (before, after)
    assert np.mean(res["losses"][-5:]) < np.mean(res0["losses"] + res["losses"][:4])


def test_same_seed_same_losses(data, tmp_path, uninterrupted):
    res_a, out_a = uninterrupted
    res_b = run(data, tmp_path / "b.pt", *DROW3_RUN)
    assert res_a["losses"] == res_b["losses"] and len(res_a["losses"]) == 8
    assert states_equal(load_checkpoint(out_a)["model_state"], load_checkpoint(tmp_path / "b.pt")["model_state"])
    res_c = run(data, tmp_path / "c.pt", *DROW3_RUN[:-1], "6", "--max-steps", "3")
    assert res_c["losses"] != res_a["losses"][:3]


def test_resume_equals_uninterrupted(data, tmp_path, uninterrupted):
    res_a, out_a = uninterrupted
    out = tmp_path / "r.pt"
    r1 = run(data, out, *DROW3_RUN, "--max-steps", "3")                  # stops mid epoch 1
    ck = load_checkpoint(out)
    assert r1["status"] == "max_steps" and ck["global_step"] == 3 and ck["epoch"] == 0 and ck["epoch_step"] == 3
    r2 = run(data, out, *DROW3_RUN, "--max-steps", "6", "--resume")     # crosses the epoch end
    r3 = run(data, out, *DROW3_RUN, "--resume")                         # finishes
    assert r1["losses"] + r2["losses"] + r3["losses"] == res_a["losses"]
    a, b = load_checkpoint(out_a), load_checkpoint(out)
    assert states_equal(a["model_state"], b["model_state"])
    assert a["epoch"] == b["epoch"] == 2 and a["global_step"] == b["global_step"] == 8
    assert a["history"] == b["history"] and len(a["history"]) == 2
    fa, fb = load_checkpoint(res_a["final_checkpoint"]), load_checkpoint(r3["final_checkpoint"])
    assert states_equal(fa["model_state"], fb["model_state"])
    sa, sb = a["optimizer_state"]["state"], b["optimizer_state"]["state"]
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k]["max_exp_avg_sq"], sb[k]["max_exp_avg_sq"]) for k in sa)


def test_dr_spaam_resume_after_sigint_equals_uninterrupted(data, tmp_path):
    full = run(data, tmp_path / "full.pt", *SPAAM_RUN, "--max-steps", "4")

    def interrupt(step, loss):
        if step == 2:
            os.kill(os.getpid(), signal.SIGINT)                              # as Ctrl-C would

    out = tmp_path / "part.pt"
    before = signal.getsignal(signal.SIGINT)     # (SIG_IGN in a background job, default_int_handler in a shell)
    r1 = run(data, out, *SPAAM_RUN, "--max-steps", "4", callback=interrupt)
    assert r1["status"] == "interrupted" and r1["global_step"] == 2
    assert load_checkpoint(out)["global_step"] == 2
    assert signal.getsignal(signal.SIGINT) is before                        # handler restored
    r2 = run(data, out, *SPAAM_RUN, "--max-steps", "4", "--resume")
    assert r1["losses"] + r2["losses"] == full["losses"]
    assert states_equal(load_checkpoint(out)["model_state"], load_checkpoint(tmp_path / "full.pt")["model_state"])


def test_periodic_checkpoints(data, tmp_path):
    out = tmp_path / "p.pt"
    seen = []

    def spy(step, loss):
        if out.exists():
            seen.append((step, load_checkpoint(out)["global_step"]))

    run(data, out, *DROW3_RUN, "--checkpoint-every", "2", "--max-steps", "5", callback=spy)
    # the callback runs after step s and before that step's checkpoint
    assert seen == [(3, 2), (4, 2), (5, 4)]
    assert load_checkpoint(out)["global_step"] == 5


def test_workers_do_not_change_losses(data, tmp_path, uninterrupted):
    res = run(data, tmp_path / "w.pt", *DROW3_RUN, "--workers", "2", "--max-steps", "3")
    assert res["losses"] == uninterrupted[0]["losses"][:3]


def test_bf16_training_runs(data, tmp_path, uninterrupted):
    # two steps: bf16 is emulated (several times slower than float32) on CPUs without bf16 units
    res = run(data, tmp_path / "bf.pt", *DROW3_RUN, "--precision", "bf16", "--max-steps", "2")
    assert len(res["losses"]) == 2 and all(np.isfinite(res["losses"]))
    assert res["losses"] != uninterrupted[0]["losses"][:2]
    np.testing.assert_allclose(res["losses"], uninterrupted[0]["losses"][:2], rtol=0.1)


# --- checkpoints -------------------------------------------------------------------------------

def test_checkpoints_load_weights_only_and_into_detector(data, tmp_path, uninterrupted):
    res, out = uninterrupted
    raw = torch.load(out, weights_only=True)
    assert raw["model"] == "DROW3" and raw["seed"] == 5 and raw["epoch"] == 2
    assert raw["optimizer_state"] is not None and isinstance(raw["rng_state"]["torch"], torch.Tensor)
    assert raw["scheduler_state"]["kind"] == "exponential" and raw["scheduler_state"]["total_steps"] == 8
    assert raw["train_set"]["num_samples"] == 30 and len(raw["train_set"]["recordings"]) == 2
    assert raw["best_val_ap"] == res["best_val_ap"] and res["best_val_ap"] is not None
    assert [h["epoch"] for h in raw["history"]] == [1, 2] and "val_ap_0_5" in raw["history"][0]
    best = torch.load(res["best_checkpoint"], weights_only=True)
    final = torch.load(res["final_checkpoint"], weights_only=True)
    assert best["optimizer_state"] is None and final["optimizer_state"] is None
    assert Path(res["final_checkpoint"]).stat().st_size < 10e6
    samples = DrowSamples(data, "val")
    det = Detector(res["final_checkpoint"], model="DROW3", beam_angles=samples[0].phi)
    xy, cls, mask = det(samples[0].scans[-1])
    assert mask.shape == (450,) and len(xy) == len(cls)
    # model-only files cannot be resumed
    with pytest.raises(ValueError, match="optimizer"):
        T.train(T.parse_args(args_for(data, res["final_checkpoint"], *DROW3_RUN, "--resume")))


def test_dr_spaam_checkpoint_half_into_detector(data, tmp_path):
    res = run(data, tmp_path / "s.pt", *SPAAM_RUN[:-4], "--epochs", "1", "--val-max-samples", "1", "--max-steps", "8",
              "--half", "--window-size", "7")
    assert res["final_checkpoint"] is not None
    raw = torch.load(res["final_checkpoint"], weights_only=True)
    assert raw["half"] and raw["model_state"]["gate.conv.0.weight"].dtype == torch.float16
    assert Path(res["final_checkpoint"]).stat().st_size < 5e6
    det = Detector(res["final_checkpoint"], model="DR-SPAAM")
    assert det.window_size == 7                                       # from the checkpoint's config
    samples = DrowSamples(data, "val")
    for s in samples[3].scans:
        xy, cls, mask = det(s)
    assert mask.shape == (450,)


def test_resume_with_other_settings_refused(data, tmp_path):
    out = tmp_path / "m.pt"
    run(data, out, *DROW3_RUN, "--max-steps", "1")
    with pytest.raises(ValueError, match="batch_size"):
        run(data, out, *DROW3_RUN[:3], "4", *DROW3_RUN[4:], "--resume")


def test_cli_main_and_argument_errors(data, tmp_path, capsys):
    out = tmp_path / "cli.pt"
    assert T.main(args_for(data, out, *DROW3_RUN, "--max-steps", "2")) == 0
    assert "max_steps at step 2/8" in capsys.readouterr().err
    assert T.main(args_for(data, out, "--model", "DROW3", "--num-scans", "5")) == 2
    assert "DROW3 is the single-scan model" in capsys.readouterr().err
    assert T.main(args_for(data, out, "--model", "nope")) == 2
    a = T.parse_args([str(data)])
    assert a.model == "DR-SPAAM" and a.num_scans == 10 and a.batch_size == 8 and a.crop_points == 64
    assert T.parse_args([str(data), "--model", "DROW"]).num_scans == 5
    assert T.parse_args([str(data), "--model", "drow3"]).num_scans == 1


def test_init_from_starts_at_those_weights(data, tmp_path, uninterrupted):
    """--init-from: the run starts from the given weights (with a fresh optimizer and schedule)."""
    _, src = uninterrupted
    init = load_checkpoint(src)["model_state"]
    out = tmp_path / "ft.pt"
    run(data, out, *DROW3_RUN, "--init-from", str(src), "--max-steps", "1", "--lr-start", "1e-12",
        "--lr-end", "1e-13")
    after = load_checkpoint(out)["model_state"]
    for k, v in init.items():
        if v.is_floating_point() and "running" not in k:
            torch.testing.assert_close(after[k], v, atol=1e-6, rtol=0)   # lr ~0: still the initial weights
    fresh = tmp_path / "fresh.pt"
    run(data, fresh, *DROW3_RUN, "--max-steps", "1", "--lr-start", "1e-12", "--lr-end", "1e-13")
    w = "backbone.0.0.weight" if "backbone.0.0.weight" in init else next(k for k, v in init.items()
                                                                         if v.is_floating_point())
    assert not torch.allclose(load_checkpoint(fresh)["model_state"][w], init[w])   # without it: a fresh init
    assert load_checkpoint(out)["train_set"]["init_from"] == src.name
    assert "init_fresh" not in load_checkpoint(out)["train_set"]


def test_init_dr_spaam_from_a_drow_backbone(data, tmp_path, uninterrupted):
    """DR-SPAAM warm-started from DROW3: every shared layer is DROW3's, the gate is the seeded fresh init
    (the same as in a run without --init-from); the reverse direction is refused, naming the gate keys."""
    _, src = uninterrupted
    drow = load_checkpoint(src)["model_state"]
    tiny = ("--max-steps", "1", "--lr-start", "1e-12", "--lr-end", "1e-13")
    warm, cold = tmp_path / "warm.pt", tmp_path / "cold.pt"
    run(data, warm, *SPAAM_RUN, "--init-from", str(src), *tiny)
    run(data, cold, *SPAAM_RUN, *tiny)
    w, c = load_checkpoint(warm), load_checkpoint(cold)
    assert w["train_set"]["init_fresh"] == ["gate"]
    floats = [k for k, v in drow.items() if v.is_floating_point() and "running" not in k]
    assert floats and all(k in w["model_state"] for k in drow)
    for k in floats:
        torch.testing.assert_close(w["model_state"][k], drow[k], atol=1e-6, rtol=0)
    gate = [k for k in w["model_state"] if k.startswith("gate.") and "running" not in k
            and w["model_state"][k].is_floating_point()]
    assert gate
    for k in gate:   # not loaded from anywhere: the same seeded init as the cold run
        torch.testing.assert_close(w["model_state"][k], c["model_state"][k], atol=1e-6, rtol=0)
    assert not torch.allclose(w["model_state"][floats[0]], c["model_state"][floats[0]])
    with pytest.raises(CheckpointError, match=r"unexpected keys: gate\."):
        run(data, tmp_path / "bad.pt", *DROW3_RUN, "--init-from", str(warm), "--max-steps", "1")


# --- issue 26: only what the manifest lists, no rule dropped, no output replaced, every size bounded ------------
GEN_TINY = ["--recordings", "3", "--scans", "24", "--scenarios", "corridor", "--annotate", "all", "--seed", "2",
            "--split", "0.67,0.33,0", "--no-progress"]


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """A crowdsim-generate data set (manifest, label sidecars): 2 train recordings, 1 val."""
    from crowdsim import generate as gen

    root = tmp_path_factory.mktemp("gen") / "ds"
    assert gen.main([str(root), *GEN_TINY]) == 0
    return root


def _copy(root, tmp_path):
    import shutil

    shutil.copytree(root, tmp_path / "ds")
    return tmp_path / "ds"


def _one_line(capsys, rc: int, *needles: str) -> str:
    """The single stderr line of a refused run (exit 2), which must contain every needle."""
    _, err = capsys.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("crowdsim-train: error: "), (rc, err)
    assert all(n in lines[0] for n in needles), (needles, lines[0])
    return lines[0]


TINY = ("--model", "DROW3", "--epochs", "1", "--batch-size", "8", "--crop-points", "16", "--max-steps", "1")


@pytest.mark.parametrize("split", ["train", "val"])
def test_a_recording_the_manifest_does_not_list_is_never_trained_on(generated, tmp_path, capsys, split):
    """Issue 26 class 3: a recording copied into train/ was trained on ("2 recordings")."""
    import shutil

    root = _copy(generated, tmp_path)
    src = sorted((root / "train").glob("*.bag.csv"))[0].name[: -len(".bag.csv")]
    for f in (root / "train").glob(f"{src}.bag.*"):
        shutil.copy(f, root / split / f.name.replace(src, "stray"))
    out = tmp_path / "m.pt"
    rc = T.main(args_for(root, out, *TINY))
    _one_line(capsys, rc, f"{split}/stray.bag.csv is not listed in its manifest.json")
    assert not out.exists()
    # validation off: the val split is not read, so what lies there does not matter; train/ still does
    rc = T.main(args_for(root, out, *TINY, "--val-max-samples", "0"))
    if split == "val":
        assert rc == 0 and out.exists()
    else:
        _one_line(capsys, rc, "train/stray.bag.csv is not listed")


def test_another_data_sets_manifest_is_refused_naming_it(generated, tmp_path, capsys):
    """Issue 26 class 3: a manifest.json swapped for another data set's was accepted. The same names but other
    recordings (another seed), a manifest without checksums, and one of another format: each refused, naming the
    file, by train (and eval: the same check_dataset)."""
    import json

    from crowdsim import generate as gen
    from detector.eval import cli as eval_cli

    other = tmp_path / "other"
    assert gen.main([str(other), *GEN_TINY[:-4], "3", *GEN_TINY[-3:]]) == 0      # --seed 3
    capsys.readouterr()
    root = _copy(generated, tmp_path)
    manifest = root / "manifest.json"
    out = tmp_path / "m.pt"
    theirs = json.loads((other / "manifest.json").read_text())
    bare = {**theirs, "recordings": [{k: v for k, v in r.items() if k != "files"} for r in theirs["recordings"]]}
    for text, needles in [
        ((other / "manifest.json").read_text(), [f"{manifest}: matches none of the 3 recordings it lists",
                                                 "another data set's manifest"]),
        (json.dumps(bare), [f"{manifest}: lists train/sim_00000_corridor and 2 more recording(s) without "
                            "checksums ('files')"]),
        (json.dumps({**theirs, "format": "my-tool/2"}), [f"{manifest}: not a crowdsim-generate manifest (format "
                                                         "'my-tool/2')"]),
    ]:
        manifest.write_text(text)
        _one_line(capsys, T.main(args_for(root, out, *TINY)), *needles)
        assert not out.exists()
        rc = eval_cli.main([str(root), "--split", "val", "--detector", "legs", "--out", str(tmp_path / "e"),
                            "--no-progress"])
        err = capsys.readouterr().err
        assert rc == 2 and str(manifest) in err and not (tmp_path / "e").exists(), err


def test_val_min_beams_without_beam_counts_is_refused_naming_the_file(generated, data, tmp_path, capsys):
    """Issue 26 class 6: --val-min-beams 3 with a corrupt labels.npz validated as if the option were off."""
    root = _copy(generated, tmp_path)
    (root / "manifest.json").unlink()                  # a plain folder: the checksums would catch it first
    labels = sorted((root / "val").glob("*.labels.npz"))[0]
    out = tmp_path / "m.pt"
    assert T.main(args_for(root, out, *TINY, "--val-min-beams", "3")) == 0      # the intact sidecar: applied
    out.unlink()
    capsys.readouterr()
    labels.write_bytes(b"PK\x03\x04 not a zip")
    rc = T.main(args_for(root, out, *TINY, "--val-min-beams", "3"))
    _one_line(capsys, rc, f"--val-min-beams = 3: {labels}: not a valid .npz", "--val-min-beams 0 counts every person")
    assert not out.exists()
    labels.unlink()                                    # no sidecar at all (the real DROW data, or converted bags)
    _one_line(capsys, T.main(args_for(root, out, *TINY, "--val-min-beams", "3")),
              f"--val-min-beams = 3: {labels}: cannot read sidecar")
    # a sidecar that does not describe the recording's persons (another recording's)
    other = sorted((generated / "train").glob("*.labels.npz"))[0]
    labels.write_bytes(other.read_bytes())
    _one_line(capsys, T.main(args_for(root, out, *TINY, "--val-min-beams", "3")),
              f"--val-min-beams = 3: {labels} does not give the beam counts of every annotated person")
    assert T.main(args_for(root, out, *TINY, "--val-min-beams", "0")) == 0      # the rule off: everyone counts


def test_outputs_never_replace_an_input_or_a_file_train_did_not_write(data, tmp_path, capsys, uninterrupted):
    """Issue 26 class 7 for crowdsim-train: --out (and its .best/.final copies) inside DATA_DIR, or the --init-from
    file, and a user's file named like a copy; an earlier run's copies are replaced only by a --resume'd run."""
    _, src = uninterrupted
    before = {p: p.read_bytes() for p in data.rglob("*") if p.is_file()}
    rc = T.main(args_for(data, data / "train" / "m.pt", *TINY))
    _one_line(capsys, rc, f"--out = '{data / 'train' / 'm.pt'}': lies inside the input data set folder {data}")
    assert {p: p.read_bytes() for p in data.rglob("*") if p.is_file()} == before
    init = tmp_path / "w.best.pt"
    init.write_bytes(src.read_bytes())
    rc = T.main(args_for(data, tmp_path / "w.pt", *TINY, "--init-from", str(init)))
    _one_line(capsys, rc, f"--out's best copy = '{init}': is the input {init}")
    mine = tmp_path / "mine.final.pt"
    mine.write_text("my notes")
    for extra in ((), ("--resume",)):
        rc = T.main(args_for(data, tmp_path / "mine.pt", *TINY, *extra))
        _one_line(capsys, rc, f"--out's final copy = '{mine}': exists and was not written by crowdsim-train")
        assert mine.read_text() == "my notes"
    # an earlier run's copies: refused without --resume, continued with it
    out = tmp_path / "run.pt"
    assert T.main(args_for(data, out, "--model", "DROW3", "--epochs", "1", "--batch-size", "8", "--crop-points",
                           "16", "--val-max-samples", "1")) == 0
    out.unlink()
    capsys.readouterr()
    best = out.with_name("run.best.pt")
    kept = best.read_bytes()
    rc = T.main(args_for(data, out, *TINY))
    _one_line(capsys, rc, f"--out's best copy = '{best}': exists (an earlier output of crowdsim-train); --resume "
                          "continues its run")
    assert best.read_bytes() == kept


@pytest.mark.parametrize("argv, needle", [
    (["--batch-size", "99999999999999999999"], "--batch-size = 99999999999999999999: must be <= 4096"),
    (["--workers", "100000"], "--workers = 100000: must be <= 256"),
    (["--num-scans", "1000000"], "--num-scans = 1000000: must be <= 100"),
    (["--crop-points", "10000000"], "--crop-points = 10000000: must be <= 100000"),
    (["--seed", str(2**64)], f"--seed = {2**64}: must be <= {2**63 - 1}"),
    (["--sequence", "1000000000"], "--sequence = 1000000000: must be <= 100000"),
    (["--val-scans", "10000000"], "--val-scans = 10000000: must be <= 1000000"),
    (["--steps", "1e23"], "argument --steps: invalid int value: '1e23'"),
])
def test_size_like_options_are_bounded_before_the_work(data, tmp_path, capsys, argv, needle):
    """Issue 26 class 11 for crowdsim-train: every size-like option bounded, the bound in the message."""
    model = ["--model", "DROW"] if "--num-scans" in argv else ["--model", "DROW3"]
    _one_line(capsys, T.main(args_for(data, tmp_path / "m.pt", *model, *argv)), needle)
    assert not any(tmp_path.iterdir())
