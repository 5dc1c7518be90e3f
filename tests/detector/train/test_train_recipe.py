"""The shipped recipe's trainer: sequence training, frozen blocks, the gate's own rate, the hold-then-decay
schedule, validation snapshots with the attention diagnostics, and the DR-AM / frozen-gate ablations."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dettrain_data import write_dataset
from detector.train import trainer as T
from detector.runtime.checkpoint import load_checkpoint
from detector.nets.cutout import scans_to_cutout
from detector.runtime.detector import Detector
from detector.runtime.modelfile import build_model
from detector.train.diagnostics import attention_share, gate_distance, gate_parameters
from detector.data.samples import DrowSamples
from detector.train.train_data import ChunkItems, cut_windows
from detector.nets.cutout import CutoutConfig

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    # 2 training recordings x 30 scans (every 2nd annotated), 1 validation recording
    return write_dataset(tmp_path_factory.mktemp("recipe"), {"train": 2, "val": 1}, seed=3)


SEQ_RUN = ("--model", "DR-SPAAM", "--window-size", "5", "--sequence", "6", "--burn-in", "2", "--batch-size", "2",
           "--crop-points", "24", "--steps", "4", "--seed", "1", "--val-every", "2", "--val-scans", "8",
           "--val-burn-in", "3")


def run(data, out, *extra, callback=None):
    return T.train(T.parse_args(["--no-progress", str(data), "--out", str(out), *extra]), step_callback=callback)


# --- data ----------------------------------------------------------------------------------------

def test_chunks_are_consecutive_scans_cut_one_by_one_with_one_crop(data):
    samples = DrowSamples(data, "train", num_scans=1, all_scans=True)
    # chunks of 7 in 30 scans: 4 chunks per recording and 2 spare scans, so that the borders can move
    items = ChunkItems(samples, CutoutConfig(fixed=True), length=7, burn_in=2, seed=0, crop_points=40,
                       flip_prob=0.0)
    assert len(items) == 2 * (30 // 7) and items._spare.tolist() == [2, 2]
    for index in (0, 7):
        rows = items.rows(0, index)
        it = items[(0, index)]
        assert np.array_equal(rows, np.arange(rows[0], rows[0] + 7))
        recs = {samples[int(i)].recording for i in rows}
        assert len(recs) == 1                                               # never across recordings
        scans = np.stack([samples[int(i)].scans[0] for i in rows])
        full = np.stack([scans_to_cutout(s[None], samples[int(rows[0])].phi)[:, 0] for s in scans], axis=1)
        starts = [s for s in range(450 - 40 + 1) if np.array_equal(full[s:s + 40], it["input"].numpy())]
        assert starts, "every frame cut out on its own, the same window for all"
        annotated = np.array([samples[int(i)].annotated for i in rows])
        assert it["supervised"].tolist() == (annotated & (np.arange(7) >= 2)).tolist()
        assert (it["target_cls"][~it["supervised"]] == -1).all()           # no loss there
        assert torch.equal(items[(0, index)]["input"], it["input"])         # deterministic per key


def test_chunk_borders_move_between_epochs(data):
    """Each epoch draws one offset per recording in [0, spare]: the chunks stay consecutive, inside their
    recording and apart from each other, and over a few epochs every offset 0..spare occurs."""
    samples = DrowSamples(data, "train", num_scans=1, all_scans=True)
    items = ChunkItems(samples, CutoutConfig(fixed=True), length=7, burn_in=2, seed=0, crop_points=40,
                       flip_prob=0.0)
    starts = np.concatenate([[0], np.cumsum(samples.counts)])
    assert samples.counts.tolist() == [30, 30] and items._spare.tolist() == [2, 2]
    for r in range(2):
        chunks = [i for i in range(len(items)) if starts[r] <= items.rows(0, i)[0] < starts[r + 1]]
        assert len(chunks) == 4
        offsets = set()
        for epoch in range(12):
            rows = np.concatenate([items.rows(epoch, i) for i in chunks])
            offset = int(rows[0] - starts[r])
            assert np.array_equal(rows, starts[r] + offset + np.arange(4 * 7))   # back to back, no overlap
            assert rows[-1] < starts[r + 1]                                       # inside the recording
            offsets.add(offset)
        assert offsets == {0, 1, 2}, f"recording {r}: the chunk borders never move: offsets {offsets}"


def test_chunk_strides_space_the_scans_and_stay_inside_the_recording(data):
    """--chunk-strides 1,2,3 (the recipe change): each chunk's 7 scans lie s apart, s drawn per chunk and
    epoch from the list (every stride occurs), inside one recording; the stride-1 chunks are unchanged."""
    samples = DrowSamples(data, "train", num_scans=1, all_scans=True)
    plain = ChunkItems(samples, CutoutConfig(fixed=True), length=7, burn_in=2, seed=0, crop_points=40,
                       flip_prob=0.0)
    ones = ChunkItems(samples, CutoutConfig(fixed=True), length=7, burn_in=2, seed=0, crop_points=40,
                      flip_prob=0.0, strides=(1,))
    items = ChunkItems(samples, CutoutConfig(fixed=True), length=7, burn_in=2, seed=0, crop_points=40,
                       flip_prob=0.0, strides=(1, 2, 3))
    starts = np.concatenate([[0], np.cumsum(samples.counts)])
    seen = set()
    for epoch in range(6):
        for i in range(len(items)):
            assert np.array_equal(ones.rows(epoch, i), plain.rows(epoch, i))
            rows = items.rows(epoch, i)
            gaps = set(np.diff(rows).tolist())
            assert len(gaps) == 1 and gaps <= {1, 2, 3}, rows
            seen |= gaps
            r = int(np.searchsorted(starts, rows[0], side="right") - 1)
            assert starts[r] <= rows[0] and rows[-1] < starts[r + 1]            # never across recordings
            assert len({samples[int(j)].recording for j in rows}) == 1
        assert np.array_equal(items.rows(epoch, 3), items.rows(epoch, 3))     # deterministic per key
    assert seen == {1, 2, 3}
    with pytest.raises(ValueError, match="stride 5 spans"):                  # 6 x 5 + 1 = 31 > 30 scans
        ChunkItems(samples, CutoutConfig(fixed=True), length=7, burn_in=2, seed=0, crop_points=40,
                   flip_prob=0.0, strides=(1, 5))


def test_chunk_strides_option_is_checked_and_named_in_the_checkpoint(data, tmp_path):
    from detector.cli import UsageError

    with pytest.raises(UsageError, match="--chunk-strides = 1,1"):
        T.parse_args([str(data), "--out", str(tmp_path / "a.pt"), *SEQ_RUN, "--chunk-strides", "1,1"])
    with pytest.raises(UsageError, match="needs --sequence"):
        T.parse_args([str(data), "--out", str(tmp_path / "a.pt"), "--model", "DR-SPAAM", "--chunk-strides", "1,2"])
    out = tmp_path / "s.pt"
    run(data, out, *SEQ_RUN, "--steps", "1", "--val-every", "1", "--chunk-strides", "1,2")
    ck = load_checkpoint(out)
    assert ck["name"] == "DR-SPAAM (chunk strides 1,2)" and ck["train_set"]["chunk_strides"] == [1, 2]


def test_cut_windows():
    assert cut_windows(224, 450, 11) == pytest.approx(10 / 224) and cut_windows(224, 450, 11) <= 0.05
    assert cut_windows(48, 450, 17) == pytest.approx(16 / 48)
    assert cut_windows(0, 450, 11) == 0.0 and cut_windows(450, 450, 11) == 0.0 and cut_windows(64, 450, 1) == 0.0


# --- the network's sequence forward ------------------------------------------------------------------

def test_forward_frames_equals_the_streamed_frames():
    torch.manual_seed(0)
    net = build_model("DR-SPAAM", window_size=5).eval()
    net.use_fast_path = False
    x = torch.rand(2, 30, 4, 56) * 2 - 1
    with torch.no_grad():
        cls, reg, bands = net.forward_frames(x)
        assert cls.shape == (2, 4, 30, 1) and reg.shape == (2, 4, 30, 2) and len(bands) == 3
        for t in range(4):
            c, r, band = net(x[:, :, : t + 1])                            # a fresh sequence of t + 1 frames
            torch.testing.assert_close(cls[:, t], c, rtol=0, atol=1e-5)
            torch.testing.assert_close(reg[:, t], r, rtol=0, atol=1e-5)
            if t:
                torch.testing.assert_close(bands[t - 1], band, rtol=0, atol=1e-4)   # large logits: GEMM shapes differ
    drow = build_model("DROW3").eval()
    with torch.no_grad():
        c3, r3, _ = drow.forward_frames(x)
        torch.testing.assert_close(c3[:, 2], drow(x[:, :, 2:3])[0], rtol=0, atol=1e-5)


def _detach_templates(net):
    """A hook that detaches the gate's carried template before every frame (truncated backpropagation, the
    property's negation): the test's reference, reaching into the gate's private ``_memory`` on purpose."""
    def detach(gate, args):
        if gate._memory is not None:
            gate._memory = gate._memory.detach()
    return net.gate.register_forward_pre_hook(detach)


def test_sequence_loss_reaches_the_gate_through_earlier_frames():
    torch.manual_seed(1)
    net = build_model("DR-SPAAM", window_size=5)
    x = torch.rand(1, 20, 4, 56) * 2 - 1
    # eval mode (BatchNorm's running statistics): the frames meet only in the carried template, so the last
    # frame's loss depends on the first frame's input through the template alone
    net.eval()
    xg = x.clone().requires_grad_(True)
    net.forward_frames(xg)[0][:, -1].sum().backward()
    assert xg.grad[:, :, 0].abs().sum() > 0 and xg.grad[:, :, 1:].abs().sum() > 0
    hook = _detach_templates(net)
    xg = x.clone().requires_grad_(True)
    net.forward_frames(xg)[0][:, -1].sum().backward()
    hook.remove()
    assert xg.grad[:, :, :-1].abs().sum() == 0                              # the negation: no path back
    # training mode, as the trainer runs it: the gate's gradient from the last frame's loss holds the earlier
    # updates' share, which a run with the template detached after every frame lacks
    net.train()

    def gate_grad(detached):
        net.zero_grad()
        hook = _detach_templates(net) if detached else None
        torch.manual_seed(2)                                                # the same dropout masks
        net.forward_frames(x)[0][:, -1].sum().backward()
        if hook is not None:
            hook.remove()
        return net.gate.conv[0].weight.grad.clone()

    full, truncated = gate_grad(False), gate_grad(True)
    assert truncated.abs().sum() > 0                                        # the last update's own share
    assert (full - truncated).abs().sum() > 0.05 * truncated.abs().sum(), "nothing through the earlier frames"


# --- diagnostics ---------------------------------------------------------------------------------

def test_attention_share_closed_form():
    # 1 frame, 5 beams, window 3: beams 1-2 hit agent 7 now and beams 2-3 hit it before
    band = np.zeros((1, 5, 3))
    band[0, :, 1] = 1.0                                                    # all weight on the same beam
    now = np.array([[-1, 7, 7, -1, -1]])
    before = np.array([[-1, -1, 7, 7, -1]])
    learned, uniform, n = attention_share(band, now, before, 3)
    assert n == 2 and learned == pytest.approx(1.0)                        # beam 2 only lands on agent 7
    assert uniform == pytest.approx(1 / 3 + 2 / 3)                         # beam 1 sees 1 of 3, beam 2 sees 2 of 3
    band[0, 1] = [0.0, 0.0, 1.0]                                           # beam 1 looks one to the right
    assert attention_share(band, now, before, 3)[0] == pytest.approx(2.0)


def test_gate_distance():
    torch.manual_seed(0)
    net = build_model("DR-SPAAM")
    g0 = gate_parameters(net)
    assert gate_distance(net, g0) == {"relative": 0.0, "cosine": pytest.approx(1.0)}
    with torch.no_grad():
        for p in net.gate.parameters():
            p.mul_(2.0)
    d = gate_distance(net, g0)
    assert d["relative"] == pytest.approx(1.0) and d["cosine"] == pytest.approx(1.0)
    assert gate_parameters(build_model("DROW3")) == {}


# --- the trainer ---------------------------------------------------------------------------------

def test_lr_hold_then_decay():
    lrs = [T.lr_at(s, 10, 1e-3, 1e-5, hold=0.5) for s in range(10)]
    assert lrs[:6] == [1e-3] * 6 and lrs[-1] == pytest.approx(1e-5)     # held 5 steps, the decay starts at 1e-3
    assert all(a > b for a, b in zip(lrs[5:], lrs[6:]))
    np.testing.assert_allclose(np.diff(np.log(lrs[5:])), np.log(1e-2) / 4)


@pytest.fixture(scope="module")
def seq_run(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("seq") / "s.pt"
    return run(data, out, *SEQ_RUN), out


def test_sequence_run_snapshots_select_on_validation(seq_run):
    res, out = seq_run
    assert res["status"] == "finished" and res["global_step"] == 4
    # chunks of 6 scans, burn-in 2, every 2nd scan annotated: 2 supervised scans per chunk, 2 chunks per step
    assert res["supervised_scans"] == 4 * 2 * 2
    hist = load_checkpoint(out)["history"]
    assert [h["global_step"] for h in hist] == [0, 2, 4]                  # the start, every 2 steps, the end
    assert hist[0]["gate_distance"] == 0.0 and all(h["gate_distance"] > 0 for h in hist[1:])
    best = load_checkpoint(res["best_checkpoint"])
    assert best["history"] == hist                                          # the whole selection log
    aps = [h["val_ap_0_5"] for h in hist]
    assert best["best_val_ap"] == max(aps)
    assert best["selected_step"] == hist[int(np.argmax(aps))]["global_step"] == best["global_step"]
    assert best["name"] == "DR-SPAAM" and best["model_config"]["window_size"] == 5
    assert best.get("gate_init") is None and load_checkpoint(out)["gate_init"]   # model-only files stay small


def test_sequence_run_resumes_to_the_same_weights(data, tmp_path, seq_run):
    res, out_a = seq_run
    out = tmp_path / "r.pt"
    r1 = run(data, out, *SEQ_RUN, "--max-steps", "3")
    ck = torch.load(out, weights_only=True)         # as written before --gate-bn-batches existed
    del ck["args"]["gate_bn_batches"]
    torch.save(ck, out)
    r2 = run(data, out, *SEQ_RUN, "--resume")
    assert r1["losses"] + r2["losses"] == res["losses"]
    a, b = load_checkpoint(out_a), load_checkpoint(out)
    assert all(torch.equal(a["model_state"][k], b["model_state"][k]) for k in a["model_state"])
    assert a["history"] == b["history"]


def test_frozen_blocks_stay_and_thaw(data, tmp_path):
    args = ("--model", "DR-SPAAM", "--window-size", "5", "--sequence", "4", "--burn-in", "1", "--batch-size", "2",
            "--crop-points", "24", "--seed", "2", "--val-max-samples", "0", "--freeze-blocks", "2")
    torch.manual_seed(2)             # the trainer seeds, then builds: these are its initial weights
    init = {k: v.clone() for k, v in build_model("DR-SPAAM", window_size=5).state_dict().items()}

    def changed(path, prefix):
        st = load_checkpoint(path)["model_state"]
        return any(not torch.equal(st[k], init[k]) for k in st if k.startswith(prefix))

    run(data, tmp_path / "f.pt", *args, "--steps", "3")
    # frozen: neither the weights nor BatchNorm's statistics move
    assert not changed(tmp_path / "f.pt", "conv_block_1.") and not changed(tmp_path / "f.pt", "conv_block_2.")
    assert changed(tmp_path / "f.pt", "conv_block_3.") and changed(tmp_path / "f.pt", "gate.")
    run(data, tmp_path / "t.pt", *args, "--steps", "3", "--freeze-steps", "1")
    assert changed(tmp_path / "t.pt", "conv_block_1.")                     # thawed after step 1


def test_gate_learning_rate_scale(data, tmp_path):
    args = ("--model", "DR-SPAAM", "--window-size", "5", "--sequence", "4", "--burn-in", "1", "--batch-size", "2",
            "--crop-points", "24", "--seed", "2", "--val-max-samples", "0", "--steps", "1", "--gate-lr-scale", "4",
            "--lr-start", "1e-3", "--lr-end", "1e-4")
    run(data, tmp_path / "g.pt", *args)
    groups = {g["name"]: g for g in load_checkpoint(tmp_path / "g.pt")["optimizer_state"]["param_groups"]}
    assert groups["gate"]["lr"] == pytest.approx(4 * groups["backbone"]["lr"])


def test_ablations_are_named_and_load_by_their_metadata(data, tmp_path):
    common = ("--sequence", "4", "--burn-in", "1", "--batch-size", "2", "--crop-points", "24", "--seed", "2",
              "--steps", "2", "--val-max-samples", "0")
    run(data, tmp_path / "am.pt", "--model", "DR-AM", *common)
    ck = load_checkpoint(tmp_path / "am.pt")
    assert ck["name"] == "DR-AM" and ck["model"] == "DR-SPAAM" and ck["model_config"]["window_size"] == 1
    det = Detector(tmp_path / "am.pt")
    assert det.window_size == 1 and det.checkpoint_info["name"] == "DR-AM"
    det(np.full(450, 5.0, np.float32))
    from benchmarks.bench.methods import checkpoint_row_name

    assert checkpoint_row_name(str(tmp_path / "am.pt")) == "DR-AM"          # crowdsim-bench --ckpt PATH
    from detector.runtime.export import export_onnx
    from detector.runtime.onnx import read_metadata

    onnx_path = export_onnx(tmp_path / "am.pt", tmp_path / "am.onnx", num_beams=450)
    assert read_metadata(onnx_path)["crowdsim.name"] == "DR-AM" and Detector(onnx_path).name == "DR-AM"

    torch.manual_seed(2)
    init = gate_parameters(build_model("DR-SPAAM", window_size=5))
    run(data, tmp_path / "fg.pt", "--model", "DR-SPAAM", "--window-size", "5", "--freeze-gate", *common)
    ck = load_checkpoint(tmp_path / "fg.pt")
    assert ck["name"] == "DR-SPAAM (frozen gate)"
    st = ck["model_state"]
    assert all(torch.equal(st[k].float(), v) for k, v in init.items())    # the gate's parameters never moved
    assert not torch.equal(st["conv_block_3.0.0.weight"].float(),
                           build_model("DR-SPAAM", window_size=5).state_dict()["conv_block_3.0.0.weight"])


def test_gate_bn_recompute_averages_the_inference_time_statistics():
    torch.manual_seed(4)
    net = build_model("DR-SPAAM", window_size=5).train()
    with torch.no_grad():                       # training-mode running averages, dropout on
        for _ in range(3):
            net.forward_frames(torch.rand(2, 24, 4, 56) * 2 - 1)
    net.eval()
    x = torch.rand(2, 24, 4, 56) * 2 - 1
    before = net(x[:, :, :2])[0]                # the fast path, folded with the old statistics
    batches = [{"input": torch.rand(2, 24, 4, 56) * 2 - 1} for _ in range(2)]
    means, variances = [], []

    def record(module, inputs, out):            # the conv's output is what BatchNorm normalises
        means.append(out.mean(dim=(0, 2)))
        variances.append(out.var(dim=(0, 2)))

    hook = net.gate.conv[0].register_forward_hook(record)
    maps = T.recompute_gate_bn(net, batches, "cpu", sequence=True)
    hook.remove()
    bn = net.gate.conv[1]
    assert maps == len(means) == 2 * 3 * 2      # 2 batches x 3 frames after the first x (new, template)
    torch.testing.assert_close(bn.running_mean, torch.stack(means).mean(0), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(bn.running_var, torch.stack(variances).mean(0), rtol=1e-5, atol=1e-6)
    assert bn.momentum == 0.1 and not net.training and net.use_fast_path
    stats = bn.running_mean.clone(), bn.running_var.clone()
    torch.manual_seed(99)                       # dropout is off: another RNG state, the same statistics
    T.recompute_gate_bn(net, batches, "cpu", sequence=True)
    assert torch.equal(bn.running_mean, stats[0]) and torch.equal(bn.running_var, stats[1])
    # the fast path was refolded with the new statistics, and agrees with the module path
    after = net(x[:, :, :2])[0]
    assert not torch.allclose(after, before)
    net.use_fast_path = False
    torch.testing.assert_close(net(x[:, :, :2])[0], after, rtol=1e-4, atol=1e-4)


def test_gate_bn_batches_leave_training_unchanged(data, tmp_path, seq_run):
    res, out_a = seq_run
    r = run(data, tmp_path / "bn.pt", *SEQ_RUN, "--gate-bn-batches", "2")
    assert r["losses"] == res["losses"]                                    # bit for bit
    hist = load_checkpoint(tmp_path / "bn.pt")["history"]
    # 2 batches of 2 chunks of 6 scans: 5 frames after the first, two maps each
    assert [h["gate_bn_maps"] for h in hist] == [2 * 5 * 2] * 3
    a, b = load_checkpoint(out_a)["model_state"], load_checkpoint(tmp_path / "bn.pt")["model_state"]
    assert torch.equal(a["conv_block_3.0.0.weight"], b["conv_block_3.0.0.weight"])
    assert not torch.equal(a["gate.conv.1.running_var"], b["gate.conv.1.running_var"])
    # the same on a finished run's file: the seq run's final snapshot becomes the option's, exactly
    T.recompute_gate_bn_checkpoint(out_a.with_name("s.final.pt"), tmp_path / "post.pt", 2)
    post, final = (load_checkpoint(p) for p in (tmp_path / "post.pt", tmp_path / "bn.final.pt"))
    assert post["name"] == "DR-SPAAM + gate BN" and post["gate_bn_maps"] == 2 * 5 * 2
    assert all(torch.equal(post["model_state"][k], v) for k, v in final["model_state"].items())
    with pytest.raises(ValueError, match="gate-bn-batches = 2: DROW3 has no attention gate"):
        T.parse_args(["--no-progress", str(data), "--out", str(tmp_path / "x.pt"), "--model", "DROW3",
                      "--gate-bn-batches", "2"])


@pytest.mark.parametrize("extra, needle", [
    (("--model", "DROW", "--sequence", "4"), "--sequence = 4"),
    (("--model", "DR-SPAAM", "--sequence", "4", "--burn-in", "4"), "--burn-in = 4"),
    (("--model", "DROW3", "--freeze-gate"), "--freeze-gate"),
    (("--model", "DR-AM", "--window-size", "7"), None),               # DR-AM's window is 1 whatever is asked
    (("--freeze-blocks", "5",), "--freeze-blocks"),
    (("--lr-hold", "1",), "--lr-hold"),
    (("--steps", "0",), "--steps"),
])
def test_bad_recipe_options(data, tmp_path, extra, needle):
    argv = ["--no-progress", str(data), "--out", str(tmp_path / "x.pt"), *extra]
    if needle is None:
        assert T.parse_args(argv).window_size == 1
        return
    with pytest.raises(ValueError, match=needle.replace("-", r"\-")):
        T.parse_args(argv)


def test_perf_train_runs(capsys):
    from benchmarks import perf_train

    assert perf_train.main(["--repeats", "1", "--crop-points", "16", "--batch-size", "2", "--num-scans", "3",
                            "--chunks", "1", "--sequence", "3", "--burn-in", "1"]) == 0
    out = capsys.readouterr().out
    assert "shipped / plain: x" in out and math.isfinite(float(out.split("shipped / plain: x")[1].split()[0]))


def _narrow_dataset(root, beams: int = 48):
    """Recordings of ``beams`` beams (a narrow scanner): the published step at its exact settings, but cheap."""
    from detector.data.drow import write_recording

    rng = np.random.default_rng(0)
    for split, n in (("train", 2), ("val", 1)):
        for i in range(n):
            scans = rng.uniform(1.0, 8.0, (30, beams)).astype(np.float32).round(2)
            persons = [np.array([[3.0, 0.05 * (t % 5)]]) for t in range(0, 30, 2)]
            write_recording(root / split, f"narrow_{split}_{i}", np.arange(30) + 100, np.arange(30) * 0.08, scans,
                            {"persons": persons}, np.arange(30)[::2] + 100)
    return root


def test_published_recipe_runs_two_steps_on_the_cpu(tmp_path, capsys):
    """The GPU script's recipe, exactly (T = 10, window 11, whole scans, batch 8), two steps on the CPU (on a
    48-beam scanner, so that the test stays fast)."""
    import json

    from benchmarks import train_published as P

    data = _narrow_dataset(tmp_path / "narrow")
    out = tmp_path / "pub.pt"
    assert P.main([str(data), "--out", str(out), "--device", "cpu", "--max-steps", "2", "--workers", "0",
                   "--no-progress"]) == 0
    ck = load_checkpoint(out)
    a = ck["args"]
    assert (a["num_scans"], a["window_size"], a["crop_points"], a["epochs"], a["batch_size"]) == (10, 11, 0, 40, 8)
    assert (a["lr_start"], a["lr_end"], a["sequence"], a["model"]) == (1e-3, 1e-6, 0, "DR-SPAAM")
    assert ck["global_step"] == 2 and ck["optimizer_state"]["param_groups"][0]["amsgrad"] is True
    timing = json.loads(out.with_name("pub.timing.json").read_text())
    assert timing["steps_run"] == 2 and timing["total_steps"] == 40 * math.ceil(30 / 8)
    assert "published recipe: crowdsim-train" in capsys.readouterr().err


def test_streamed_validation_applies_the_benchs_dont_care_rule(tmp_path):
    """--val-min-beams: persons hit by fewer beams (the sidecar's exact count) are don't-care, exactly as the
    bench's --min-beams makes them; 0 counts everyone."""
    from crowdsim.generate import GenerateConfig, generate
    from detector.train.diagnostics import _person_beams, read_validation, stream_validate
    from detector.eval.evaluation import evaluate_frames

    root = tmp_path / "gen"
    generate(root, GenerateConfig(recordings=1, scans=16, scenarios=("hall",), split=(0, 1, 0), annotate="all",
                                  seed=5), progress=False)
    recs = read_validation(root, "val")
    beams = _person_beams(recs[0])
    assert beams is not None and len(beams) == recs[0].num_annotated
    few = sum(int((b < 3).sum()) for b in beams[4:])
    assert few > 0                                     # some persons are barely seen: the rule matters
    torch.manual_seed(0)
    net = build_model("DROW3")
    every = stream_validate(net, recs, torch.device("cpu"), burn_in=4)
    rule = stream_validate(net, recs, torch.device("cpu"), burn_in=4, min_beams=3)
    assert every["dont_care"] == 0 and rule["dont_care"] == few
    assert rule["0.5"]["num_gt"] == every["0.5"]["num_gt"] - few
    # evaluate_frames: a frame's ignore mask is evaluate()'s gt_ignore
    frames = [(np.zeros((0, 2)), np.zeros(0), np.array([[2.0, 0.1], [3.0, -0.2]]), np.array([True, False]))]
    assert evaluate_frames(frames).results[0].num_gt == 1
    with pytest.raises(ValueError, match="ignore mask"):
        evaluate_frames([(np.zeros((0, 2)), np.zeros(0), np.array([[2.0, 0.1]]), np.array([True, False]))])


@pytest.mark.parametrize("model, num_scans", [("DROW", 3), ("DROW3", 1)])
def test_streamed_validation_scores_drow_as_the_detector_streams_it(tmp_path, model, num_scans):
    """DROW (T scans) is validated on the same scored scans as the single-scan networks: each with the T - 1
    scans before it, a recording's first scan filling the slots before it, exactly as a streaming
    Detector over the recording gives (the bench's path). One recording per network call: lockstep batches
    change the float summation, which reorders a random network's near-equal scores."""
    from crowdsim.generate import GenerateConfig, generate
    from detector.runtime.checkpoint import save_checkpoint
    from detector.train.diagnostics import read_validation, stream_validate
    from detector.data.drow import laser_phi
    from detector.eval.streaming import detect_recordings
    from detector.eval.evaluation import evaluate_frames

    root = tmp_path / "gen"
    generate(root, GenerateConfig(recordings=2, scans=12, scenarios=("hall",), split=(0, 1, 0), annotate="all",
                                  seed=6), progress=False)
    recs = read_validation(root, "val")
    torch.manual_seed(1)
    net = build_model(model)
    net.eval()
    burn_in, max_scans = 2, 10
    res = stream_validate(net, recs, torch.device("cpu"), burn_in=burn_in, max_scans=max_scans,
                          num_scans=num_scans, cutout=CutoutConfig(fixed=model != "DROW"), batch=1)
    ckpt = tmp_path / "n.pt"
    save_checkpoint(ckpt, net.state_dict(), model=model, model_config={"num_scans": num_scans})
    det = Detector(ckpt, model=model, num_scans=num_scans, beam_angles=laser_phi(recs[0].num_beams))
    frames = []
    for rec, dets in zip(recs, detect_recordings(det, recs, stride=1, context=0)):
        for a, row in enumerate(rec.annotation_index().tolist()):
            if burn_in <= row < max_scans:
                frames.append((dets[a][0], dets[a][1], np.asarray(rec.persons[a])))
    assert res["scored"] == len(frames) == 2 * (max_scans - burn_in)
    ref = evaluate_frames(frames).to_dict()
    for r in ("0.3", "0.5"):
        assert res[r]["num_gt"] == ref[r]["num_gt"] > 0
        assert res[r]["ap"] == ref[r]["ap"]


@pytest.mark.parametrize("model, num_scans", [("DR-SPAAM", 1), ("DROW", 3)])
def test_streamed_validation_at_a_stride_is_the_subsampled_recordings_stream(tmp_path, model, num_scans):
    """--val-strides: stride 3 streams scans 0, 3, 6, ... of each recording, scoring those at index >= burn-in;
    the same as streaming, at stride 1, recordings that hold only those scans, with the burn-in counted in them."""
    from crowdsim.generate import GenerateConfig, generate
    from detector.data.drow import Recording
    from detector.train.diagnostics import read_validation, stream_validate

    root = tmp_path / "gen"
    generate(root, GenerateConfig(recordings=2, scans=20, scenarios=("hall",), split=(0, 1, 0), annotate="all",
                                  seed=7), progress=False)
    recs = read_validation(root, "val")
    torch.manual_seed(2)
    net = build_model(model).eval()
    cut = CutoutConfig(fixed=model != "DROW")
    s3 = stream_validate(net, recs, torch.device("cpu"), burn_in=5, max_scans=19, num_scans=num_scans, cutout=cut,
                         batch=1, stride=3)
    fed = np.arange(0, 19, 3)                                          # 0, 3, ..., 18: 7 scans, 5 scored
    sub = []
    for r in recs:
        keep = np.isin(r.annotated_seqs, r.seqs[fed])
        sub.append(Recording(r.name, r.seqs[fed], r.times[fed], r.scans[fed], r.annotated_seqs[keep],
                             [r.persons[a] for a in np.flatnonzero(keep)],
                             [r.walkers[a] for a in np.flatnonzero(keep)],
                             [r.wheelchairs[a] for a in np.flatnonzero(keep)]))
    ref = stream_validate(net, sub, torch.device("cpu"), burn_in=2, num_scans=num_scans, cutout=cut, batch=1)
    one = stream_validate(net, recs, torch.device("cpu"), burn_in=5, max_scans=19, num_scans=num_scans, cutout=cut,
                          batch=1)
    assert s3["scored"] == ref["scored"] == 2 * 5 and one["scored"] == 2 * 14
    for r in ("0.3", "0.5"):
        assert s3[r]["num_gt"] == ref[r]["num_gt"] > 0 and s3[r]["ap"] == ref[r]["ap"]
    assert s3["0.5"]["ap"] != one["0.5"]["ap"]
    with pytest.raises(ValueError, match="stride"):
        stream_validate(net, recs, torch.device("cpu"), stride=0)


def test_val_strides_log_stride_3_beside_the_selecting_stride_1(data, tmp_path):
    """--val-strides 1,3: every snapshot logs stride 3's AP and attention share beside stride 1's, stride 1
    alone selects (the same snapshots and selection as without it); bad lists are refused."""
    from detector.cli import UsageError

    plain = run(data, tmp_path / "p.pt", *SEQ_RUN)
    both = run(data, tmp_path / "b.pt", *SEQ_RUN, "--val-strides", "1,3")
    ck = torch.load(tmp_path / "b.pt", weights_only=False)
    hist, ref = ck["history"], torch.load(tmp_path / "p.pt", weights_only=False)["history"]
    assert [h["global_step"] for h in hist] == [0, 2, 4]
    assert ck["selected_step"] == torch.load(tmp_path / "p.pt", weights_only=False)["selected_step"]
    for h, r in zip(hist, ref):
        assert h["val_ap_0_5"] == r["val_ap_0_5"] and h["s3_val_ap_0_5"] is not None
        assert 0 < h["s3_scored"] < h["scored"]
        assert "s3_attention_share" in h and "s3_template_distance" in h
    assert both["losses"] == plain["losses"]
    for bad in ("3", "1,0", "1,3,3", "1,x", ""):
        with pytest.raises(UsageError, match="--val-strides"):
            T.parse_args([str(data), "--val-strides", bad])


def test_template_distance_is_the_relative_feature_distance_on_agent_beams():
    from detector.train.diagnostics import template_distance

    new = np.ones((1, 3, 2, 2))
    template = new.copy()
    template[0, 1] = 0.0                               # beam 1's template: all gone
    template[0, 2] = 0.5                               # beam 2's: half
    hit = np.array([[False, True, True]])
    assert template_distance(new, template, hit) == (pytest.approx(1.0 + 0.5), 2)
    assert template_distance(new, template, np.array([[True, False, False]])) == (0.0, 1)


def test_checkpoints_count_the_supervised_scans_across_resumes(data, tmp_path):
    """``supervised_scans`` in every checkpoint and snapshot record: the run's total so far, the same for a run
    stopped and resumed as for one that was not (the budget of a shipped model, issue 24)."""
    whole = run(data, tmp_path / "w.pt", *SEQ_RUN)
    run(data, tmp_path / "r.pt", *SEQ_RUN, "--max-steps", "3")
    run(data, tmp_path / "r.pt", *SEQ_RUN, "--resume")
    a, b = (torch.load(tmp_path / n, weights_only=False) for n in ("w.pt", "r.pt"))
    assert a["supervised_scans"] == b["supervised_scans"] == whole["supervised_scans"] > 0
    assert [h["supervised_scans"] for h in a["history"]] == [h["supervised_scans"] for h in b["history"]]
    assert a["history"][0]["supervised_scans"] == 0 < a["history"][-1]["supervised_scans"] == a["supervised_scans"]
    best = torch.load(tmp_path / "w.best.pt", weights_only=False)
    sel = next(h for h in best["history"] if h["global_step"] == best["selected_step"])
    assert best["supervised_scans"] == sel["supervised_scans"]
