"""``crowdsim-convert``: a ROS bag's laser scans (and odometry) as a DROW recording, with no ROS installation.

Example::

    crowdsim-convert corridor.bag data/mine/test                    # ROS 1 bag -> data/mine/test/corridor.bag.*
    crowdsim-convert run_2024_05_01/ data/mine/test --scanner s300_full --odom-topic /odom   # a ROS 2 bag folder
    crowdsim-convert hokuyo.mcap data/mine/test --write-scanner hokuyo.toml  # a grid of its own: write it, use it

Reads ROS 1 ``.bag`` files and ROS 2 bags (a folder with ``metadata.yaml``, or one ``.mcap`` / ``.db3`` file)
with ``rosbags`` and its type store, and writes ``OUT/<name>.bag.{csv,wp,wa,wc,odom2}`` with
:func:`detector.data.drow.write_recording` (no annotations: the three label files are empty), so that the
detectors (``crowdsim-eval``, :class:`detector.Detector`) and the statistics run on a user's own recordings.

Scans: the ``sensor_msgs/LaserScan`` topic (``--scan-topic``, needed only when there are several). Every
scan must have the same beam grid. The grid is fitted to a crowdsim scanner (``--scanner``, default ``drow``):
the scanner's beams must be beams of the bag (a crop, and every ``m``-th beam when the bag's increment is
``1/m`` of the scanner's), each within ``--angle-tolerance`` of its angle; a scan in the clockwise order
(negative ``angle_increment``) is reversed first. Ranges are never resampled: interpolating across a depth
edge would invent points between a leg and the wall behind it. A grid that does not fit is refused with one
line; ``--write-scanner FILE.toml`` then writes the bag's own grid as a scanner file (the largest set of
beams symmetric about the laser's x axis, as every crowdsim scanner is) and converts with it. A real S300's
541 beams from -135 deg to 135 deg fit ``s300_full``; DROW's own 450 beams sit half a beam (0.25 deg) off the
S300's native grid (its convention, :func:`detector.data.drow.laser_phi`), so a real S300 bag does not fit ``drow``.

Ranges (:func:`crowdsim.io.ros2.ranges_from_ros`): +-inf, NaN and values outside the message's
``[range_min, range_max]``, and values beyond the scanner's ``max_range``, become its no-return value
(29.96 m for DROW).

Times: seconds relative to the first scan, at each scan's reference time (the middle of its selected
beams: ``header.stamp`` plus that beam's index times ``time_increment``), so the time column starts at 0.0
(``crowdsim-generate``'s starts at the first scan's simulation time, one scan period after the episode start:
0.08 s for DROW; readers of the DROW format use only differences); ``--time log`` uses the bag's receive
times instead of the header stamps, for drivers that stamp badly. Stamps must increase.

The laser's mounting (``/tf_static``, composed in 3D along its chain of static transforms): an upside-down
laser (its z axis within 5 deg of pointing down, e.g. rolled 180 deg) sees beam angle ``a`` at ``-a`` from
above, so its beams are mirrored before fitting, with or without odometry; the recording is the scan seen
from above, like every DROW scan. ``--write-scanner`` takes ``mounting_height`` from the laser's height
above the root of that chain (``base_footprint`` / ``base_link``: on the floor by REP 105), and says so;
without a transform for the laser it keeps the drow preset's 0.37 m and says that.

Odometry (``.odom2``, the laser's pose): ``nav_msgs/Odometry`` (``--odom-topic``; the only one by default;
``--no-odom`` skips it) gives the pose of its child frame (e.g. ``base_link``), linearly interpolated to each
scan's reference time (scans outside the odometry's time span get no line); ``/tf_static`` gives the laser's
pose on that frame (seen from above: the direction of its x axis), composed on top. A laser tilted between
5 and 175 deg is refused with odometry (the DROW pose is planar); without it its ranges are taken as they are.

Outputs: ``OUT/<name>.bag.*`` and the ``--write-scanner`` file are never the bag or the ``--scanner`` file, nor
inside a ROS 2 bag's folder, nor in a ``crowdsim-generate`` data set (whose manifest lists what it holds); an
existing recording is replaced only with ``--force``, an existing scanner file only when this command wrote
it (its first line says so) and ``--force`` is given. Everything is written into a hidden folder inside OUT
and renamed into place at the end, so a failure (or Ctrl-C) leaves nothing, not even the folders it made.

Bad input (no LaserScan topic, a grid that does not fit, a non-finite grid or range limit, a damaged or
truncated bag, an output that exists without ``--force``) prints one line and exits with status 2; nothing
is written.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import struct
import sys
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from crowdsim.io.ros2 import ranges_from_ros
from crowdsim.sensor.scanner import ScannerSpec, get_scanner

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["ConvertError", "BagScans", "Selection", "read_bag", "fit_grid", "scanner_of_grid", "convert", "main"]

PROG = "crowdsim-convert"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
DEFAULT_TOLERANCE_DEG = 0.01
MAX_TILT = math.radians(5.0)      # a laser tilted more than this off the base's plane is refused


class ConvertError(ValueError):
    """A problem with the bag or the options, reported in one line (exit status 2)."""


# ----------------------------------------------------------------------------------------------
# reading a bag
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class BagScans:
    """The scans of one LaserScan topic (S scans of n beams) and what the odometry says about them.

    Fields: ``topic``, ``frame`` (the scans' frame id), ``stamps`` (S,) int64 ns (header stamps, or receive
    times with ``--time log``), the grid as the messages give it (float32 fields as float64: ``angle_min``,
    ``angle_increment``, ``time_increment``, ``scan_time``, ``range_min``, ``range_max``), ``ranges`` (S, n)
    float32 as published, ``odom_topic`` (or None), ``odom_stamps`` (M,) int64 ns and ``odom_poses`` (M, 3)
    float64 (x, y, theta) of its child frame ``odom_frame``, ``laser_on_base`` (3,) the laser's planar pose on
    that frame (from ``/tf_static``); the odometry fields are None without odometry. ``mount``: where
    ``/tf_static`` puts the laser (in ``odom_frame``, or in the root of its static chain without odometry;
    None when it has no transform for the laser frame); an upside-down laser's beams are mirrored.
    ``height``: (the root frame of the laser's static chain, the laser's height above it, m), or None.
    """

    topic: str
    frame: str
    stamps: np.ndarray
    angle_min: float
    angle_increment: float
    time_increment: float
    scan_time: float
    range_min: float
    range_max: float
    ranges: np.ndarray
    odom_topic: str | None = None
    odom_frame: str | None = None
    odom_stamps: np.ndarray | None = None
    odom_poses: np.ndarray | None = None
    laser_on_base: np.ndarray | None = None
    mount: LaserMount | None = None
    height: tuple[str, float] | None = None

    @property
    def num_beams(self) -> int:
        return int(self.ranges.shape[1])

    @property
    def upside_down(self) -> bool:
        return self.mount is not None and self.mount.upside_down

    def grid(self) -> str:
        """The grid in words, for messages."""
        last = self.angle_min + (self.num_beams - 1) * self.angle_increment
        return (f"{self.num_beams} beams from {math.degrees(self.angle_min):.4f} to {math.degrees(last):.4f} deg "
                f"by {math.degrees(self.angle_increment):.6f} deg"
                + (" (the laser upside down: mirrored, seen from above)" if self.upside_down else ""))


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _yaw(q: Any) -> tuple[float, float]:
    """Yaw of a quaternion, and the tilt of its z axis from the vertical (rad)."""
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0 or not math.isfinite(n):
        return math.nan, math.nan
    x, y, z, w = x / n, y / n, z / n, w / n
    zz = 1.0 - 2.0 * (x * x + y * y)                   # the rotated z axis' vertical component
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)), math.acos(max(-1.0, min(1.0, zz)))


def _choose(bag: Path, kind: str, option: str, found: list[str], wanted: str | None, optional: bool) -> str | None:
    if wanted is not None:
        if wanted not in found:
            raise ConvertError(f"{bag}: {option} {wanted!r}: no {kind} topic of that name (the bag's {kind} "
                               f"topics: {found or 'none'})")
        return wanted
    if len(found) == 1:
        return found[0]
    if not found:
        if optional:
            return None
        raise ConvertError(f"{bag}: no {kind} topic in the bag")
    raise ConvertError(f"{bag}: several {kind} topics {found}: choose one with {option}")


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def _rotation(q: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@dataclass(frozen=True)
class LaserMount:
    """Where ``/tf_static`` puts the laser frame in ``frame`` (the odometry's child frame, or the root of the
    laser's static chain): ``xyz`` (3,) m, ``planar`` (3,) its (x, y, yaw) seen from above (the yaw of its
    x axis), ``tilt`` (rad) of its z axis from the vertical, and whether it is upside down (``tilt`` within
    :data:`MAX_TILT` of 180 deg: seen from above, beam angle ``a`` of the message points at ``-a``)."""

    frame: str
    xyz: np.ndarray
    planar: np.ndarray
    tilt: float

    @property
    def upside_down(self) -> bool:
        return self.tilt >= math.pi - MAX_TILT

    @property
    def level(self) -> bool:
        return self.tilt <= MAX_TILT or self.upside_down


def _laser_mount(bag: Path, transforms: dict[str, tuple[str, Any]], laser: str, base: str | None) -> LaserMount | None:
    """The laser frame's pose in ``base`` (None: the root of its chain) from the static transforms
    {child: (parent, tf)}, composed in 3D. None when /tf_static has no transform for the laser and no ``base``
    is asked for.

    Raises:
        ConvertError: ``base`` given and not reached, a loop, a quaternion that is not a rotation.
    """
    t, q = np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])        # the laser in the current frame
    frame, seen = laser, {laser}
    if base is None and laser not in transforms:
        return None
    while frame != base:
        if frame not in transforms:
            if base is None:
                break                                      # the chain's root
            raise ConvertError(f"{bag}: /tf_static has no transform chain from the odometry's frame {base!r} "
                               f"to the laser frame {laser!r} (stopped at {frame!r}); use --no-odom")
        parent, tf = transforms[frame]
        r = tf.rotation
        qs = np.array([float(r.x), float(r.y), float(r.z), float(r.w)])
        n = float(np.linalg.norm(qs))
        if not (n > 0 and math.isfinite(n)):
            raise ConvertError(f"{bag}: /tf_static {parent!r} -> {frame!r}: rotation {qs.tolist()} is not a rotation")
        qs /= n
        step = np.array([float(tf.translation.x), float(tf.translation.y), float(tf.translation.z)])
        t = step + _rotation(qs) @ t                       # the laser in ``parent``
        q = _qmul(qs, q)
        frame = parent
        if frame in seen:
            raise ConvertError(f"{bag}: /tf_static has a loop through {frame!r}")
        seen.add(frame)
    R = _rotation(q)
    tilt = math.acos(max(-1.0, min(1.0, float(R[2, 2]))))
    return LaserMount(frame=frame, xyz=t, planar=np.array([t[0], t[1], math.atan2(R[1, 0], R[0, 0])]), tilt=tilt)


def read_bag(path: str | Path, scan_topic: str | None = None, odom_topic: str | None = None, *,
             use_odom: bool = True, time_source: str = "stamp") -> BagScans:
    """Read the LaserScan topic (and odometry, and the laser's static pose) of a ROS 1 or ROS 2 bag.

    Raises:
        ConvertError: no such topic (or several to choose from), a damaged or truncated bag, scans whose
            grid changes, stamps that do not increase, a missing or tilted static transform.
        FileNotFoundError: ``path`` does not exist.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import Stores, get_typestore

    bag = Path(path)
    if not bag.exists():
        raise FileNotFoundError(f"{bag}: no such bag")
    if time_source not in ("stamp", "log"):
        raise ConvertError(f"--time {time_source!r}: must be 'stamp' or 'log'")
    store = get_typestore(Stores.ROS2_HUMBLE)       # for ROS 2 bags without message definitions
    damaged = (AnyReaderError, Reader1Error, Reader2Error, SerdeError, EOFError, KeyError, IndexError,
               ValueError, OSError, struct.error)
    try:
        with AnyReader([bag], default_typestore=store) as reader:
            by_type: dict[str, list[str]] = {}
            for c in reader.connections:
                by_type.setdefault(c.msgtype, [])
                if c.topic not in by_type[c.msgtype]:
                    by_type[c.msgtype].append(c.topic)
            topic = _choose(bag, "sensor_msgs/LaserScan", "--scan-topic", sorted(by_type.get(LASER_SCAN, [])),
                            scan_topic, optional=False)
            otopic = None
            if use_odom:
                otopic = _choose(bag, "nav_msgs/Odometry", "--odom-topic", sorted(by_type.get(ODOMETRY, [])),
                                 odom_topic, optional=True)
            elif odom_topic is not None:
                raise ConvertError("--odom-topic and --no-odom exclude each other")
            scans = _read_scans(bag, reader, topic, time_source)
            odom = None if otopic is None else _read_odometry(bag, reader, otopic, time_source)
            static: dict[str, tuple[str, Any]] = {}
            conns = [c for c in reader.connections if c.topic == "/tf_static" and c.msgtype == TF_MESSAGE]
            for c, _, raw in (reader.messages(connections=conns) if conns else ()):   # (none: every message)
                for tf in reader.deserialize(raw, c.msgtype).transforms:
                    static[tf.child_frame_id.lstrip("/")] = (tf.header.frame_id.lstrip("/"), tf.transform)
            mount = _laser_mount(bag, static, scans["frame"], None if odom is None else odom[0])
            root = mount if odom is None else _laser_mount(bag, static, scans["frame"], None)
            laser_on_base = None
            if odom is not None:
                if not mount.level:
                    raise ConvertError(f"{bag}: /tf_static tilts the laser {scans['frame']!r} by "
                                       f"{math.degrees(mount.tilt):.1f} deg on {odom[0]!r} (neither level nor upside "
                                       "down): the DROW odometry is planar; use --no-odom")
                laser_on_base = mount.planar
    except ConvertError:
        raise
    except damaged as e:
        raise ConvertError(f"{bag}: cannot read the bag (damaged or truncated?): {type(e).__name__}: {e}") from None
    return BagScans(topic=topic, odom_topic=None if odom is None else otopic, laser_on_base=laser_on_base, mount=mount,
                    height=None if root is None else (root.frame, float(root.xyz[2])),
                    odom_frame=None if odom is None else odom[0],
                    odom_stamps=None if odom is None else odom[1], odom_poses=None if odom is None else odom[2],
                    **{k: v for k, v in scans.items()})


def _unusable(m: Any) -> str | None:
    """Why a LaserScan's grid or range limits cannot be used (a non-finite field, fewer than 2 beams, a zero
    increment, limits out of order), naming the field; None when they can."""
    for name in ("angle_min", "angle_increment", "time_increment", "scan_time", "range_min", "range_max"):
        v = float(getattr(m, name))
        if not math.isfinite(v):
            return f"{name} = {v!r}: must be a finite number"
    if len(m.ranges) < 2:
        return f"{len(m.ranges)} beams: not a usable beam grid (at least 2)"
    if float(m.angle_increment) == 0.0:
        return "angle_increment = 0.0: not a usable beam grid"
    if not 0.0 <= float(m.range_min) < float(m.range_max):
        return (f"range_min = {float(m.range_min)!r}, range_max = {float(m.range_max)!r}: must satisfy "
                "0 <= range_min < range_max")
    return None


def _read_scans(bag: Path, reader: Any, topic: str, time_source: str) -> dict[str, Any]:
    conns = [c for c in reader.connections if c.topic == topic]
    stamps, ranges = [], []
    grid = None
    frame = ""
    for k, (c, log_ns, raw) in enumerate(reader.messages(connections=conns)):
        m = reader.deserialize(raw, c.msgtype)
        g = (len(m.ranges), float(m.angle_min), float(m.angle_increment))
        why = _unusable(m)
        if why:
            raise ConvertError(f"{bag}: {topic} message {k}: {why}")
        if grid is None:
            grid = g
            frame = m.header.frame_id.lstrip("/")
            fields = {"angle_min": float(m.angle_min), "angle_increment": float(m.angle_increment),
                      "time_increment": float(m.time_increment), "scan_time": float(m.scan_time),
                      "range_min": float(m.range_min), "range_max": float(m.range_max)}
        elif g != grid:
            raise ConvertError(f"{bag}: {topic} message {k}: the beam grid changes ({g[0]} beams from angle_min "
                               f"{g[1]!r} by {g[2]!r}; the first scan: {grid[0]} from {grid[1]!r} by {grid[2]!r})")
        stamps.append(_stamp_ns(m.header) if time_source == "stamp" else int(log_ns))
        ranges.append(np.asarray(m.ranges, dtype=np.float32))
    if not stamps:
        raise ConvertError(f"{bag}: {topic} holds no messages")
    st = np.array(stamps, dtype=np.int64)
    bad = np.flatnonzero(np.diff(st) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        what = "header stamps" if time_source == "stamp" else "receive times"
        raise ConvertError(f"{bag}: {topic} message {k}: {what} do not increase ({st[k - 1]} ns, then {st[k]} ns)"
                           + ("; --time log uses the bag's receive times" if time_source == "stamp" else ""))
    return {"frame": frame, "stamps": st, "ranges": np.stack(ranges), **fields}


def _read_odometry(bag: Path, reader: Any, topic: str, time_source: str) -> tuple[str, np.ndarray, np.ndarray] | None:
    conns = [c for c in reader.connections if c.topic == topic]
    stamps, poses = [], []
    child = None
    for c, log_ns, raw in reader.messages(connections=conns):
        m = reader.deserialize(raw, c.msgtype)
        child = child or m.child_frame_id.lstrip("/")
        p = m.pose.pose
        yaw, _ = _yaw(p.orientation)
        stamps.append(_stamp_ns(m.header) if time_source == "stamp" else int(log_ns))
        poses.append((float(p.position.x), float(p.position.y), yaw))
    if not stamps:
        return None
    st = np.array(stamps, dtype=np.int64)
    pz = np.array(poses, dtype=np.float64)
    order = np.argsort(st, kind="stable")
    st, pz = st[order], pz[order]
    keep = np.concatenate([[True], np.diff(st) > 0])     # repeated stamps: the first
    if not np.all(np.isfinite(pz[keep])):
        raise ConvertError(f"{bag}: {topic}: non-finite odometry pose")
    return child or "base_link", st[keep], pz[keep]


# ----------------------------------------------------------------------------------------------
# fitting the beam grid
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Selection:
    """Which of the bag's n beams make the scanner's N: beams ``first + stride * i`` (i < N) of the scan in
    counter-clockwise order (reversed first when ``reverse``), and the largest angle error (rad)."""

    first: int
    stride: int
    count: int
    reverse: bool
    max_error: float

    def indices(self, n: int) -> np.ndarray:
        """The selected beams as indices into the message's ``ranges`` (n,), in the scanner's order."""
        idx = self.first + self.stride * np.arange(self.count)
        return (n - 1 - idx) if self.reverse else idx


def _ccw(bag: BagScans) -> tuple[float, float, bool]:
    """The grid in counter-clockwise order seen from above: first angle, increment (> 0), whether it was
    reversed (an upside-down laser's beam ``a`` points at ``-a``: its grid is mirrored first)."""
    n, a0, inc = bag.num_beams, bag.angle_min, bag.angle_increment
    if bag.upside_down:
        a0, inc = -a0, -inc
    if inc > 0:
        return a0, inc, False
    return a0 + (n - 1) * inc, -inc, True


def fit_grid(bag: BagScans, spec: ScannerSpec, tolerance: float) -> Selection:
    """The beams of the bag that are the scanner's beams, each within ``tolerance`` rad; ConvertError if none."""
    n = bag.num_beams
    a0, inc, rev = _ccw(bag)
    phi = spec.beam_angles()
    N = spec.num_beams
    want = (f"scanner {spec.name!r} ({N} beams from {math.degrees(phi[0]):.4f} to {math.degrees(phi[-1]):.4f} deg "
            f"by {math.degrees(spec.angle_increment):.6f} deg)")
    hint = "; convert with a scanner of that grid (--scanner FILE.toml), or write the bag's own with --write-scanner FILE.toml"
    stride = int(round(spec.angle_increment / inc))
    if stride < 1:
        raise ConvertError(f"the bag's grid ({bag.grid()}) is coarser than {want}{hint}")
    first = int(round((phi[0] - a0) / inc))
    if first < 0 or first + stride * (N - 1) > n - 1:
        raise ConvertError(f"the bag's grid ({bag.grid()}) does not cover {want}{hint}")
    angles = a0 + (first + stride * np.arange(N)) * inc
    err = float(np.max(np.abs(angles - phi)))
    if not err <= tolerance:
        raise ConvertError(f"the bag's grid ({bag.grid()}) does not fit {want}: its nearest beams are up to "
                           f"{math.degrees(err):.4f} deg off (tolerance {math.degrees(tolerance):g} deg){hint}")
    return Selection(first=first, stride=stride, count=N, reverse=rev, max_error=err)


def scanner_of_grid(bag: BagScans, name: str, tolerance: float) -> ScannerSpec:
    """A scanner spec of the bag's own grid: its increment, and the largest run of its beams symmetric about
    the laser's x axis (a crowdsim scanner's beams are ``(i - (N-1)/2) * increment``); its ranges and, from
    ``time_increment`` and ``scan_time``, its timing, and its mounting height from ``/tf_static``
    (:func:`mounting_height`; the other fields, and the height when the bag does not give it: the ``drow``
    preset's, edit the file for yours). ConvertError when no beams are symmetric about 0."""
    n = bag.num_beams
    a0, inc, _ = _ccw(bag)
    u = -a0 / inc                                     # where 0 rad falls, in beams
    tol = tolerance / inc
    if abs(u - round(u)) <= tol:                      # a beam at 0: an odd number of beams
        c = int(round(u))
        half = min(c, n - 1 - c)
        count = 2 * half + 1
    elif abs(u - math.floor(u) - 0.5) <= tol:         # 0 between two beams: an even number
        c = int(math.floor(u))
        half = min(c + 1, n - 1 - c)
        count = 2 * half
    else:
        raise ConvertError(f"the bag's grid ({bag.grid()}) has no beams symmetric about the laser's x axis (0 deg "
                           f"lies {abs(u - round(u)):.3f} beams from a beam): no crowdsim scanner can hold it")
    if count < 2:
        raise ConvertError(f"the bag's grid ({bag.grid()}) has fewer than 2 beams symmetric about 0 deg")
    scan_period = bag.scan_time
    if not scan_period > 0 and len(bag.stamps) > 1:
        scan_period = float(np.median(np.diff(bag.stamps))) * 1e-9
    if not scan_period > 0:
        scan_period = 0.1
    ti = abs(bag.time_increment)
    if ti > 0:
        mirror = ti * 2 * math.pi / inc               # beam_period = mirror_period * increment / 2 pi
        rotations = max(1, int(round(scan_period / mirror)))
        skew = True
    else:
        mirror, rotations, skew = scan_period, 1, False
    range_max = float(bag.range_max)
    fields: dict[str, Any] = {"name": name, "num_beams": count, "angle_increment": inc, "mirror_period": mirror,
                              "rotations_per_scan": rotations, "time_skew": skew,
                              "max_range": range_max, "min_range": max(0.0, float(bag.range_min)),
                              "no_return": 29.96 if range_max < 29.96 else round(range_max + 0.01, 2)}
    height = mounting_height(bag)
    if height is not None:
        fields["mounting_height"] = height[1]
    try:
        return ScannerSpec.from_dict(fields, source=f"the bag's grid ({bag.grid()})")
    except ValueError as e:
        raise ConvertError(str(e)) from None


def mounting_height(bag: BagScans) -> tuple[str, float] | None:
    """(frame, m): the laser's height above the root frame of its ``/tf_static`` chain (``base_footprint`` or
    ``base_link``, on the floor by REP 105's convention), when the bag has one and it lies in
    ``ScannerSpec``'s ``(0, 2.5]`` m; else None (the scanner file then keeps the drow preset's 0.37 m)."""
    if bag.height is None or not 0.0 < bag.height[1] <= 2.5:
        return None
    return bag.height[0], round(bag.height[1], 6)


def _scanner_toml(spec: ScannerSpec, comment: str) -> str:
    """The geometry and timing fields of ``spec`` as a scanner file (``ScannerSpec.from_file`` reads it)."""
    from crowdsim.sim.scenario import to_toml

    keys = ("name", "num_beams", "angle_increment", "mirror_period", "rotations_per_scan", "time_skew",
            "max_range", "min_range", "no_return", "mounting_height")
    d = spec.to_dict()
    return f"# {comment}\n" + to_toml({k: d[k] for k in keys})


# ----------------------------------------------------------------------------------------------
# converting
# ----------------------------------------------------------------------------------------------
def _interpolate_poses(t: np.ndarray, ts: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses (x, y, theta) at times ``t`` (ns) from samples at ``ts``: linear, theta unwrapped; (mask, (T, 3))
    for the times inside the samples' span."""
    inside = (t >= ts[0]) & (t <= ts[-1])
    tt = t[inside].astype(np.float64)
    tsf = ts.astype(np.float64)
    th = np.unwrap(poses[:, 2])
    out = np.stack([np.interp(tt, tsf, poses[:, 0]), np.interp(tt, tsf, poses[:, 1]), np.interp(tt, tsf, th)], axis=1)
    out[:, 2] = (out[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return inside, out


@dataclass(frozen=True)
class ConvertResult:
    """What :func:`convert` wrote: the recording's prefix, scans, beams, the selection and odometry lines."""

    prefix: Path
    scans: int
    selection: Selection
    no_return: int
    odometry_lines: int


def convert(bag: BagScans, out_dir: str | Path, name: str, spec: ScannerSpec, tolerance: float) -> ConvertResult:
    """Write ``bag``'s scans fitted to ``spec`` as the DROW recording ``out_dir/<name>.bag`` (atomic)."""
    from crowdsim.sim.robot import compose
    from detector.data import drow

    sel = fit_grid(bag, spec, tolerance)
    idx = sel.indices(bag.num_beams)
    ranges = ranges_from_ros(bag.ranges[:, idx], bag.range_min, bag.range_max, spec.no_return)
    beyond = ranges > np.float32(spec.max_range)
    ranges[beyond] = np.float32(spec.no_return)
    no_return = int(np.count_nonzero(ranges == np.float32(spec.no_return)))
    # the reference time of a scan: the middle of its selected beams, in measurement order
    middle = 0.5 * (float(idx[0]) + float(idx[-1]))
    ref = bag.stamps + np.int64(round(middle * bag.time_increment * 1e9))
    times = (ref - ref[0]).astype(np.float64) * 1e-9
    seqs = np.arange(len(ref), dtype=np.int64)
    odom = None
    if bag.odom_poses is not None and bag.laser_on_base is not None:
        inside, base = _interpolate_poses(ref, bag.odom_stamps, bag.odom_poses)
        laser = compose(base, np.broadcast_to(bag.laser_on_base, base.shape))
        odom = np.column_stack([seqs[inside].astype(np.float64), times[inside], laser])
        if not len(odom):
            odom = None
    stale = Path(out_dir) / f"{name}.bag.odom2"
    if odom is None and stale.exists():       # a replaced recording's odometry must not outlive it
        stale.unlink()
    prefix = drow.write_recording(out_dir, name, seqs, times, ranges, None, [], odometry=odom)
    return ConvertResult(prefix=prefix, scans=len(seqs), selection=sel, no_return=no_return,
                         odometry_lines=0 if odom is None else len(odom))


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    from detector.cli import ArgumentParser

    p = ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("bag", type=Path, help="a ROS 1 .bag, a ROS 2 bag folder, or a .mcap / .db3 file")
    p.add_argument("out", type=Path, help="the folder to write <name>.bag.{csv,wp,wa,wc,odom2} in (created)")
    p.add_argument("--name", default=None, help="recording name (default: the bag's name)")
    p.add_argument("--scan-topic", default=None, help="the LaserScan topic (needed when there are several)")
    p.add_argument("--odom-topic", default=None, help="the Odometry topic (default: the only one, if any)")
    p.add_argument("--no-odom", action="store_true", help="write no .odom2")
    p.add_argument("--scanner", default=None, help="fit the beams to this scanner (preset or .toml/.json file; "
                   "default: drow)")
    p.add_argument("--write-scanner", type=Path, default=None, metavar="FILE.toml",
                   help="write the bag's own grid as a scanner file and convert with it (instead of --scanner)")
    p.add_argument("--angle-tolerance", type=float, default=DEFAULT_TOLERANCE_DEG, metavar="DEG",
                   help="largest angle between a scanner beam and the bag's beam taken for it, degrees")
    p.add_argument("--time", choices=("stamp", "log"), default="stamp",
                   help="scan times from the header stamps or the bag's receive times")
    p.add_argument("--force", action="store_true", help="replace an existing recording (and scanner file)")
    return p


def _default_name(bag: Path) -> str:
    name = bag.resolve().name if bag.is_dir() else bag.name
    for suffix in (".mcap", ".db3", ".bag"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name).lstrip(".")
    return safe or "recording"


RECORDING_SUFFIXES = ("csv", "wp", "wa", "wc", "odom2")


def _scanner_file_is_ours(path: Path) -> bool:
    """A scanner file this command wrote: its first line is the comment :func:`_run` puts there."""
    with open(path, "rb") as f:
        return f.readline(4096).startswith(f"# written by {PROG} ".encode())


def _check_outputs(args: argparse.Namespace, name: str) -> None:
    """Every output path before the bag is read: none is an input or inside a bag folder, OUT is no folder of a
    crowdsim-generate data set (its manifest lists what it holds), an existing recording is replaced only with
    ``--force``, and an existing scanner file only when this command wrote it (and ``--force``).

    Raises:
        UsageError: naming the option, the path and the rule.
    """
    from detector.cli import UsageError, check_new_output_file, check_not_input, check_output_dir
    from detector.data.manifest import read_metadata

    inputs = [args.bag] + ([Path(args.scanner)] if args.scanner and Path(args.scanner).suffix in (".toml", ".json")
                           else [])
    folders = [args.bag] if args.bag.is_dir() else []
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"OUT = {str(args.out)!r}: is not a folder")
    check_output_dir("OUT", args.out)
    check_not_input("OUT", args.out, inputs, folders=folders)
    for d in (args.out, args.out.parent):
        if d.is_dir() and read_metadata(d) is not None:
            raise UsageError(f"OUT = {str(args.out)!r}: {'is' if d == args.out else 'lies in'} the crowdsim-generate "
                             f"data set {d}, whose manifest lists what it holds: convert into a folder of your own")
    for suffix in RECORDING_SUFFIXES:
        check_new_output_file("OUT", args.out / f"{name}.bag.{suffix}", inputs=inputs, folders=folders,
                              force=args.force, prog=PROG)
    if args.write_scanner is not None:
        check_new_output_file("--write-scanner", args.write_scanner, suffix=".toml", inputs=inputs, folders=folders,
                              force=args.force, ours=_scanner_file_is_ours, prog=PROG)


def main(argv: Sequence[str] | None = None) -> int:
    """The ``crowdsim-convert`` command; returns the exit status (0 done, 2 bad bag or option, 130 Ctrl-C)."""
    from detector.cli import run_main

    return run_main(PROG, _run, argv, interrupted="nothing partial was written")


def _run(argv: Sequence[str] | None) -> int:
    import shutil

    from detector.cli import Outputs

    args = _parser().parse_args(argv)
    try:
        if not (math.isfinite(args.angle_tolerance) and args.angle_tolerance > 0):
            raise ConvertError(f"--angle-tolerance {args.angle_tolerance!r}: must be a positive number of degrees")
        if args.write_scanner is not None and args.scanner is not None:
            raise ConvertError("--write-scanner and --scanner exclude each other (the scanner is the bag's own)")
        if args.write_scanner is not None and args.write_scanner.suffix != ".toml":
            raise ConvertError(f"--write-scanner {str(args.write_scanner)!r}: must end in .toml")
        if not args.bag.exists():
            raise ConvertError(f"{args.bag}: no such bag")
        name = args.name if args.name is not None else _default_name(args.bag)
        if not name or "/" in name or name.startswith("."):
            raise ConvertError(f"--name {name!r}: must be a plain file name")
        _check_outputs(args, name)
        spec = None if args.write_scanner is not None else get_scanner(args.scanner or "drow")
        tol = math.radians(args.angle_tolerance)
        with Outputs() as made:
            made.probe("OUT", args.out / f"{name}.bag.csv")           # the folders are made (and removed on failure)
            if args.write_scanner is not None:
                made.probe("--write-scanner", args.write_scanner)
            bag = read_bag(args.bag, args.scan_topic, args.odom_topic, use_odom=not args.no_odom,
                           time_source=args.time)
            text = None
            if args.write_scanner is not None:
                own = scanner_of_grid(bag, name, tol)
                height = mounting_height(bag)
                text = _scanner_toml(own, f"written by {PROG} from {args.bag.name} ({bag.topic}: {bag.grid()}); "
                                          + (f"mounting_height: the laser above {height[0]!r} in /tf_static"
                                             if height else "mounting_height: not in the bag's /tf_static, the "
                                             "drow preset's: edit it"))
                spec = ScannerSpec.from_dict(tomllib.loads(text), source=str(args.write_scanner))  # what the file says
                fit_grid(bag, spec, tol)            # fits by construction; checked before anything is written
            # everything into a hidden folder inside OUT first, then renamed into place (the .csv last): a
            # failure leaves neither a recording nor a scanner file behind
            stage = made.folder(args.out / f".{PROG}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
            try:
                res = convert(bag, stage, name, spec, tol)
                if text is not None:
                    (stage / "scanner.toml").write_text(text)
                    os.replace(stage / "scanner.toml", made.add(args.write_scanner))
                stale = args.out / f"{name}.bag.odom2"
                if res.odometry_lines == 0 and stale.exists():     # a replaced recording's odometry must not outlive it
                    stale.unlink()
                for suffix in sorted(RECORDING_SUFFIXES, key=lambda x: x == "csv"):
                    f = stage / f"{name}.bag.{suffix}"
                    if f.exists():
                        os.replace(f, made.add(args.out / f.name))
            finally:
                shutil.rmtree(stage, ignore_errors=True)
        res = dataclasses.replace(res, prefix=args.out / f"{name}.bag")
    except OSError as e:                           # (ConvertError and a bad scanner file: run_main says them)
        raise ConvertError(f"{e.filename or args.out}: {e.strerror or e}") from None
    s = res.selection
    print(f"{args.bag}: {bag.topic}: {res.scans} scans of {bag.num_beams} beams -> {res.prefix}.csv: "
          f"{s.count} beams for scanner {spec.name!r} (from beam {s.first}, every {s.stride}"
          f"{', reversed' if s.reverse else ''}; angles within {math.degrees(s.max_error):.2g} deg); "
          f"{res.no_return} no-return readings")
    if args.write_scanner is not None:
        h = mounting_height(bag)
        print(f"scanner file of the bag's grid: {args.write_scanner} (use it with --scanner, crowdsim-sim, Detector); "
              + (f"mounting_height {h[1]:g} m (the laser above {h[0]!r} in /tf_static)" if h else
                 f"mounting_height {spec.mounting_height:g} m (the drow preset's: the bag's /tf_static does not give "
                 "it; edit the file)"))
    if bag.upside_down:
        print(f"laser: upside down in /tf_static ({math.degrees(bag.mount.tilt):.1f} deg from upright): its beams "
              "are mirrored, so that the recording is the scan seen from above")
    elif bag.mount is not None and not bag.mount.level:
        print(f"laser: tilted {math.degrees(bag.mount.tilt):.1f} deg in /tf_static: its ranges are taken as they are")
    if bag.odom_topic is None:
        print("odometry: none (no .odom2)" + (" (--no-odom)" if args.no_odom else ""))
    else:
        print(f"odometry: {bag.odom_topic}, the laser on {bag.odom_frame!r} at "
              f"({bag.laser_on_base[0]:.3f}, {bag.laser_on_base[1]:.3f}, {math.degrees(bag.laser_on_base[2]):.2f} deg): "
              f"{res.odometry_lines} of {res.scans} scans inside its time span")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
