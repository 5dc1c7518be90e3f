"""How much of each agent's legs the scan could not see because something nearer was in the way.

For every agent, the beams that *would* hit one of its two leg circles if it stood alone in the world
(a ray from the laser's origin along the beam's direction, the legs as they stand at the scan's reference
time); of those, the share that something else blocked: another agent's leg nearer along the same ray, or
a detected echo (a wall, furniture, another agent) nearer than the leg. A beam that reached the leg but
brought no echo back (dark trousers, a glancing angle) is not occluded: the leg was in sight, the sensor
just did not see it (``GroundTruth.beam_return`` says why).

The bench bins recall by this share (:mod:`benchmarks.bench.breakdown`); ``crowdsim-generate`` writes it into
the label sidecar as ``agent_occluded``. The legs move by up to a few centimetres during the 80 ms sweep, so
for beams that graze a leg's edge the share is approximate; the margin :data:`IN_FRONT` keeps the legs' own
echoes from counting as something in front of them.
"""
from __future__ import annotations

import numpy as np

__all__ = ["IN_FRONT", "leg_entry_ranges", "occluded_share"]

#: a surface counts as in front of a leg when it is this much nearer along the beam (m): more than the
#: echo's range rounding and the legs' motion along the beam during one beam's time (1.5 m/s x 1 ms)
IN_FRONT = 0.02


def leg_entry_ranges(legs: np.ndarray, leg_radii: np.ndarray, beam_angles: np.ndarray) -> np.ndarray:
    """``(P, N)`` float64: the range at which beam ``n``'s ray enters the nearer of agent ``p``'s two leg circles
    (``inf`` where it misses both).

    Args:
        legs: ``(P, 2, 2)`` leg centres in the laser frame (x forward, y left), metres.
        leg_radii: ``(P, 2)`` their radii, metres.
        beam_angles: ``(N,)`` beam directions in the laser frame, radians.
    """
    u = np.stack([np.cos(beam_angles), np.sin(beam_angles)], axis=1)              # (N, 2)
    c = np.asarray(legs, np.float64)                                                # (P, 2, 2)
    along = c @ u.T                                                                 # (P, 2, N) projection
    perp2 = (c * c).sum(axis=2)[..., None] - along ** 2                             # squared miss distance
    rho2 = np.asarray(leg_radii, np.float64)[..., None] ** 2
    inside = rho2 - perp2
    entry = along - np.sqrt(np.maximum(inside, 0.0))
    hit = (inside >= 0.0) & (along > 0.0)
    return np.where(hit, np.maximum(entry, 0.0), np.inf).min(axis=1)               # (P, N)


def occluded_share(ids: np.ndarray, legs: np.ndarray, leg_radii: np.ndarray, beam_angles: np.ndarray,
                   beam_object: np.ndarray, exact_ranges: np.ndarray, max_range: float) -> np.ndarray:
    """``(P,)`` float64: for each agent, the share of the beams that would hit its legs (within ``max_range``) that
    something nearer blocked (see the module docstring); NaN for an agent no beam would hit.

    Args:
        ids: ``(P,)`` agent ids (``GroundTruth.ids``), the values of ``beam_object``.
        legs, leg_radii: ``GroundTruth.legs`` ``(P, 2, 2)`` and ``GroundTruth.leg_radii`` ``(P, 2)``.
        beam_angles: ``(N,)`` the scanner's beam directions.
        beam_object: ``(N,)`` the agent each beam's detected echo came from (``NO_OBJECT`` otherwise).
        exact_ranges: ``(N,)`` that echo's true range (the scanner's ``no_return`` value where none).
        max_range: the scanner's maximum range; legs farther along a beam are out of sight anyway.
    """
    ids = np.asarray(ids, np.int64)
    if ids.size == 0:
        return np.zeros(0, np.float64)
    entry = leg_entry_ranges(legs, leg_radii, beam_angles)                          # (P, N)
    would = entry <= max_range
    nearest_other = np.full_like(entry, np.inf)
    if ids.size > 1:                         # the nearest leg of any *other* agent on each beam
        order = np.sort(entry, axis=0)
        first, second = order[0], order[1]
        nearest_other = np.where(entry == first[None], second[None], first[None])
    echo = np.asarray(exact_ranges, np.float64)[None, :]
    echo_other = np.asarray(beam_object, np.int64)[None, :] != ids[:, None]
    blocked = (nearest_other < entry - IN_FRONT) | (echo_other & (echo < entry - IN_FRONT))
    n_would = would.sum(axis=1)
    share = (blocked & would).sum(axis=1) / np.maximum(n_would, 1)
    return np.where(n_would > 0, share, np.nan)
