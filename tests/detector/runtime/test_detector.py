"""The streaming Detector front end and detector.runtime.checkpoint, against the golden reference Detector."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch

from golden_tolerance import assert_cutouts_match_golden

from detector.runtime.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from detector.nets.cutout import scans_to_cutout
from detector.runtime.detector import Detector
from detector.runtime.modelfile import build_model
from detector.nets.postprocess import PostprocessConfig, distance_nms, drow_voting
from testpaths import GOLDEN

STATE = {"DR-SPAAM": GOLDEN / "golden_dr_spaam_state.pt", "DROW3": GOLDEN / "golden_drow3_state.pt"}
TAG = {"DR-SPAAM": "dr_spaam", "DROW3": "drow3"}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def run_sequence(det: Detector, scans) -> list:
    return [det(s) for s in scans]


def match_dets(xy, ref_xy, tol=1e-4) -> np.ndarray:
    """perm[k] = row of ref_xy that det k is (nearest, within tol); asserts a one-to-one mapping."""
    d = np.linalg.norm(np.asarray(xy, np.float64)[:, None] - np.asarray(ref_xy, np.float64)[None], axis=2)
    perm = d.argmin(axis=1)
    assert np.all(d[np.arange(len(xy)), perm] < tol), d[np.arange(len(xy)), perm].max()
    assert len(set(perm.tolist())) == len(perm)
    return perm


# --- end to end against the golden reference Detector ------------------------------------------

@pytest.mark.parametrize("model", ["DR-SPAAM", "DROW3"])
def test_golden_end_to_end(golden_io, model):
    tag = TAG[model]
    det = Detector(STATE[model], model=model, beam_angles=golden_io["detector_scan_phi"])
    outs = run_sequence(det, golden_io["scans"])
    xy, cls, mask = outs[-1]
    ref_xy, ref_cls, ref_mask = (golden_io[f"detector_{tag}_dets_xy"], golden_io[f"detector_{tag}_dets_cls"],
                                 golden_io[f"detector_{tag}_instance_mask"])
    assert xy.shape == ref_xy.shape and cls.shape == ref_cls.shape and mask.shape == (450,)
    perm = match_dets(xy, ref_xy, tol=1e-5)
    np.testing.assert_allclose(xy, ref_xy[perm], atol=1e-5)
    np.testing.assert_allclose(cls, ref_cls[perm], atol=1e-5)
    # order may differ only among exactly tied scores (the 5 no-return rays of DROW3)
    moved = np.flatnonzero(perm != np.arange(len(perm)))
    for k in moved:
        assert np.sum(ref_cls == ref_cls[perm[k]]) > 1, f"det {k} moved without a tie"
    if model == "DROW3":
        assert len(moved) <= 5
    # instance mask equal up to the renaming of the tied detections
    ids = np.concatenate([[0], perm + 1])
    np.testing.assert_array_equal(ids[mask], ref_mask)


@pytest.mark.parametrize("model", ["DR-SPAAM", "DROW3"])
def test_golden_stages(golden_io, model):
    """Cutout and network outputs of the 10th call equal the reference Detector's recorded ones."""
    tag = TAG[model]
    det = Detector(STATE[model], model=model, beam_angles=golden_io["detector_scan_phi"])
    for s in golden_io["scans"][:9]:
        det.predict(s)
    scan = det.check_scan(golden_io["scans"][9])
    ct = det.make_cutout(scan)
    assert_cutouts_match_golden(ct, golden_io[f"detector_{tag}_cutout_last"])
    cls, reg = det.run_network(ct)
    np.testing.assert_allclose(cls, golden_io[f"detector_{tag}_pred_cls_last"][:, 0], atol=1e-5)
    np.testing.assert_allclose(reg, golden_io[f"detector_{tag}_pred_reg_last"], atol=1e-4)


def test_dr_spaam_carries_template_and_reset_forgets(golden_io):
    det = Detector(STATE["DR-SPAAM"], model="DR-SPAAM", beam_angles=golden_io["detector_scan_phi"])
    first = det.predict(golden_io["scans"][0])
    seq = [det.predict(s) for s in golden_io["scans"][1:]]
    fresh = Detector(STATE["DR-SPAAM"], model="DR-SPAAM", beam_angles=golden_io["detector_scan_phi"])
    alone = fresh.predict(golden_io["scans"][9])
    assert np.abs(seq[-1][0] - alone[0]).max() > 1e-3        # the template matters
    det.reset()
    again = det.predict(golden_io["scans"][0])
    np.testing.assert_array_equal(again[0], first[0])
    np.testing.assert_array_equal(again[1], first[1])


def test_drow3_is_stateless(golden_io):
    det = Detector(STATE["DROW3"], model="DROW3", beam_angles=golden_io["detector_scan_phi"])
    a = det.predict(golden_io["scans"][3])
    det.predict(golden_io["scans"][4])
    b = det.predict(golden_io["scans"][3])
    np.testing.assert_array_equal(a[0], b[0])


def test_drow_ring_buffer(golden_io):
    """DROW T: the newest T scans, cut with the newest scan's windows; the first scan fills the gaps."""
    phi = golden_io["detector_scan_phi"]
    # the reference below runs the bare net on its default (fast) path: the same path, so equal to 1e-6 (the
    # paths differ by float32 rounding, up to about 1e-6: tests/detector/runtime/test_execution.py)
    det = Detector(STATE["DROW3"], model="DROW", num_scans=3, beam_angles=phi, execution="fast")
    assert det.num_scans == 3 and det.cutout_config.fixed is False
    assert Detector(STATE["DROW3"], model="DROW", beam_angles=phi).num_scans == 5      # the default
    net = build_model("DROW").eval()
    net.load_state_dict(torch.load(STATE["DROW3"], weights_only=True)["model_state"])
    scans = golden_io["scans"]
    got = [det.predict(s) for s in scans[:5]]
    for k in (0, 1, 4):
        idx = [max(0, k - 2 + j) for j in range(3)]           # oldest first, clamped to scan 0
        ct = scans_to_cutout(scans[idx], phi, fixed=False)
        with torch.no_grad():
            logit, reg = net(torch.from_numpy(ct)[None])
        np.testing.assert_allclose(got[k][0], torch.sigmoid(logit[0, :, 0]).numpy(), atol=1e-6)
        np.testing.assert_allclose(got[k][1], reg[0].numpy(), atol=1e-5)
    det.reset()
    np.testing.assert_array_equal(det.predict(scans[0])[0], got[0][0])
    # observe() advances the buffer exactly like a detecting call
    det.reset()
    for s in scans[:4]:
        det.observe(s)
    np.testing.assert_array_equal(det.predict(scans[4])[0], got[4][0])


def test_dr_spaam_observe_equals_call(golden_io):
    phi = golden_io["detector_scan_phi"]
    a = Detector(STATE["DR-SPAAM"], model="DR-SPAAM", beam_angles=phi)
    b = Detector(STATE["DR-SPAAM"], model="DR-SPAAM", beam_angles=phi)
    for s in golden_io["scans"][:3]:
        a(s)
        b.observe(s)
    np.testing.assert_array_equal(a.predict(golden_io["scans"][3])[0], b.predict(golden_io["scans"][3])[0])


def test_drow_t1_equals_drow3(golden_io):
    phi = golden_io["detector_scan_phi"]
    a = Detector(STATE["DROW3"], model="DROW", num_scans=1, beam_angles=phi).predict(golden_io["scans"][5])
    b = Detector(STATE["DROW3"], model="DROW3", beam_angles=phi).predict(golden_io["scans"][5])
    np.testing.assert_array_equal(a[0], b[0])


# --- input checking --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def drow3(golden_io):
    return Detector(STATE["DROW3"], model="DROW3", beam_angles=golden_io["detector_scan_phi"])


@pytest.mark.parametrize("value, pattern", [(np.nan, "nan"), (np.inf, "inf"), (-0.5, "-0.5")])
def test_bad_range_names_beam_and_value(golden_io, drow3, value, pattern):
    scan = golden_io["scans"][0].copy()
    scan[123] = value
    with pytest.raises(ValueError, match=rf"beam 123 .*{pattern}"):
        drow3(scan)


def test_wrong_length_raises(golden_io, drow3):
    with pytest.raises(ValueError, match=r"shape \(450,\).*\(449,\)"):
        drow3(golden_io["scans"][0][:449])
    with pytest.raises(ValueError, match="shape"):
        drow3(golden_io["scans"][:2])


def test_far_ranges_are_clipped(golden_io, drow3):
    scan = golden_io["scans"][0].copy()
    nr = scan >= 29.99 - 1e-6
    assert nr.sum() >= 3
    far = scan.copy()
    far[nr] = np.array([35.0, 1e6, 30.0] * 100)[: nr.sum()]
    a, b = drow3(scan), drow3(far)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(drow3.check_scan(far), scan)


def test_beam_angle_options(golden_io):
    a = Detector(STATE["DROW3"], model="DROW3")
    b = Detector(STATE["DROW3"], model="DROW3", fov_deg=224.5)
    c = Detector(STATE["DROW3"], model="DROW3", fov=math.radians(224.5), num_beams=450)
    np.testing.assert_array_equal(a.beam_angles, b.beam_angles)
    np.testing.assert_array_equal(a.beam_angles, c.beam_angles)
    assert a.beam_angles.dtype == np.float64
    np.testing.assert_allclose(a.beam_angles, golden_io["phi"], atol=1e-12)
    np.testing.assert_allclose(a.beam_angles, golden_io["detector_scan_phi"], atol=1e-6)
    with pytest.raises(ValueError, match="at most one"):
        Detector(STATE["DROW3"], model="DROW3", fov=1.0, fov_deg=50.0)
    with pytest.raises(ValueError, match="increase"):
        Detector(STATE["DROW3"], model="DROW3", beam_angles=golden_io["phi"][::-1].copy())
    d = Detector(STATE["DROW3"], model="DROW3", fov_deg=180.0, num_beams=361)
    with pytest.raises(ValueError, match=r"\(361,\)"):
        d(golden_io["scans"][0])


def test_spatial_stride(golden_io):
    phi = golden_io["detector_scan_phi"]
    det = Detector(STATE["DROW3"], model="DROW3", beam_angles=phi, stride=2)
    xy, cls, mask = det(golden_io["scans"][9])
    assert mask.shape == (225,)
    ct = scans_to_cutout(golden_io["scans"][9:10], phi, stride=2)
    np.testing.assert_array_equal(det.make_cutout(det.check_scan(golden_io["scans"][9])), ct)
    assert len(xy) == len(cls) == mask.max()


def test_voting_postprocess(golden_io):
    """postprocess=voting: the Detector's detections are DROW's voting (drow_voting, checked against the published
    code in test_postprocess.py) of its own predictions, which on this scan differ from distance NMS's."""
    phi, scans = golden_io["detector_scan_phi"], golden_io["scans"]
    det = Detector(STATE["DR-SPAAM"], model="DR-SPAAM", beam_angles=phi, postprocess=PostprocessConfig(method="voting"))
    seen = []                                   # the raw predictions each call grouped

    def run_network(cutout):
        seen.append(Detector.run_network(det, cutout))
        return seen[-1]

    det.run_network = run_network
    xy, cls, mask = run_sequence(det, scans)[-1]
    scan, (pred_cls, pred_reg) = det.check_scan(scans[9]), seen[-1]
    assert len(seen) == 10
    c = PostprocessConfig()
    voted = drow_voting(scan, phi, pred_cls, pred_reg, bin_size=c.bin_size, blur_sigma=c.blur_sigma,
                        x_range=c.x_range, y_range=c.y_range, vote_radius=c.vote_radius, min_score=c.min_score)
    suppressed = distance_nms(scan, phi, pred_cls, pred_reg, min_dist=c.min_dist)
    for ours, want in ((xy, voted[0]), (cls, voted[1]), (mask, voted[2])):
        np.testing.assert_array_equal(ours, want)
    assert len(voted[0]) != len(suppressed[0])                  # 108 detections against 68: the case tells them apart
    assert len(xy) == len(cls) == mask.max() >= 1


def test_option_errors():
    with pytest.raises(ValueError, match="unknown model"):
        Detector(STATE["DROW3"], model="YOLO")
    with pytest.raises(ValueError, match="num_scans"):
        Detector(STATE["DROW3"], model="DROW3", num_scans=5)
    with pytest.raises(ValueError, match="precision"):
        Detector(STATE["DROW3"], model="DROW3", precision="int8")
    with pytest.raises(ValueError, match="stride"):
        Detector(STATE["DROW3"], model="DROW3", stride=0)


# --- checkpoints --------------------------------------------------------------------------------

def test_wrong_checkpoint_names_file_and_keys(tmp_path):
    with pytest.raises(CheckpointError, match=r"golden_drow3_state\.pt.*missing keys: gate\.conv\.0\.weight"):
        Detector(STATE["DROW3"], model="DR-SPAAM")
    with pytest.raises(CheckpointError, match=r"golden_dr_spaam_state\.pt.*unexpected keys: gate\.conv"):
        Detector(STATE["DR-SPAAM"], model="DROW3")
    state = torch.load(STATE["DROW3"], weights_only=True)["model_state"]
    key = next(k for k, v in state.items() if v.dim() == 3)
    state[key] = state[key][:, :, :2].clone()
    bad = tmp_path / "bad_shape.pt"
    torch.save({"model_state": state}, bad)
    with pytest.raises(CheckpointError, match=rf"bad_shape\.pt.*shape mismatch: {re.escape(key)}"):
        Detector(bad, model="DROW3")
    with pytest.raises(CheckpointError, match="no such file"):
        Detector(tmp_path / "nope.pt", model="DROW3")
    junk = tmp_path / "junk.pt"
    torch.save({"weights": 1}, junk)
    with pytest.raises(CheckpointError, match=r"junk\.pt.*model_state"):
        Detector(junk, model="DROW3")


def test_load_model_state_keep_fresh_only_spares_those_keys():
    """DR-SPAAM from the golden DROW3 state: with keep_fresh=("gate.",) the backbone loads and the gate
    keeps its own values; any other missing key is still an error."""
    from detector.runtime.checkpoint import load_model_state
    from detector.runtime.modelfile import build_model

    drow = torch.load(STATE["DROW3"], weights_only=True)["model_state"]
    torch.manual_seed(0)
    net = build_model("DR-SPAAM")
    gate_before = {k: v.clone() for k, v in net.state_dict().items() if k.startswith("gate.")}
    fresh = load_model_state(net, drow, STATE["DROW3"], keep_fresh=("gate.",))
    assert sorted(fresh) == sorted(gate_before)
    own = net.state_dict()
    assert all(torch.equal(own[k], v) for k, v in drow.items())
    assert all(torch.equal(own[k], v) for k, v in gate_before.items())
    partial = {k: v for k, v in drow.items() if not k.startswith("conv_cls.")}
    with pytest.raises(CheckpointError, match=r"missing keys: conv_cls\.weight"):
        load_model_state(build_model("DR-SPAAM"), partial, "partial.pt", keep_fresh=("gate.",))


def test_checkpoint_roundtrip_weights_only_and_half(tmp_path, golden_io):
    ref = torch.load(STATE["DR-SPAAM"], weights_only=True)["model_state"]
    opt_state = {"state": {0: {"step": torch.tensor(3.0), "exp_avg": torch.ones(4)}}, "param_groups": [{"lr": 1e-3}]}
    meta = dict(model="DR-SPAAM", model_config={"window_size": 11, "num_scans": 10}, epoch=3, global_step=120,
                optimizer_state=opt_state, scheduler_state={"kind": "exponential", "global_step": 120},
                rng_state={"torch": torch.get_rng_state()}, seed=7, train_set={"root": "/x", "samples": 5},
                best_val_ap=0.5)
    full = save_checkpoint(tmp_path / "sub" / "full.pt", ref, **meta)
    half = save_checkpoint(tmp_path / "half.pt", ref, half=True, **meta)
    raw = torch.load(full, weights_only=True)
    assert set(raw) >= {"model_state", "model", "model_config", "epoch", "optimizer_state", "scheduler_state",
                        "rng_state", "seed", "train_set", "best_val_ap"}
    assert raw["epoch"] == 3 and raw["seed"] == 7 and raw["model_config"]["num_scans"] == 10
    for k, v in ref.items():
        assert torch.equal(raw["model_state"][k], v)
    raw_half = torch.load(half, weights_only=True)
    assert raw_half["model_state"]["gate.conv.0.weight"].dtype == torch.float16
    assert raw_half["model_state"]["conv_block_1.0.0.weight"].dtype == torch.float16
    assert raw_half["optimizer_state"]["state"][0]["step"].dtype == torch.float32   # never halved
    nbt = [k for k in ref if k.endswith("num_batches_tracked")]
    assert nbt and all(raw_half["model_state"][k].dtype == ref[k].dtype for k in nbt)
    assert half.stat().st_size < 0.6 * full.stat().st_size
    assert half.stat().st_size < 10e6 and full.stat().st_size < 10e6
    back = load_checkpoint(half)
    assert back["model_state"]["gate.conv.0.weight"].dtype == torch.float32
    assert back["optimizer_state"]["state"][0]["exp_avg"].dtype == torch.float32
    for k, v in ref.items():
        if v.is_floating_point():
            torch.testing.assert_close(back["model_state"][k], v, atol=2e-3 * float(v.abs().max()) + 1e-7, rtol=1e-3)
    assert not list(tmp_path.glob("**/*.tmp"))
    # the published loader pattern works on a half file: load_state_dict copies into float32 params
    net = build_model("DR-SPAAM")
    net.load_state_dict(raw_half["model_state"])
    assert net.gate.conv[0].weight.dtype == torch.float32
    # and the Detector loads both; the half one agrees closely
    phi = golden_io["detector_scan_phi"]
    a = Detector(full, model="DR-SPAAM", beam_angles=phi).predict(golden_io["scans"][0])
    b = Detector(half, model="DR-SPAAM", beam_angles=phi).predict(golden_io["scans"][0])
    c = Detector(STATE["DR-SPAAM"], model="DR-SPAAM", beam_angles=phi).predict(golden_io["scans"][0])
    np.testing.assert_array_equal(a[0], c[0])
    assert np.abs(a[0] - b[0]).max() < 5e-3


def test_checkpoint_model_mismatch_is_reported(tmp_path):
    ref = torch.load(STATE["DROW3"], weights_only=True)["model_state"]
    p = save_checkpoint(tmp_path / "drow.pt", ref, model="DROW", model_config={"num_scans": 3})
    det = Detector(p, model="DROW")
    assert det.num_scans == 3                                     # taken from the checkpoint
    assert Detector(p, model="DROW", num_scans=5).num_scans == 5  # the argument wins
    with pytest.raises(CheckpointError, match="holds a DROW model"):
        Detector(p, model="DR-SPAAM")


def test_atomic_save_leaves_old_file_on_failure(tmp_path, monkeypatch):
    ref = {"w": torch.ones(3)}
    p = save_checkpoint(tmp_path / "c.pt", ref, model="DROW3")
    before = p.read_bytes()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        save_checkpoint(p, {"w": torch.zeros(3)}, model="DROW3")
    assert p.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["c.pt"]


# --- bfloat16 ---------------------------------------------------------------------------------

# Measured on the golden scans with the golden (random, unsaturated) weights, all 10 frames, CPU,
# torch 2.13 (Xeon with AMX): per-point |d score| <= 0.0044; regressed centres moved by a median of
# <= 4.7 mm, 99th percentile <= 2.1 cm, max 7.9 cm (DR-SPAAM, template carried over 10 frames);
# 74-94 % of the float32 NMS detections have a bf16 detection within 5 cm, whose score differs by
# <= 0.010. (The other NMS detections move because scores of ~0.4 +- 0.002 get re-ordered and NMS
# keeps another point of the same cluster.) The limits below leave about 2x margin.
BF16_CLS = 0.01
BF16_CENTRE_MEDIAN, BF16_CENTRE_P99, BF16_CENTRE_MAX = 0.01, 0.04, 0.15
BF16_MATCH_RADIUS, BF16_MATCH_FRACTION, BF16_MATCH_CLS = 0.05, 0.65, 0.02


@pytest.mark.filterwarnings("ignore:Detector. precision='bfloat16':RuntimeWarning")
@pytest.mark.parametrize("model", ["DR-SPAAM", "DROW3"])
def test_bfloat16_agrees_with_float32(golden_io, model):
    from detector.nets.postprocess import regressed_centres

    phi = golden_io["detector_scan_phi"]
    f32 = Detector(STATE[model], model=model, beam_angles=phi)
    b16 = Detector(STATE[model], model=model, beam_angles=phi, precision="bfloat16")
    # DROW3 is stateless: 2 frames (900 cutouts) suffice. DR-SPAAM carries its template over: with alpha = 0.5
    # an error made k updates ago weighs 0.5^k in it, so by frame 6 the first frame's error weighs 0.5^5 = 3 %
    # and the bf16 error has reached its steady level (the limits above hold on all 10 frames; bf16 is
    # emulated, 10x or more slower than float32, on CPUs without bf16 units)
    for s in golden_io["scans"][:6] if model == "DR-SPAAM" else golden_io["scans"][:2]:
        p32, p16 = f32.predict(s), b16.predict(s)
        assert p16[0].dtype == np.float32 and p16[1].dtype == np.float32
        assert np.abs(p32[0] - p16[0]).max() < BF16_CLS
        assert np.abs(p32[0] - p16[0]).max() > 0                     # bf16 really was used
        scan = f32.check_scan(s)
        d = np.linalg.norm(regressed_centres(scan, phi, p32[1]) - regressed_centres(scan, phi, p16[1]), axis=1)
        assert np.median(d) < BF16_CENTRE_MEDIAN
        assert np.percentile(d, 99) < BF16_CENTRE_P99
        assert d.max() < BF16_CENTRE_MAX
        xy_a, cls_a, _ = f32.postprocess_predictions(scan, *p32)
        xy_b, cls_b, _ = b16.postprocess_predictions(scan, *p16)
        dd = np.linalg.norm(xy_a[:, None] - xy_b[None], axis=2)
        j = dd.argmin(axis=1)
        near = dd[np.arange(len(j)), j] < BF16_MATCH_RADIUS
        assert near.mean() >= BF16_MATCH_FRACTION
        assert np.abs(cls_a[near] - cls_b[j[near]]).max() < BF16_MATCH_CLS


def test_bfloat16_warns_without_bf16_units(monkeypatch):
    import detector.runtime.detector as dd

    monkeypatch.setattr(dd, "cpu_has_bf16", lambda: False)
    with pytest.warns(RuntimeWarning, match="emulated"):
        Detector(STATE["DROW3"], model="DROW3", precision="bf16")
    monkeypatch.setattr(dd, "cpu_has_bf16", lambda: True)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Detector(STATE["DROW3"], model="DROW3", precision="bf16")
