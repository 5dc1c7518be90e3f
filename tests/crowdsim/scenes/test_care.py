"""crowdsim.scenes.care: the care-home presets (care_aisle, care_dayroom, care_junction), built through
make_scenario and generated through crowdsim-generate. Oracles: what DROW's recordings show (REALISM.md), as
bounds over 12 seeds of each preset (about as many walking-aid users as walking people, a few pedestrians, and
in half the seeds or more a robot that stands, glass and a map that reaches beyond the scanner's 30 m); a
segment-intersection test written here for the outlines; and, on the README's seed-2024 data set, the
REALISM.md definitions of the mean valid reading and of the no-return shares next to annotated objects and
elsewhere, computed here beam by beam (which crowdsim-stats must reproduce) and compared with DROW v2's 5.07 m
and 8.29 % against 12.66 %."""
import math

import numpy as np
import pytest

from crowdsim.scenes.presets import make_scenario

CARE = ("care_aisle", "care_dayroom", "care_junction")


def test_care_presets_look_like_drow():
    """DROW's scenes: under one pedestrian and about one wheelchair or walker user per scan, a robot that
    mostly stands; corridors that run beyond the scanner's 30 m and glass."""
    from detector.data.labels import AgentClass
    for name in CARE:
        classes, parked, glass, far = [], 0, 0, 0
        for seed in range(12):
            s = make_scenario(name, seed)
            classes += [p.agent_class for p in s.pedestrians]
            parked += s.robot.controller == "parked" or s.robot.dwell > 0
            m = s.map.build(dict((mm.name, mm) for mm in s.materials))
            glass += len(m.glass_segments[0]) > 0
            lo, hi = np.asarray(m.bounds[:2]), np.asarray(m.bounds[2:])
            far += float(np.hypot(*(hi - lo))) > 30.0
        aid = sum(c != AgentClass.PERSON for c in classes)
        assert 0.6 <= aid / (len(classes) - aid) <= 1.6, name           # about as many aid users as walkers
        assert len(classes) / 12 <= 6, name
        assert glass >= 6 and far >= 6 and parked >= 6, name


def _crossings(poly: np.ndarray) -> list[tuple[int, int]]:
    """Pairs of non-adjacent edges of a closed polygon that touch or cross (a simple polygon has none)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    n = len(poly)

    def side(p, q, r):
        cross = (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])
        return np.sign(cross)

    out = []
    for i in range(n):
        j = np.arange(i + 2, n - (i == 0))
        if not j.size:
            continue
        s1, s2 = side(a[i], b[i], a[j]), side(a[i], b[i], b[j])
        s3, s4 = side(a[j], b[j], a[i]), side(a[j], b[j], b[i])
        bad = (s1 * s2 <= 0) & (s3 * s4 <= 0) & ~((s1 == 0) & (s2 == 0) & (s3 == 0) & (s4 == 0))
        for k in j[(s1 == 0) & (s2 == 0)]:        # colinear edges: overlapping, or apart on one line
            u = b[i] - a[i]
            t = sorted(((a[k] - a[i]) @ u / (u @ u), (b[k] - a[i]) @ u / (u @ u)))
            bad[k - i - 2] = t[1] >= 0 and t[0] <= 1
        out += [(i, int(k)) for k in j[bad]]
    return out


def test_the_outlines_are_simple_polygons_with_the_robot_and_people_inside():
    """Rooms off corridors, lounges and halls never overlap one another (the outline of every layout is a
    simple polygon), and the robot and everyone start in free space."""
    for name in CARE:
        for seed in range(12):
            s = make_scenario(name, seed)
            poly = np.asarray(s.map.boundary, dtype=np.float64)
            assert _crossings(poly) == [], (name, seed)
            m = s.map.build(dict((mm.name, mm) for mm in s.materials))
            starts = np.array([s.robot.start[:2]] + [p.start for p in s.pedestrians])
            assert m.contains_point(starts, clearance=0.2).all(), (name, seed)


@pytest.fixture(scope="module")
def readme_2024(tmp_path_factory):
    """The README's data set ``crowdsim-generate OUT --recordings 6 --scans 500 --seed 2024`` (about 5 s)."""
    from crowdsim.generate import GenerateConfig, generate
    out = tmp_path_factory.mktemp("care") / "ds"
    generate(out, GenerateConfig(recordings=6, scans=500, seed=2024), progress=False, say=lambda msg: None)
    return out


def _by_hand(root):
    """REALISM.md's mean valid reading and invalid shares near annotated objects / elsewhere, beam by beam:
    ``(valid sum, valid count, near invalid, near beams, elsewhere invalid, elsewhere beams)``."""
    from detector.data import drow
    v_sum = v_n = 0.0
    counts = np.zeros(4, dtype=np.int64)
    for csv in sorted(root.glob("*/*.bag.csv")):
        rec = drow.read_recording(csv)
        r = rec.scans.astype(np.float64)
        valid = (r > 0) & (r < 29.95)
        v_sum += float(r[valid].sum())
        v_n += int(valid.sum())
        phi = drow.laser_phi(r.shape[1])
        row = {int(s): k for k, s in enumerate(rec.seqs)}
        for a, seq in enumerate(rec.annotated_seqs):
            near = np.zeros(r.shape[1], dtype=bool)
            for kind in (rec.persons, rec.walkers, rec.wheelchairs):
                for rho, ang in kind[a]:
                    if rho <= 0.5:
                        near[:] = True
                    else:
                        near |= np.abs(phi - ang) <= math.asin(0.5 / rho)
            bad = ~valid[row[int(seq)]]
            counts += [int((bad & near).sum()), int(near.sum()), int((bad & ~near).sum()), int((~near).sum())]
    return v_sum, v_n, *counts.tolist()


def test_valid_readings_reach_as_far_as_in_drow(readme_2024):
    """Issue 23: the care scenes' rooms are large and open enough that valid readings average about DROW's
    5.07 m (measured: 5.19 m; the first care scenes gave 3.45 m), and crowdsim-stats says the same."""
    from crowdsim import stats
    v_sum, v_n, *_ = _by_hand(readme_2024)
    s = stats.dataset_stats([readme_2024]).summary()
    assert s["mean_valid_reading_m"] == pytest.approx(v_sum / v_n, rel=1e-9)
    assert 4.6 <= s["mean_valid_reading_m"] <= 5.8
    assert 2.8 <= s["sd_valid_reading_m"] <= 4.5                     # DROW: 3.54 m; measured 3.68 m
    assert 0.09 <= s["invalid_share"] <= 0.16                        # DROW: 11.98 %; measured 13.1 %


def test_no_returns_are_rarer_next_to_annotated_objects(readme_2024):
    """Issue 23: as in DROW (8.29 % next to annotated objects against 12.66 % elsewhere), beams next to
    people and their aids miss less often than the others (measured: 9.84 % against 13.47 %; the first care
    scenes gave 11.64 % against 8.97 %: people in corridors seen against the far, glancing walls), and
    crowdsim-stats counts the same beams."""
    from crowdsim import stats
    _, _, near_bad, near_n, else_bad, else_n = _by_hand(readme_2024)
    acc = stats.dataset_stats([readme_2024])
    assert (acc.near_invalid, acc.near_beams, acc.else_invalid, acc.else_beams) == (near_bad, near_n, else_bad, else_n)
    near, elsewhere = near_bad / near_n, else_bad / else_n
    assert near < 0.85 * elsewhere
    assert 0.05 <= near <= 0.12 and 0.09 <= elsewhere <= 0.17
