"""Function-preserving warm starts (detector.train.warmstart): oracle, the golden DROW3 weights and outputs of the
published implementation (tests/golden), and DROW3 itself run on the same inputs.

* DROW (T=5) from DROW3, fed five copies of a scan's cutouts, gives DROW3's outputs on that scan (1e-5), with
  the published key set;
* DR-SPAAM from DROW3 gives DROW3's outputs on the first scan of a stream; after it, what the tests measure
  (the numbers are in the module docstring of detector/train/warmstart.py);
* crowdsim-train --init-from applies the map by itself.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from detector.nets.models import DrowNet, DrSpaam
from detector.train.warmstart import FUSION_KEY, dr_spaam_from_drow, drow_from_drow3, rescale_fusion
from testpaths import GOLDEN

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ATOL = 1e-5
GOLDEN_REG_ATOL = 1e-4      # as tests/detector/nets/test_models.py: other CPUs round the golden offsets differently


def _drow3_state() -> dict:
    return torch.load(GOLDEN / "golden_drow3_state.pt", weights_only=True)["model_state"]


def _ref_keys(name: str) -> list[dict]:
    return json.loads((GOLDEN / name).read_text())["keys"]


def _assert_published_keys(state: dict, ref: str) -> None:
    spec = _ref_keys(ref)
    assert list(state) == [k["name"] for k in spec]
    for k in spec:
        assert list(state[k["name"]].shape) == k["shape"], k["name"]
        assert str(state[k["name"]].dtype) == "torch." + k["dtype"], k["name"]


def _drow3() -> DrowNet:
    m = DrowNet()
    m.load_state_dict(_drow3_state(), strict=True)
    return m.eval()


def _scan(golden_io, t: int = 9) -> torch.Tensor:
    """The cutouts of golden scan ``t`` on their own: ``(1, N, 1, M)``."""
    return torch.from_numpy(golden_io["cutouts_per_frame"][:, t:t + 1])[None]


def _spaam_from_drow3(seed: int, window: int = 11) -> DrSpaam:
    torch.manual_seed(seed)
    m = DrSpaam(window_size=window)
    m.load_state_dict(dr_spaam_from_drow(_drow3_state(), m.state_dict()), strict=True)
    return m.eval()


# --- DROW (T) from DROW3 ------------------------------------------------------------------------------------

@pytest.mark.parametrize("fast", [True, False], ids=["fast", "modules"])
@pytest.mark.parametrize("num_scans", [5, 2, 10])
def test_drow_from_drow3_on_identical_scans_gives_drow3s_outputs(golden_io, num_scans, fast):
    drow3 = _drow3()
    drow = DrowNet(num_scans=num_scans)
    drow.load_state_dict(drow_from_drow3(_drow3_state(), num_scans), strict=True)
    drow.eval()
    drow3.use_fast_path = drow.use_fast_path = fast
    x = _scan(golden_io)
    with torch.no_grad():
        cls3, reg3 = drow3(x)
        cls, reg = drow(x.expand(-1, -1, num_scans, -1).contiguous())
    np.testing.assert_allclose(cls.numpy(), cls3.numpy(), rtol=0, atol=ATOL)       # logits
    np.testing.assert_allclose(reg.numpy(), reg3.numpy(), rtol=0, atol=ATOL)
    # and the published implementation's DROW3 outputs on that scan
    np.testing.assert_allclose(torch.sigmoid(cls[0]).numpy(), golden_io["drow3_pred_cls"], rtol=0, atol=ATOL)
    np.testing.assert_allclose(reg[0].numpy(), golden_io["drow3_pred_reg"], rtol=0, atol=GOLDEN_REG_ATOL)


def test_without_the_map_drow5_is_not_drow3(golden_io):
    """The map is needed: DROW3's weights as they are, on five copies, give other outputs (block 3 sees 5 f)."""
    drow = DrowNet(num_scans=5)
    drow.load_state_dict(_drow3_state(), strict=True)
    drow.eval()
    x = _scan(golden_io)
    with torch.no_grad():
        p = torch.sigmoid(drow(x.expand(-1, -1, 5, -1).contiguous())[0][0]).numpy()
    assert np.abs(p - golden_io["drow3_pred_cls"]).max() > 0.1


def test_drow_from_drow3_keeps_the_published_keys_and_its_input():
    src = _drow3_state()
    before = {k: v.clone() for k, v in src.items()}
    out = drow_from_drow3(src, 5)
    _assert_published_keys(out, "ref_keys_drow3.json")
    DrowNet(num_scans=5).load_state_dict(out, strict=True)
    assert all(torch.equal(src[k], before[k]) for k in src)                     # the input is left alone
    changed = [k for k in out if not torch.equal(out[k], src[k])]
    assert changed == [FUSION_KEY]
    torch.testing.assert_close(out[FUSION_KEY], src[FUSION_KEY] / 5, rtol=1e-7, atol=0)
    assert torch.equal(out["conv_block_3.0.0.bias"], src["conv_block_3.0.0.bias"])   # the bias is not scaled


def test_rescale_fusion_round_trip_and_errors():
    src = _drow3_state()
    back = rescale_fusion(rescale_fusion(src, 1, 5), 5, 1)
    torch.testing.assert_close(back[FUSION_KEY], src[FUSION_KEY], rtol=1e-6, atol=0)
    assert rescale_fusion(src, 3, 3)[FUSION_KEY] is src[FUSION_KEY]
    with pytest.raises(ValueError, match="must be >= 1"):
        drow_from_drow3(src, 0)
    with pytest.raises(TypeError, match="must be an int"):
        drow_from_drow3(src, 5.0)
    with pytest.raises(ValueError, match="not a DROW3 / DR-SPAAM state dict"):
        drow_from_drow3({"x": torch.zeros(1)}, 5)
    with pytest.raises(TypeError, match="state dict"):
        drow_from_drow3([1, 2], 5)


# --- DR-SPAAM from DROW3 ------------------------------------------------------------------------------------

def test_dr_spaam_from_drow3_copies_the_backbone_and_keeps_the_fresh_gate():
    src = _drow3_state()
    torch.manual_seed(3)
    init = DrSpaam(window_size=11).state_dict()
    out = dr_spaam_from_drow(src, init)
    _assert_published_keys(out, "ref_keys_dr_spaam.json")
    DrSpaam(window_size=17).load_state_dict(out, strict=True)    # the published detector's window loads it too
    for k, v in out.items():
        assert torch.equal(v, init[k] if k.startswith("gate.") else src[k]), k
    with pytest.raises(ValueError, match="attention-gate keys"):
        dr_spaam_from_drow(out, init)
    with pytest.raises(ValueError, match="missing conv_block_1.0.0.weight"):
        dr_spaam_from_drow({k: v for k, v in src.items() if k != "conv_block_1.0.0.weight"}, init)


@pytest.mark.parametrize("fast", [True, False], ids=["fast", "modules"])
def test_dr_spaam_from_drow3_is_drow3_on_the_first_scan_of_a_stream(golden_io, fast):
    """The first scan's template is its own features: the outputs are DROW3's (bit for bit on this CPU, measured)."""
    drow3, spaam = _drow3(), _spaam_from_drow3(0)
    drow3.use_fast_path = spaam.use_fast_path = fast
    for t in (0, 9):
        spaam.reset()
        with torch.no_grad():
            cls, reg, sim = spaam(_scan(golden_io, t), inference=True)
            cls3, reg3 = drow3(_scan(golden_io, t))
        assert sim is None
        np.testing.assert_allclose(cls.numpy(), cls3.numpy(), rtol=0, atol=1e-6)
        np.testing.assert_allclose(reg.numpy(), reg3.numpy(), rtol=0, atol=1e-6)


def test_dr_spaam_from_drow5_is_drow5_on_the_first_scan(golden_io):
    """From DROW (T=5): the fusion weight scaled back by 5, so one scan of DR-SPAAM is DROW (T=5) on five copies."""
    drow5_state = drow_from_drow3(_drow3_state(), 5)
    drow5 = DrowNet(num_scans=5)
    drow5.load_state_dict(drow5_state)
    drow5.eval()
    torch.manual_seed(0)
    spaam = DrSpaam(window_size=11)
    spaam.load_state_dict(dr_spaam_from_drow(drow5_state, spaam.state_dict(), num_scans=5))
    spaam.eval()
    x = _scan(golden_io)
    with torch.no_grad():
        cls, reg, _ = spaam(x, inference=True)
        cls5, reg5 = drow5(x.expand(-1, -1, 5, -1).contiguous())
    np.testing.assert_allclose(cls.numpy(), cls5.numpy(), rtol=0, atol=ATOL)
    np.testing.assert_allclose(reg.numpy(), reg5.numpy(), rtol=0, atol=ATOL)


@pytest.fixture(scope="module")
def drow3_frames(golden_io):
    """DROW3's outputs on each of the ten golden scans on its own (one batched call): ``(cls (10, N, 1), reg)``."""
    x = torch.from_numpy(golden_io["cutouts_per_frame"]).permute(1, 0, 2)[:, :, None]     # (10, N, 1, M)
    with torch.no_grad():
        return _drow3()(x)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dr_spaam_from_drow3_after_the_first_scan_is_close_to_drow3_not_equal(golden_io, drow3_frames, seed):
    """Frames 2-10 of the golden stream: the fresh gate attends almost uniformly over its window (self weight
    about 1/11), so the template blends the neighbours in and the outputs differ from DROW3's by about as much
    as DROW3's own outputs change from scan to scan. Measured (seeds 0-2): mean |dp| 0.011-0.013 per frame,
    max 0.09; mean offset error 0.07-0.08 m; self weight 0.07-0.09. The bounds leave a factor of about 2."""
    spaam = _spaam_from_drow3(seed)
    with torch.no_grad():
        for t in range(10):
            cls, reg, band = spaam(_scan(golden_io, t), inference=True)
            cls3, reg3 = drow3_frames[0][t:t + 1], drow3_frames[1][t:t + 1]
            dp = (torch.sigmoid(cls) - torch.sigmoid(cls3)).abs()
            if t == 0:
                assert float(dp.max()) == pytest.approx(0.0, abs=1e-6)
                continue
            assert 0.005 < float(dp.mean()) < 0.025, t          # not function-preserving ...
            assert float(dp.max()) < 0.2, t                      # ... but close
            assert float((reg - reg3).norm(dim=-1).mean()) < 0.16, t
            self_weight = float(band[0, :, band.shape[-1] // 2].mean())
            assert 0.5 / 11 < self_weight < 2 / 11, t


def test_dr_spaam_from_drow3_on_a_static_scene(golden_io, drow3_frames):
    """Ten identical scans: frame 1 is DROW3; later frames drift to a fixed point about 0.008-0.01 away (mean)."""
    spaam = _spaam_from_drow3(0)
    x = _scan(golden_io)
    with torch.no_grad():
        p3 = torch.sigmoid(drow3_frames[0][9:10])
        gaps = [float((torch.sigmoid(spaam(x, inference=True)[0]) - p3).abs().mean()) for _ in range(10)]
    assert gaps[0] == pytest.approx(0.0, abs=1e-6)
    assert all(0.003 < g < 0.02 for g in gaps[1:]), gaps
    assert abs(gaps[-1] - gaps[-2]) < 1e-3                        # converged


# --- crowdsim-train --init-from -----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    from dettrain_data import write_dataset

    return write_dataset(tmp_path_factory.mktemp("wsdata"), {"train": 1}, seed=3)


@pytest.fixture(scope="module")
def drow3_checkpoint(tmp_path_factory):
    from detector.runtime.checkpoint import save_checkpoint

    path = tmp_path_factory.mktemp("wsck") / "drow3.pt"
    save_checkpoint(path, _drow3_state(), model="DROW3", model_config={"num_scans": 1})
    return path


@pytest.mark.parametrize("model,num_scans,factor", [("DROW", 5, 0.2), ("DROW", 3, 1 / 3), ("DROW3", 1, 1.0),
                                                    ("DR-SPAAM", 2, 1.0)])
def test_init_from_applies_the_map(tiny_data, drow3_checkpoint, tmp_path, model, num_scans, factor):
    """--init-from a DROW3 checkpoint: DROW (T) gets block 3's first weight over T, DR-SPAAM the backbone as it is
    (and a fresh gate); the map is recorded in the run's metadata."""
    from detector.runtime.checkpoint import load_checkpoint
    from detector.train import trainer as T

    out = tmp_path / "run.pt"
    T.train(T.parse_args(["--no-progress", str(tiny_data), "--out", str(out), "--model", model, "--num-scans",
                          str(num_scans), "--batch-size", "2", "--crop-points", "16", "--max-steps", "1",
                          "--val-max-samples", "0", "--lr-start", "1e-12", "--lr-end", "1e-13",
                          "--init-from", str(drow3_checkpoint)]))
    ck = load_checkpoint(out)
    src = _drow3_state()
    torch.testing.assert_close(ck["model_state"][FUSION_KEY], src[FUSION_KEY] * factor, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(ck["model_state"]["conv_block_1.0.0.weight"], src["conv_block_1.0.0.weight"],
                               atol=1e-6, rtol=0)
    init_map = ck["train_set"].get("init_map")
    if factor != 1.0:
        assert init_map == f"DROW3 -> DROW (T={num_scans}): {FUSION_KEY} x 1/{num_scans}"
    elif model == "DR-SPAAM":
        assert init_map == "DROW3 -> DR-SPAAM: backbone copied, gate fresh"
        assert ck["train_set"]["init_fresh"] == ["gate"]
    else:
        assert init_map is None
