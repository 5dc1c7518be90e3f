"""Crowd motion: the Helbing-Molnar social force model, vectorised over all pedestrians, and path planning.

Social force (Helbing and Molnar, "Social force model for pedestrian dynamics", Phys. Rev. E 51, 1995),
SPEC section 4, per pedestrian ``a`` (all quantities per unit mass, m/s^2):

- driving term ``(v0_a e_a - v_a) / tau`` toward the current target (``e_a`` the unit direction);
- repulsion from every other pedestrian and from the robot, ``-grad V(b)``, ``V(b) = V0 exp(-b / sigma)``,
  with the elliptical distance ``2 b = sqrt((|r| + |r - s e_b|)^2 - s^2)`` (``r = x_a - x_b``,
  ``s = |v_b| step_time``), weighted by 1 inside the field of view (200 deg around ``e_a``) and by 0.5
  outside it;
- repulsion from every wall segment and pillar, ``-grad U``, ``U = U0 exp(-d / R)`` with ``d`` the distance to
  the nearest point of that segment (or pillar surface);
- optional group cohesion: a pull of ``group_strength * (|c - x| - group_radius)`` toward the centroid ``c`` of
  the walking members of the same group when farther than ``group_radius``;
- the resulting velocity is clipped to ``vmax_factor * v0_a``.

Distances are between centres, as in the paper. Agents larger than a person (walker and wheelchair users)
use the gap beyond their extra size (``size_excess`` = collider radius - ``nominal_radius``), so that a
wheelchair keeps the clearance a person would.

Standing people have no goal but an anchor: their driving term pulls them back to it (at most
``standing_speed``); they ignore other pedestrians' social repulsion (a group chatting does not spread
apart), but still feel the robot and the walls, and their pymunk collider is pushed by contact.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SocialForceParams:
    """Parameters of the social force model (SPEC section 4 defaults). SI units."""

    v0: float = 2.1                  # V0, m^2/s^2: strength of the pedestrian-pedestrian potential
    sigma: float = 0.3               # m: its range
    u0: float = 10.0                 # U0, m^2/s^2: strength of the wall potential
    r: float = 0.2                   # R, m: its range
    fov_deg: float = 200.0           # field of view (full angle) inside which repulsion counts fully
    outside_weight: float = 0.5      # weight of repulsion from behind
    tau: float = 0.5                 # s, relaxation time of the driving term
    vmax_factor: float = 1.3         # speed limit = vmax_factor * preferred speed
    step_time: float = 0.4           # s: the other's step s_b = |v_b| step_time in the elliptical potential
    robot_weight: float = 2.5        # the robot repels like a pedestrian times this: people give a robot a wider berth
    group_strength: float = 2.0      # 1/s^2: cohesion pull per metre beyond group_radius
    group_radius: float = 0.6        # m
    standing_speed: float = 0.4      # m/s: the fastest a standing person walks back to their anchor
    nominal_radius: float = 0.25     # m: size of a person for whom centre distances apply unchanged
    arrival_radius: float = 0.5      # m: a waypoint counts as reached within this distance
    stuck_time: float = 12.0         # s without getting 0.5 m closer to the target -> give it up

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ValueError(f"social.{f.name} = {v!r}: must be a finite number")
            if v < 0:
                raise ValueError(f"social.{f.name} = {v!r}: must not be negative")
        for name in ("sigma", "r", "tau", "vmax_factor", "fov_deg", "arrival_radius", "stuck_time"):
            if getattr(self, name) <= 0:
                raise ValueError(f"social.{name} = {getattr(self, name)!r}: must be positive")
        if self.fov_deg > 360:
            raise ValueError(f"social.fov_deg = {self.fov_deg!r}: must be at most 360")


def _pair_repulsion(p: SocialForceParams, px, py, ox, oy, ovx, ovy, extra, geometry: list | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration on each of P agents from each of Q others, x and y parts (P,Q): ``-grad V(b)``.

    px, py (P,); ox, oy, ovx, ovy (Q,) positions and velocities of the others; extra (P,Q) size excess
    of the pair (subtracted from the centre distance, floored at 5 cm). Components rather than (P,Q,2)
    arrays: this is the hot loop of the crowd (about half the cost per element). ``geometry``: a list that
    receives ``(rx, ry, |r|)`` (P,Q), for callers that need them too.
    """
    rx = px[:, None] - ox[None, :]                      # from the other to me
    ry = py[:, None] - oy[None, :]
    rn = np.sqrt(rx * rx + ry * ry)
    if geometry is not None:
        geometry[:] = (rx, ry, rn)
    inv = 1.0 / np.maximum(rn, 1e-12)
    a = np.maximum(rn - extra, 0.05)
    sc = a * inv
    qx = ovx * p.step_time                              # the other's step s e_b
    qy = ovy * p.step_time
    s2 = (qx * qx + qy * qy)[None, :]
    rqx = rx * sc - qx[None, :]
    rqy = ry * sc - qy[None, :]
    c = np.sqrt(rqx * rqx + rqy * rqy)
    ac = a + c
    b = 0.5 * np.sqrt(np.maximum(ac * ac - s2, 1e-12))
    coef = (p.v0 / p.sigma) * np.exp(-b / p.sigma) * ac / (4.0 * b)   # |dV/db| * (a + c) / (4 b)
    invc = 1.0 / np.maximum(c, 1e-12)
    ux, uy = rx * inv, ry * inv                         # r^
    gx, gy = ux + rqx * invc, uy + rqy * invc           # (4 b / (a + c)) d b / d r_eff
    # chain rule through r_eff = r^ (|r| - extra): the radial part passes, the tangential part scales by sc
    gr = gx * ux + gy * uy
    gx = gr * ux + sc * (gx - gr * ux)
    gy = gr * uy + sc * (gy - gr * uy)
    return coef * gx, coef * gy


def driving_accelerations(p: SocialForceParams, pos: np.ndarray, vel: np.ndarray, target: np.ndarray,
                          speed: np.ndarray, walking: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The driving term ``(v_desired - v) / tau``, (P,2), and the desired directions ``e`` (P,2).

    Walking: ``v_desired = speed * e`` toward the target; standing: toward the anchor at
    ``min(standing_speed, distance / tau)``, so a standing person settles on the anchor.
    """
    tx, ty = target[:, 0] - pos[:, 0], target[:, 1] - pos[:, 1]
    dist = np.sqrt(tx * tx + ty * ty)
    inv = 1.0 / np.maximum(dist, 1e-12)
    ex, ey = tx * inv, ty * inv
    vd = np.where(walking, speed, np.minimum(p.standing_speed, dist / p.tau))
    acc = np.stack([(ex * vd - vel[:, 0]) / p.tau, (ey * vd - vel[:, 1]) / p.tau], axis=1)
    return acc, np.stack([ex, ey], axis=1)


def social_accelerations(p: SocialForceParams, pos: np.ndarray, vel: np.ndarray, target: np.ndarray,
                         speed: np.ndarray, walking: np.ndarray, size_excess: np.ndarray, group: np.ndarray,
                         seg_a: np.ndarray, seg_b: np.ndarray, pillars: np.ndarray,
                         robot_pos: np.ndarray | None = None, robot_vel: np.ndarray | None = None,
                         robot_excess: float = 0.0) -> np.ndarray:
    """The whole social-force acceleration of every pedestrian, (P,2) float64: driving + interactions.

    pos, vel, target: (P,2); speed: (P,) preferred speed; walking: (P,) bool (False: standing at ``target``);
    size_excess: (P,); group: (P,) int64 (-1: alone); seg_a, seg_b: (S,2) walls; pillars: (K,3) (x, y, r);
    robot_pos/robot_vel: (2,) or None.
    """
    if len(pos) == 0:
        return np.zeros((0, 2))
    drive, e = driving_accelerations(p, pos, vel, target, speed, walking)
    return drive + interaction_accelerations(p, pos, vel, e, walking, size_excess, group, seg_a, seg_b, pillars,
                                             robot_pos, robot_vel, robot_excess)


def interaction_accelerations(p: SocialForceParams, pos: np.ndarray, vel: np.ndarray, e: np.ndarray,
                              walking: np.ndarray, size_excess: np.ndarray, group: np.ndarray,
                              seg_a: np.ndarray, seg_b: np.ndarray, pillars: np.ndarray,
                              robot_pos: np.ndarray | None = None, robot_vel: np.ndarray | None = None,
                              robot_excess: float = 0.0) -> np.ndarray:
    """Repulsion from others, the robot, walls and pillars, and group cohesion, (P,2) float64.

    e: (P,2) desired directions (the field of view is centred on them); the other arguments as in
    :func:`social_accelerations`.
    """
    P = len(pos)
    if P == 0:
        return np.zeros((0, 2))
    px, py = pos[:, 0], pos[:, 1]
    ex, ey = e[:, 0], e[:, 1]
    # every term accumulates into the same x and y buffers, in this order (the sum is not associative:
    # reordering the terms would change the last bits of the trajectories)
    ax = np.zeros(P)
    ay = np.zeros(P)
    cos_half = math.cos(math.radians(p.fov_deg) / 2.0)
    if P > 1:
        _add_pedestrian_repulsion(ax, ay, p, px, py, ex, ey, vel, walking, size_excess, cos_half)
    if robot_pos is not None and p.robot_weight > 0:
        _add_robot_repulsion(ax, ay, p, px, py, ex, ey, walking, size_excess, cos_half,
                             robot_pos, robot_vel, robot_excess)
    k = p.u0 / p.r
    if len(seg_a):
        _add_wall_repulsion(ax, ay, p, k, px, py, size_excess, seg_a, seg_b)
    if len(pillars):
        _add_pillar_repulsion(ax, ay, p, k, px, py, size_excess, pillars)
    acc = np.stack([ax, ay], axis=1)
    if p.group_strength > 0 and np.any(group >= 0):
        _add_group_cohesion(acc, p, px, py, group, walking)
    return acc


def _add_pedestrian_repulsion(ax, ay, p, px, py, ex, ey, vel, walking, size_excess, cos_half) -> None:
    """Adds every other pedestrian's repulsion to ``ax``, ``ay`` (P,), in place.

    Standing people do not feel it (a group chatting does not spread apart), and others behind one's back
    count less (``outside_weight``): people react to what they see ahead."""
    extra = size_excess[:, None] + size_excess[None, :]
    geo: list = []
    fx, fy = _pair_repulsion(p, px, py, px, py, vel[:, 0], vel[:, 1], extra, geo)
    # the other is in view when the direction to it (-r) is within fov/2 of e
    rx, ry, rn = geo
    in_view = -(ex[:, None] * rx + ey[:, None] * ry) >= cos_half * rn
    w = np.where(in_view, 1.0, p.outside_weight)
    np.fill_diagonal(w, 0.0)                            # no one repels themselves
    w *= walking[:, None]
    ax += np.einsum("pq,pq->p", w, fx)
    ay += np.einsum("pq,pq->p", w, fy)


def _add_robot_repulsion(ax, ay, p, px, py, ex, ey, walking, size_excess, cos_half,
                         robot_pos, robot_vel, robot_excess) -> None:
    """Adds the robot's repulsion to ``ax``, ``ay`` (P,), in place: the same potential as another
    pedestrian's (one extra "other" column), scaled by ``robot_weight``.

    Unlike other pedestrians the robot is felt by standing people too (see the module docstring), and by
    them from every side: they face no walking direction that a field of view could be centred on."""
    rpx, rpy = float(robot_pos[0]), float(robot_pos[1])
    fx, fy = _pair_repulsion(p, px, py, np.array([rpx]), np.array([rpy]), np.array([float(robot_vel[0])]),
                             np.array([float(robot_vel[1])]), (size_excess + robot_excess)[:, None])
    dx, dy = rpx - px, rpy - py
    in_view = ex * dx + ey * dy >= cos_half * np.sqrt(dx * dx + dy * dy)
    w = np.where(in_view | ~walking, 1.0, p.outside_weight) * p.robot_weight
    ax += w * fx[:, 0]
    ay += w * fy[:, 0]


def _add_wall_repulsion(ax, ay, p, k, px, py, size_excess, seg_a, seg_b) -> None:
    """Adds the repulsion of every wall segment to ``ax``, ``ay`` (P,), in place, from its nearest point
    (the closest approach is what a walker keeps clear of, whatever the wall's length)."""
    sax, say = seg_a[:, 0], seg_a[:, 1]
    dx, dy = seg_b[:, 0] - sax, seg_b[:, 1] - say
    dd = dx * dx + dy * dy
    idd = np.where(dd > 0, 1.0 / np.where(dd > 0, dd, 1.0), 0.0)   # a degenerate segment is its point a
    relx = px[:, None] - sax[None, :]
    rely = py[:, None] - say[None, :]
    t = np.clip((relx * dx + rely * dy) * idd, 0.0, 1.0)
    nx = relx - t * dx                                  # from the nearest wall point to me
    ny = rely - t * dy
    dw = np.sqrt(nx * nx + ny * ny)
    gap = np.maximum(dw - size_excess[:, None], 0.0)
    _add_surface_push(ax, ay, p, k, nx, ny, dw, gap)


def _add_pillar_repulsion(ax, ay, p, k, px, py, size_excess, pillars) -> None:
    """Adds the repulsion of every pillar (x, y, r) to ``ax``, ``ay`` (P,), in place, from its surface."""
    nx = px[:, None] - pillars[None, :, 0]
    ny = py[:, None] - pillars[None, :, 1]
    dc = np.sqrt(nx * nx + ny * ny)
    gap = np.maximum(dc - pillars[None, :, 2] - size_excess[:, None], 0.0)
    _add_surface_push(ax, ay, p, k, nx, ny, dc, gap)


def _add_surface_push(ax, ay, p, k, nx, ny, dist, gap) -> None:
    """``-grad U`` of walls and pillars alike, summed over the obstacles into ``ax``, ``ay``: (P, S)
    offsets ``nx``, ``ny`` from the obstacle to each pedestrian, their length ``dist`` and the ``gap`` left
    (``k = U0 / R``). The push is along the offset, so only its size depends on the obstacle's shape."""
    mag = k * np.exp(-gap / p.r) / np.maximum(dist, 1e-12)
    ax += np.einsum("ps,ps->p", mag, nx)
    ay += np.einsum("ps,ps->p", mag, ny)


def _add_group_cohesion(acc, p, px, py, group, walking) -> None:
    """Adds the pull toward each group's centroid to ``acc`` (P,2), in place.

    Only walking members count, for the centroid as for the pull: a member who stands neither drags the
    others nor is dragged, and one left walking alone feels nothing."""
    member = (group >= 0) & walking
    if not np.any(member):
        return
    g = np.where(member, group, 0)
    ng = int(g.max()) + 1
    cnt = np.bincount(g[member], minlength=ng).astype(np.float64)
    cx = np.bincount(g[member], weights=px[member], minlength=ng) / np.maximum(cnt, 1.0)
    cy = np.bincount(g[member], weights=py[member], minlength=ng) / np.maximum(cnt, 1.0)
    gx, gy = cx[g] - px, cy[g] - py
    dc = np.sqrt(gx * gx + gy * gy)
    pull = p.group_strength * np.maximum(dc - p.group_radius, 0.0) / np.maximum(dc, 1e-12)
    pull = np.where(member & (cnt[g] > 1), pull, 0.0)
    acc[:, 0] += pull * gx
    acc[:, 1] += pull * gy


def target_velocities(p: SocialForceParams, vel: np.ndarray, acc: np.ndarray, speed: np.ndarray,
                      walking: np.ndarray, dt: float) -> np.ndarray:
    """``v + a dt`` clipped to the speed limit (``vmax_factor`` times the preferred speed), (P,2)."""
    v = vel + acc * dt
    vmax = np.where(walking, p.vmax_factor * speed, p.vmax_factor * p.standing_speed)
    n = np.sqrt(np.einsum("pk,pk->p", v, v))
    scale = np.where(n > vmax, vmax / np.maximum(n, 1e-12), 1.0)
    return v * scale[:, None]


# --- path planning ---------------------------------------------------------------------------------
class Navigator:
    """Shortest paths around walls on a coarse grid (8-connected, Dijkstra via scipy), then string-pulled.

    Only used when the straight line to a target is blocked (a goal in the next room): social forces steer
    around people and pillars, not around a wall between a pedestrian and its goal.
    """

    def __init__(self, m, clearance: float = 0.3, resolution: float = 0.2) -> None:
        from scipy.sparse import coo_matrix

        self.map = m
        self.clearance = clearance
        self.res = resolution
        xmin, ymin, xmax, ymax = m.bounds
        self.origin = np.array([xmin, ymin], dtype=np.float64)
        self.nx = max(1, int(math.ceil((xmax - xmin) / resolution)))
        self.ny = max(1, int(math.ceil((ymax - ymin) / resolution)))
        ii, jj = np.meshgrid(np.arange(self.nx), np.arange(self.ny), indexing="ij")
        centres = self.origin + (np.stack([ii.ravel(), jj.ravel()], axis=1) + 0.5) * resolution
        self.centres = centres
        free = m.contains_point(centres, clearance=clearance)
        # two neighbouring free cells are at most res*sqrt(2) apart: a wall between them would be closer than
        # clearance to one of them, so the edge test is only needed for a tight map's fallback
        check_edges = False
        if not free.any():
            free = m.contains_point(centres, clearance=0.0)
            check_edges = True
        self.free = free
        rows, cols, wts = [], [], []
        I, J = ii.ravel(), jj.ravel()
        for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
            valid = (I + di < self.nx) & (J + dj >= 0) & (J + dj < self.ny)
            a = I[valid] * self.ny + J[valid]
            b = (I[valid] + di) * self.ny + (J[valid] + dj)
            ok = free[a] & free[b]
            # moving between two free cells must not cross a (thin) wall
            if check_edges and ok.any():
                ok[ok] = m.line_of_sight(centres[a[ok]], centres[b[ok]])
            w = resolution * math.hypot(di, dj)
            rows.append(a[ok]); cols.append(b[ok]); wts.append(np.full(int(ok.sum()), w))
        r = np.concatenate(rows); c = np.concatenate(cols); w = np.concatenate(wts)
        n = self.nx * self.ny
        self.graph = coo_matrix((np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                                shape=(n, n)).tocsr()

    def _cell(self, p: np.ndarray) -> int:
        """The free cell nearest to p."""
        d = np.einsum("ck,ck->c", self.centres - p, self.centres - p)
        d[~self.free] = np.inf
        return int(np.argmin(d))

    def plan(self, start, goal) -> list[np.ndarray]:
        """Waypoints from start to goal (the goal last); just ``[goal]`` when no path exists."""
        from scipy.sparse.csgraph import dijkstra

        start = np.asarray(start, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        cs, cg = self._cell(start), self._cell(goal)
        _, pred = dijkstra(self.graph, indices=cg, return_predecessors=True)
        if cs != cg and pred[cs] < 0:
            return [goal]
        cells = [cs]
        while cells[-1] != cg:
            cells.append(int(pred[cells[-1]]))
        pts = [start] + [self.centres[c] for c in cells[1:-1]] + [goal]
        # string pulling: from each kept point jump to the farthest point of an unbroken clear view
        out, i = [], 0
        clear = 0.6 * self.clearance
        while i < len(pts) - 1:
            rest = np.array(pts[i + 1:])
            vis = self.map.line_of_sight(np.repeat(pts[i][None], len(rest), axis=0), rest, clearance=clear)
            vis[0] = True  # neighbouring grid points are always connected
            j = i + (len(rest) if vis.all() else int(np.argmin(vis)))
            out.append(pts[j])
            i = j
        return out
