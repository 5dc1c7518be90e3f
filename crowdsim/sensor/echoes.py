"""The S300's echo model: what one beam returns, from the rays cast across its spot (numpy only).

The S300 is a pulsed time-of-flight scanner (SPEC section 3, REALISM.md). One beam's spot (full angle
``ScannerSpec.beam_divergence``) is sampled by ``K = ScannerSpec.spot_rays`` rays at the centres of K equal
slices, each carrying ``1/K`` of the pulse (a top-hat spot; the middle ray is the beam's centre ray). Each ray
that meets a surface sends back the power of a Lambertian reflector,

    p_k = (1/K) * reflectivity_k * cos(incidence_k) / t_k^2

(the radar equation for an extended diffuse target; Kashani et al. 2015, "A review of LiDAR radiometric
processing"), in units where a surface filling the spot at normal incidence with reflectivity
``reference_reflectivity`` at ``reference_range`` returns exactly the detection threshold.

Echoes. The returns of the K rays arrive as pulses at their ranges. Pulses closer in range than
``echo_separation`` overlap into one echo, whose detected range is the power-weighted mean of theirs (the
centroid of the summed pulse); pulses further apart are separate echoes. The receiver reports the first
(nearest) echo whose power, times the beam's pulse-to-pulse fluctuation ``F`` (log-normal, ``ln F ~
N(0, detection_sigma^2)``: speckle and receiver noise), reaches the threshold; if none does, the beam
returns nothing. So a spot straddling a leg and the wall 3 m behind returns the leg or the wall, never a
point in between; an edge with a small gap returns a range between the two surfaces; a dark or far surface,
or one seen at a glancing angle, returns nothing near its range limit, by chance.

A spot whose rays all lie on one surface reports its centre ray's exact range (an oblique surface spreads
the pulse symmetrically about it; :func:`crowdsim.sensor.measurement.measure` takes that case before the echoes), so
with one ray per spot, or a spot on one surface, the range is the geometric one to the last bit; the echoes
of a spot across surfaces report their power-weighted ranges.
"""
from __future__ import annotations

import numpy as np

__all__ = ["detection_threshold", "spot_power", "resolve_spots", "ANY_LIGHT"]


def detection_threshold(reference_reflectivity: float, reference_range: float) -> float:
    """The received power (in the units of :func:`spot_power`) detected with probability 1/2."""
    return reference_reflectivity / (reference_range * reference_range)


def spot_power(t: np.ndarray, reflectivity: np.ndarray, cos_inc: np.ndarray) -> np.ndarray:
    """Power of every ray of a spot, ``(n, K)``: ``(1/K) rho cos / t^2``, 0 where a ray hit nothing (t inf,
    reflectivity and cos finite there: the quotient is exactly 0)."""
    p = reflectivity * cos_inc
    p /= t * t
    p *= 1.0 / t.shape[1]
    return p


def resolve_spots(t: np.ndarray, hit: np.ndarray, power: np.ndarray, separation: float,
                  threshold: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The echo each of ``n`` spots reports: see the module docstring.

    Args:
        t: ``(n, K)`` float64 range of each ray (inf: nothing hit).
        hit: ``(n, K)`` int64 primitive each ray hit (-1: nothing).
        power: ``(n, K)`` float64 from :func:`spot_power` (0 where nothing was hit).
        separation: echoes closer in range than this overlap into one, m.
        threshold: ``(n,)`` float64 power an echo needs to be detected (the threshold over the beam's ``F``),
            positive (:data:`ANY_LIGHT` detects every echo that returns any light).

    Returns:
        ``range (n,)`` of the reported echo (inf: none), ``label (n,)`` int64 the primitive that gave most of
        its power (-1: none), ``detected (n,)`` bool.
    """
    n, K = t.shape
    nk = n * K
    # the rays of every spot in range order, flat: spot j's rays at j K .. j K + K - 1 (misses, inf, last)
    order = t.argsort(axis=1, kind="stable")
    order += _offsets(n, K)
    flat = order.ravel()
    ts, hs, ps = t.ravel()[flat], hit.ravel()[flat], power.ravel()[flat]
    # echoes: runs of rays whose ranges follow each other within `separation` (a miss has no power and
    # only ever follows a hit: it joins no echo's power); an echo starts at each spot's first ray and after
    # each larger gap
    tf = np.minimum(ts, _FAR)                                           # finite: no inf - inf below
    start = np.empty(nk, dtype=bool)
    np.greater(tf[1:] - tf[:-1], separation, out=start[1:])
    start[::K] = True
    starts = start.nonzero()[0]
    spot = starts // K                                                  # the spot of every echo
    e_power = np.add.reduceat(ps, starts)
    e_moment = np.add.reduceat(ps * tf, starts)
    found = e_power >= threshold[spot]                                   # (threshold > 0: some light)
    # the nearest detected echo of each spot: echoes come in range order, so the first found per spot
    first = np.empty(n, dtype=np.int64)
    first.fill(-1)
    f = found.nonzero()[0][::-1]
    first[spot[f]] = f                                                  # (repeated indices: the last write wins)
    detected = first >= 0
    e = first[detected]
    rng = np.empty(n)
    rng.fill(np.inf)
    rng[detected] = e_moment[e] / e_power[e]
    # the label: the ray of the echo with the most power (its nearest such ray when tied: the sort is
    # stable and the rays of an echo come in range order), the first of its echo after sorting by
    # (echo, -power)
    echo_of_ray = start.cumsum()
    by_power = np.lexsort((-ps, echo_of_ray))
    label = np.empty(n, dtype=np.int64)
    label.fill(-1)
    label[detected] = hs[by_power[starts[e]]]
    return rng, label, detected


_FAR = 1e30       # stands for a miss's infinite range where ranges are subtracted
#: the smallest positive power: as a threshold, every echo that returns any light is detected
ANY_LIGHT = 5e-324
_OFFSETS: dict[tuple[int, int], np.ndarray] = {}


def _offsets(n: int, K: int) -> np.ndarray:
    """``[[0], [K], [2K], ...]`` (n, 1) int64, cached."""
    a = _OFFSETS.get((n, K))
    if a is None:
        a = np.arange(0, n * K, K, dtype=np.int64)[:, None]
        a.flags.writeable = False
        if len(_OFFSETS) < 512:
            _OFFSETS[(n, K)] = a
    return a
