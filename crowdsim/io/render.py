"""Top-down ``rgb_array`` rendering with a plain numpy raster (no pygame, no display).

The static map (walls, pillars) is rasterised once into a background image per map; every frame
copies it and stamps disks (legs, aids, torsos, the robot), a heading line, the goal and the scan
points, all with vectorised fancy indexing (STACK.md section 5: about 0.1-0.3 ms a frame).

Pixel convention: column = ``(x - xmin) * s``, row = ``(ymax - y) * s`` with ``s`` pixels per metre,
so the world's y axis points up in the image. Images are ``uint8`` arrays of shape ``(H, W, 3)``.

Colours (RGB), shared with :mod:`crowdsim.io.recording`:

- scan points by the :class:`~detector.data.labels.Part` their beam hit: wall amber, left leg red,
  right leg blue, aid magenta (no-return beams are not drawn);
- agents by :class:`~detector.data.labels.AgentClass` (torsos, faintly): person blue, walker green,
  wheelchair orange;
- walls and pillars near-black, legs dark grey, aids purple, robot light grey with a red heading,
  goal green.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from crowdsim.sensor.ground_truth import GroundTruth
from detector.data.labels import AgentClass, Part

PART_COLORS: dict[int, tuple[int, int, int]] = {
    int(Part.NOTHING): (160, 160, 160),
    int(Part.WALL): (255, 150, 0),
    int(Part.LEFT_LEG): (220, 30, 30),
    int(Part.RIGHT_LEG): (30, 90, 230),
    int(Part.AID): (210, 0, 210),
}
CLASS_COLORS: dict[int, tuple[int, int, int]] = {
    int(AgentClass.PERSON): (40, 120, 255),
    int(AgentClass.WALKER): (0, 170, 60),
    int(AgentClass.WHEELCHAIR): (255, 120, 0),
}
BACKGROUND = (248, 248, 245)
WALL_COLOR = (25, 25, 30)
LEG_COLOR = (70, 70, 70)
AID_COLOR = (120, 60, 160)
ROBOT_COLOR = (200, 200, 200)
ROBOT_OUTLINE = (20, 20, 20)
HEADING_COLOR = (230, 0, 0)
GOAL_COLOR = (0, 160, 0)
TORSO_ALPHA = 0.25
DEFAULT_TORSO_RADIUS = 0.25     # used when only a GroundTruth (no torso sizes) is available
DEFAULT_ROBOT_RADIUS = 0.3


def part_colors(parts: np.ndarray) -> np.ndarray:
    """RGB colour of each beam label, (N,) int -> (N, 3) uint8 (unknown labels grey)."""
    lut = np.full((256, 3), 160, dtype=np.uint8)
    for k, c in PART_COLORS.items():
        lut[k] = c
    return lut[np.asarray(parts, dtype=np.int64) & 0xFF]


def class_colors(classes: np.ndarray) -> np.ndarray:
    """RGB colour of each agent class, (P,) int -> (P, 3) uint8 (unknown classes grey)."""
    lut = np.full((256, 3), 128, dtype=np.uint8)
    for k, c in CLASS_COLORS.items():
        lut[k] = c
    return lut[np.asarray(classes, dtype=np.int64) & 0xFF]


def laser_to_world(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Laser-frame points (N, 2) to the world frame, given the scanner pose (x, y, theta)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    out = np.empty_like(points)
    out[:, 0] = pose[0] + c * points[:, 0] - s * points[:, 1]
    out[:, 1] = pose[1] + s * points[:, 0] + c * points[:, 1]
    return out


# --- raster primitives (all vectorised over primitives and pixels) -------------------------------------
def _disk_offsets(radius_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    R = int(math.ceil(radius_px))
    dy, dx = np.mgrid[-R:R + 1, -R:R + 1]
    return dy.ravel(), dx.ravel(), np.hypot(dy.ravel(), dx.ravel())


def _stamp_disks(img: np.ndarray, centers_px: np.ndarray, radii_px: np.ndarray, color: Any,
                 alpha: float = 1.0, ring: float = 0.0) -> None:
    """Fill disks (K centres (col, row) in pixels, radii in pixels) with one colour or (K, 3) colours.

    ``ring > 0`` draws only an outline of that width. ``alpha < 1`` blends over what is there.
    """
    centers_px = np.asarray(centers_px, dtype=np.float64).reshape(-1, 2)
    k = centers_px.shape[0]
    if k == 0:
        return
    radii_px = np.broadcast_to(np.asarray(radii_px, dtype=np.float64), (k,))
    dy, dx, dist = _disk_offsets(float(radii_px.max()) + 0.5)
    cc = np.rint(centers_px[:, 0]).astype(np.int64)
    rr = np.rint(centers_px[:, 1]).astype(np.int64)
    # sub-pixel centre: measure from the true centre, not the rounded one
    fc = centers_px[:, 0] - cc
    fr = centers_px[:, 1] - rr
    d = np.hypot(dx[None, :] - fc[:, None], dy[None, :] - fr[:, None])
    inside = d <= radii_px[:, None] + 0.5
    if ring > 0:
        inside &= d >= radii_px[:, None] + 0.5 - ring
    cols = cc[:, None] + dx[None, :]
    rows = rr[:, None] + dy[None, :]
    h, w = img.shape[:2]
    inside &= (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    which, _ = np.nonzero(inside)
    rows, cols = rows[inside], cols[inside]
    col = np.asarray(color, dtype=np.float64)
    col = col[which] if col.ndim == 2 else np.broadcast_to(col, (rows.size, 3))
    if alpha >= 1.0:
        img[rows, cols] = col.astype(np.uint8)
    else:
        img[rows, cols] = (img[rows, cols] * (1.0 - alpha) + col * alpha).astype(np.uint8)


def _draw_segments(img: np.ndarray, a_px: np.ndarray, b_px: np.ndarray, color: Any, half_width_px: float) -> None:
    """Thick line segments from ``a_px`` to ``b_px`` ((S, 2), pixel (col, row)), sampled every half pixel."""
    a_px = np.asarray(a_px, dtype=np.float64).reshape(-1, 2)
    b_px = np.asarray(b_px, dtype=np.float64).reshape(-1, 2)
    if a_px.shape[0] == 0:
        return
    n = np.maximum(2, np.ceil(2.0 * np.hypot(*(b_px - a_px).T)).astype(np.int64) + 1)
    seg = np.repeat(np.arange(a_px.shape[0]), n)
    start = np.repeat(np.cumsum(n) - n, n)
    t = (np.arange(seg.size) - start) / (n[seg] - 1)
    pts = a_px[seg] + t[:, None] * (b_px[seg] - a_px[seg])
    hw = max(0.5, float(half_width_px))
    _stamp_disks(img, pts, np.full(pts.shape[0], hw - 0.5), color)


def _draw_points(img: np.ndarray, pts_px: np.ndarray, colors: np.ndarray, half: int = 1) -> None:
    """Square dots (2*half+1 pixels wide) at pixel positions, (K, 3) colours."""
    pts_px = np.asarray(pts_px, dtype=np.float64).reshape(-1, 2)
    if pts_px.shape[0] == 0:
        return
    dy, dx = np.mgrid[-half:half + 1, -half:half + 1]
    cols = np.rint(pts_px[:, 0]).astype(np.int64)[:, None] + dx.ravel()[None, :]
    rows = np.rint(pts_px[:, 1]).astype(np.int64)[:, None] + dy.ravel()[None, :]
    h, w = img.shape[:2]
    ok = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    which, _ = np.nonzero(ok)
    img[rows[ok], cols[ok]] = np.asarray(colors, dtype=np.uint8)[which]


class TopDownRenderer:
    """Renders one static map and, per frame, the moving scene, as ``(H, W, 3)`` uint8 images.

    Args:
        bounds: ``(xmin, ymin, xmax, ymax)`` of the area to draw, metres (a margin is added).
        segments: ``(S, 2, 2)`` wall segments, world frame.
        circles: ``(K, 3)`` static pillars ``(x, y, r)``.
        px_per_m: pixels per metre; default: fit the longer side into ``max_size`` pixels.
        max_size: longest image side in pixels when ``px_per_m`` is not given.
        margin: metres of empty border around ``bounds``.
    """

    def __init__(self, bounds, segments: np.ndarray, circles: np.ndarray | None = None, *,
                 px_per_m: float | None = None, max_size: int = 640, margin: float = 0.5) -> None:
        xmin, ymin, xmax, ymax = (float(v) for v in bounds)
        if not (math.isfinite(xmin + ymin + xmax + ymax) and xmax > xmin and ymax > ymin):
            raise ValueError(f"render bounds {tuple(bounds)!r} must be finite with xmax > xmin and ymax > ymin")
        self.xmin, self.ymax = xmin - margin, ymax + margin
        width_m, height_m = xmax - xmin + 2 * margin, ymax - ymin + 2 * margin
        if px_per_m is None:
            if max_size < 16:
                raise ValueError(f"max_size = {max_size!r} must be at least 16 pixels")
            px_per_m = (max_size - 1) / max(width_m, height_m)
        if not (math.isfinite(px_per_m) and px_per_m > 0):
            raise ValueError(f"px_per_m = {px_per_m!r} must be positive")
        self.scale = float(px_per_m)
        # the far edge lands on the last pixel centre (1e-9: (max_size - 1) / w * w may round up)
        self.width = int(math.floor(width_m * self.scale + 1e-9)) + 1
        self.height = int(math.floor(height_m * self.scale + 1e-9)) + 1
        self.segments = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2).copy()
        self.circles = (np.zeros((0, 3)) if circles is None
                        else np.asarray(circles, dtype=np.float64).reshape(-1, 3).copy())
        bg = np.empty((self.height, self.width, 3), dtype=np.uint8)
        bg[:] = BACKGROUND
        wall_hw = max(1.0, 0.04 * self.scale)
        _draw_segments(bg, self.to_px(self.segments[:, 0]), self.to_px(self.segments[:, 1]), WALL_COLOR, wall_hw)
        if len(self.circles):
            _stamp_disks(bg, self.to_px(self.circles[:, :2]), self.circles[:, 2] * self.scale, WALL_COLOR)
        bg.setflags(write=False)
        self.background = bg

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        """World ``(..., 2)`` metres -> pixel ``(..., 2)`` as (column, row), float."""
        xy = np.asarray(xy, dtype=np.float64)
        out = np.empty_like(xy)
        out[..., 0] = (xy[..., 0] - self.xmin) * self.scale
        out[..., 1] = (self.ymax - xy[..., 1]) * self.scale
        return out

    def same_map(self, segments: np.ndarray, circles: np.ndarray | None) -> bool:
        circles = np.zeros((0, 3)) if circles is None else np.asarray(circles, dtype=np.float64).reshape(-1, 3)
        return (np.array_equal(self.segments, np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2))
                and np.array_equal(self.circles, circles))

    def render(self, *, legs: np.ndarray | None = None, aids: np.ndarray | None = None,
               torsos: np.ndarray | None = None, torso_classes: np.ndarray | None = None,
               robot_pose: np.ndarray | None = None, robot_radius: float = DEFAULT_ROBOT_RADIUS,
               goal: np.ndarray | None = None, scan_xy: np.ndarray | None = None,
               scan_parts: np.ndarray | None = None) -> np.ndarray:
        """Draw one frame. Circles are ``(K, 3)`` ``(x, y, r)`` in the world frame; ``scan_xy`` is ``(N, 2)``
        world-frame points with ``scan_parts`` (N,) labels (``Part.NOTHING`` points are skipped)."""
        img = self.background.copy()
        s = self.scale
        if torsos is not None and len(torsos):
            torsos = np.asarray(torsos, dtype=np.float64).reshape(-1, 3)
            colors = (class_colors(torso_classes) if torso_classes is not None
                      else np.broadcast_to(np.array(CLASS_COLORS[0], np.uint8), (len(torsos), 3)))
            _stamp_disks(img, self.to_px(torsos[:, :2]), torsos[:, 2] * s, colors.astype(np.float64), alpha=TORSO_ALPHA)
        if aids is not None and len(aids):
            aids = np.asarray(aids, dtype=np.float64).reshape(-1, 3)
            _stamp_disks(img, self.to_px(aids[:, :2]), np.maximum(aids[:, 2] * s, 1.0), AID_COLOR)
        if legs is not None and len(legs):
            legs = np.asarray(legs, dtype=np.float64).reshape(-1, 3)
            _stamp_disks(img, self.to_px(legs[:, :2]), np.maximum(legs[:, 2] * s, 1.5), LEG_COLOR)
        if goal is not None:
            g = self.to_px(np.asarray(goal, dtype=np.float64).reshape(1, 2))[0]
            arm = max(3.0, 0.25 * s)
            _draw_segments(img, np.array([g - arm, g + [arm, -arm]]), np.array([g + arm, g + [-arm, arm]]),
                           GOAL_COLOR, 1.0)
            _stamp_disks(img, g[None], [arm * 1.2], GOAL_COLOR, ring=1.5)
        if robot_pose is not None:
            p = np.asarray(robot_pose, dtype=np.float64)
            c = self.to_px(p[None, :2])
            r_px = max(3.0, robot_radius * s)
            _stamp_disks(img, c, [r_px], ROBOT_COLOR)
            _stamp_disks(img, c, [r_px], ROBOT_OUTLINE, ring=1.2)
            tip = self.to_px(p[None, :2] + 1.4 * max(robot_radius, 3.0 / s) * np.array([[math.cos(p[2]), math.sin(p[2])]]))
            _draw_segments(img, c, tip, HEADING_COLOR, 1.0)
        if scan_xy is not None and len(scan_xy):
            scan_xy = np.asarray(scan_xy, dtype=np.float64).reshape(-1, 2)
            parts = (np.full(len(scan_xy), int(Part.WALL)) if scan_parts is None
                     else np.asarray(scan_parts, dtype=np.int64))
            keep = (parts != int(Part.NOTHING)) & np.all(np.isfinite(scan_xy), axis=1)
            _draw_points(img, self.to_px(scan_xy[keep]), part_colors(parts[keep]), half=1 if s >= 15 else 0)
        return img


# --- scene extraction ------------------------------------------------------------------------------------
def _geometry_bounds(geometry: Any, margin: float = 0.0) -> tuple[float, float, float, float]:
    pts = [np.asarray(geometry.seg_a, dtype=np.float64).reshape(-1, 2),
           np.asarray(geometry.seg_b, dtype=np.float64).reshape(-1, 2),
           np.asarray(geometry.scanner_pose, dtype=np.float64)[None, :2]]
    c = np.asarray(geometry.circ_center, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(geometry.circ_radius, dtype=np.float64).reshape(-1, 1)
    if len(c):
        pts += [c - r, c + r]
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0) - margin, allp.max(axis=0) + margin
    hi = np.maximum(hi, lo + 1.0)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _geometry_circles(geometry: Any) -> dict[str, np.ndarray]:
    """Split the sweep geometry's circles into static pillars, legs and aids, each (K, 3)."""
    c = np.asarray(geometry.circ_center, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(geometry.circ_radius, dtype=np.float64).reshape(-1)
    part = np.asarray(geometry.circ_part).reshape(-1)
    circ = np.concatenate([c, r[:, None]], axis=1)
    return {"pillars": circ[part == int(Part.WALL)],
            "legs": circ[(part == int(Part.LEFT_LEG)) | (part == int(Part.RIGHT_LEG))],
            "aids": circ[part == int(Part.AID)]}


def scene_arrays(source: Any, scan: Any = None, gt: GroundTruth | None = None) -> dict[str, Any]:
    """Everything :meth:`TopDownRenderer.render` (and the recorder) draws, from a World or a
    ``(geometry, scan, gt)`` tuple. Keys: ``bounds, segments, pillars, legs, aids, torsos, torso_classes,
    robot_pose, robot_radius, goal, scan_xy, scan_parts`` (arrays in the world frame; any may be None).

    With a World and no ``scan``/``gt``, the scan comes from ``world.sense()``, which draws the scan
    noise from ``world.rng`` (it changes the world's random stream; pass the last step's scan to avoid that).
    """
    if isinstance(source, tuple):
        if len(source) != 3:
            raise ValueError(f"render_scene expects a World or a (geometry, scan, gt) tuple, got a {len(source)}-tuple")
        geometry, scan, gt = source
        world = None
    else:
        world = source
        if scan is None or gt is None:
            scan, gt = world.sense()
        geometry = world.sweep_geometry()
    circles = _geometry_circles(geometry)
    out: dict[str, Any] = {"legs": circles["legs"], "aids": circles["aids"], "goal": None,
                           "torsos": None, "torso_classes": None,
                           "robot_radius": DEFAULT_ROBOT_RADIUS}
    if world is not None:
        m = world.map
        out["bounds"] = tuple(float(v) for v in m.bounds)
        out["segments"] = np.asarray(m.segments, dtype=np.float64).reshape(-1, 2, 2)
        out["pillars"] = np.asarray(m.circles, dtype=np.float64).reshape(-1, 3)
        robot = world.robot
        out["robot_pose"] = np.asarray(robot.pose, dtype=np.float64).copy()
        out["robot_radius"] = float(robot.radius)
        out["goal"] = None if robot.goal is None else np.asarray(robot.goal, dtype=np.float64).copy()
        snap = world.agent_snapshot()
        centers = np.asarray(snap.torso_centers, dtype=np.float64).reshape(-1, 2)
        radii = np.broadcast_to(np.asarray(snap.torso_radius, dtype=np.float64), (len(centers),))
        out["torsos"] = np.concatenate([centers, radii[:, None]], axis=1)
        out["torso_classes"] = np.asarray(snap.classes)
    else:
        out["bounds"] = _geometry_bounds(geometry)
        out["segments"] = np.stack([np.asarray(geometry.seg_a, np.float64).reshape(-1, 2),
                                    np.asarray(geometry.seg_b, np.float64).reshape(-1, 2)], axis=1)
        out["pillars"] = circles["pillars"]
        out["robot_pose"] = np.asarray(geometry.scanner_pose, dtype=np.float64).copy()
        if gt is not None and gt.num_agents:
            out["torsos"] = np.concatenate([gt.centers_world, np.full((gt.num_agents, 1), DEFAULT_TORSO_RADIUS)],
                                           axis=1)
            out["torso_classes"] = gt.classes
    if scan is not None:
        pose = gt.scanner_pose if gt is not None else np.asarray(geometry.scanner_pose, dtype=np.float64)
        out["scan_xy"] = laser_to_world(scan.points(), pose)
        out["scan_parts"] = np.asarray(scan.beam_part)
    else:
        out["scan_xy"], out["scan_parts"] = None, None
    return out


# --- annotation for stand-alone images: scale bar, time, legend ----------------------------------------
SCALE_BAR_COLOR = (0, 0, 0)
TEXT_COLOR = (20, 20, 20)
SCALE_BAR_LENGTHS = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0)   # metres: the longest that fits a quarter of the width
_ROW = 18                       # legend row height, pixels


def _torso_swatch(cls: AgentClass) -> tuple[int, int, int]:
    """The colour a torso of ``cls`` has on the background (drawn with :data:`TORSO_ALPHA`)."""
    c = np.array(CLASS_COLORS[int(cls)], float) * TORSO_ALPHA + np.array(BACKGROUND, float) * (1 - TORSO_ALPHA)
    return tuple(int(v) for v in np.round(c))


LEGEND = (   # (label, colour, kind): kind "disk", "dot" (a scan point) or "line"
    ("walls, pillars", WALL_COLOR, "disk"), ("person", _torso_swatch(AgentClass.PERSON), "disk"),
    ("walker user", _torso_swatch(AgentClass.WALKER), "disk"),
    ("wheelchair user", _torso_swatch(AgentClass.WHEELCHAIR), "disk"), ("legs", LEG_COLOR, "disk"),
    ("walker, wheelchair", AID_COLOR, "disk"), ("robot", ROBOT_COLOR, "disk"), ("heading", HEADING_COLOR, "line"),
    ("goal", GOAL_COLOR, "disk"), ("beam hit: wall", PART_COLORS[int(Part.WALL)], "dot"),
    ("left leg", PART_COLORS[int(Part.LEFT_LEG)], "dot"), ("right leg", PART_COLORS[int(Part.RIGHT_LEG)], "dot"),
    ("aid", PART_COLORS[int(Part.AID)], "dot"),
)


def scale_bar_length(width_px: int, px_per_m: float) -> float:
    """The scale bar's length in metres: the longest of :data:`SCALE_BAR_LENGTHS` within a quarter of the width."""
    fits = [m for m in SCALE_BAR_LENGTHS if m * px_per_m <= width_px / 4]
    return fits[-1] if fits else SCALE_BAR_LENGTHS[0]


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: the fixed bitmap font
        return ImageFont.load_default()


def annotate(img: np.ndarray, renderer: TopDownRenderer, *, time_s: float | None = None) -> np.ndarray:
    """A stand-alone copy of a rendered frame with a strip below it: scale bar, time, legend.

    The strip opens with a scale bar of ``L`` metres (:func:`scale_bar_length`) at the frame's scale, drawn
    exactly ``round(L * px_per_m)`` pixels long, 3 px thick, starting at column 8 of the strip's first row
    (rows ``H + 13 .. H + 15``); then the scan's time and one entry per colour of the picture. Returns
    ``(H + h, W, 3)`` uint8 whose first ``H`` rows are ``img`` unchanged.
    """
    from PIL import Image, ImageDraw

    h, w = img.shape[:2]
    font = _font(12)
    measure = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    metres = scale_bar_length(w, renderer.scale)
    length = int(round(metres * renderer.scale))
    items: list[tuple[str, Any, str, int]] = [(f"{metres:g} m", None, "bar", length + 6)]
    if time_s is not None:
        items.append((f"t = {time_s:.2f} s", None, "text", 0))
    items += [(label, color, kind, 14) for label, color, kind in LEGEND]
    placed, x, y = [], 8, 8                       # lay the entries out in rows, then size the strip
    for label, color, kind, lead in items:
        width = lead + int(measure.textlength(label, font=font))
        if x + width > w - 4 and x > 8:
            x, y = 8, y + _ROW
        placed.append((x, y, label, color, kind, lead))
        x += width + 14
    out = np.empty((h + y + _ROW + 4, w, 3), np.uint8)
    out[:h] = img
    out[h:] = BACKGROUND
    out[h] = (180, 180, 180)                      # a rule between the map and the strip
    bar_row = h + 14
    out[bar_row - 1:bar_row + 2, 8:8 + length] = SCALE_BAR_COLOR       # the bar, 3 px thick
    out[bar_row - 4:bar_row + 2, 8] = SCALE_BAR_COLOR                   # end ticks
    out[bar_row - 4:bar_row + 2, 8 + length - 1] = SCALE_BAR_COLOR
    pil = Image.fromarray(out)
    draw = ImageDraw.Draw(pil)
    for x, y, label, color, kind, lead in placed:
        top = h + y
        if kind == "disk":
            draw.ellipse((x, top + 1, x + 9, top + 10), fill=color,
                         outline=ROBOT_OUTLINE if color == ROBOT_COLOR else None)
        elif kind == "dot":
            draw.rectangle((x + 3, top + 4, x + 6, top + 7), fill=color)
        elif kind == "line":
            draw.line((x, top + 6, x + 10, top + 6), fill=color, width=2)
        draw.text((x + lead, top), label, fill=TEXT_COLOR, font=font)
    return np.asarray(pil)


def render_scene(source: Any, scan: Any = None, gt: GroundTruth | None = None, *, path: str | Path | None = None,
                 px_per_m: float | None = None, max_size: int = 640,
                 renderer: TopDownRenderer | None = None, annotate_image: bool = False) -> np.ndarray:
    """Render a World (optionally with its last ``scan``/``gt``) or a ``(geometry, scan, gt)`` tuple.

    Returns the ``(H, W, 3)`` uint8 image; with ``path``, also writes it as a PNG. Pass a ``renderer``
    built for the same map to reuse its pre-drawn background. ``annotate_image``: add a strip with a scale
    bar, the scan's time and a legend below the map (:func:`annotate`), for pictures looked at on their own.
    """
    scene = scene_arrays(source, scan, gt)
    if renderer is None or not renderer.same_map(scene["segments"], scene["pillars"]):
        renderer = TopDownRenderer(scene["bounds"], scene["segments"], scene["pillars"],
                                   px_per_m=px_per_m, max_size=max_size)
    img = renderer.render(legs=scene["legs"], aids=scene["aids"], torsos=scene["torsos"],
                          torso_classes=scene["torso_classes"], robot_pose=scene["robot_pose"],
                          robot_radius=scene["robot_radius"], goal=scene["goal"],
                          scan_xy=scene["scan_xy"], scan_parts=scene["scan_parts"])
    if annotate_image:
        time_s = getattr(gt, "time", None) if gt is not None else getattr(scan, "time", None)
        img = annotate(img, renderer, time_s=None if time_s is None else float(time_s))
    if path is not None:
        save_png(path, img)
    return img


def save_png(path: str | Path, img: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 image as PNG with Pillow (a rerun dependency), tagged ``Software: crowdsim``
    (how ``crowdsim-sim --png`` knows its own files), atomically: into a hidden temporary beside ``path``,
    then renamed, so ``path`` is the whole image or untouched. Its folder must exist."""
    import os
    import uuid

    from PIL import Image  # imported lazily: 20 ms, only needed when saving
    from PIL.PngImagePlugin import PngInfo

    path = Path(path)
    img = np.asarray(img)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"save_png: expected an (H, W, 3) uint8 image, got {img.dtype} {img.shape}")
    info = PngInfo()
    info.add_text("Software", "crowdsim")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        Image.fromarray(np.ascontiguousarray(img)).save(tmp, format="PNG", pnginfo=info)
        os.replace(tmp, path)
    except OSError as e:
        raise ValueError(f"{path}: cannot write PNG: {e.strerror or e}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return path
