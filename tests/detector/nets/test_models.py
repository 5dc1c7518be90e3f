"""DrowNet / DrSpaam against the golden state dicts and outputs of the published implementation."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from benchmarks.perf_nets import dense_attend   # the published attention, written out densely
from closed_forms import band_attention          # the same, one cutout at a time, sharing no code with the model
from detector.nets.models import DrowNet, DrSpaam, SpatialAttentionMemory, dense_similarity
from testpaths import GOLDEN

CLS_ATOL, REG_ATOL = 1e-5, 1e-4
# Attention weights after ten frames: the templates feed back into the next frame's logits (dot
# products of 128-d embeddings, |logit| up to ~1e2), which magnifies float32 rounding. The published
# float32 run is itself 1.47e-5 away from a float64 run of the same computation (measured with
# this model in float64), so a summation order differing from the published one anywhere in the
# ten frames moves `sim` by about that much. CPUs differ in that order too: on an AVX2 machine even the
# dense reference (the published computation written out) is 1.7e-5 away from the AVX-512 golden run
# (measured). The band attention's agreement with the dense reference is tested to 1e-12 in float64
# (test_band_attention_equals_masked_full_softmax).
SIM_ATOL = 3e-5


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _state(name):
    return torch.load(GOLDEN / f"golden_{name}_state.pt", weights_only=True)["model_state"]


def _drow():
    m = DrowNet()
    m.load_state_dict(_state("drow3"), strict=True)
    return m.eval()


def _spaam(window):
    m = DrSpaam(window_size=window)
    m.load_state_dict(_state("dr_spaam"), strict=True)
    return m.eval()


def _np(t):
    return t.detach().float().numpy()


# --- state dicts -------------------------------------------------------------------------------

@pytest.mark.parametrize("model,ref", [(lambda: DrowNet(), "ref_keys_drow3.json"),
                                       (lambda: DrSpaam(window_size=17), "ref_keys_dr_spaam.json"),
                                       (lambda: DrSpaam(window_size=11), "ref_keys_dr_spaam.json")])
def test_state_dict_keys_and_shapes(model, ref):
    spec = json.loads((GOLDEN / ref).read_text())
    sd = model().state_dict()
    assert list(sd) == [k["name"] for k in spec["keys"]]
    for k in spec["keys"]:
        assert list(sd[k["name"]].shape) == k["shape"], k["name"]
        assert str(sd[k["name"]].dtype) == "torch." + k["dtype"], k["name"]
    n_params = sum(p.numel() for p in model().parameters())
    assert n_params == spec["num_parameters"]


def test_golden_checkpoints_load_strictly():
    DrowNet().load_state_dict(_state("drow3"), strict=True)
    DrSpaam().load_state_dict(_state("dr_spaam"), strict=True)
    with pytest.raises(RuntimeError):
        DrowNet().load_state_dict(_state("dr_spaam"), strict=True)


# --- DROW3 -------------------------------------------------------------------------------------

@pytest.mark.parametrize("fast", [True, False])
def test_drow3_matches_golden(golden_io, fast):
    m = _drow()
    m.use_fast_path = fast
    with torch.no_grad():
        cls, reg = m(torch.from_numpy(golden_io["cutouts_per_frame"][:, 9:10])[None])
        cls10, reg10 = m(torch.from_numpy(golden_io["cutouts"])[None])
    assert cls.shape == (1, 450, 1) and reg.shape == (1, 450, 2)
    np.testing.assert_allclose(_np(torch.sigmoid(cls[0])), golden_io["drow3_pred_cls"], rtol=0, atol=CLS_ATOL)
    np.testing.assert_allclose(_np(reg[0]), golden_io["drow3_pred_reg"], rtol=0, atol=REG_ATOL)
    np.testing.assert_allclose(_np(torch.sigmoid(cls10[0])), golden_io["drow3_10scans_pred_cls"], rtol=0, atol=CLS_ATOL)
    np.testing.assert_allclose(_np(reg10[0]), golden_io["drow3_10scans_pred_reg"], rtol=0, atol=REG_ATOL)


def test_drow3_num_scans_check():
    with pytest.raises(ValueError, match="T = 2"):
        DrowNet(num_scans=5).eval()(torch.zeros(1, 3, 2, 56))
    with pytest.raises(ValueError, match="cutouts"):
        DrowNet()(torch.zeros(3, 2, 56))


# --- DR-SPAAM ----------------------------------------------------------------------------------

@pytest.fixture(scope="module", params=[(17, True), (11, True), (17, False)],
                ids=["w17-fast", "w11-fast", "w17-modules"])
def spaam_run(request, golden_io):
    """Frame-by-frame run with memory (the Detector path) and the batch run of one model.

    The window only matters in the attention, which both paths share, so the module path (the
    training path) is run for one window."""
    window, fast = request.param
    m = _spaam(window)
    m.use_fast_path = fast
    cpf = torch.from_numpy(golden_io["cutouts_per_frame"])
    seq = []
    with torch.no_grad():
        for t in range(10):
            cls, reg, sim = m(cpf[:, t:t + 1][None], inference=True, return_sim=True)
            seq.append((cls, reg, sim))
        batch = m(torch.from_numpy(golden_io["cutouts"])[None])
    return window, m, seq, batch


def test_spaam_sequential_matches_golden(golden_io, spaam_run):
    w, _, seq, _ = spaam_run
    assert seq[0][2] is None                                   # the first frame only starts the memory
    for t, (cls, reg, _) in enumerate(seq):
        np.testing.assert_allclose(_np(torch.sigmoid(cls[0])), golden_io[f"dr_spaam_w{w}_pred_cls"][t], rtol=0,
                                   atol=CLS_ATOL, err_msg=f"frame {t}")
        np.testing.assert_allclose(_np(reg[0]), golden_io[f"dr_spaam_w{w}_pred_reg"][t], rtol=0, atol=REG_ATOL,
                                   err_msg=f"frame {t}")


def test_spaam_sim_matches_golden(golden_io, spaam_run):
    w, _, seq, _ = spaam_run
    sim = _np(seq[-1][2][0])
    assert sim.shape == (450, 450)
    np.testing.assert_allclose(sim.sum(1), 1.0, atol=1e-5)
    np.testing.assert_allclose(sim, golden_io[f"dr_spaam_w{w}_sim_last"], rtol=0, atol=SIM_ATOL)
    assert np.all(sim[golden_io[f"dr_spaam_w{w}_neighbor_mask"] == 0] == 0)


def test_spaam_batch_matches_golden(golden_io, spaam_run):
    w, _, seq, (cls, reg, sim) = spaam_run
    np.testing.assert_allclose(_np(cls[0]), golden_io[f"dr_spaam_w{w}_batch_pred_cls_logit"], rtol=0, atol=1e-4)
    np.testing.assert_allclose(_np(torch.sigmoid(cls[0])), golden_io[f"dr_spaam_w{w}_batch_pred_cls"], rtol=0,
                               atol=CLS_ATOL)
    np.testing.assert_allclose(_np(reg[0]), golden_io[f"dr_spaam_w{w}_batch_pred_reg"], rtol=0, atol=REG_ATOL)
    assert sim.shape == (1, 450, 2 * (w // 2) + 1)             # band weights unless asked for dense
    # the batch forward is the sequential run's last frame
    np.testing.assert_allclose(_np(cls), _np(seq[-1][0]), rtol=0, atol=1e-5)


@pytest.mark.parametrize("w", [17, 11])
def test_neighbor_mask_matches_golden(golden_io, w):
    m = _spaam(w)
    np.testing.assert_array_equal(m.neighbor_mask(450).numpy(), golden_io[f"dr_spaam_w{w}_neighbor_mask"])


@pytest.mark.parametrize("w", [17, 11])
def test_dense_reference_gate_reproduces_golden_sim(golden_io, w):
    # The module path with the attention swapped for the explicit masked full softmax reproduces
    # the golden attention of frame 9: this pins down what the band attention has to compute.
    m = _spaam(w)
    m.use_fast_path = False
    m.gate._attend = dense_attend(m.gate)
    cpf = torch.from_numpy(golden_io["cutouts_per_frame"])
    with torch.no_grad():
        for t in range(10):
            cls, _, sim = m(cpf[:, t:t + 1][None], inference=True, return_sim=True)
    np.testing.assert_allclose(_np(sim[0]), golden_io[f"dr_spaam_w{w}_sim_last"], rtol=0, atol=SIM_ATOL)
    np.testing.assert_allclose(_np(torch.sigmoid(cls[0])), golden_io[f"dr_spaam_w{w}_pred_cls"][9], rtol=0, atol=CLS_ATOL)


@pytest.mark.parametrize("n,window,panoramic", [(450, 17, False), (100, 11, False), (100, 11, True),
                                                (40, 17, True), (9, 17, True), (5, 17, False),
                                                (64, 8, False), (1, 3, False)])
def test_band_attention_equals_masked_full_softmax(n, window, panoramic):
    """The band attention against the SPEC's softmax over each cutout's window, written as a loop over the
    cutouts (closed_forms.band_attention: no code shared with the model's band columns or neighbor_mask)."""
    gen = torch.Generator().manual_seed(n * 100 + window)
    gate = SpatialAttentionMemory(window_size=window, panoramic_scan=panoramic).eval()
    emb_x = torch.randn(2, n, 128, generator=gen, dtype=torch.float64) * 3
    emb_t = torch.randn(2, n, 128, generator=gen, dtype=torch.float64) * 3
    memory = torch.randn(2, n, 256, 14, generator=gen, dtype=torch.float64)
    atten, band = gate._attend(emb_x, emb_t, memory)
    ref_atten, ref_band = band_attention(emb_x.numpy(), emb_t.numpy(), memory.numpy(), window, panoramic)
    np.testing.assert_allclose(band.numpy(), ref_band, rtol=0, atol=1e-12)
    np.testing.assert_allclose(atten.numpy(), ref_atten, rtol=0, atol=1e-12)
    # the benchmark's dense baseline (perf_nets.dense_attend) computes the same
    torch.testing.assert_close(dense_attend(gate)(emb_x, emb_t, memory)[1], band, rtol=0, atol=1e-12)
    dense = gate.dense_similarity(band)
    torch.testing.assert_close(dense.sum(-1), torch.ones(2, n, dtype=torch.float64))
    mask = gate.neighbor_mask(n).double()
    assert torch.all(dense[:, mask == 0] == 0)
    if panoramic and n >= window:                              # every row sees exactly `window` cutouts
        assert torch.all(mask.sum(1) == 2 * (window // 2) + 1)
        assert mask[0, -1] == 1 and mask[-1, 0] == 1


def test_band_attention_float32_channels_last_layout():
    # the fast path keeps templates channels-last; the result must not depend on the layout
    gen = torch.Generator().manual_seed(3)
    gate = SpatialAttentionMemory(window_size=17).eval()
    emb_x, emb_t = torch.randn(1, 60, 128, generator=gen), torch.randn(1, 60, 128, generator=gen)
    mem_cl = torch.randn(1, 60, 14, 256, generator=gen).transpose(-1, -2)   # (B, N, C, L) view
    a1, b1 = gate._attend(emb_x, emb_t, mem_cl)
    a2, b2 = gate._attend(emb_x, emb_t, mem_cl.contiguous())
    torch.testing.assert_close(a1, a2, rtol=0, atol=1e-6)
    torch.testing.assert_close(b1, b2, rtol=0, atol=0)


def test_dense_similarity_function():
    band = torch.arange(1.0, 4.0).expand(1, 4, 3)
    dense = dense_similarity(band, 3)
    expected = torch.tensor([[2., 3, 0, 0], [1, 2, 3, 0], [0, 1, 2, 3], [0, 0, 1, 2]])
    torch.testing.assert_close(dense[0], expected)
    dense = dense_similarity(band, 3, panoramic=True)
    assert dense[0, 0, 3] == 1 and dense[0, 3, 0] == 3


@pytest.mark.parametrize("panoramic", [False, True])
def test_fast_path_equals_module_path(panoramic):
    torch.manual_seed(0)                                       # the weight init
    gen = torch.Generator().manual_seed(0)
    m = DrSpaam(window_size=5, panoramic_scan=panoramic).eval()
    with torch.no_grad():                                      # non-trivial BatchNorm statistics
        for mod in m.modules():
            if isinstance(mod, torch.nn.BatchNorm1d):
                mod.running_mean.normal_(0, 0.1, generator=gen)
                mod.running_var.uniform_(0.5, 2.0, generator=gen)
                mod.weight.uniform_(0.5, 1.5, generator=gen)
    x = torch.randn(2, 30, 3, 56, generator=gen)
    outs = []
    for fast in (True, False):
        m.use_fast_path = fast
        with torch.no_grad():
            outs.append(m(x))
    # the attention logits of random weights reach ~1e2: float32 rounding differences of the two
    # paths show up magnified in the weights (up to ~6e-5 over 12 seeds), less in cls / reg
    for a, b, atol in zip(outs[0], outs[1], (3e-5, 3e-5, 2e-4)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=atol)
    d = DrowNet().eval()
    with torch.no_grad():
        d.use_fast_path = True
        a = d(x)
        d.use_fast_path = False
        b = d(x)
    for u, v in zip(a, b):
        torch.testing.assert_close(u, v, rtol=1e-4, atol=3e-5)


def test_fast_path_in_chunks(monkeypatch):
    import detector.nets.models as dm
    torch.manual_seed(2)
    m = DrSpaam(window_size=5).eval()
    x = torch.randn(1, 40, 3, 56)
    with torch.no_grad():
        ref = m(x)
        monkeypatch.setattr(dm, "_FAST_CHUNK", 32)            # 120 cutouts in 4 pieces
        out = m(x)
    for a, b in zip(out, ref):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6)


def test_folded_weights_follow_parameter_changes():
    torch.manual_seed(1)
    gen = torch.Generator().manual_seed(1)
    m = DrSpaam(window_size=5).eval()
    x = torch.randn(1, 25, 2, 56, generator=gen)
    with torch.no_grad():
        before = m(x)[0]
        for mod in m.modules():                               # in place: bumps the version counters
            if isinstance(mod, torch.nn.BatchNorm1d):
                mod.running_var.mul_(4.0)
        after = m(x)[0]
        m.use_fast_path = False
        ref = m(x)[0]
    assert not torch.allclose(before, after)
    torch.testing.assert_close(after, ref, rtol=1e-4, atol=1e-5)
    m.use_fast_path = True
    m.load_state_dict(DrSpaam(window_size=5).state_dict())    # other weights, copied in place
    with torch.no_grad():
        fast = m(x)[0]
        m.use_fast_path = False
        torch.testing.assert_close(fast, m(x)[0], rtol=1e-4, atol=1e-5)
        m.use_fast_path = True
        m.double()                                            # cast: the cache is emptied
        torch.testing.assert_close(m(x.double())[0].float(), fast, rtol=1e-4, atol=1e-5)


def test_inference_memory_carry_and_reset(golden_io):
    m = _spaam(17)
    x = torch.from_numpy(golden_io["cutouts_per_frame"][:, :2])[None]
    with torch.inference_mode():
        c0, _, s0 = m(x[:, :, :1], inference=True)
        c1, _, s1 = m(x[:, :, 1:2], inference=True)
        assert s0 is None and s1 is not None
        m.reset()
        c0b, _, s0b = m(x[:, :, :1], inference=True)
        assert s0b is None
        torch.testing.assert_close(c0b, c0, rtol=0, atol=0)
        cb, _, _ = m(x)                                        # inference=False: resets, loops over T
        torch.testing.assert_close(cb, c1, rtol=0, atol=1e-5)
        with pytest.raises(ValueError, match="reset"):
            m(torch.zeros(1, 449, 1, 56), inference=True)
    with pytest.raises(ValueError, match="M = 48"):
        m(torch.zeros(1, 450, 1, 48))


def test_training_step_backward():
    torch.manual_seed(0)
    m = DrSpaam(window_size=5).train()
    x = torch.randn(2, 20, 3, 56)
    cls, reg, sim = m(x)
    assert cls.shape == (2, 20, 1) and reg.shape == (2, 20, 2) and sim.shape == (2, 20, 5)
    (cls.sum() + reg.square().sum()).backward()
    for name, p in m.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    assert m.gate.conv[0].weight.grad.abs().sum() > 0
    # dropout is active in training mode
    with torch.no_grad():
        assert not torch.equal(m(x)[0], m(x)[0])
    d = DrowNet().train()
    c, r = d(x)
    (c.sum() + r.sum()).backward()
    assert d.conv_block_1[0][0].weight.grad is not None


@pytest.mark.parametrize("native", [True, False], ids=["fast-path", "module-path"])
@pytest.mark.parametrize("kind", ["spaam", "drow"])
def test_bfloat16_autocast_inference(golden_io, kind, native, monkeypatch):
    # `native` decides which path autocast takes (the fast one needs native bf16 units to pay off)
    import detector.nets.models as dm
    monkeypatch.setattr(dm, "_NATIVE_LOWP", native)
    # 150 of the 450 beams: the emulated bf16 GEMMs (CPUs without bf16 units) are slow
    x = torch.from_numpy(golden_io["cutouts_per_frame"][150:300, 9:10])[None]
    m = _spaam(17) if kind == "spaam" else _drow()
    with torch.inference_mode():
        ref = m(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = m(x)
    assert out[0].dtype == torch.float32 and out[1].dtype == torch.float32
    dcls = (torch.sigmoid(out[0]) - torch.sigmoid(ref[0])).abs().max().item()
    dreg = (out[1] - ref[1]).abs().max().item()
    assert dcls < 0.05 and dreg < 0.25, (dcls, dreg)
    # and bfloat16 really was used: its rounding (8 mantissa bits) moved the scores by 1.8e-3 to 3.2e-3 here
    # (measured on both paths and networks), float32 alone moves them by 0 (the same kernels) or ~1e-6
    assert dcls > 1e-4, f"autocast ran in float32: |d score| = {dcls}"


@pytest.mark.parametrize("kwargs", [{"window_size": 0}, {"alpha": 1.5}, {"num_pts": 4}, {"dropout": 1.0}])
def test_constructor_validation(kwargs):
    with pytest.raises(ValueError):
        DrSpaam(**kwargs)
