"""detector.nets.cutout against the golden cutouts of the published implementation (golden_README.md)."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from golden_tolerance import assert_cutouts_match_golden, differing_windows

import detector.nets.cutout as cutout_module
from detector.nets import _fp
from detector.nets.cutout import CutoutConfig, num_cutouts, scans_to_cutout, scans_to_cutout_torch

ATOL = 1e-6


def _golden_cases(golden_io):
    """(name, scans, phi, overrides) for every golden cutout array."""
    s, phi = golden_io["scans"], golden_io["phi"]
    pair = golden_io["edge_pair_scans"]
    return {
        "cutouts": (s, phi, {}),
        "edge_pair_cutout_joint": (pair, phi, {}),
        "edge_pair_cutout_single0": (pair[:1], phi, {}),
        "edge_cutout_noarea": (s[-1:], phi, {"area_mode": False}),
        "edge_cutout_stride2": (s[-1:], phi, {"stride": 2}),
        "edge_cutout_notfixed": (s, phi, {"fixed": False}),
        # the reference Detector: one scan per call, float32 linspace angles
        "detector_dr_spaam_cutout_last": (s[-1:], golden_io["detector_scan_phi"], {}),
        "detector_drow3_cutout_last": (s[-1:], golden_io["detector_scan_phi"], {}),
    }


CASES = ["cutouts", "edge_pair_cutout_joint", "edge_pair_cutout_single0", "edge_cutout_noarea",
         "edge_cutout_stride2", "edge_cutout_notfixed", "detector_dr_spaam_cutout_last",
         "detector_drow3_cutout_last"]


@pytest.mark.parametrize("name", CASES)
def test_numpy_matches_golden(golden_io, name):
    scans, phi, kw = _golden_cases(golden_io)[name]
    got = scans_to_cutout(scans, phi, **kw)
    ref = golden_io[name]
    assert got.shape == ref.shape and got.dtype == np.float32 and got.flags.c_contiguous
    assert_cutouts_match_golden(got, ref)


def test_windows_that_differ_from_golden_are_half_angle_roundings(golden_io, monkeypatch):
    # Where our cutout differs from the golden one, moving that window's float32 half-angle by one or
    # two ulps (how the golden machine's SIMD arctan rounded it) reproduces the golden window to 1e-6:
    # the cutout itself is exact, only the CPU's arctan differs.
    scans, phi, ref = golden_io["scans"], golden_io["phi"], golden_io["cutouts"]
    windows = differing_windows(scans_to_cutout(scans, phi), ref)
    exact = _fp.arctan
    for p, t in windows:
        fixed = False
        for ulps in (1, -1, 2, -2):
            def nudged(x, p=p, t=t, ulps=ulps):
                h = exact(x)
                if h.shape == scans.shape:
                    h = h.copy()
                    for _ in range(abs(ulps)):
                        h[t, p] = np.nextafter(h[t, p], np.float32(np.inf if ulps > 0 else -np.inf))
                return h
            monkeypatch.setattr(cutout_module._fp, "arctan", nudged)
            again = scans_to_cutout(scans, phi)
            monkeypatch.setattr(cutout_module._fp, "arctan", exact)
            if np.abs(again[p, t] - ref[p, t]).max() <= ATOL:
                fixed = True
                break
        assert fixed, f"window (point {p}, scan {t}) differs from golden for another reason"


def test_float32_arctan_is_correctly_rounded(golden_io):
    import math
    x = (0.5 / np.maximum(golden_io["scans"], 1e-2)).astype(np.float32)
    want = np.array([math.atan(float(v)) for v in x.ravel()]).astype(np.float32).reshape(x.shape)
    assert np.array_equal(_fp.arctan(x), want)


def test_per_frame_calls_match_golden(golden_io):
    got = np.concatenate([scans_to_cutout(golden_io["scans"][t:t + 1], golden_io["phi"]) for t in range(10)], axis=1)
    assert_cutouts_match_golden(got, golden_io["cutouts_per_frame"])


def test_area_factor_is_joint_over_the_call(golden_io):
    # the second scan of the pair has a close object: it raises s_area for the first scan too
    joint = scans_to_cutout(golden_io["edge_pair_scans"], golden_io["phi"])
    single = scans_to_cutout(golden_io["edge_pair_scans"][:1], golden_io["phi"])
    assert np.abs(joint[:, :1] - single).max() > 0.5
    # the two golden arrays differ in the same way
    assert np.abs(golden_io["edge_pair_cutout_joint"][:, :1] - golden_io["edge_pair_cutout_single0"]).max() > 0.5


def test_float32_phi_differs_from_float64_phi(golden_io):
    # the Detector's float32 angles move the sample indices (golden README): both paths reproduce
    a = scans_to_cutout(golden_io["scans"][-1:], golden_io["phi"])
    b = scans_to_cutout(golden_io["scans"][-1:], golden_io["detector_scan_phi"])
    assert np.abs(a - b).max() > 1e-2


def test_config_object_and_overrides(golden_io):
    s, phi = golden_io["scans"][-1:], golden_io["phi"]
    cfg = CutoutConfig(stride=2)
    np.testing.assert_array_equal(scans_to_cutout(s, phi, cfg), scans_to_cutout(s, phi, stride=2))
    np.testing.assert_array_equal(scans_to_cutout(s, phi, cfg, stride=1), scans_to_cutout(s, phi))


@pytest.mark.parametrize("stride", [1, 2, 3, 4, 7])
def test_output_shape(golden_io, stride):
    out = scans_to_cutout(golden_io["scans"][:3], golden_io["phi"], stride=stride, num_points=20)
    assert out.shape == (num_cutouts(450, stride), 3, 20) == (-(-450 // stride), 3, 20)


def test_not_fixed_equals_fixed_for_one_scan(golden_io):
    s, phi = golden_io["scans"][4:5], golden_io["phi"]
    np.testing.assert_array_equal(scans_to_cutout(s, phi, fixed=False), scans_to_cutout(s, phi, fixed=True))


def test_not_fixed_places_windows_by_newest_scan(golden_io):
    s, phi = golden_io["scans"], golden_io["phi"]
    nf = scans_to_cutout(s, phi, fixed=False)
    fx = scans_to_cutout(s, phi, fixed=True)
    np.testing.assert_array_equal(nf[:, -1], fx[:, -1])      # the newest scan is cut the same way
    assert np.abs(nf[:, 0] - fx[:, 0]).max() > 0.1            # the others are not


def test_uncentered_is_clipped_range(golden_io):
    s, phi = golden_io["scans"][-1:], golden_io["phi"]
    raw = scans_to_cutout(s, phi, centered=False)
    cen = scans_to_cutout(s, phi)
    r = s[-1][:, None]
    assert np.all(raw[:, 0] >= (r - 0.5) - 1e-6) and np.all(raw[:, 0] <= (r + 0.5) + 1e-6)
    np.testing.assert_allclose((raw[:, 0] - r) / 0.5, cen[:, 0], atol=1e-5)
    # the centre sample of an odd cutout is the point itself
    mid = scans_to_cutout(s, phi, centered=False, num_points=55, area_mode=False)[:, 0, 27]
    np.testing.assert_allclose(mid, s[-1], atol=1e-4)


def test_padding_outside_the_scan():
    phi = np.deg2rad(np.arange(-30, 30.5, 0.5))
    scans = np.full((1, phi.size), 5.0, np.float32)
    ct = scans_to_cutout(scans, phi, centered=False, area_mode=False)
    # the first beam's window reaches beyond the scan: left half padded (clipped to s + D)
    assert np.all(ct[0, 0, :20] == np.float32(5.5))
    assert np.all(ct[60, 0, 20:36] == np.float32(5.0))


def test_window_wraps_at_plus_minus_pi():
    # a 360 deg scan: the window of the last beam continues at the first beams (angle wrap)
    n = 720
    inc = 2 * np.pi / n
    phi = -np.pi + inc * np.arange(n)
    scans = np.full((1, n), 3.0, np.float32)
    scans[0, :3] = 2.8                                        # an object just past +pi
    ct = scans_to_cutout(scans, phi, area_mode=False)
    # the right half of the last beam's window wraps to beams 0, 1, ...: the object shows there
    np.testing.assert_allclose(ct[-1, 0, 29:32], -0.4, atol=1e-5)
    assert np.all(ct[-1, 0, :28] == 0.0) and np.all(ct[-1, 0, 34:] == 0.0)
    # a sample between the last and the first beam is outside the index range: padded (clipped to +1)
    assert ct[-1, 0, 28] == 1.0
    np.testing.assert_allclose(ct[0, 0, :27], 0.4, atol=1e-5)  # beam 0 sees the end of the scan
    np.testing.assert_allclose(scans_to_cutout_torch(scans, phi, area_mode=False).numpy(), ct, atol=ATOL)


@pytest.mark.parametrize("name", CASES)
def test_torch_matches_numpy(golden_io, name):
    scans, phi, kw = _golden_cases(golden_io)[name]
    got = scans_to_cutout_torch(torch.from_numpy(scans), torch.from_numpy(phi), **kw)
    assert got.dtype == torch.float32 and tuple(got.shape) == golden_io[name].shape
    np.testing.assert_allclose(got.numpy(), scans_to_cutout(scans, phi, **kw), rtol=0, atol=ATOL)
    assert_cutouts_match_golden(got.numpy(), golden_io[name])


def test_torch_batch_has_one_area_factor_per_element(golden_io):
    pair = golden_io["edge_pair_scans"]
    batch = np.stack([golden_io["scans"][:2], pair, golden_io["scans"][8:]])  # (3, 2, 450); only `pair` has s_area > 3
    got = scans_to_cutout_torch(torch.from_numpy(batch), torch.from_numpy(golden_io["phi"]), stride=2)
    assert tuple(got.shape) == (3, 225, 2, 56)
    for b in range(3):
        np.testing.assert_allclose(got[b].numpy(), scans_to_cutout(batch[b], golden_io["phi"], stride=2), rtol=0, atol=ATOL)


def test_torch_non_fixed_and_float64_scans(golden_io):
    s = golden_io["scans"][5:].astype(np.float64)
    got = scans_to_cutout_torch(torch.from_numpy(s), golden_io["phi"], fixed=False, num_points=40)
    np.testing.assert_allclose(got.numpy(), scans_to_cutout(s, golden_io["phi"], fixed=False, num_points=40),
                               rtol=0, atol=ATOL)


@pytest.mark.parametrize("field,value", [
    ("window_width", 0.0), ("window_depth", -1.0), ("num_points", 1), ("num_points", 5.0),
    ("stride", 0), ("padding_value", float("nan")), ("area_mode", 1), ("window_width", "1"),
])
def test_config_validation(field, value):
    with pytest.raises(ValueError, match=field):
        CutoutConfig(**{field: value})


def test_bad_inputs(golden_io):
    with pytest.raises(ValueError, match="unknown option"):
        scans_to_cutout(golden_io["scans"], golden_io["phi"], num_cutout_pts=56)
    with pytest.raises(ValueError, match="phi"):
        scans_to_cutout(golden_io["scans"], golden_io["phi"][:-1])
    with pytest.raises(ValueError, match="scans"):
        scans_to_cutout(golden_io["scans"][0], golden_io["phi"])
    with pytest.raises(ValueError, match="config"):
        scans_to_cutout(golden_io["scans"], golden_io["phi"], {"stride": 2})
    bad = golden_io["scans"].copy()
    bad[3, 17] = np.nan
    with pytest.raises(ValueError, match=r"scans\[3, 17\] = .*nan"):
        scans_to_cutout(bad, golden_io["phi"])
    with pytest.raises(ValueError, match="increase"):
        scans_to_cutout(golden_io["scans"], golden_io["phi"][::-1])
    with pytest.raises(ValueError, match="finite"):
        scans_to_cutout_torch(torch.from_numpy(bad), golden_io["phi"])
    with pytest.raises(ValueError, match=r"\(T, N\)"):
        scans_to_cutout_torch(torch.zeros(5), golden_io["phi"])


def test_import_is_torch_free():
    code = "import detector.nets.cutout, sys; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
