"""ROS 2 interop, out: a simulation as an MCAP bag of ROS 2 messages, with no ROS installation.

:class:`McapBagWriter` writes one bag (the ``mcap`` package, profile ``ros2``, zstd chunks) that ``ros2 bag play``
replays and Foxglove or RViz open; :class:`McapBagFile` writes it to a file atomically (``crowdsim-sim --mcap``,
``crowdsim-generate --mcap``). Message definitions (the schemas) come from ``rosbags``' ROS 2 Humble type store:
one wire layout from Humble to Kilted. The messages are CDR-encoded here, with numpy templates (:class:`_Layout`):
``mcap-ros2-support``'s generic encoder took 275 us for one LaserScan and 1.5 ms for a MarkerArray of 30 markers
on the development machine, as much as a whole simulation step. The tests decode every topic with
``mcap-ros2-support``'s decoder and check the bytes against ``rosbags``' serializer.

Topics (stamps and log times are simulation time, seconds since the episode start: play with ``--clock``):

- ``/scan`` (``sensor_msgs/msg/LaserScan``, frame ``laser``): every scan, see below.
- ``/odom`` (``nav_msgs/msg/Odometry``, frame ``odom``, child ``base_link``): the odometry's estimate of the
  base pose and the base's twist in ``base_link``. Covariances: not modelled, so unknown by the convention of
  ``sensor_msgs`` (``Imu``): element 0 of both ``pose.covariance`` and ``twist.covariance`` is -1, the rest 0.
- ``/tf`` (``tf2_msgs/msg/TFMessage``): ``odom -> base_link`` (the odometry) and ``map -> odom`` (the true
  correction, what a perfect localiser would publish: the identity while odometry is exact), one per scan at
  its reference time; and two more, so that every scan's beams lie inside the transforms a tf2 lookup
  interpolates between (``laser_geometry`` looks up each scan's first and last beam): one at the first
  scan's first beam (its ``header.stamp``, 12.5 ms before its reference time for DROW) and one at the last
  scan's last beam, the base pose there extrapolated from the nearest scan's with the base's twist (constant
  velocity over half a sweep), the correction held.
- ``/tf_static`` (``tf2_msgs/msg/TFMessage``, transient-local): ``base_link -> laser``, the scanner offset at
  its mounting height, once.
- ``/ground_truth/persons``, ``/ground_truth/walkers``, ``/ground_truth/wheelchairs``
  (``geometry_msgs/msg/PoseArray``, frame ``laser``): every agent of the class (the DROW classes), in agent
  order: its centre in the scan plane (z = 0 of ``laser``, so ``ScannerSpec.mounting_height`` above the
  floor, where the scan's points lie; the DROW annotations' plane) and walking direction (yaw) at the
  scan's reference time.
- ``/ground_truth/markers`` (``visualization_msgs/msg/MarkerArray``, frame ``laser``): ns ``legs`` id 0, every
  leg as one sphere list; ns ``agents``, one cylinder per agent whose id is the agent's id (stable over the
  run: for trackers), coloured by class.
- ``/walls`` (``visualization_msgs/msg/MarkerArray``, frame ``map``, transient-local): the map, once: walls as
  one line list at the scan plane's height, pillars as cylinders.
- ``/tracks/markers`` (``visualization_msgs/msg/MarkerArray``, frame ``laser``; only in bags written with
  tracks, ``crowdsim-sim --track``): every scan, a DELETEALL and then each track as an arrow from its position
  along its velocity (where it is in 1 s; ns ``tracks``, id = the track's) and its id as text (ns ``track_ids``).

Frames follow REP 105: ``map`` is the world frame, ``odom`` starts at the robot's true start pose (so it is
``map`` while odometry is exact), ``base_link`` is the robot base on the floor, ``laser`` the scanner
(x forward, y left, at ``ScannerSpec.mounting_height``).

Times. A scan's ``header.stamp`` is its first beam (ROS convention): the reference time (the middle beam)
minus ``(N - 1) / 2`` beam periods, :func:`first_beam_time`; ``time_increment`` is the beam period
(``ScannerSpec.beam_period``, 55.6 us for DROW; 0 without ``time_skew``), so beam ``i`` is measured at
``stamp + i * time_increment``. Odometry, TF and ground truth are stamped at the scan's reference time. Every
message of a scan is logged (MCAP log time, ROS receive time) at the simulation time of that scan, its
reference time; the static topics at time 0.

LaserScan fields: ``angle_min``/``angle_max`` = the first and last of ``ScannerSpec.beam_angles()`` (beam 0 is
the rightmost), ``angle_increment``, ``scan_time`` = the scan period (0.08 s for DROW), ``range_min``,
``range_max`` = the spec's, ``intensities`` empty (the S300 reports none).

No return. DROW writes 29.96 m (``ScannerSpec.no_return``) where nothing returned, whatever the cause; ROS
(REP 117) writes -inf for a detection nearer than ``range_min`` and +inf for no detection within range.
Out (:func:`ranges_to_ros`): a beam whose echo was nearer than the scanner's ``min_range``
(``ReturnCause.TOO_NEAR`` in ``Scan.beam_return``) becomes -inf; the other no-return beams (nothing in range,
too dark, glass, a random dropout: what a real driver cannot tell apart from no echo) and anything above
``max_range`` (29.95 m) +inf. In (:func:`ranges_from_ros`): +-inf, NaN and anything outside
``[range_min, range_max]`` become the scanner's no-return value. Ranges are float32 in ROS, as in the DROW files.
"""
from __future__ import annotations

import json
import math
import os
import struct
import uuid
from pathlib import Path
from typing import Any, BinaryIO, Mapping

import numpy as np

from crowdsim.sensor.ground_truth import GroundTruth
from detector.data.labels import AgentClass, ReturnCause
from crowdsim.io.render import class_colors
from crowdsim.sensor.measurement import Scan
from crowdsim.sensor.scanner import ScannerSpec

__all__ = [
    "McapBagWriter", "McapBagFile", "TOPICS", "MAP_FRAME", "ODOM_FRAME", "BASE_FRAME", "LASER_FRAME",
    "ranges_to_ros", "ranges_from_ros", "first_beam_time", "to_nanoseconds", "qos_profile_yaml", "msgdef",
]

MAP_FRAME, ODOM_FRAME, BASE_FRAME, LASER_FRAME = "map", "odom", "base_link", "laser"

#: topic -> ROS 2 message type (the table in the module docstring)
TOPICS: dict[str, str] = {
    "/scan": "sensor_msgs/msg/LaserScan",
    "/odom": "nav_msgs/msg/Odometry",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/ground_truth/persons": "geometry_msgs/msg/PoseArray",
    "/ground_truth/walkers": "geometry_msgs/msg/PoseArray",
    "/ground_truth/wheelchairs": "geometry_msgs/msg/PoseArray",
    "/ground_truth/markers": "visualization_msgs/msg/MarkerArray",
    "/walls": "visualization_msgs/msg/MarkerArray",
}
LATCHED = ("/tf_static", "/walls")
CLASS_TOPICS = {AgentClass.PERSON: "/ground_truth/persons", AgentClass.WALKER: "/ground_truth/walkers",
                AgentClass.WHEELCHAIR: "/ground_truth/wheelchairs"}
# display sizes of the agent cylinders, m (diameter, height): only what Foxglove / RViz draw
AGENT_DISPLAY = {AgentClass.PERSON: (0.45, 1.75), AgentClass.WALKER: (0.75, 1.65), AgentClass.WHEELCHAIR: (0.8, 1.3)}
_DISPLAY_SIZE = np.array([AGENT_DISPLAY[AgentClass(k)] for k in range(len(AgentClass))])          # by class
_DISPLAY_RGBA = np.concatenate([class_colors(np.arange(len(AgentClass))) / 255.0,
                                np.full((len(AgentClass), 1), 0.6)], axis=1)                    # by class
MARKER_ARROW, MARKER_CYLINDER, MARKER_LINE_LIST, MARKER_SPHERE_LIST, MARKER_TEXT = 0, 3, 5, 7, 9
MARKER_ADD, MARKER_DELETEALL = 0, 3
#: ``/tracks/markers``, written by a writer made with ``tracks=True`` (``crowdsim-sim --track``)
TRACKS_TOPIC = "/tracks/markers"
_TYPESTORE = "ros2_humble"


# ----------------------------------------------------------------------------------------------
# times and ranges
# ----------------------------------------------------------------------------------------------
def to_nanoseconds(t: float) -> int:
    """Seconds (float) to integer nanoseconds, rounded to the nearest (MCAP log times, ROS stamps)."""
    return int(round(float(t) * 1e9))


def first_beam_time(reference_time: float, spec: ScannerSpec) -> float:
    """When the first beam (beam 0, the rightmost) of a scan was measured: its ``header.stamp``, s.

    ``reference_time`` is the scan's (its middle beam, ``Scan.time``); without ``time_skew`` every beam is
    measured at the reference time.
    """
    if not spec.time_skew:
        return float(reference_time)
    return float(reference_time) - (spec.num_beams - 1) / 2.0 * spec.beam_period


def ranges_to_ros(ranges: np.ndarray, spec: ScannerSpec, beam_return: np.ndarray | None = None) -> np.ndarray:
    """DROW-style ranges (N,) (``spec.no_return`` where nothing returned) as ROS ranges (N,) float32 by REP 117:
    +inf where nothing returned, -inf where ``beam_return`` (N,) (``Scan.beam_return``, when given) says the
    echo was nearer than ``min_range`` (``ReturnCause.TOO_NEAR``)."""
    r = np.asarray(ranges, dtype=np.float64)
    out = r.astype(np.float32)
    none = (r == spec.no_return) | (r > spec.max_range)
    out[none] = np.inf
    if beam_return is not None:
        out[none & (np.asarray(beam_return) == int(ReturnCause.TOO_NEAR))] = -np.inf
    return out


def ranges_from_ros(ranges: np.ndarray, range_min: float, range_max: float, no_return: float) -> np.ndarray:
    """ROS ranges (N,) as DROW-style ranges (N,) float32: +-inf, NaN and values outside
    ``[range_min, range_max]`` (the message's own limits) become ``no_return``."""
    r = np.asarray(ranges, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(r) | (r < np.float32(range_min)) | (r > np.float32(range_max))
    return np.where(bad, np.float32(no_return), r)


# ----------------------------------------------------------------------------------------------
# schemas and QoS
# ----------------------------------------------------------------------------------------------
_MSGDEFS: dict[str, str] = {}


def msgdef(msgtype: str) -> str:
    """The ``ros2msg`` schema text of a ROS 2 type (with its dependencies), from ``rosbags``' Humble store."""
    text = _MSGDEFS.get(msgtype)
    if text is None:
        from rosbags.typesys import Stores, get_typestore

        text, _ = get_typestore(Stores(_TYPESTORE)).generate_msgdef(msgtype, ros_version=2)
        _MSGDEFS[msgtype] = text
    return text


def qos_profile_yaml(*, latched: bool, depth: int | None = None) -> str:
    """``offered_qos_profiles`` of a channel, as rosbag2 stores it (a YAML list of one profile, the integer
    enums that every rosbag2 reads back: history 1 keep-last, reliability 1 reliable, durability 1
    transient-local or 2 volatile, liveliness 1 automatic, zero durations = unspecified)."""
    depth = (1 if latched else 10) if depth is None else int(depth)
    zero = "\n    sec: 0\n    nsec: 0"
    return (f"- history: 1\n  depth: {depth}\n  reliability: 1\n  durability: {1 if latched else 2}\n"
            f"  deadline:{zero}\n  lifespan:{zero}\n  liveliness: 1\n  liveliness_lease_duration:{zero}\n"
            f"  avoid_ros_namespace_conventions: false\n")


# ----------------------------------------------------------------------------------------------
# CDR
# ----------------------------------------------------------------------------------------------
_I32, _U32, _STAMP = struct.Struct("<i"), struct.Struct("<I"), struct.Struct("<iI")
_ZEROS36 = (0.0,) * 36
_UNKNOWN36 = (-1.0,) + (0.0,) * 35      # a covariance not modelled: -1 in element 0 (sensor_msgs' convention)
_STRINGS: dict[str, bytes] = {}


def _string_bytes(s: str) -> bytes:
    """A CDR string: uint32 length (with the NUL), UTF-8 bytes, NUL (cached: frames and namespaces repeat)."""
    b = _STRINGS.get(s)
    if b is None:
        raw = s.encode("utf-8")
        b = _U32.pack(len(raw) + 1) + raw + b"\0"
        if len(_STRINGS) < 1024:
            _STRINGS[s] = b
    return b


class _Cdr:
    """One message being encoded in little-endian CDR (XCDR1), ROS 2's wire format for plain types.

    Every primitive is aligned to its size (at most 8) relative to the start of the payload, after the
    4-byte encapsulation header; strings are a uint32 length (with the NUL), the bytes and a NUL;
    sequences a uint32 count and their elements (an empty one has no padding).
    """

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00")      # encapsulation: CDR, little endian

    def at(self, size: int) -> int:
        """Pad to ``size`` alignment; the offset (in ``buf``) where a field of that size goes next."""
        r = (len(self.buf) - 4) % size
        if r:
            self.buf += bytes(size - r)
        return len(self.buf)

    def u32(self, v: int) -> None:
        self.at(4)
        self.buf += _U32.pack(v)

    def i32(self, v: int) -> None:
        self.at(4)
        self.buf += _I32.pack(v)

    def boolean(self, v: bool) -> None:
        self.buf.append(1 if v else 0)

    def f64s(self, a: Any) -> None:
        """A run of float64 (a struct of doubles, or a fixed array of them), no count: an array, or a tuple
        of floats (packed with ``struct``, cheaper for a handful)."""
        self.at(8)
        if isinstance(a, tuple):
            self.buf += struct.pack(f"<{len(a)}d", *a)
        else:
            self.buf += np.ascontiguousarray(a, dtype="<f8").tobytes()

    def f32s(self, a: Any) -> None:
        self.at(4)
        self.buf += np.ascontiguousarray(a, dtype="<f4").tobytes()

    def seq_f32(self, a: np.ndarray) -> None:
        self.u32(len(a))
        if len(a):
            self.f32s(a)

    def seq_f64s(self, a: np.ndarray) -> None:
        """A sequence of structs of doubles (Point, Pose): ``a`` (K, n) float64."""
        self.u32(len(a))
        if len(a):
            self.f64s(a)

    def string(self, s: str) -> None:
        self.at(4)
        self.buf += _string_bytes(s)

    def stamp(self, ns: int) -> None:
        self.at(4)
        self.buf += _STAMP.pack(*divmod(int(ns), 1_000_000_000))

    def header(self, ns: int, frame: str) -> None:
        """std_msgs/Header: the stamp (int32 sec, uint32 nanosec) and the frame id (4-aligned after it)."""
        self.at(4)
        self.buf += _STAMP.pack(*divmod(int(ns), 1_000_000_000)) + _string_bytes(frame)

    def bytes(self) -> bytes:
        return bytes(self.buf)


def _marker(c: _Cdr, stamp_ns: int, frame: str, ns: str, mid: int, mtype: int, pose: Any, scale: Any,
            color: Any, points: np.ndarray | None = None, text: str = "", action: int = MARKER_ADD) -> dict[str, int]:
    """Encode one ``visualization_msgs/Marker`` (Humble layout; action ADD unless ``action``, lifetime 0 = forever)
    into ``c``.

    Returns the offsets in ``c.buf`` of its stamp (``stamp``), ``pose``, ``scale`` and first point
    (``points``; only when there are points).
    """
    off = {"stamp": c.at(4)}
    c.header(stamp_ns, frame)
    c.string(ns)
    c.i32(mid)
    c.i32(mtype)
    c.i32(action)                               # ADD (0), DELETEALL (3)
    off["pose"] = c.at(8)
    c.f64s(pose)                                # Pose: position (3), orientation (4)
    off["scale"] = c.at(8)
    c.f64s(scale)                               # Vector3
    c.f32s(color)                               # ColorRGBA
    c.stamp(0)                                  # lifetime: 0 = forever
    c.boolean(False)                            # frame_locked
    pts = np.zeros((0, 3)) if points is None else points
    c.seq_f64s(pts)                             # points
    if len(pts):
        off["points"] = len(c.buf) - 24 * len(pts)
    c.u32(0)                                    # colors
    c.string("")                                # texture_resource
    c.header(0, "")                             # texture (CompressedImage): header, format, data
    c.string("")
    c.u32(0)
    c.u32(0)                                    # uv_coordinates
    c.string(text)                              # text
    c.string("")                                # mesh_resource
    c.string("")                                # mesh_file: filename, data
    c.u32(0)
    c.boolean(False)                            # mesh_use_embedded_materials
    return off


def _ground_truth_markers(c: _Cdr, stamp_ns: int, ids: np.ndarray, cylinders: np.ndarray, scales: np.ndarray,
                          colors: np.ndarray, legs: np.ndarray, leg_diameter: float) -> dict[str, int]:
    """``/ground_truth/markers`` (a MarkerArray): the legs as one sphere list (ns ``legs``, id 0; ``legs``
    (2P, 3)), then one cylinder per agent (ns ``agents``, id = the agent's id; ``cylinders`` (P, 7) poses,
    ``scales`` (P, 3), ``colors`` (P, 4) RGBA). Returns the offsets: ``stamp<k>``/``pose<k>`` of marker k
    (0 the legs), ``legs_scale`` and ``legs`` (the first point)."""
    c.u32(1 + len(ids))
    o = _marker(c, stamp_ns, LASER_FRAME, "legs", 0, MARKER_SPHERE_LIST, _planar((0.0, 0.0, 0.0)),
                (leg_diameter,) * 3, (0.2, 0.2, 0.2, 1.0), points=legs)
    off = {"stamp0": o["stamp"], "legs_scale": o["scale"]}
    if "points" in o:
        off["legs"] = o["points"]
    for i in range(len(ids)):
        o = _marker(c, stamp_ns, LASER_FRAME, "agents", int(ids[i]), MARKER_CYLINDER, cylinders[i], scales[i],
                    colors[i])
        off[f"stamp{i + 1}"], off[f"pose{i + 1}"] = o["stamp"], o["pose"]
    return off


def _track_markers(c: _Cdr, stamp_ns: int, ids: np.ndarray, xy: np.ndarray, velocity: np.ndarray) -> None:
    """``/tracks/markers`` (a MarkerArray, frame ``laser``): DELETEALL (the last scan's tracks go), then per track
    an arrow from its position along its velocity (the point it reaches in 1 s; ns ``tracks``, id = the track's)
    and its id as text above it (ns ``track_ids``)."""
    c.u32(1 + 2 * len(ids))
    _marker(c, stamp_ns, LASER_FRAME, "tracks", 0, MARKER_ARROW, _planar((0.0, 0.0, 0.0)), (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0, 0.0), action=MARKER_DELETEALL)
    for i, (x, y) in enumerate(np.asarray(xy, np.float64).reshape(-1, 2).tolist()):
        vx, vy = (float(v) for v in velocity[i])
        pts = np.array([[x, y, 0.0], [x + vx, y + vy, 0.0]])
        _marker(c, stamp_ns, LASER_FRAME, "tracks", int(ids[i]), MARKER_ARROW, _planar((0.0, 0.0, 0.0)),
                (0.05, 0.12, 0.12), (1.0, 0.55, 0.0, 1.0), points=pts)
        _marker(c, stamp_ns, LASER_FRAME, "track_ids", int(ids[i]), MARKER_TEXT, _planar((x, y, 0.0), 0.3),
                (0.0, 0.0, 0.25), (1.0, 1.0, 1.0, 1.0), text=str(int(ids[i])))


def _laser_scan(c: _Cdr, stamp_ns: int, spec: ScannerSpec, angles: np.ndarray, ranges32: np.ndarray
                ) -> dict[str, int]:
    """Encode a ``sensor_msgs/LaserScan`` of ``spec`` into ``c``; returns the offsets of its stamp and ranges."""
    c.header(stamp_ns, LASER_FRAME)
    c.f32s([angles[0], angles[-1], spec.angle_increment, spec.beam_period if spec.time_skew else 0.0,
            spec.scan_period, spec.min_range, spec.max_range])
    c.u32(len(ranges32))
    off = {"stamp": 4, "ranges": c.at(4)}
    c.f32s(ranges32)
    c.u32(0)                                    # intensities: the S300 reports none
    return off


def _transforms(c: _Cdr, items: list[tuple[int, str, str, tuple[float, ...]]]) -> dict[str, int]:
    """Encode a ``tf2_msgs/TFMessage`` of ``(stamp_ns, parent, child, (x, y, z, qx, qy, qz, qw))`` transforms into
    ``c``; returns the offsets of transform k's ``stamp<k>`` and ``pose<k>`` (translation, rotation)."""
    c.u32(len(items))
    off = {}
    for k, (stamp_ns, parent, child, xyzq) in enumerate(items):
        off[f"stamp{k}"] = c.at(4)
        c.header(stamp_ns, parent)
        c.string(child)
        off[f"pose{k}"] = c.at(8)
        c.f64s(xyzq)
    return off


def _odometry(c: _Cdr, stamp_ns: int, pose7: tuple[float, ...], twist6: tuple[float, ...]) -> dict[str, int]:
    """Encode a ``nav_msgs/Odometry`` (``odom`` -> ``base_link``) into ``c``; returns the offsets of its stamp,
    pose and twist (covariances: not modelled, unknown: -1 in element 0)."""
    c.header(stamp_ns, ODOM_FRAME)
    c.string(BASE_FRAME)
    off = {"stamp": 4, "pose": c.at(8)}
    c.f64s(pose7)
    c.f64s(_UNKNOWN36)
    off["twist"] = c.at(8)
    c.f64s(twist6)
    c.f64s(_UNKNOWN36)
    return off


def _pose_array(c: _Cdr, stamp_ns: int, frame: str, poses: np.ndarray) -> dict[str, int]:
    """Encode a ``geometry_msgs/PoseArray`` (``poses`` (K, 7)) into ``c``; returns the offsets of its stamp and
    first pose (when it has one)."""
    c.header(stamp_ns, frame)
    c.seq_f64s(poses)
    off = {"stamp": 4}
    if len(poses):
        off["poses"] = len(c.buf) - 56 * len(poses)
    return off


def _encoded(fn: Any, *args: Any) -> bytes:
    """The bytes of one message encoded field by field by ``fn(c, *args)``."""
    c = _Cdr()
    fn(c, *args)
    return c.bytes()


class _Layout:
    """Messages of one layout: one message encoded field by field (the template), then any number of messages
    at once by writing the fields that differ into copies of it through a numpy structured view.

    ``fn(c, *args)`` encodes the template and returns the offsets of its fields; ``kinds`` names the fields to
    fill: ``"stamp"`` (int64 nanoseconds, stored as int32 sec and uint32 nanosec) or a numpy format such as
    ``("<f8", (7,))``. Messages are encoded field by field in Python at about 25 calls per marker; filling
    templates costs a few numpy calls per field for a whole batch. Bitwise the same bytes (tested).
    """

    def __init__(self, kinds: Mapping[str, Any], fn: Any, *args: Any) -> None:
        c = _Cdr()
        off = fn(c, *args)
        self.template = np.frombuffer(bytes(c.buf), dtype=np.uint8)
        names, formats, offsets = [], [], []
        for name, kind in kinds.items():
            if kind == "stamp":
                names += [f"{name}.sec", f"{name}.nsec"]
                formats += ["<i4", "<u4"]
                offsets += [off[name], off[name] + 4]
            else:
                names.append(name)
                formats.append(kind)
                offsets.append(off[name])
        self.stamps = [n for n, k in kinds.items() if k == "stamp"]
        self.dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": len(c.buf)})

    def fill(self, count: int, values: Mapping[str, np.ndarray]) -> list[bytes]:
        """``count`` messages; ``values[name]`` (count, ...) for every field (stamps: int64 ns)."""
        raw = np.tile(self.template, count)     # raw bytes: numpy copies of a structured array drop the gaps
        view = raw.view(self.dtype)
        split: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for name, v in values.items():
            if name in self.stamps:
                if id(v) not in split:
                    split[id(v)] = np.divmod(v, 1_000_000_000)
                view[f"{name}.sec"], view[f"{name}.nsec"] = split[id(v)]
            else:
                view[name] = v
        data, size = raw.tobytes(), self.dtype.itemsize
        return [data[k * size:(k + 1) * size] for k in range(count)]


def _compose_inverse(a: list[float], b: list[float]) -> tuple[float, float, float]:
    """``a (+) b^-1`` for planar poses (x, y, theta): the pose of ``b``'s parent frame in ``a``'s (scalar
    arithmetic: two of these per scan cost less than one numpy call; equal to
    ``crowdsim.sim.robot.compose(a, relative(b, 0))``, tested)."""
    t = a[2] - b[2]
    c, s = math.cos(t), math.sin(t)
    x = a[0] - (c * b[0] - s * b[1])
    y = a[1] - (s * b[0] + c * b[1])
    return x, y, math.atan2(s, c)


def _planar(pose: Any, z: float = 0.0) -> tuple[float, ...]:
    """A planar pose (x, y, theta) as a Transform / Pose: the tuple (x, y, z, qx, qy, qz, qw)."""
    x, y, theta = (float(v) for v in pose)
    return (x, y, float(z), 0.0, 0.0, math.sin(0.5 * theta), math.cos(0.5 * theta))


# ----------------------------------------------------------------------------------------------
# the writer
# ----------------------------------------------------------------------------------------------
_POSE = ("<f8", (7,))
BATCH_SCANS = 64     # scans encoded together (a batch costs a few numpy calls per field, whatever its size)


class McapBagWriter:
    """Write a simulation as a ROS 2 MCAP bag (the topics of the module docstring) to a binary stream.

    Use :meth:`for_world` and :meth:`write_world` with a :class:`~crowdsim.sim.world.World`, or the constructor and
    :meth:`write` with a scan stream of your own; then :meth:`finish` (or a ``with`` block). The stream is not
    closed; :class:`McapBagFile` writes a file atomically. Scans are encoded and written in batches of
    :data:`BATCH_SCANS` (the bytes do not depend on it).

    Args:
        stream: a writable, seekable binary stream (a file opened ``"wb"``, ``io.BytesIO``).
        scanner: the scanner of the scans.
        scanner_offset: (x, y, yaw) of the laser on the base (m, m, rad; ``RobotSpec.scanner_offset``).
        walls: (S, 2, 2) float64 wall segments in the world frame (``Map.segments``), or None.
        pillars: (K, 3) float64 pillars ``(x, y, r)`` in the world frame (``Map.circles``), or None.
        metadata: str -> str pairs stored in the MCAP metadata record ``crowdsim`` (with the scanner spec).
        compression: chunk compression, ``"zstd"`` (default), ``"lz4"`` or ``"none"``.
        tracks: also a ``/tracks/markers`` topic (``visualization_msgs/msg/MarkerArray``, frame ``laser``): the
            tracks given to :meth:`write` (``crowdsim-sim --track``), ids as text and velocities as arrows.

    The bytes depend only on the arguments and the messages written (no wall-clock times): the same
    simulation gives the same file.
    """

    def __init__(self, stream: BinaryIO, scanner: ScannerSpec, *, scanner_offset: Any = (0.0, 0.0, 0.0),
                 walls: np.ndarray | None = None, pillars: np.ndarray | None = None,
                 metadata: Mapping[str, str] | None = None, compression: str = "zstd", tracks: bool = False) -> None:
        from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

        import crowdsim

        if not isinstance(scanner, ScannerSpec):
            raise TypeError(f"McapBagWriter: scanner must be a ScannerSpec, got {type(scanner).__name__}")
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in kinds:
            raise ValueError(f"McapBagWriter: field compression = {compression!r}: must be one of {sorted(kinds)}")
        offset = np.asarray(scanner_offset, dtype=np.float64)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise ValueError(f"McapBagWriter: field scanner_offset = {scanner_offset!r}: must be a finite (x, y, yaw)")
        self.spec = scanner
        self.scanner_offset = offset
        self._offset = offset.tolist()
        self._angles = scanner.beam_angles()
        self._w = Writer(stream, compression=kinds[compression])
        self._w.start(profile="ros2", library=f"crowdsim {crowdsim.__version__}; {LIBRARY_IDENTIFIER}")
        schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.tracks = bool(tracks)
        topics = {**TOPICS, **({TRACKS_TOPIC: "visualization_msgs/msg/MarkerArray"} if self.tracks else {})}
        for topic, msgtype in topics.items():
            if msgtype not in schemas:
                schemas[msgtype] = self._w.register_schema(msgtype, "ros2msg", msgdef(msgtype).encode())
            self._channels[topic] = self._w.register_channel(
                topic, "cdr", schemas[msgtype], {"offered_qos_profiles": qos_profile_yaml(latched=topic in LATCHED)})
        meta = {"scanner": json.dumps(scanner.to_dict(), sort_keys=True), "crowdsim_version": crowdsim.__version__,
                "frames": f"{MAP_FRAME} -> {ODOM_FRAME} -> {BASE_FRAME} -> {LASER_FRAME}"}
        meta.update({str(k): str(v) for k, v in (metadata or {}).items()})
        self._w.add_metadata("crowdsim", meta)
        zero7 = (0.0,) * 7
        self._tf = _Layout({"stamp0": "stamp", "pose0": _POSE, "stamp1": "stamp", "pose1": _POSE}, _transforms,
                           [(0, MAP_FRAME, ODOM_FRAME, zero7), (0, ODOM_FRAME, BASE_FRAME, zero7)])
        self._odom = _Layout({"stamp": "stamp", "pose": _POSE, "twist": ("<f8", (6,))}, _odometry, 0, zero7,
                             (0.0,) * 6)
        self._scan = _Layout({"stamp": "stamp", "ranges": ("<f4", (scanner.num_beams,))}, _laser_scan, 0, scanner,
                             self._angles, np.zeros(scanner.num_beams, np.float32))
        self._agent_layouts: dict[bytes, tuple] = {}     # the ground truth's layouts, by agent ids and classes
        self._pending: list[tuple] = []
        self._last: tuple | None = None          # the last scan's times, poses and twist (for the final /tf)
        self._count = 0
        self._finished = False
        self._write_static(walls, pillars)

    @classmethod
    def for_world(cls, stream: BinaryIO, world: Any, metadata: Mapping[str, str] | None = None,
                  **kwargs: Any) -> "McapBagWriter":
        """A writer for a :class:`~crowdsim.sim.world.World`: its scanner, scanner offset, walls and pillars."""
        return cls(stream, world.scanner, scanner_offset=world.robot.scanner_offset, walls=world.map.segments,
                   pillars=world.map.circles, metadata=metadata, **kwargs)

    # --- static topics -------------------------------------------------------------------------------
    def _write_static(self, walls: np.ndarray | None, pillars: np.ndarray | None) -> None:
        h = self.spec.mounting_height
        self._add("/tf_static", 0, _encoded(_transforms, [(0, BASE_FRAME, LASER_FRAME, _planar(self.scanner_offset, h))]))
        c = _Cdr()
        segs = np.zeros((0, 2, 2)) if walls is None else np.asarray(walls, dtype=np.float64).reshape(-1, 2, 2)
        circ = np.zeros((0, 3)) if pillars is None else np.asarray(pillars, dtype=np.float64).reshape(-1, 3)
        c.u32(1 + len(circ))
        pts = np.concatenate([segs.reshape(-1, 2), np.full((2 * len(segs), 1), h)], axis=1)
        # walls at the scanner's height, so that they lie in the plane of the scan points
        _marker(c, 0, MAP_FRAME, "walls", 0, MARKER_LINE_LIST, _planar((0.0, 0.0, 0.0)), (0.03, 0.0, 0.0),
                (0.1, 0.1, 0.12, 1.0), points=pts)
        for i, (x, y, r) in enumerate(circ.tolist()):
            _marker(c, 0, MAP_FRAME, "pillars", i, MARKER_CYLINDER, _planar((x, y, 0.0), 1.0),
                    (2 * r, 2 * r, 2.0), (0.1, 0.1, 0.12, 1.0))
        self._add("/walls", 0, c.bytes())

    def _add(self, topic: str, log_ns: int, data: bytes) -> None:
        self._w.add_message(self._channels[topic], log_time=log_ns, data=data, publish_time=log_ns,
                            sequence=self._count)

    # --- per scan ----------------------------------------------------------------------------------
    def write(self, scan: Scan, gt: GroundTruth, base_twist: Any = (0.0, 0.0, 0.0), tracks: Any = None) -> None:
        """Log one scan and its ground truth at the scan's reference time (buffered: see :meth:`flush`).

        Args:
            scan: the scan (``ranges`` (N,) with ``spec.no_return`` where nothing returned).
            gt: its ground truth (laser frame at the reference time; ``scanner_pose`` the true laser pose,
                ``odom_pose`` the odometry's estimate of it).
            base_twist: (vx, vy, omega) of the base in its own frame (m/s, m/s, rad/s), for ``/odom``.
            tracks: with ``tracks=True``: the scan's tracks, anything with ``ids`` (T,), ``xy`` (T, 2) and
                ``velocity`` (T, 2) in the laser frame (a :class:`detector.track.kalman.TrackState`); None: none.
        """
        if self._finished:
            raise RuntimeError("McapBagWriter: write after finish")
        if tracks is not None and not self.tracks:
            raise ValueError("McapBagWriter.write: tracks given, but the writer was made without tracks=True")
        if not isinstance(scan, Scan) or not isinstance(gt, GroundTruth):
            raise TypeError(f"McapBagWriter.write: expected a Scan and a GroundTruth, got {type(scan).__name__} "
                            f"and {type(gt).__name__}")
        spec = self.spec
        if scan.ranges.shape != (spec.num_beams,):
            raise ValueError(f"McapBagWriter.write: field ranges has shape {scan.ranges.shape}; the scanner "
                             f"{spec.name!r} has {spec.num_beams} beams")
        # the robot: the odometry estimate of the base (its laser pose (+) the inverse offset), and the true
        # correction map -> odom (the true laser pose (+) the inverse of its estimate: the offset cancels)
        odom_laser = gt.odom_pose.tolist()
        vx, vy, wz = (float(v) for v in base_twist)
        key = gt.ids.tobytes() + b"|" + np.asarray(gt.classes, dtype=np.int8).tobytes()
        t_ns, first_ns = to_nanoseconds(scan.time), to_nanoseconds(first_beam_time(scan.time, spec))
        map_odom = _compose_inverse(gt.scanner_pose.tolist(), odom_laser)
        base = _compose_inverse(odom_laser, self._offset)
        if self._count == 0 and not self._pending and first_ns < t_ns:
            # the first scan's first beam comes before its transforms: one /tf there, so that tf2 does not
            # extrapolate into the past at the first stamp
            self._add("/tf", first_ns, self._extra_tf(first_ns, map_odom, base, (vx, vy, wz), (first_ns - t_ns) * 1e-9))
        self._last = (t_ns, t_ns + (t_ns - first_ns), map_odom, base, (vx, vy, wz))
        self._pending.append((t_ns, first_ns, ranges_to_ros(scan.ranges, spec, scan.beam_return),
                              _planar(map_odom), _planar(base), (vx, vy, 0.0, 0.0, 0.0, wz),
                              gt.centers, gt.headings, gt.legs, gt.leg_radii, key, gt.ids, gt.classes,
                              None if tracks is None else (np.asarray(tracks.ids), np.asarray(tracks.xy),
                                                           np.asarray(tracks.velocity))))
        if len(self._pending) >= BATCH_SCANS:
            self.flush()

    @staticmethod
    def _extra_tf(stamp_ns: int, map_odom: tuple, base: tuple, twist: tuple, dt: float) -> bytes:
        """A ``/tf`` at ``stamp_ns``: the base pose ``base`` (x, y, theta in ``odom``) moved on for ``dt`` s with
        its ``twist`` (vx, vy, omega in its own frame), and the correction ``map_odom`` as it is."""
        x, y, th = base
        vx, vy, w = twist
        c, s = math.cos(th), math.sin(th)
        moved = (x + dt * (c * vx - s * vy), y + dt * (s * vx + c * vy), th + dt * w)
        return _encoded(_transforms, [(stamp_ns, MAP_FRAME, ODOM_FRAME, _planar(map_odom)),
                                      (stamp_ns, ODOM_FRAME, BASE_FRAME, _planar(moved))])

    def write_world(self, world: Any, scan: Scan, gt: GroundTruth, tracks: Any = None) -> None:
        """:meth:`write` with the base's twist read from ``world.robot``."""
        r = world.robot
        vx, vy, w = r.twist.tolist()
        c, s = math.cos(r.pose[2]), math.sin(r.pose[2])
        self.write(scan, gt, (c * vx + s * vy, -s * vx + c * vy, w), tracks)

    def _ground_truth_layouts(self, ids: np.ndarray, classes: np.ndarray) -> tuple:
        """The PoseArray layouts (by class) and the MarkerArray layout of one set of agents."""
        P = len(ids)
        classes = np.asarray(classes, dtype=np.intp)
        per_class = []
        for cls, topic in CLASS_TOPICS.items():
            sel = np.flatnonzero(classes == int(cls))
            kinds = {"stamp": "stamp", **({"poses": ("<f8", (len(sel), 7))} if len(sel) else {})}
            per_class.append((topic, sel, _Layout(kinds, _pose_array, 0, LASER_FRAME, np.zeros((len(sel), 7)))))
        size = _DISPLAY_SIZE[classes]                               # (P, 2) diameter, height
        kinds = {f"stamp{k}": "stamp" for k in range(P + 1)}
        kinds.update({f"pose{k + 1}": _POSE for k in range(P)})
        kinds["legs_scale"] = ("<f8", (3,))
        if P:
            kinds["legs"] = ("<f8", (2 * P, 3))
        markers = _Layout(kinds, _ground_truth_markers, 0, ids, np.zeros((P, 7)), size[:, [0, 0, 1]],
                          _DISPLAY_RGBA[classes], np.zeros((2 * P, 3)), 0.0)
        # cylinders stand on the floor: their centres are half their height above it, in the laser frame
        return per_class, markers, 0.5 * size[:, 1] - self.spec.mounting_height

    def flush(self) -> None:
        """Encode and write the buffered scans (a batch of one layout at a time)."""
        while self._pending:
            key = self._pending[0][10]
            n = next((k for k, rec in enumerate(self._pending) if rec[10] != key), len(self._pending))
            batch, self._pending = self._pending[:n], self._pending[n:]
            self._write_batch(batch)

    def _write_batch(self, batch: list[tuple]) -> None:
        K = len(batch)
        (t, t_scan, ranges, map_odom, odom, twist, centers, headings, legs2, leg_radii, key, ids, classes,
         tracks) = zip(*batch)
        if key[0] not in self._agent_layouts:
            if len(self._agent_layouts) >= 64:    # a stream whose agents keep changing: keep the cache small
                self._agent_layouts.clear()
            self._agent_layouts[key[0]] = self._ground_truth_layouts(ids[0], classes[0])
        per_class, markers, cyl_z = self._agent_layouts[key[0]]
        t = np.array(t, dtype=np.int64)
        out = {"/tf": self._tf.fill(K, {"stamp0": t, "pose0": np.array(map_odom), "stamp1": t, "pose1": np.array(odom)}),
               "/odom": self._odom.fill(K, {"stamp": t, "pose": np.array(odom), "twist": np.array(twist)}),
               "/scan": self._scan.fill(K, {"stamp": np.array(t_scan, dtype=np.int64), "ranges": np.array(ranges)})}
        P = len(ids[0])
        poses = np.zeros((K, P, 7))                                 # position (x, y, 0), yaw quaternion
        poses[:, :, :2] = centers
        half = 0.5 * np.array(headings).reshape(K, P)
        poses[:, :, 5] = np.sin(half)
        poses[:, :, 6] = np.cos(half)
        for topic, sel, layout in per_class:
            out[topic] = layout.fill(K, {"stamp": t, **({"poses": poses[:, sel]} if len(sel) else {})})
        values: dict[str, np.ndarray] = {f"stamp{k}": t for k in range(P + 1)}
        poses[:, :, 2] = cyl_z
        for k in range(P):
            values[f"pose{k + 1}"] = poses[:, k]
        # one size for a sphere list: the mean leg diameter
        diameter = 2.0 * np.array(leg_radii).reshape(K, -1).mean(axis=1) if P else np.full(K, 0.11)
        values["legs_scale"] = np.repeat(diameter[:, None], 3, axis=1)
        if P:
            legs = np.zeros((K, 2 * P, 3))
            legs[:, :, :2] = np.array(legs2).reshape(K, 2 * P, 2)
            values["legs"] = legs
        out["/ground_truth/markers"] = markers.fill(K, values)
        order = ["/tf", "/odom", "/scan", *(topic for topic, _, _ in per_class), "/ground_truth/markers"]
        for k in range(K):
            self._count += 1
            for topic in order:
                self._add(topic, int(t[k]), out[topic][k])
            if self.tracks:                      # a marker array a scan (their number changes scan by scan)
                c = _Cdr()
                tr = tracks[k] if tracks[k] is not None else (np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)))
                _track_markers(c, int(t[k]), *tr)
                self._add(TRACKS_TOPIC, int(t[k]), c.bytes())

    def finish(self) -> None:
        """Write the buffered scans, the last chunk and the summary (indexes, statistics). Idempotent."""
        if not self._finished:
            self.flush()
            if self._last is not None and self._last[1] > self._last[0]:
                # the last scan's last beam comes after its transforms: one /tf there
                t_ns, end_ns, map_odom, base, twist = self._last
                self._add("/tf", end_ns, self._extra_tf(end_ns, map_odom, base, twist, (end_ns - t_ns) * 1e-9))
            self._finished = True
            self._w.finish()

    def __enter__(self) -> "McapBagWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.finish()


class McapBagFile:
    """An MCAP bag written atomically to ``path``: into a hidden temporary beside it, renamed on :meth:`close`.

    ``with McapBagFile(path, world) as bag: bag.write_world(world, scan, gt)``; leaving the block by an
    exception (or calling :meth:`abort`) removes the temporary, so ``path`` is either the complete bag or
    untouched.
    """

    def __init__(self, path: str | Path, world: Any, metadata: Mapping[str, str] | None = None,
                 tracks: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)      # as for every output: a missing folder is made
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
        self._fh = open(self._tmp, "xb")
        self._state = "open"
        try:
            self.writer = McapBagWriter.for_world(self._fh, world, metadata, tracks=tracks)
        except BaseException:
            self.abort()
            raise

    def write_world(self, world: Any, scan: Scan, gt: GroundTruth, tracks: Any = None) -> None:
        """:meth:`McapBagWriter.write_world`."""
        self.writer.write_world(world, scan, gt, tracks)

    def close(self) -> None:
        """Finish the bag and move it to ``path``. Idempotent; after :meth:`abort`, an error."""
        if self._state == "closed":
            return
        if self._state != "open":
            raise RuntimeError(f"McapBagFile({str(self.path)!r}) was aborted")
        try:
            self.writer.finish()
            self._fh.close()
            os.replace(self._tmp, self.path)
        except BaseException:
            self.abort()
            raise
        self._state = "closed"

    def abort(self) -> None:
        """Drop the temporary, leaving ``path`` as it was (nothing to do once closed)."""
        if self._state != "open":
            return
        self._state = "aborted"
        try:
            self._fh.close()
        finally:
            self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> "McapBagFile":
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
