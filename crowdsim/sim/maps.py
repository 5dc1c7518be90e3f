"""Static maps: walls as segments, solid polygons and circular pillars, with vectorised geometry queries.

A :class:`Map` is plain numpy (float64) so that the crowd model, the laser and the tests can use it without
pymunk; :meth:`Map.add_to_space` puts the same geometry into a pymunk space as static shapes.

Free space is everything inside ``bounds`` (and inside ``boundary`` when one is given) that is outside every
solid polygon and every pillar. Plain segments are zero-thickness walls: they block motion and the laser but
enclose nothing by themselves.

Every segment and pillar has a :class:`~crowdsim.sensor.materials.Material` (``segment_materials``,
``circle_materials``): its reflectivity decides whether the laser gets an echo back, and a transparent one
(glass) blocks people but passes the beam (:attr:`Map.laser_segments`, :attr:`Map.glass_segments`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from crowdsim.sensor.materials import DEFAULT_WALL, Material, get_material

# pymunk collision categories (STACK.md section 1): the laser sees walls and legs, never torsos or the robot.
CAT_WALL = 0b00001
CAT_LEG = 0b00010
CAT_TORSO = 0b00100
CAT_ROBOT = 0b01000
CAT_LASER = 0b10000


def _as_points(a: np.ndarray | Sequence) -> np.ndarray:
    p = np.asarray(a, dtype=np.float64)
    if p.ndim == 1:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points must have shape (P, 2), got {p.shape}")
    return p


def points_to_segments_distance(points: np.ndarray, seg_a: np.ndarray, seg_b: np.ndarray
                                ) -> tuple[np.ndarray, np.ndarray]:
    """Distance from every point to every segment and the nearest points.

    points (P,2), seg_a/seg_b (S,2) -> distances (P,S), nearest points (P,S,2). Degenerate segments are points.
    """
    d = seg_b - seg_a                                     # (S,2)
    dd = np.einsum("sk,sk->s", d, d)                      # (S,)
    inv = np.where(dd > 0.0, 1.0 / np.where(dd > 0.0, dd, 1.0), 0.0)
    rel = points[:, None, :] - seg_a[None, :, :]          # (P,S,2)
    t = np.clip(np.einsum("psk,sk->ps", rel, d) * inv, 0.0, 1.0)
    nearest = seg_a[None, :, :] + t[..., None] * d[None, :, :]
    diff = points[:, None, :] - nearest
    return np.sqrt(np.einsum("psk,psk->ps", diff, diff)), nearest


def points_in_polygon(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule, vectorised: points (P,2), poly (V,2) closed implicitly -> (P,) bool."""
    x, y = points[:, 0:1], points[:, 1:2]
    x0, y0 = poly[:, 0][None, :], poly[:, 1][None, :]
    x1, y1 = np.roll(poly[:, 0], -1)[None, :], np.roll(poly[:, 1], -1)[None, :]
    straddle = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    crossing = straddle & (x < xc)
    return (np.count_nonzero(crossing, axis=1) % 2) == 1


def segments_intersect(p0: np.ndarray, p1: np.ndarray, seg_a: np.ndarray, seg_b: np.ndarray) -> np.ndarray:
    """Whether segment p0-p1 (each (Q,2)) properly intersects any of the walls (S,2): (Q,) bool."""
    r = (p1 - p0)[:, None, :]                              # (Q,1,2)
    s = (seg_b - seg_a)[None, :, :]                        # (1,S,2)
    qp = seg_a[None, :, :] - p0[:, None, :]                # (Q,S,2)
    denom = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    tn = qp[..., 0] * s[..., 1] - qp[..., 1] * s[..., 0]
    un = qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]
    ok = np.abs(denom) > 1e-15
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(ok, tn / np.where(ok, denom, 1.0), -1.0)
        u = np.where(ok, un / np.where(ok, denom, 1.0), -1.0)
    return np.any(ok & (t >= 0.0) & (t <= 1.0) & (u >= 0.0) & (u <= 1.0), axis=1)


@dataclass(frozen=True, eq=False)
class Map:
    """The static world.

    segments: (S,2,2) float64 wall segments [[ax, ay], [bx, by]], including the edges of every polygon;
    circles: (K,3) float64 pillars (x, y, r); bounds: (xmin, ymin, xmax, ymax);
    polygons: solid obstacles, each (V,2); boundary: optional outer outline (V,2), free space is inside it;
    segment_materials (S,) and circle_materials (K,): the :class:`~crowdsim.sensor.materials.Material` of each.
    """

    segments: np.ndarray
    circles: np.ndarray
    bounds: tuple[float, float, float, float]
    polygons: tuple[np.ndarray, ...] = ()
    boundary: np.ndarray | None = None
    segment_materials: tuple[Material, ...] = ()
    circle_materials: tuple[Material, ...] = ()

    @classmethod
    def build(cls, segments: Iterable = (), polygons: Iterable = (), circles: Iterable = (),
              bounds: Sequence[float] | None = None, boundary: Sequence | None = None, *,
              segment_materials: Sequence[str] | None = None, polygon_materials: Sequence[str] | None = None,
              circle_materials: Sequence[str] | None = None, boundary_material: str | Sequence[str] | None = None,
              material: str = DEFAULT_WALL, custom_materials: Mapping[str, Material] | None = None) -> "Map":
        """Assemble a map. segments: [x1, y1, x2, y2] each; polygons: solid, [[x, y], ...] each (closed
        implicitly); circles: [x, y, r]; boundary: outer outline (its edges become walls); bounds default to
        the bounding box of everything.

        Materials are names (:mod:`crowdsim.sensor.materials`, or ``custom_materials``): one per segment, per polygon
        (all its edges), per circle and for the boundary (one name, or one per boundary edge: edge ``i`` runs
        from vertex ``i`` to vertex ``i + 1``); what is not given is ``material``."""
        segs = [np.asarray(s, dtype=np.float64).reshape(2, 2) for s in segments]
        polys = tuple(np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in polygons)
        bnd = None if boundary is None else np.asarray(boundary, dtype=np.float64).reshape(-1, 2)

        def names(given: Sequence[str] | None, n: int, what: str, default: str) -> list[str]:
            if given is None:
                return [default] * n
            given = list(given)
            if len(given) != n:
                raise ValueError(f"{what}_materials: {len(given)} materials for {n} {what}s")
            return given

        seg_mat = names(segment_materials, len(segs), "segment", material)
        poly_mat = names(polygon_materials, len(polys), "polygon", material)
        outlines = [(p, [m] * len(p)) for p, m in zip(polys, poly_mat)]
        if bnd is not None:
            if boundary_material is None or isinstance(boundary_material, str):
                edge_mat = [boundary_material or material] * len(bnd)
            else:
                edge_mat = names(boundary_material, len(bnd), "boundary edge", material)
            outlines.append((bnd, edge_mat))
        for p, mats in outlines:
            for i in range(len(p)):
                segs.append(np.stack([p[i], p[(i + 1) % len(p)]]))
                seg_mat.append(mats[i])
        seg_arr = np.array(segs, dtype=np.float64).reshape(-1, 2, 2)
        circles = list(circles)
        circ = np.array([np.asarray(c, dtype=np.float64).reshape(3) for c in circles],
                        dtype=np.float64).reshape(-1, 3)
        circ_mat = names(circle_materials, len(circ), "circle", material)
        if bounds is None:
            pts = [seg_arr.reshape(-1, 2)]
            if len(circ):
                pts += [circ[:, :2] - circ[:, 2:3], circ[:, :2] + circ[:, 2:3]]
            allp = np.concatenate(pts) if sum(len(p) for p in pts) else np.zeros((1, 2))
            bounds = (*allp.min(axis=0), *allp.max(axis=0))
        b = tuple(float(v) for v in bounds)
        for a in (seg_arr, circ, *polys):
            a.setflags(write=False)
        if bnd is not None:
            bnd.setflags(write=False)
        return cls(segments=seg_arr, circles=circ, bounds=b, polygons=polys, boundary=bnd,  # type: ignore[arg-type]
                   segment_materials=tuple(get_material(m, custom_materials) for m in seg_mat),
                   circle_materials=tuple(get_material(m, custom_materials) for m in circ_mat))

    def __post_init__(self) -> None:
        # what the laser needs, once: opaque walls with their reflectivity, and the glass apart
        # a Map made directly without materials: painted walls; a list of the wrong length is an error
        for name, n in (("segment_materials", self.segments.shape[0]), ("circle_materials", self.circles.shape[0])):
            given = getattr(self, name)
            if len(given) == 0 and n:
                object.__setattr__(self, name, (get_material(DEFAULT_WALL),) * n)
            elif len(given) != n:
                raise ValueError(f"Map: field {name!r} has {len(given)} materials for {n} elements")
        transparent = np.array([m.transparent for m in self.segment_materials], dtype=bool).reshape(-1)
        refl = np.array([m.reflectivity for m in self.segment_materials], dtype=np.float64).reshape(-1)
        opaque = ~transparent
        derived = {
            "laser_seg_a": np.ascontiguousarray(self.segments[opaque, 0, :]),
            "laser_seg_b": np.ascontiguousarray(self.segments[opaque, 1, :]),
            "laser_seg_reflectivity": refl[opaque],
            "glass_a": np.ascontiguousarray(self.segments[transparent, 0, :]),
            "glass_b": np.ascontiguousarray(self.segments[transparent, 1, :]),
            "circle_reflectivity": np.array([m.reflectivity for m in self.circle_materials], dtype=np.float64),
        }
        for k, v in derived.items():
            v.setflags(write=False)
            object.__setattr__(self, k, v)

    # --- queries ----------------------------------------------------------------------------
    @property
    def seg_a(self) -> np.ndarray:
        return self.segments[:, 0, :]

    @property
    def seg_b(self) -> np.ndarray:
        return self.segments[:, 1, :]

    @property
    def laser_segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The walls the laser can hit: ``(seg_a (S', 2), seg_b (S', 2), reflectivity (S',))`` (no glass)."""
        return self.laser_seg_a, self.laser_seg_b, self.laser_seg_reflectivity

    @property
    def glass_segments(self) -> tuple[np.ndarray, np.ndarray]:
        """Transparent walls (they stop people, not the beam): ``(glass_a (G, 2), glass_b (G, 2))``."""
        return self.glass_a, self.glass_b

    def distance_to_walls(self, points) -> np.ndarray:
        """Distance from each point to the nearest wall surface (segment or pillar), (P,) float64.

        Inside a pillar the distance is negative (minus the depth). ``inf`` for an empty map.
        """
        p = _as_points(points)
        best = np.full(len(p), np.inf)
        if len(self.segments):
            d, _ = points_to_segments_distance(p, self.seg_a, self.seg_b)
            best = np.minimum(best, d.min(axis=1))
        if len(self.circles):
            dc = np.hypot(p[:, None, 0] - self.circles[None, :, 0], p[:, None, 1] - self.circles[None, :, 1])
            best = np.minimum(best, (dc - self.circles[None, :, 2]).min(axis=1))
        return best

    def contains_point(self, points, clearance: float = 0.0) -> np.ndarray:
        """Whether each point lies in free space at least ``clearance`` from every wall, (P,) bool."""
        p = _as_points(points)
        xmin, ymin, xmax, ymax = self.bounds
        ok = (p[:, 0] >= xmin + clearance) & (p[:, 0] <= xmax - clearance) \
            & (p[:, 1] >= ymin + clearance) & (p[:, 1] <= ymax - clearance)
        if self.boundary is not None:
            ok &= points_in_polygon(p, self.boundary)
        for poly in self.polygons:
            ok &= ~points_in_polygon(p, poly)
        ok &= self.distance_to_walls(p) >= clearance
        return ok

    def line_of_sight(self, p0, p1, clearance: float = 0.0) -> np.ndarray:
        """Whether the straight paths p0[i] -> p1[i] cross no wall and pass no pillar closer than clearance.

        p0, p1: (Q,2) -> (Q,) bool. With clearance > 0 the path's distance to segment end points counts too
        (so a path that grazes a door post is blocked).
        """
        a, b = _as_points(p0), _as_points(p1)
        free = np.ones(len(a), dtype=bool)
        if len(self.segments):
            free &= ~segments_intersect(a, b, self.seg_a, self.seg_b)
            if clearance > 0:
                d, _ = points_to_segments_distance(self.segments.reshape(-1, 2), a, b)   # (2S, Q)
                free &= np.all(d >= clearance, axis=0)
        if len(self.circles):
            d, _ = points_to_segments_distance(self.circles[:, :2], a, b)                # (K, Q)
            free &= np.all(d >= self.circles[:, 2:3] + clearance, axis=0)
        return free

    # --- pymunk ------------------------------------------------------------------------------
    def add_to_space(self, space, radius: float = 0.0) -> list:
        """Add every wall and pillar to ``space.static_body`` (category WALL); returns the shapes."""
        import pymunk

        flt = pymunk.ShapeFilter(categories=CAT_WALL)
        shapes = []
        for (ax, ay), (bx, by) in self.segments.tolist():
            s = pymunk.Segment(space.static_body, (ax, ay), (bx, by), radius)
            shapes.append(s)
        for x, y, r in self.circles.tolist():
            shapes.append(pymunk.Circle(space.static_body, r, (x, y)))
        for s in shapes:
            s.filter = flt
            s.friction = 0.0
            s.elasticity = 0.0
        space.add(*shapes)
        return shapes


# --- builders used by the presets --------------------------------------------------------------
def rectangle(xmin: float, ymin: float, xmax: float, ymax: float) -> list[list[float]]:
    """Corners of an axis-aligned rectangle, counter-clockwise."""
    return [[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]]


def box(cx: float, cy: float, w: float, h: float, angle: float = 0.0) -> list[list[float]]:
    """Corners of a w x h box centred at (cx, cy), rotated by ``angle``."""
    c, s = np.cos(angle), np.sin(angle)
    out = []
    for dx, dy in ((-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2)):
        out.append([cx + c * dx - s * dy, cy + s * dx + c * dy])
    return out
