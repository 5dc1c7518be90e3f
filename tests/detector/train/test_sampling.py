"""Sampled supervised scans (detector.train.sampling): oracle, the full-scan loss (detector.nets.loss.detection_loss)
on the same predictions, and the stateless network run on every cutout.

* the sampled loss is unbiased: its average over many seeded draws matches the full loss within a bound of four
  standard errors of that average, and each far negative's inclusion frequency matches its probability;
* positives and near-positives are always kept, ignored cutouts never;
* with room for every negative it *is* the full loss; on an eval-mode DROW3 the kept cutouts' outputs are the
  full scan's (stateless), so the network's sampled loss is unbiased too;
* crowdsim-train --sample-negatives: refused where it does not apply, reproducible, the full loss when nothing
  is dropped.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from detector.data.drow import laser_phi
from detector.nets.loss import detection_loss
from detector.nets.targets import regression_targets
from detector.train.sampling import (NEAR_BEAMS, near_positive_mask, sample_cutouts, sampled_detection_loss,
                                     sampled_forward_loss, step_rng)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def batch(golden_io):
    """The ten golden scans' targets (our targets.py on the published inputs), predictions correlated with them,
    and a stretch of ignored cutouts in scan 3: ``(cls (10, 450), reg_t (10, 450, 2), logits (10, 450, 1),
    reg (10, 450, 2))``."""
    phi = laser_phi(450)
    cls, reg_t = [], []
    for t in range(10):
        xy = golden_io["persons_xy"][t]
        rphi = np.stack([np.hypot(xy[:, 0], xy[:, 1]), np.arctan2(xy[:, 1], xy[:, 0])], axis=1)
        c, r = regression_targets(golden_io["scans"][t], phi, rphi)
        cls.append(c)
        reg_t.append(r)
    cls, reg_t = torch.from_numpy(np.stack(cls)), torch.from_numpy(np.stack(reg_t))
    cls[3, 100:140] = -1
    g = torch.Generator().manual_seed(0)
    logits = (torch.randn(10, 450, 1, generator=g) * 1.5 + 2.5 * (cls[..., None] > 0) - 1.0)
    reg = reg_t + torch.randn(10, 450, 2, generator=g) * 0.1
    return cls, reg_t, logits, reg


def _sampled(batch, n, seed, near=NEAR_BEAMS):
    cls, reg_t, logits, reg = batch
    s = sample_cutouts(cls, n, np.random.default_rng(seed), near)
    return s, sampled_detection_loss(s.take(logits), s.take(reg), cls, reg_t, s)


def test_the_batch_is_realistic(batch):
    cls = batch[0]
    pos = (cls > 0).sum(dim=1)
    assert bool(((pos > 10) & (pos < 120)).all()) and int((cls < 0).sum()) == 40
    kept = near_positive_mask(cls).sum(axis=1)
    assert (kept < 200).all()                                       # a minority of each scan is always kept


@pytest.mark.parametrize("n", [8, 32])
def test_positives_and_near_positives_are_always_kept_ignored_never(batch, n):
    cls = batch[0].numpy()
    pos = cls > 0
    for seed in range(50):
        s = sample_cutouts(batch[0], n, np.random.default_rng(seed))
        keep = np.zeros_like(pos)
        keep[s.batch.numpy(), s.point.numpy()] = True
        w = np.zeros(pos.shape, np.float32)
        w[s.batch.numpy(), s.point.numpy()] = s.weight.numpy()
        assert keep[pos].all() and (w[pos] == 1).all()
        assert not keep[cls < 0].any()
        for b in range(cls.shape[0]):
            p = np.flatnonzero(pos[b])
            near = [i for i in range(cls.shape[1]) if cls[b, i] == 0 and p.size and np.abs(p - i).min() <= NEAR_BEAMS]
            assert keep[b, near].all() and (w[b, near] == 1).all()
            far = (cls[b] == 0) & ~np.isin(np.arange(cls.shape[1]), near)
            assert int((keep[b] & far).sum()) == min(n, int(far.sum()))
            np.testing.assert_allclose(w[b][keep[b] & far], far.sum() / min(n, far.sum()), rtol=1e-6)
        assert s.num_valid == int((cls >= 0).sum()) and s.num_points == cls.size
        assert list(zip(s.batch.tolist(), s.point.tolist())) == sorted(zip(s.batch.tolist(), s.point.tolist()))


@pytest.mark.parametrize("n", [4, 32])
def test_sampled_loss_is_unbiased(batch, n):
    """The mean over 2,000 seeded draws lies within 4 standard errors of the full loss (seeds fixed: the same
    verdict on every run); the offset term is the full one in every draw."""
    cls, reg_t, logits, reg = batch
    full, full_cls, full_reg = detection_loss(logits, reg, cls, reg_t)
    draws = np.array([[float(v) for v in _sampled(batch, n, seed)[1]] for seed in range(2000)])
    mean, se = draws.mean(axis=0), draws.std(axis=0, ddof=1) / np.sqrt(len(draws))
    assert se[1] > 0                                                 # the draws do vary
    assert abs(mean[1] - float(full_cls)) < 4 * se[1], (mean[1], float(full_cls), se[1])
    assert abs(mean[0] - float(full)) < 4 * se[0]
    np.testing.assert_allclose(draws[:, 2], float(full_reg), rtol=1e-6)
    assert se[1] / float(full_cls) < 0.02                            # and the estimate is usefully tight


def test_far_negatives_inclusion_frequency_matches_its_probability(batch):
    cls = batch[0]
    n, draws = 16, 1000
    count = np.zeros(cls.shape)
    for seed in range(draws):
        s = sample_cutouts(cls, n, np.random.default_rng(seed))
        count[s.batch.numpy(), s.point.numpy()] += 1
    far = (cls.numpy() == 0) & ~near_positive_mask(cls)
    for b in range(cls.shape[0]):
        pi = n / far[b].sum()
        freq = count[b][far[b]] / draws
        # each count is Binomial(draws, pi): 5 standard deviations, for ~400 cutouts per scan
        assert np.abs(freq - pi).max() < 5 * np.sqrt(pi * (1 - pi) / draws), b
        assert abs(freq.mean() - pi) < 1e-9                          # exactly n per draw


def test_with_room_for_every_negative_it_is_the_full_loss(batch):
    cls, reg_t, logits, reg = batch
    s, got = _sampled(batch, 450, 0)
    assert s.num_kept == int((cls >= 0).sum()) and torch.all(s.weight == 1)
    for a, b in zip(got, detection_loss(logits, reg, cls, reg_t)):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)


def test_the_network_run_on_the_kept_cutouts_only_gives_the_same_outputs(golden_io):
    """DROW3 (eval mode) is stateless: the kept cutouts' outputs are the full scan's, so the sampled loss of the
    network is the sampled loss of its full-scan predictions (unbiased, above)."""
    from testpaths import GOLDEN
    from detector.nets.models import DrowNet

    net = DrowNet()
    net.load_state_dict(torch.load(GOLDEN / "golden_drow3_state.pt", weights_only=True)["model_state"])
    net.eval()
    x = torch.from_numpy(golden_io["cutouts_per_frame"]).permute(1, 0, 2)[:4, :, None]     # (4, 450, 1, 56)
    cls = torch.from_numpy(np.tile(golden_io["oracle_target_cls"], (4, 1)))
    reg_t = torch.from_numpy(np.tile(golden_io["oracle_target_reg"], (4, 1, 1)))
    with torch.no_grad():
        logits, reg = net(x)
        loss, _, _, s = sampled_forward_loss(net, x, cls, reg_t, 16, np.random.default_rng(5))
        kept_logits, kept_reg = net(s.take(x))
    torch.testing.assert_close(kept_logits, s.take(logits), rtol=0, atol=1e-5)
    torch.testing.assert_close(kept_reg, s.take(reg), rtol=0, atol=1e-5)
    ref = sampled_detection_loss(s.take(logits), s.take(reg), cls, reg_t, s)[0]
    torch.testing.assert_close(loss, ref, rtol=1e-5, atol=1e-6)
    assert s.num_kept < 0.5 * s.num_points


def test_all_ignored_keeps_one_cutout_at_weight_zero():
    cls = torch.full((2, 30), -1)
    s = sample_cutouts(cls, 4, np.random.default_rng(0))
    assert s.num_kept == 1 and float(s.weight[0]) == 0.0 and s.num_valid == 0
    logits = torch.zeros(1, 1, 1, requires_grad=True)
    total, c, r = sampled_detection_loss(logits, torch.zeros(1, 1, 2), cls, torch.zeros(2, 30, 2), s)
    assert float(total.detach()) == 0.0
    total.backward()


def test_bad_inputs_are_refused():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"\(B, N\)"):
        sample_cutouts(torch.zeros(5, dtype=torch.long), 4, rng)
    with pytest.raises(TypeError, match="integer labels"):
        sample_cutouts(torch.zeros(2, 5), 4, rng)
    with pytest.raises(ValueError, match="num_negatives = 0"):
        sample_cutouts(torch.zeros(2, 5, dtype=torch.long), 0, rng)
    with pytest.raises(TypeError, match="near_beams"):
        sample_cutouts(torch.zeros(2, 5, dtype=torch.long), 4, rng, near_beams=1.5)
    with pytest.raises(TypeError, match="Generator"):
        sample_cutouts(torch.zeros(2, 5, dtype=torch.long), 4, 0)


def test_step_rng_is_fixed_by_seed_and_step():
    assert step_rng(3, 7).random() == step_rng(3, 7).random()
    assert step_rng(3, 7).random() != step_rng(3, 8).random() != step_rng(4, 7).random()


# --- crowdsim-train --sample-negatives ----------------------------------------------------------------------

@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from dettrain_data import write_dataset

    return write_dataset(tmp_path_factory.mktemp("sampdata"), {"train": 1}, seed=4)


def _train(data, out, *extra):
    from detector.train import trainer as T

    return T.train(T.parse_args(["--no-progress", str(data), "--out", str(out), "--batch-size", "4",
                                 "--crop-points", "0", "--val-max-samples", "0", "--seed", "1", *extra]))


def test_cli_refuses_sample_negatives_where_it_does_not_apply(data):
    from detector.cli import UsageError
    from detector.train import trainer as T

    for extra, match in ((["--model", "DR-SPAAM"], "DR-SPAAM's attention"), (["--model", "DR-AM"], "DR-AM's"),
                         (["--model", "DROW", "--sequence", "4"], "--sequence"),
                         (["--model", "DROW3", "--sequence", "4"], "drop --sequence"),
                         (["--model", "DROW3", "--sample-negatives", "-1"], "--sample-negatives")):
        args = [str(data), *extra] + ([] if "-1" in extra else ["--sample-negatives", "8"])
        with pytest.raises(UsageError, match=match):
            T.parse_args(args)
    a = T.parse_args([str(data), "--model", "DROW", "--sample-negatives", "8", "--near-beams", "0"])
    assert (a.sample_negatives, a.near_beams) == (8, 0)
    assert T.parse_args([str(data)]).sample_negatives == 0 and T.parse_args([str(data)]).near_beams == NEAR_BEAMS
    a = T.parse_args([str(data), "--model", "DR-SPAAM", "--sequence", "4", "--sample-negatives", "8"])
    assert (a.sequence, a.sample_negatives) == (4, 8)


def test_dr_spaam_selected_outputs_are_the_full_chunks():
    """Blocks 3-4 on the selected cutouts only: in eval mode their outputs are the full chunk's at those
    indices, to float32 rounding (the convolutions run on another batch size: 3.6e-7 measured); the attention
    weights are bit for bit the same (the memory saw every cutout)."""
    from detector.runtime.modelfile import build_model

    torch.manual_seed(0)
    net = build_model("DR-SPAAM", window_size=5).eval()
    x = torch.rand(2, 40, 4, 56) * 2 - 1
    with torch.no_grad():
        cls, reg, bands = net.forward_frames(x)
        select = torch.tensor([0, 7, 39, 40 + 3, 3 * 40 + 11, 4 * 40 + 0, 8 * 40 - 1])
        cls_s, reg_s, bands_s = net.forward_frames(x, select=select)
    assert cls_s.shape == (1, 7, 1) and reg_s.shape == (1, 7, 2)
    torch.testing.assert_close(cls_s[0], cls.reshape(-1, 1)[select], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(reg_s[0], reg.reshape(-1, 2)[select], rtol=1e-5, atol=1e-5)
    assert not torch.allclose(cls_s[0], cls.reshape(-1, 1)[select.flip(0)], atol=1e-3)   # the order matters
    assert all(torch.equal(a, b) for a, b in zip(bands, bands_s))


def test_cli_dr_spaam_sampled_chunks_train_reproducibly(data, tmp_path):
    """--sequence with --sample-negatives: only the loss scans' kept cutouts reach blocks 3-4, reproducibly; the
    supervised scans are the chunks' annotated loss scans, as without sampling, and room for every negative gives another
    loss than 4 negatives do (a draw)."""
    common = ("--model", "DR-SPAAM", "--window-size", "5", "--sequence", "4", "--burn-in", "1", "--max-steps", "2",
              "--batch-size", "2", "--freeze-blocks", "2")
    a = _train(data, tmp_path / "a.pt", *common, "--sample-negatives", "4")
    b = _train(data, tmp_path / "b.pt", *common, "--sample-negatives", "4")
    every = _train(data, tmp_path / "e.pt", *common, "--sample-negatives", "450")
    assert a["losses"] == b["losses"] and all(np.isfinite(a["losses"]))
    assert a["supervised_scans"] == every["supervised_scans"] > 0
    assert a["losses"][0] != every["losses"][0]


def test_cli_sampled_runs_are_reproducible(data, tmp_path):
    common = ("--model", "DROW3", "--max-steps", "2", "--sample-negatives", "16")
    a = _train(data, tmp_path / "a.pt", *common)
    b = _train(data, tmp_path / "b.pt", *common)
    assert a["losses"] == b["losses"] and all(np.isfinite(a["losses"]))
    assert a["supervised_scans"] == 8


@pytest.mark.parametrize("model", [("DROW3",), ("DROW", "--num-scans", "2")], ids=["DROW3", "DROW-T2"])
def test_cli_with_nothing_dropped_it_is_the_full_scan_step(data, tmp_path, model):
    """Room for every negative: the first step's loss is the full-scan recipe's (the same batch, dropout draws
    and cutout order); with 16 negatives it is another (a draw)."""
    common = ("--model", *model, "--max-steps", "1", "--batch-size", "2")
    full = _train(data, tmp_path / "full.pt", *common)
    every = _train(data, tmp_path / "every.pt", *common, "--sample-negatives", "450")
    some = _train(data, tmp_path / "some.pt", *common, "--sample-negatives", "16")
    assert every["losses"][0] == pytest.approx(full["losses"][0], rel=1e-5)
    assert some["losses"][0] != pytest.approx(full["losses"][0], rel=1e-5)


def test_perf_train_times_the_sampled_recipes(capsys):
    """benchmarks/perf_train.py at a tiny size: a row per recipe, each with a finite ratio to today's recipe."""
    from benchmarks import perf_train

    assert perf_train.main(["--repeats", "1", "--networks", "DROW3,DROW", "--crop-points", "16", "--chunks", "1",
                            "--sequence", "3", "--burn-in", "1", "--drow-batch-size", "2", "--scan-points", "48",
                            "--sample-negatives", "4", "--threads", "1"]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.startswith("  ") and " x" in line]
    assert [r[0] for r in rows] == ["shipped", "samples", "sampled", "shipped", "sampled"]
    ratios = [float(next(w for w in r if w.startswith("x"))[1:]) for r in rows]
    assert ratios[0] == ratios[3] == 1.0 and all(np.isfinite(ratios))
