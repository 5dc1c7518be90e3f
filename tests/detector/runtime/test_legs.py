"""detector.runtime.legs, the training-free leg detector, against closed-form scenes (tests/helpers/closed_forms.py ray casts):
an isolated pair of legs is found at its centre; a wall corner, a pillar and a flat wall are not persons."""
from __future__ import annotations

import math

import numpy as np
import pytest

from closed_forms import ray_circle, ray_segment
from detector.data.drow import laser_phi
from detector.runtime.legs import SEARCH_SPACE, LegDetector, LegParams, make_detector

PHI = laser_phi(450)
NO_RETURN = 29.96
SHIN = 0.055                     # m, radius of a bare shin at 37 cm (SPEC section 4: 10.5-12 cm across)


def cast(circles=(), segments=(), quantize=False) -> np.ndarray:
    """Exact ranges of the DROW scanner at the origin: circles ((x, y), r) and segments (a, b)."""
    o = np.zeros(2)
    out = np.full(PHI.size, NO_RETURN)
    for k, a in enumerate(PHI):
        d = np.array([math.cos(a), math.sin(a)])
        hits = [ray_circle(o, d, c, r) for c, r in circles] + [ray_segment(o, d, p, q) for p, q in segments]
        best = min(hits, default=math.inf)
        if best < 29.95:
            out[k] = round(best, 2) if quantize else best
    return out


def legs_at(center, heading: float, gap: float = 0.2):
    """Two shins ``gap`` apart (centre to centre) across ``heading``, centred on ``center``."""
    c = np.asarray(center, float)
    side = np.array([-math.sin(heading), math.cos(heading)]) * gap / 2
    return [(c + side, SHIN), (c - side, SHIN)]


BACK_WALL = [((9.0, -12.0), (9.0, 12.0))]


@pytest.mark.parametrize("center, heading, gap", [((1.5, 0.0), 0.0, 0.2), ((3.0, 1.0), 0.7, 0.25),
                                                  ((5.0, -2.0), -0.3, 0.3), ((2.0, -1.5), -0.3, 0.15),
                                                  ((7.0, 0.5), 0.2, 0.3)])
@pytest.mark.parametrize("quantize", [False, True])
def test_an_isolated_pair_of_legs_is_detected_at_its_centre(center, heading, gap, quantize):
    scan = cast(legs_at(center, heading, gap), BACK_WALL, quantize)
    xy, scores = LegDetector(PHI)(scan)
    assert len(xy) >= 1
    best = int(np.argmax(scores))
    err = float(np.hypot(*(xy[best] - center)))
    assert err < 0.05, f"best detection {xy[best]} is {err:.3f} m from the pair's centre {center}"
    assert np.all(np.hypot(*(xy - np.asarray(center)).T)[scores >= 0.5 * scores[best]] < 0.3)   # no rival


def test_one_leg_half_hiding_the_other_is_still_a_person():
    """Legs one behind the other along the ray (the far one mostly hidden): the near leg alone is seen, and the
    centre estimate is off by up to half the gap (measured 6 cm for a 15 cm gap), not within 5 cm."""
    xy, scores = LegDetector(PHI)(cast(legs_at((2.0, -1.5), 1.2, 0.15), BACK_WALL))
    best = int(np.argmax(scores))
    assert np.hypot(*(xy[best] - (2.0, -1.5))) < 0.1


def test_a_room_corner_gives_no_detection():
    corner = [((4.0, -6.0), (4.0, 2.5)), ((4.0, 2.5), (-3.0, 2.5))]        # concave, seen from inside
    for quantize in (False, True):
        xy, _ = LegDetector(PHI)(cast(segments=corner, quantize=quantize))
        assert len(xy) == 0, xy


def test_an_outer_wall_corner_gives_no_detection():
    block = [((3.0, -0.5), (3.0, 0.8)), ((3.0, -0.5), (4.5, -0.5))]      # the corner of a block, pointing at us
    xy, _ = LegDetector(PHI)(cast(segments=block + BACK_WALL))
    assert len(xy) == 0, xy


@pytest.mark.parametrize("radius, distance", [(0.2, 2.0), (0.25, 3.0), (0.4, 5.0)])
def test_a_pillar_gives_no_detection(radius, distance):
    xy, _ = LegDetector(PHI)(cast([((distance, 0.4), radius)], BACK_WALL))
    assert len(xy) == 0, xy


def test_a_flat_wall_and_an_empty_scan_give_nothing():
    det = LegDetector(PHI)
    assert len(det(cast(segments=[((2.5, -8.0), (2.5, 8.0))]))[0]) == 0
    xy, sc = det(np.full(450, NO_RETURN))
    assert xy.shape == (0, 2) and sc.shape == (0,)


def test_stateless_protocol_and_batched_call():
    det = make_detector(beam_angles=PHI, scan_period=0.08)
    scans = [cast(legs_at((2.0 + k, 0.3), 0.2 * k), BACK_WALL) for k in range(3)]
    alone = [det(s) for s in scans]
    det.reset()
    det.observe(scans[0])
    batched = det.detect_streams(np.stack(scans), np.arange(3), np.ones(3, bool), np.array([True, False, True]))
    assert batched[1] is None
    for k in (0, 2):
        np.testing.assert_array_equal(batched[k][0], alone[k][0])
        np.testing.assert_array_equal(batched[k][1], alone[k][1])
    with pytest.raises(ValueError, match=r"shape \(449,\)"):
        det(np.zeros(449))


def test_params_are_checked_and_every_tuned_field_exists():
    fields = LegParams().to_dict()
    assert set(SEARCH_SPACE) <= set(fields)
    for k, (lo, hi) in SEARCH_SPACE.items():
        assert lo <= fields[k] <= hi, f"default {k} = {fields[k]} outside its search range {lo, hi}"
    with pytest.raises(TypeError, match="LegParams: field jump_distance = True: must be a number"):
        LegParams(jump_distance=True)
    with pytest.raises(ValueError, match="LegParams: field nms_radius = 0.0: must be > 0"):
        LegParams(nms_radius=0.0)
    with pytest.raises(ValueError, match="max_leg_width"):
        LegParams(max_leg_width=0.5, max_blob_width=0.4)
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['nope'\]"):
        make_detector(beam_angles=PHI, scan_period=0.08, nope=1)
    assert make_detector(beam_angles=PHI, scan_period=0.08, pair_distance=0.4).params.pair_distance == 0.4


def test_perf_legs_measures_both_detectors(one_torch_thread):
    from benchmarks.perf_legs import measure

    r = measure(num_scans=10, rounds=1, warmup=0)
    assert r["legs_scans_per_s"] > 0 and r["drow3_scans_per_s"] > 0 and r["scans"] == 10
