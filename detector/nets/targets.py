"""Training targets of the DROW / DR-SPAAM detectors (numpy only).

Every scan point within the label radius of an annotation is a positive; its regression target is
the offset from the point to that annotation's centre, expressed in the point's own *canonical*
frame. Both conventions were established by reproducing the published implementation's targets
bit for bit (``tests/golden/golden_io.npz``: ``oracle_target_cls`` / ``oracle_target_reg``):

* Assignment: a point goes to the annotation that minimises ``distance - radius`` over all
  annotations with ``distance < radius`` (strictly). With one radius (persons only) that is simply
  the nearest annotation; with several classes a large wheelchair radius can win over a slightly
  nearer person. Ties between annotations go to the first one in the order wheelchairs, walkers,
  persons (the order of the published code); a point exactly on a circle is negative.
* Offset: for a point at ``(r_n, phi_n)`` and a centre at ``(r_d, phi_d)``,
  ``dx = r_d sin(phi_d - phi_n)`` (sideways, positive to the left of the ray) and
  ``dy = r_d cos(phi_d - phi_n) - r_n`` (along the ray, positive away from the scanner); i.e. the
  centre rotated by ``-phi_n`` into the ray's frame, minus the point, with the two components
  stored (lateral, radial). Negative points get ``(0, 0)`` and class 0. Points are not treated
  specially by range (a 0 m or a 29.99 m "no return" point is classified like any other).
* Classes: ``person_only=True`` (the DR-SPAAM default) uses only the persons, class 1; walking
  aids and wheelchairs are then simply background, as in the published code. With
  ``person_only=False`` the classes follow the DROW code: wheelchair 1, walker 2, person 3
  (``DROW_LABELS``), each class with its own radius (0.6, 0.4, 0.35 m).

The targets of a left-right flipped scan (beam order reversed, annotation angles negated, symmetric
``phi``) are the flipped targets: class order reversed, ``reg[::-1] * (-1, 1)`` (:func:`flip_targets`).
"""
from __future__ import annotations

import numpy as np

__all__ = ["regression_targets", "flip_targets", "DROW_LABELS", "PERSON_ONLY_LABEL"]

#: class ids for ``person_only=False`` (the DROW code's convention)
DROW_LABELS = {"wheelchair": 1, "walker": 2, "person": 3}
#: class id of a person for ``person_only=True``
PERSON_ONLY_LABEL = 1


def _as_rphi(a, what: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 2), dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"regression_targets: {what} must have shape (k, 2) of (r, phi), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"regression_targets: {what} holds a non-finite value: {arr[~np.isfinite(arr).all(1)][0]}")
    return arr


def regression_targets(
    scan,
    phi,
    persons_rphi,
    walkers_rphi=(),
    wheelchairs_rphi=(),
    radius_person: float = 0.35,
    radius_walker: float = 0.4,
    radius_wheelchair: float = 0.6,
    person_only: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-point class and offset targets of one scan.

    Args:
        scan: (N,) ranges (any float dtype; computed in float64).
        phi: (N,) beam angles, radians.
        persons_rphi, walkers_rphi, wheelchairs_rphi: (k, 2) annotation centres as (r, phi).
        radius_*: label radii, metres.
        person_only: see the module docstring.

    Returns:
        ``target_cls`` (N,) int64 and ``target_reg`` (N, 2) float32 (lateral, radial offset).
    """
    scan = np.asarray(scan, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    if scan.ndim != 1 or phi.shape != scan.shape:
        raise ValueError(f"regression_targets: scan {scan.shape} and phi {phi.shape} must both be (N,)")
    n = scan.shape[0]
    groups = [(_as_rphi(persons_rphi, "persons_rphi"), radius_person, PERSON_ONLY_LABEL)]
    if not person_only:
        # the DROW code's order: wheelchairs, walkers, persons (decides ties)
        groups = [
            (_as_rphi(wheelchairs_rphi, "wheelchairs_rphi"), radius_wheelchair, DROW_LABELS["wheelchair"]),
            (_as_rphi(walkers_rphi, "walkers_rphi"), radius_walker, DROW_LABELS["walker"]),
            (groups[0][0], radius_person, DROW_LABELS["person"]),
        ]
    dets = np.concatenate([g[0] for g in groups], axis=0)
    radii = np.concatenate([np.full(len(g[0]), g[1], dtype=np.float64) for g in groups])
    labels = np.concatenate([np.full(len(g[0]), g[2], dtype=np.int64) for g in groups])

    target_cls = np.zeros(n, dtype=np.int64)
    target_reg = np.zeros((n, 2), dtype=np.float32)
    if len(dets) == 0:
        return target_cls, target_reg

    px, py = scan * np.cos(phi), scan * np.sin(phi)
    dx_, dy_ = dets[:, 0] * np.cos(dets[:, 1]), dets[:, 0] * np.sin(dets[:, 1])
    excess = np.hypot(px[:, None] - dx_[None, :], py[:, None] - dy_[None, :]) - radii[None, :]   # (N, K)
    best = np.argmin(excess, axis=1)                       # first minimum: the tie order above
    pos = excess[np.arange(n), best] < 0.0                 # strictly inside
    k = best[pos]
    target_cls[pos] = labels[k]
    dphi = dets[k, 1] - phi[pos]
    target_reg[pos, 0] = dets[k, 0] * np.sin(dphi)
    target_reg[pos, 1] = dets[k, 0] * np.cos(dphi) - scan[pos]
    return target_cls, target_reg


def flip_targets(target_cls: np.ndarray, target_reg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The targets of the left-right flipped scan: beams reversed and the lateral offset negated.

    Exact (equal to recomputing the targets from the flipped scan and annotations) when ``phi`` is
    exactly antisymmetric, ``phi[::-1] == -phi``, as :func:`detector.data.drow.laser_phi` is.
    """
    cls = np.ascontiguousarray(np.asarray(target_cls)[::-1])
    reg = np.array(np.asarray(target_reg)[::-1], dtype=np.float32, copy=True)
    reg[:, 0] = -reg[:, 0]
    return cls, reg
