"""Training targets: the golden reference targets, conventions, classes, and the left-right flip."""
from __future__ import annotations

import numpy as np
import pytest

from detector.data.drow import laser_phi
from detector.nets.targets import DROW_LABELS, flip_targets, regression_targets
from testpaths import GOLDEN

GOLDEN_IO = GOLDEN / "golden_io.npz"


def to_rphi(xy: np.ndarray) -> np.ndarray:
    return np.stack([np.hypot(xy[:, 0], xy[:, 1]), np.arctan2(xy[:, 1], xy[:, 0])], axis=1)


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN_IO) as z:
        return {k: z[k] for k in ("scans", "phi", "persons_xy", "oracle_target_cls", "oracle_target_reg")}


def test_matches_golden_targets(golden):
    cls, reg = regression_targets(golden["scans"][9], golden["phi"], to_rphi(golden["persons_xy"][9]))
    assert cls.dtype == np.int64 and cls.shape == (450,)
    assert reg.dtype == np.float32 and reg.shape == (450, 2)
    np.testing.assert_array_equal(cls, golden["oracle_target_cls"])
    np.testing.assert_allclose(reg, golden["oracle_target_reg"], rtol=0, atol=1e-6)
    assert (cls == 1).sum() == 38  # the golden case is not trivial


def test_golden_with_own_phi_and_other_classes_ignored(golden):
    """laser_phi differs from the published linspace by <= 2.2e-16; person_only ignores walkers/wheelchairs."""
    scan, persons = golden["scans"][9], to_rphi(golden["persons_xy"][9])
    assert np.abs(laser_phi(450) - golden["phi"]).max() < 1e-15
    cls, reg = regression_targets(scan, laser_phi(450), persons, walkers_rphi=persons[:2] + [0.05, 0.0],
                                  wheelchairs_rphi=persons[2:3])
    np.testing.assert_array_equal(cls, golden["oracle_target_cls"])
    np.testing.assert_allclose(reg, golden["oracle_target_reg"], rtol=0, atol=1e-6)


def test_offset_convention_hand_example():
    # point at (2, 0); centre at x=2.1, y=0.2: lateral +0.2 (left of the ray), radial +0.1 (farther)
    # the same geometry rotated by +90 deg: point at (0, 2), centre at (-0.2, 2.1)
    scan = np.array([2.0, 2.0])
    phi = np.array([0.0, np.pi / 2])
    persons = to_rphi(np.array([[2.1, 0.2], [-0.2, 2.1]]))
    cls, reg = regression_targets(scan, phi, persons)
    np.testing.assert_array_equal(cls, [1, 1])
    np.testing.assert_allclose(reg, [[0.2, 0.1], [0.2, 0.1]], atol=1e-7)


def test_negatives_and_empty():
    scan = np.array([1.0, 5.0, 29.99, 0.0])
    phi = np.array([0.0, 0.1, 0.2, 0.3])
    cls, reg = regression_targets(scan, phi, np.zeros((0, 2)))
    assert not cls.any() and not reg.any()
    cls, reg = regression_targets(scan, phi, [])
    assert not cls.any() and not reg.any()
    cls, reg = regression_targets(scan, phi, [[1.1, 0.0]])
    np.testing.assert_array_equal(cls, [1, 0, 0, 0])
    assert not reg[1:].any()


def test_radius_is_strict():
    scan, phi = np.array([1.0]), np.array([0.0])
    assert regression_targets(scan, phi, [[1.5, 0.0]], radius_person=0.5)[0][0] == 0
    assert regression_targets(scan, phi, [[1.5, 0.0]], radius_person=0.5000001)[0][0] == 1


def test_nearest_annotation_wins():
    phi = np.array([0.0, 0.0])
    scan = np.array([1.0, 1.2])
    persons = [[1.3, 0.0], [0.9, 0.0]]  # point 0 nearest to the 2nd, point 1 to the 1st
    cls, reg = regression_targets(scan, phi, persons)
    np.testing.assert_array_equal(cls, [1, 1])
    np.testing.assert_allclose(reg[:, 1], [0.9 - 1.0, 1.3 - 1.2], atol=1e-7)


def test_all_classes_drow_labels_and_radii():
    scan = np.array([1.0, 3.0, 5.0, 7.5])
    phi = np.zeros(4)
    persons, walkers, wcs = [[1.3, 0.0]], [[3.38, 0.0]], [[5.55, 0.0]]
    cls, _ = regression_targets(scan, phi, persons, walkers, wcs, person_only=False)
    np.testing.assert_array_equal(cls, [DROW_LABELS["person"], DROW_LABELS["walker"], DROW_LABELS["wheelchair"], 0])
    assert DROW_LABELS == {"wheelchair": 1, "walker": 2, "person": 3}
    cls, _ = regression_targets(scan, phi, persons, walkers, wcs, person_only=True)
    np.testing.assert_array_equal(cls, [1, 0, 0, 0])
    # assignment by distance minus radius: the wheelchair (0.3 from its 0.6 circle's centre) beats
    # a person 0.25 away (0.1 inside its 0.35 circle)
    cls, reg = regression_targets(np.array([2.0]), np.zeros(1), [[2.25, 0.0]], [], [[1.7, 0.0]], person_only=False)
    assert cls[0] == DROW_LABELS["wheelchair"]
    np.testing.assert_allclose(reg[0], [0.0, -0.3], atol=1e-7)


def test_bad_input():
    with pytest.raises(ValueError, match="phi"):
        regression_targets(np.ones(3), np.ones(4), [])
    with pytest.raises(ValueError, match="persons_rphi"):
        regression_targets(np.ones(3), np.ones(3), [[1.0, 2.0, 3.0]])
    with pytest.raises(ValueError, match="non-finite"):
        regression_targets(np.ones(3), np.ones(3), [[np.nan, 0.0]])


@pytest.mark.parametrize("person_only", [True, False])
def test_flip_targets_equal_targets_of_flipped_scan(golden, person_only):
    phi = laser_phi(450)
    assert np.array_equal(phi[::-1], -phi)
    scan = golden["scans"][9]
    persons = to_rphi(golden["persons_xy"][9])
    walkers, wcs = persons[:2] + [0.1, 0.02], persons[3:] + [0.2, -0.03]
    flip = lambda a: a * [1.0, -1.0]  # noqa: E731
    cls, reg = regression_targets(scan, phi, persons, walkers, wcs, person_only=person_only)
    fcls, freg = regression_targets(scan[::-1], phi, flip(persons), flip(walkers), flip(wcs), person_only=person_only)
    ecls, ereg = flip_targets(cls, reg)
    assert cls.any()
    np.testing.assert_array_equal(fcls, ecls)
    np.testing.assert_array_equal(freg, ereg)   # exact with an antisymmetric phi
    # with the published (1-ulp asymmetric) phi it still agrees far below float32 precision
    gcls, greg = regression_targets(scan[::-1], golden["phi"], flip(persons), flip(walkers), flip(wcs),
                                    person_only=person_only)
    np.testing.assert_array_equal(gcls, ecls)
    np.testing.assert_allclose(greg, ereg, rtol=0, atol=1e-6)
