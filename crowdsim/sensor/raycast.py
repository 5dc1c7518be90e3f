"""Exact, vectorised float64 raycasting against static segments and moving circles (pure geometry, numpy only).

The laser is simulated here rather than with pymunk queries: pymunk sees one state of the world at a
time, while a time-skewed sweep needs every beam to see the world at its own instant (STACK.md, section 2).
pymunk's ``segment_query_first`` stays the test oracle (``tests/crowdsim/sensor/test_raycast.py``).

Two entry points share one implementation:

- :func:`cast_rays`: ``B`` independent rays, each with its own origin, direction and time;
- :func:`cast_spots`: ``N`` beams of ``K`` rays each (the sub-rays across one beam spot, at fixed angular
  offsets from the beam's direction), the rays of a beam sharing its origin and time. The scanner's
  the echo model runs the same code: the broad phase and the gathering are done once per beam, not per ray.

Algorithm
---------
1. Broad phase (angular). All rays of one call are assumed to leave from near one point (the scanner
   during one sweep; the result is exact anyway, only slower, if they do not). Around a reference
   origin ``o_ref`` (the centre of the origins' bounding box) every primitive gets the interval of
   directions under which any ray could see it:

   - a circle becomes the disc that contains it at every ray time of the call, grown by ``d_o``, the
     largest distance of a ray origin from ``o_ref`` (a ray from ``o`` hitting a disc is a ray from
     ``o_ref`` hitting that disc shifted by ``o_ref - o``); its interval is ``bearing +- asin(R / dist)``;
   - a segment is grown the same way into a capsule of radius ``d_o``. The tangent rays from ``o_ref`` to
     a capsule touch one of its two end discs, so its interval runs from the outer tangent of one end
     disc to the outer tangent of the other, the way the segment itself lies (a segment subtends less
     than pi from any point off it); the end discs' half-widths are bounded by ``asin(d_o / dist)``
     with ``dist`` the distance from ``o_ref`` to the segment.

   Primitives that contain ``o_ref`` once grown see every ray; those farther than ``max_range`` see none.
   Beam angles (relative to the middle beam) are sorted once (a scanner sweep already is). An interval,
   widened by the spot's half-width, becomes a run of sorted positions found with ``searchsorted`` in the
   angles repeated over two turns, which handles the wrap-around at +-pi without special cases; runs
   become (beam, primitive) candidate pairs with ``repeat``/``cumsum``. The intervals carry a 1e-9 rad
   margin: the broad phase never drops a hit, it only saves work (``broad_phase=False`` tests all pairs
   and gives the same hits and the same distances to within a few ulps: numpy's SIMD loops may round
   one product differently depending on its position in the array).
2. Narrow phase, float64, per candidate pair, in the beam's own frame (points are multiplied by the
   conjugate of the unit direction, as complex numbers, so the beam runs along the positive real axis;
   a sub-ray's frame is one more fixed turn):

   - segment ``a``-``b``: the ray meets it iff the two ends lie on opposite sides of the ray's line (or
     one on it), ``cross(d, a) cross(d, b) <= 0``, at the distance ``s = cross(a, b) / cross(d, b - a)``
     if that is not negative. A ray parallel to the segment misses it, also when colinear.
   - circle at its position at the ray's time, ``c + v dt``: with ``z = (c + v dt - o) conj(d)`` the hit is
     at ``s = Re z - sqrt(r^2 - (Im z)^2)``; the absolute error is a few ulps of the range (no
     cancellation that matters at 1e-9 m). ``s > 0`` holds exactly when the circle is ahead and does not
     contain the origin: a circle that contains the ray's origin is ignored (a laser inside an object
     cannot see it; pymunk instead reports a hit at alpha 0 there, STACK.md gotcha 4).
3. Reduction: the nearest hit per ray with ``np.minimum.at``; exact ties (a ray through the shared
   corner of two walls) go to the lowest primitive index; a nearest hit beyond ``max_range`` is none.

Everything is computed on complex128 views of the ``(n, 2)`` float64 inputs (no copies): one gather or
one arithmetic call then handles both coordinates. The cost of a scan is mostly the number of numpy
calls (about 100, a few microseconds each), not the number of pairs; see ``benchmarks/perf_sim.py``.
"""
from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi
_ANGLE_MARGIN = 1e-9     # rad: keeps the broad phase conservative against rounding in atan2/asin
_DIST_MARGIN = 1e-9      # m
_EMPTY_I = np.zeros(0, dtype=np.int64)


def polygon_edges(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The closed edges of a polygon as segments: ``(V, 2)`` vertices -> ``(a, b)``, each ``(V, 2)`` float64."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 2:
        raise ValueError(f"polygon_edges: vertices must have shape (V>=2, 2), got {v.shape}")
    return v.copy(), np.roll(v, -1, axis=0)


# --- input handling --------------------------------------------------------------------------------
def _cplx(name: str, x: np.ndarray, n: int | None = None) -> np.ndarray:
    """(n, 2) float64 -> (n,) complex128 view (a copy only if the input is not C-contiguous float64)."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or (n is not None and a.shape[0] != n):
        want = f"({n}, 2)" if n is not None else "(n, 2)"
        raise ValueError(f"crowdsim.sensor.raycast: {name} must have shape {want}, got {a.shape}")
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    return a.view(np.complex128).reshape(a.shape[0])


def _real1(name: str, x: np.ndarray, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"crowdsim.sensor.raycast: {name} must have shape ({n},), got {a.shape}")
    return a


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angles into [-pi, pi] (either end may occur; ``%`` on floats is three times slower)."""
    return a - TWO_PI * np.rint(a * (1.0 / TWO_PI))   # (np.round(x) with 0 decimals is rint)


def _check_max_range(max_range: float) -> float:
    if not (isinstance(max_range, (int, float, np.floating, np.integer)) and max_range > 0
            and math.isfinite(max_range)):
        raise ValueError(f"crowdsim.sensor.raycast: max_range must be a positive finite number, got {max_range!r}")
    return float(max_range)


# --- public API ------------------------------------------------------------------------------------
def cast_rays(origins: np.ndarray, directions: np.ndarray, beam_dt: np.ndarray,
              seg_a: np.ndarray, seg_b: np.ndarray,
              circ_center: np.ndarray, circ_velocity: np.ndarray, circ_radius: np.ndarray,
              max_range: float, *, ray_angles: np.ndarray | None = None,
              broad_phase: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of each ray within ``max_range``.

    Args:
        origins: (B, 2) float64 ray starts (world frame).
        directions: (B, 2) float64 unit directions (``t`` is a distance only if they are unit).
        beam_dt: (B,) float64 time of each ray relative to the reference time of ``circ_center``:
            ray ``j`` sees circle ``k`` at ``circ_center[k] + circ_velocity[k] * beam_dt[j]``.
        seg_a, seg_b: (S, 2) float64 segment end points (static).
        circ_center, circ_velocity: (C, 2) float64; circ_radius: (C,) float64, positive.
        max_range: hits farther than this are ignored.
        ray_angles: optional (B,) float64 ``atan2`` of ``directions`` (any multiple of 2 pi added): saves
            computing it when the caller has it. It must be consistent with ``directions``.
        broad_phase: False tests every (ray, primitive) pair (for tests): the same hits, the same
            distances to a few ulps.

    Returns:
        t: (B,) float64 distance to the nearest hit, ``inf`` where nothing is hit within ``max_range``.
        hit: (B,) int64 index of what was hit: ``0..S-1`` segments, ``S..S+C-1`` circles, ``-1`` none.
    """
    o = _cplx("origins", origins)
    B = o.shape[0]
    d = _cplx("directions", directions, B)
    if ray_angles is not None:
        ray_angles = _real1("ray_angles", ray_angles, B)
    t, hit = _cast(o, d, None, _real1("beam_dt", beam_dt, B), ray_angles,
                   seg_a, seg_b, circ_center, circ_velocity, circ_radius, max_range, broad_phase)
    return t.reshape(B), hit.reshape(B)


def cast_spots(origins: np.ndarray, directions: np.ndarray, beam_dt: np.ndarray,
               seg_a: np.ndarray, seg_b: np.ndarray,
               circ_center: np.ndarray, circ_velocity: np.ndarray, circ_radius: np.ndarray,
               max_range: float, *, offsets: np.ndarray, beam_angles: np.ndarray | None = None,
               broad_phase: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hits of ``N`` beams of ``K`` rays each: the sub-rays across each beam's spot.

    Ray ``k`` of beam ``j`` leaves from ``origins[j]`` at time ``beam_dt[j]`` in the direction
    ``directions[j]`` turned by ``offsets[k]`` (counter-clockwise), i.e. ``d_jk = d_j * exp(1j offsets[k])``
    as complex numbers; that is how the directions are computed here, and tests should use the same form.

    Args:
        origins: (N, 2) float64; directions: (N, 2) float64 unit; beam_dt: (N,) float64: per beam, as in
            :func:`cast_rays`.
        offsets: (K,) float64 angles of the sub-rays relative to the beam direction, |offset| < pi / 2.
        beam_angles: optional (N,) float64 ``atan2`` of ``directions`` (any multiple of 2 pi added).
        Other arguments as in :func:`cast_rays`.

    Returns:
        t: (N, K) float64 distances (``inf``: no hit); hit: (N, K) int64 indices as in :func:`cast_rays`.
    """
    o = _cplx("origins", origins)
    N = o.shape[0]
    d = _cplx("directions", directions, N)
    off = np.asarray(offsets, dtype=np.float64)
    if off.ndim != 1 or off.size < 1 or not np.all(np.abs(off) < 0.5 * math.pi):
        raise ValueError(f"crowdsim.sensor.raycast: offsets must be a (K>=1,) array of angles within +-pi/2, got {off!r}")
    if beam_angles is not None:
        beam_angles = _real1("beam_angles", beam_angles, N)
    return _cast(o, d, off, _real1("beam_dt", beam_dt, N), beam_angles,
                 seg_a, seg_b, circ_center, circ_velocity, circ_radius, max_range, broad_phase)


# --- implementation --------------------------------------------------------------------------------
def _prims(seg_a, seg_b, circ_center, circ_velocity, circ_radius):
    """Validated complex views of the primitives: sa, sb (S,), cc, cv (C,) complex; cr (C,) float."""
    sa = _cplx("seg_a", seg_a)
    sb = _cplx("seg_b", seg_b, sa.shape[0])
    cc = _cplx("circ_center", circ_center)
    C = cc.shape[0]
    return sa, sb, cc, _cplx("circ_velocity", circ_velocity, C), _real1("circ_radius", circ_radius, C)


def _cast(o, d, off, dt, ang, seg_a, seg_b, circ_center, circ_velocity, circ_radius, max_range, broad_phase):
    """Validate the primitives, then :func:`raycast_prepared`."""
    sa, sb, cc, cv, cr = _prims(seg_a, seg_b, circ_center, circ_velocity, circ_radius)
    return raycast_prepared(o, d, None if off is None else prepare_subrays(off), dt, ang, sa, sb, cc, cv, cr,
                   _check_max_range(max_range), broad_phase)


def prepare_subrays(offsets: np.ndarray) -> tuple[np.ndarray, float]:
    """``(turn, halfwidth)`` of sub-ray offsets for :func:`raycast_prepared`: ``exp(-1j offsets)`` as a (K, 1)
    column (it turns a point from the beam's frame into each sub-ray's) and the largest |offset|; computed
    once by callers that reuse them across calls (the scanner, per spec)."""
    off = np.asarray(offsets, dtype=np.float64)
    turn = np.empty((off.shape[0], 1), dtype=np.complex128)
    turn.real = np.cos(off)[:, None]
    turn.imag = -np.sin(off)[:, None]
    return turn, float(np.max(np.abs(off)))


def raycast_prepared(o, d, sub, dt, ang, sa, sb, cc, cv, cr, max_range, broad_phase=True, hint=None,
                     incidence=False):
    """The raycaster's entry point for inputs that are already validated (complex views), as the scanner
    calls it every scan: (N, K) views ``(t, hit)`` of (K, N) arrays, and with ``incidence`` also ``cos``, the
    ``|cos|`` of the angle between each ray and the normal of the surface it hit (0 where it hit nothing).
    No argument is checked here.

    o (N,) complex origins, d (N,) complex unit directions, dt (N,), ang (N,) beam angles or None;
    sub: :func:`prepare_subrays` of the K sub-ray offsets, or None (K = 1). ``hint``: optional tuple for the
    broad phase from a caller that knows it (the scanner), as :func:`_sweep_hint` computes it: ``rel``
    (N,) non-decreasing within [-pi, pi] (``perm`` None) or sorted with ``perm`` the order,
    ``rel = ang - a_ref`` modulo 2 pi, ``|o - o_ref| <= d_o`` for every origin, ``dt_lo <= dt <= dt_hi``.
    """
    N = d.shape[0]
    S = sa.shape[0]
    C = cc.shape[0]
    K, halfwidth = (1, 0.0) if sub is None else (sub[0].shape[0], sub[1])
    cv_any = _any_c(cv)
    if N == 0 or S + C == 0:
        beams = prims = _EMPTY_I
        n_seg = 0
    elif broad_phase:
        if hint is None:
            hint = _sweep_hint(o, np.angle(d) if ang is None else ang, dt)
        beams, prims, n_seg = _candidate_pairs(hint, halfwidth, dt, sa, sb, cc, cv, cr, max_range, cv_any)
    else:
        beams = np.tile(np.arange(N, dtype=np.int64), S + C)
        prims = np.repeat(np.arange(S + C, dtype=np.int64), N)
        n_seg = N * S
    out = _narrow(o, np.conj(d), dt, beams, prims, n_seg, sa, sb, cc, cv, cr, max_range, sub, N,
                  cv_any and np.count_nonzero(dt) > 0, incidence)
    # (K, N) layout, returned as (N, K) views: reductions over each beam's sub-rays run along
    # contiguous memory
    return tuple(a.reshape(K, N).T for a in out)


def _any_c(z: np.ndarray) -> bool:
    """``np.any`` of a contiguous complex array, through its float64 view.

    (``np.count_nonzero`` rather than ``.any()`` here and below: numpy's reductions cost about 2 us a call on
    small arrays, ``count_nonzero`` a quarter of that, and a scan makes several such tests.)"""
    return np.count_nonzero(z.view(np.float64)) > 0


def _narrow(o, cd, dt, beams, prims, n_seg, sa, sb, cc, cv, cr, max_range, sub, N, moving, incidence=False):
    """Narrow phase and reduction over candidate pairs: flat (K N,) ``t`` and ``hit`` (and with ``incidence``
    ``cos``), ray k of beam j at k N + j; the first ``n_seg`` pairs are those of segments. ``cd``: conjugated
    unit directions (multiplying by them turns into the beam's frame). ``moving``: whether any circle moves
    and any ray time is not zero (the caller's to compute; a false value skips moving the circles).

    Incidence comes from what the narrow phase has anyway: for a segment ``|cross(d, b - a)| / |b - a|``,
    for a circle ``sqrt(r^2 - b^2) / r`` with ``b`` the ray's distance from its centre."""
    S = sa.shape[0]
    K = 1 if sub is None else sub[0].shape[0]
    # turns into each sub-ray's frame as a (K, 1) column: the (K, n) arrays below keep the pairs
    # along the contiguous axis (an inner axis of length K would make numpy loop per pair). A single
    # sub-ray is cast along the beam itself, its offset not applied (the scanner never passes one)
    turn = sub[0] if K > 1 else None
    t_out = np.empty(K * N)
    t_out.fill(np.inf)
    hit_out = np.empty(K * N, dtype=np.int64)
    hit_out.fill(-1)
    n = beams.shape[0]
    cos_out = None
    if incidence:
        cos_out = np.zeros(K * N)
    if n == 0:
        return (t_out, hit_out) if cos_out is None else (t_out, hit_out, cos_out)

    # Distances and hit flags go to flat buffers: the segments' (K, n_seg) block first, then the circles'
    # (K, n_c), both contiguous; within each ray the pairs stay in increasing primitive order (the
    # candidate pairs are primitive-major, segments first), which the reduction's tie rule relies on.
    n_c = n - n_seg
    cut = K * n_seg
    dist = np.empty(K * n)
    ok = np.empty(K * n, dtype=bool)
    geo = np.empty(K * n) if incidence else None     # |cos| of the incidence at every pair
    with np.errstate(divide="ignore", invalid="ignore"):
        if n_seg:
            _narrow_segments(o, cd, beams[:n_seg], prims[:n_seg], sa, sb, turn, dist[:cut].reshape(K, n_seg),
                             ok[:cut].reshape(K, n_seg), None if geo is None else geo[:cut].reshape(K, n_seg))
        if n_c:
            _narrow_circles(o, cd, dt, beams[n_seg:], prims[n_seg:] - S, cc, cv, cr, moving, turn,
                            dist[cut:].reshape(K, n_c), ok[cut:].reshape(K, n_c),
                            None if geo is None else geo[cut:].reshape(K, n_c))
    ray, prim = _pair_rays(beams, prims, n_seg, K, N)
    _reduce(t_out, hit_out, ok, dist, ray, prim, max_range, geo, cos_out, S)
    return (t_out, hit_out) if cos_out is None else (t_out, hit_out, cos_out)


def _narrow_segments(o, cd, jb, kp, sa, sb, turn, dist, ok, geo):
    """Segment pairs (beam ``jb``, segment ``kp``) of :func:`_narrow`, written into its (K, n_seg) views
    ``dist`` (distance along the ray), ``ok`` (hit flag) and ``geo`` (incidence, or None).

    In the beam's frame the ray is the positive real axis, so a cross product with its direction is just
    an imaginary part; a sub-ray costs one more complex multiply by its fixed turn."""
    rot = cd[jb]
    za = (sa[kp] - o[jb]) * rot                 # segment start a in the beam frame
    w = (sb - sa)[kp] * rot                     # segment vector b - a in the beam frame
    ax, ay, wx, wy = za.real, za.imag, w.real, w.imag
    cab = ax * wy - ay * wx                     # cross(a, b) = cross(a, b - a)
    if turn is not None:                        # cross(d_k, a) and cross(d_k, b - a) per sub-ray
        ca = (za * turn).imag
        den = (w * turn).imag
    else:
        ca, den = ay, wy
    # the ray meets the segment iff its ends lie on opposite sides of it (or one on it):
    # cross(d, a) cross(d, b) <= 0; then at distance cross(a, b) / cross(d, b - a)
    s = np.divide(cab, den, out=dist)
    okb = np.less_equal(ca * (ca + den), 0.0, out=ok)
    okb &= s >= 0.0                             # (the range limit is applied after the reduction)
    if geo is not None:                         # |cross(d, b - a)| / |b - a|
        np.divide(np.abs(den), np.abs(w), out=geo)   # |w| = |b - a|


def _narrow_circles(o, cd, dt, jb, kp, cc, cv, cr, moving, turn, dist, ok, geo):
    """Circle pairs (beam ``jb``, circle ``kp``, counted from 0) of :func:`_narrow`, into its (K, n_c) views
    ``dist``, ``ok`` and ``geo`` (or None), as :func:`_narrow_segments`.

    The circle is placed at the beam's own time before turning into its frame: that is what makes a
    time-skewed sweep exact (each beam sees the crowd where it is when that beam fires)."""
    f = cc[kp] - o[jb]
    if moving:                                  # moving circles: where they are at the beam's time
        f += cv[kp] * dt[jb]
    z = f * cd[jb]                              # circle centre in the beam frame
    rk = cr[kp]
    if turn is not None:                        # along and across each sub-ray
        zk = z * turn
        along, perp = zk.real, zk.imag
    else:
        along, perp = z.real, z.imag
    half_chord = np.sqrt(rk * rk - perp * perp)
    s = np.subtract(along, half_chord, out=dist)
    # s > 0: ahead and the origin outside; nan (the line misses the circle) fails
    np.greater(s, 0.0, out=ok)
    if geo is not None:                         # cos = sqrt(r^2 - b^2) / r
        np.divide(half_chord, rk, out=geo)


def _pair_rays(beams, prims, n_seg, K, N):
    """``(ray, prim)``: the ray (k N + j) and the primitive of every flat position of :func:`_narrow`'s
    buffers, for the reduction. With one ray per beam they are the candidate pairs themselves; with K
    sub-rays each pair is repeated per sub-ray in the same segments-then-circles block layout."""
    if K == 1:
        return beams, prims
    n = beams.shape[0]
    n_c = n - n_seg
    cut = K * n_seg
    kN = (_arange(K) * N)[:, None]
    ray = np.empty(K * n, dtype=np.int64)
    prim = np.empty(K * n, dtype=np.int64)
    if n_seg:
        np.add(beams[:n_seg], kN, out=ray[:cut].reshape(K, n_seg))
        prim[:cut].reshape(K, n_seg)[...] = prims[:n_seg]
    if n_c:
        np.add(beams[n_seg:], kN, out=ray[cut:].reshape(K, n_c))
        prim[cut:].reshape(K, n_c)[...] = prims[n_seg:]
    return ray, prim


def _reduce(t_out, hit_out, ok, dist, ray, prim, max_range, geo=None, cos_out=None, S=0):
    """Nearest hit per ray, in place on flat ``t_out`` / ``hit_out`` (inf / -1 on entry): ``ok``, ``dist``,
    ``ray``, ``prim`` (flat, one entry per (sub-ray, pair) position) flag, measure and name the candidates
    (``dist`` is overwritten). Exact ties go to the lowest primitive index: each ray's positions must come
    in non-decreasing primitive order. With ``geo``, ``cos_out`` (0 on entry) gets the winner's incidence
    (``geo`` as :func:`_narrow` fills it; primitives from ``S`` on are circles)."""
    # Non-hits become inf and take part (cheaper than compacting the hits first): they never beat a hit,
    # and a ray left at inf is reset to "no hit" below whatever they wrote.
    np.putmask(dist, ~ok, np.inf)                       # (putmask: a third of copyto's cost here)
    np.minimum.at(t_out, ray, dist)
    # Among exact ties the lowest primitive comes first in each ray's run: write the winners in reverse
    # so that it is the last write (numpy keeps the last of repeated indices).
    w = (dist == t_out[ray]).nonzero()[0][::-1]
    rw = ray[w]
    hit_out[rw] = prim[w]
    if cos_out is not None:
        cos_out[rw] = geo[w]                            # the same reversed order: each ray keeps its winner's
    far = t_out > max_range                             # the nearest hit is out of range: none in range
    if np.count_nonzero(far):
        t_out[far] = np.inf
        hit_out[far] = -1
        if cos_out is not None:
            cos_out[far] = 0.0


def _sweep_hint(o, ang, dt):
    """``(o_ref, d_o, a_ref, rel, perm, dt_lo, dt_hi)`` for the broad phase from origins, beam angles (any
    order) and beam times."""
    N = o.shape[0]
    ox, oy = o.real, o.imag
    x0, x1, y0, y1 = float(ox.min()), float(ox.max()), float(oy.min()), float(oy.max())
    o_ref = complex(0.5 * (x0 + x1), 0.5 * (y0 + y1))
    d_o = 0.5 * math.hypot(x1 - x0, y1 - y0)            # bounds |o - o_ref| for every origin
    a_ref = float(ang[N // 2])
    rel = _wrap(ang - a_ref)
    perm = None
    if N > 1 and not np.all(rel[1:] >= rel[:-1]):
        perm = np.argsort(rel, kind="stable")
        rel = rel[perm]
    return o_ref, d_o, a_ref, rel, perm, float(dt.min()), float(dt.max())


def _candidate_pairs(hint, halfwidth, dt, sa, sb, cc, cv, cr, max_range, cv_any):
    """Broad phase: (beam, primitive) pairs that may hit, primitive-major (segments first, then circles).

    ``hint`` as :func:`_sweep_hint` returns it; ``halfwidth``: largest angle of a beam's sub-rays from
    its direction. Returns ``(beams, prims, n_seg)``: two int64 arrays of equal length, ``prims``
    non-decreasing (segments ``0..S-1``, circles ``S..S+C-1``), and how many of the pairs are segments'.
    Every actual hit is among them.
    ``cv_any``: whether any circle moves (computed when None).
    """
    o_ref, d_o, a_ref, rel, perm, dt_lo, dt_hi = hint
    N = rel.shape[0]
    S = sa.shape[0]
    C = cc.shape[0]
    M = S + C
    d_o = d_o + _DIST_MARGIN
    ext = np.empty(2 * N)
    ext[:N] = rel
    np.add(rel, TWO_PI, out=ext[N:])

    # Every primitive as a capsule pa-pb of radius rho around o_ref (circles: pa == pb), written in place
    # into one buffer each (segments first)
    pa = np.empty(M, dtype=np.complex128)
    pb = np.empty(M, dtype=np.complex128)
    rho = np.empty(M)
    if S:
        np.subtract(sa, o_ref, out=pa[:S])
        np.subtract(sb, o_ref, out=pb[:S])
        rho[:S] = d_o
    if C:
        pc = np.subtract(cc, o_ref, out=pa[S:])
        rho_c = np.add(cr, d_o, out=rho[S:])
        if dt_hi > dt_lo and cv_any:
            # the disc that holds the circle during the sweep
            if dt_hi + dt_lo != 0.0:
                pc += cv * (0.5 * (dt_lo + dt_hi))
            rho_c += np.abs(cv) * (0.5 * (dt_hi - dt_lo))
        pb[S:] = pc
    e = pa - pb                                          # (this way round, u needs no negation)
    ee = np.abs(e) ** 2
    u = (pa * np.conj(e)).real / (ee + 1e-300)           # the point of the segment nearest o_ref: pa - u e
    np.maximum(u, 0.0, out=u)                            # clip to [0, 1] (nan cannot occur: ee + 1e-300 > 0)
    np.minimum(u, 1.0, out=u)
    dist = np.abs(pa - u * e)                           # distance from o_ref to the segment
    beta = np.arctan2(pa.imag, pa.real) - a_ref
    q = pb * np.conj(pa)                                # pb's direction relative to pa's: the segment's own
    delta = np.arctan2(q.imag, q.real)                  # extent, in (-pi, pi] (0 for circles, pa == pb)
    # half-width of the end discs' tangents; dist <= |pa|, |pb| makes it conservative for both ends
    hw = np.arcsin(np.minimum(rho / dist, 1.0)) + (halfwidth + _ANGLE_MARGIN)
    lo = beta + np.minimum(delta, 0.0) - hw
    hi = beta + np.maximum(delta, 0.0) + hw             # (a run longer than N beams is capped below)

    # Shift each interval to start in [-pi, pi): it then ends below 3 pi, inside `ext`.
    shift = TWO_PI * np.floor((lo + math.pi) * (1.0 / TWO_PI))
    # (array methods rather than np.* functions: a microsecond less dispatch each, and a scan makes many calls)
    start = ext.searchsorted(lo - shift, "left")
    count = np.minimum(ext.searchsorted(hi - shift, "right") - start, N)
    full = dist <= rho                                   # o_ref inside the capsule: every beam
    if np.count_nonzero(full):
        start = np.where(full, 0, start)
        count = np.where(full, N, count)
    count *= dist - rho <= max_range                     # beyond the range: no beam

    ends = count.cumsum()
    total = int(ends[-1])
    if total == 0:
        return _EMPTY_I, _EMPTY_I, 0
    n_seg = int(ends[S - 1]) if S else 0
    prims = _arange(M).repeat(count)
    first = ends - count                                 # where each primitive's run begins in the pair list
    pos = _arange(total) + (start - first).repeat(count)
    if perm is None:
        return _twice_arange(N)[pos], prims, n_seg
    return np.concatenate([perm, perm])[pos], prims, n_seg


_ARANGE = np.arange(1 << 14, dtype=np.int64)
_ARANGE.flags.writeable = False


def _arange(n: int) -> np.ndarray:
    """``np.arange(n)`` as int64, a read-only view of a cached array for small n."""
    return _ARANGE[:n] if n <= _ARANGE.shape[0] else np.arange(n, dtype=np.int64)


_TWICE: dict[int, np.ndarray] = {}


def _twice_arange(n: int) -> np.ndarray:
    """``[0..n-1, 0..n-1]``, cached (read-only): maps positions in the doubled angle list to beams."""
    a = _TWICE.get(n)
    if a is None:
        a = np.concatenate([np.arange(n, dtype=np.int64)] * 2)
        a.flags.writeable = False
        if len(_TWICE) < 64:
            _TWICE[n] = a
    return a
