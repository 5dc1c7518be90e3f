"""crowdsim-convert: ROS 1 and ROS 2 bags to DROW recordings.

The bags are written with ``rosbags`` (its own ROS 1 and CDR serializers) from known scans and a known
motion, so the expected DROW files are known independently: the scanner's beams picked from the bag's grid by
index, the no-return mapping, times in integer nanoseconds, and poses of a linear motion (which linear
interpolation reproduces) composed with the static transforms by ``crowdsim.sim.robot.compose``.
"""
from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from crowdsim.io import convert as conv
from crowdsim.io.convert import main
from crowdsim.sim.robot import compose
from crowdsim.sensor.scanner import ScannerSpec, get_scanner
from detector.data import drow

S, N_BAG, FIRST = 15, 460, 5          # 460 beams on DROW's half-beam grid: the drow scanner is beams 5..454
INC = math.radians(0.5)
T0 = 1_700_000_000 * 10**9            # the bag's clock, ns
SCAN_NS = 80_000_000
TIME_INCREMENT = 1e-4
MOUNT = [("base_link", "laser_mount", (0.25, 0.05, 0.1)), ("laser_mount", "laser", (0.05, 0.0, -0.05))]
ODOM_NS = 40_000_000                  # 25 Hz, ending before the last two scans
V = (0.5, -0.2, 0.3)                  # x, y, yaw rates of the base: a linear motion


def known_scans(seed: int = 0) -> np.ndarray:
    """(S, N_BAG) float32 ranges (counter-clockwise) with every kind of reading that is not a return."""
    rng = np.random.default_rng(seed)
    r = np.round(rng.uniform(0.2, 25.0, (S, N_BAG)), 2).astype(np.float32)
    r[0, 10:20] = np.inf
    r[1, 30] = np.nan
    r[2, 40] = -np.inf
    r[3, 50] = 0.0           # below range_min
    r[4, 60] = 35.0          # above range_max
    r[5, 70] = 29.97         # a return, but past the drow scanner's max_range (29.95)
    r[6, 80] = 29.95         # a return at max_range
    return r


def expected_drow(r: np.ndarray) -> np.ndarray:
    out = r[:, FIRST:FIRST + 450].copy()
    bad = ~np.isfinite(out) | (out < np.float32(0.05)) | (out > np.float32(29.95))
    out[bad] = np.float32(29.96)
    return out


def _base_pose(t_ns: np.ndarray) -> np.ndarray:
    tau = (np.asarray(t_ns, dtype=np.int64) - T0).astype(np.float64) * 1e-9
    return np.stack([V[0] * tau, V[1] * tau, V[2] * tau], axis=-1)


def write_bag(path: Path, ros1: bool, *, ranges: np.ndarray, angle_min: float = -(N_BAG - 1) / 2 * INC,
              increment: float = INC, scan_topics=("/scan",), odom: bool = True, clockwise: bool = False,
              storage: StoragePlugin = StoragePlugin.SQLITE3, mount=MOUNT, tf_static: bool | None = None,
              laser_quat=None, fields: dict | None = None) -> Path:
    """A bag with LaserScans (and /odom, /tf_static) written by rosbags. ``tf_static`` (default: ``odom``) writes
    the ``mount`` chain; ``laser_quat`` (x, y, z, w) replaces the rotation of its last transform; ``fields``
    overrides LaserScan fields of every message."""
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1:         # rosbags' Noetic store lacks tf2_msgs: its one-line definition
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    T = store.types
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr

    def header(ns: int, frame: str):
        kw = {"stamp": T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), "frame_id": frame}
        return T["std_msgs/msg/Header"](**kw, **({"seq": 0} if ros1 else {}))

    def quat(yaw: float):
        return T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))

    def vec(cls: str, x: float, y: float, z: float):
        return T[cls](x=x, y=y, z=z)

    msgs = []       # (log time, topic, msgtype, message)
    if odom if tf_static is None else tf_static:
        tfs = [T["geometry_msgs/msg/TransformStamped"](
            header=header(T0, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=vec("geometry_msgs/msg/Vector3", x, y, 0.3),
                rotation=(T["geometry_msgs/msg/Quaternion"](**dict(zip("xyzw", laser_quat)))
                          if laser_quat is not None and k == len(mount) - 1 else quat(yaw))))
            for k, (parent, child, (x, y, yaw)) in enumerate(mount)]
        msgs.append((T0, "/tf_static", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=tfs)))
    if odom:
        zero = np.zeros(36)
        for k in range(int((S - 3) * SCAN_NS / ODOM_NS) + 1):
            ns = T0 + k * ODOM_NS
            x, y, yaw = _base_pose(ns)
            pose = T["geometry_msgs/msg/Pose"](position=vec("geometry_msgs/msg/Point", x, y, 0.0), orientation=quat(yaw))
            twist = T["geometry_msgs/msg/Twist"](linear=vec("geometry_msgs/msg/Vector3", V[0], V[1], 0.0),
                                                 angular=vec("geometry_msgs/msg/Vector3", 0.0, 0.0, V[2]))
            m = T["nav_msgs/msg/Odometry"](header=header(ns, "odom"), child_frame_id="base_link",
                                           pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=zero),
                                           twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=zero))
            msgs.append((ns + 1000, "/odom", "nav_msgs/msg/Odometry", m))
    for topic in scan_topics:
        for k in range(len(ranges)):
            ns = T0 + SCAN_NS + k * SCAN_NS
            r, a0, inc = ranges[k], angle_min, increment
            if clockwise:
                r, a0, inc = r[::-1].copy(), angle_min + (len(r) - 1) * increment, -increment
            kw = dict(angle_min=a0, angle_max=a0 + (len(r) - 1) * inc, angle_increment=inc,
                      time_increment=TIME_INCREMENT, scan_time=0.08, range_min=0.05, range_max=30.0)
            kw.update(fields or {})
            m = T["sensor_msgs/msg/LaserScan"](header=header(ns, "/laser" if ros1 else "laser"),
                                               ranges=np.ascontiguousarray(r, np.float32),
                                               intensities=np.zeros(0, np.float32), **kw)
            msgs.append((ns + 30_000_000, topic, "sensor_msgs/msg/LaserScan", m))
    writer = Writer1(path) if ros1 else Writer2(path, version=8, storage_plugin=storage)
    conns = {}
    with writer:
        for log, topic, msgtype, m in sorted(msgs, key=lambda x: x[0]):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], log, ser(m, msgtype))
    return path


def expected_odometry(ref_ns: np.ndarray) -> np.ndarray:
    laser_on_base = np.zeros(3)
    for _, _, step in reversed(MOUNT):
        laser_on_base = compose(np.array(step), laser_on_base)
    inside = ref_ns <= T0 + (int((S - 3) * SCAN_NS / ODOM_NS)) * ODOM_NS
    return inside, compose(_base_pose(ref_ns[inside]), np.broadcast_to(laser_on_base, (int(inside.sum()), 3)))


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("bags")
    r = known_scans()
    return r, write_bag(d / "run.bag", True, ranges=r), write_bag(d / "run2", False, ranges=r, clockwise=True)


def _one_line_error(capsys, *needles):
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("crowdsim-convert: error: "), cap.err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def test_ros1_and_ros2_bags_convert_to_the_known_recording(bags, tmp_path):
    r, bag1, bag2 = bags
    out1, out2 = tmp_path / "a", tmp_path / "b"
    assert main([str(bag1), str(out1)]) == 0
    assert main([str(bag2), str(out2), "--name", "run"]) == 0          # clockwise: reversed on the way in
    rec1, rec2 = drow.read_recording(out1 / "run.bag"), drow.read_recording(out2 / "run.bag")
    assert rec1 == rec2
    for suffix in ("csv", "wp", "wa", "wc", "odom2"):
        assert (out1 / f"run.bag.{suffix}").read_bytes() == (out2 / f"run.bag.{suffix}").read_bytes()
    assert np.array_equal(rec1.scans, expected_drow(r))
    assert rec1.seqs.tolist() == list(range(S)) and rec1.num_annotated == 0
    # the reference time: the middle of the selected beams, FIRST + 224.5 beams after the stamp
    assert np.array_equal(rec1.times, np.arange(S) * SCAN_NS * 1e-9)
    mid_ns = round((FIRST + 449 / 2) * float(np.float32(TIME_INCREMENT)) * 1e9)
    ref = T0 + SCAN_NS + np.arange(S) * SCAN_NS + mid_ns
    inside, laser = expected_odometry(ref)
    assert 0 < inside.sum() < S
    assert rec1.odometry[:, 0].tolist() == np.flatnonzero(inside).tolist()
    assert np.allclose(rec1.odometry[:, 2:], laser, atol=1e-9)


def test_own_grid_scanner_file(tmp_path, capsys):
    """A real S300's 541 beams (a beam at 0 deg) do not fit DROW's grid (half a beam off); they fit s300_full,
    and --write-scanner writes that grid as a scanner file and converts with it."""
    r = np.round(np.random.default_rng(1).uniform(0.5, 20, (4, 541)), 2).astype(np.float32)
    bag = write_bag(tmp_path / "s300.bag", True, ranges=r, angle_min=-math.radians(135), odom=False)
    out = tmp_path / "out"
    assert main([str(bag), str(out)]) == 2
    _one_line_error(capsys, "does not fit scanner 'drow'", "--write-scanner")
    assert not out.exists()
    assert main([str(bag), str(out), "--scanner", "s300_full"]) == 0
    assert np.array_equal(drow.read_recording(out / "s300.bag").scans, r)
    toml = tmp_path / "mine.toml"
    assert main([str(bag), str(tmp_path / "out2"), "--write-scanner", str(toml)]) == 0
    spec = ScannerSpec.from_file(toml)
    assert (spec.num_beams, spec.name) == (541, "s300")
    assert abs(spec.angle_increment - INC) < 1e-8 and spec.max_range == 30.0 and spec.time_skew
    assert np.allclose(spec.beam_angles(), get_scanner("s300_full").beam_angles(), atol=1e-6)
    assert np.array_equal(drow.read_recording(tmp_path / "out2" / "s300.bag").scans, r)
    # an asymmetric grid (a Hokuyo's): the file holds its largest symmetric run of beams
    bag = write_bag(tmp_path / "hokuyo.bag", True, ranges=r[:, :300], angle_min=-100.5 * INC, odom=False)
    assert main([str(bag), str(tmp_path / "out3"), "--write-scanner", str(tmp_path / "h.toml")]) == 0
    spec = ScannerSpec.from_file(tmp_path / "h.toml")
    assert spec.num_beams == 202        # beams 0..201, symmetric about 0 deg (100.5 beams each side)
    assert np.array_equal(drow.read_recording(tmp_path / "out3" / "hokuyo.bag").scans, r[:, :202])


def test_stride_crop_and_tolerance(tmp_path, capsys):
    """A bag at twice the resolution (909 beams from -113.5 deg by 0.25 deg): every second beam from beam 5;
    shifted by a fraction of a beam: refused."""
    fine = np.round(np.random.default_rng(2).uniform(0.5, 20, (3, 2 * 450 + 9)), 2).astype(np.float32)
    bag = write_bag(tmp_path / "fine.bag", True, ranges=fine, angle_min=-(2 * 450 + 8) / 2 * INC / 2,
                    increment=INC / 2, odom=False)
    assert main([str(bag), str(tmp_path / "o")]) == 0
    assert np.array_equal(drow.read_recording(tmp_path / "o" / "fine.bag").scans, fine[:, 5:5 + 899:2])
    shifted = write_bag(tmp_path / "shifted.bag", True, ranges=fine, angle_min=-(2 * 450 + 8) / 2 * INC / 2 + 1e-3,
                        increment=INC / 2, odom=False)
    assert main([str(shifted), str(tmp_path / "p")]) == 2
    _one_line_error(capsys, "does not fit", "tolerance 0.01 deg")
    assert main([str(shifted), str(tmp_path / "p"), "--angle-tolerance", "0.1"]) == 0


def test_bags_without_a_scan_topic_or_with_several(tmp_path, capsys, bags):
    r = known_scans()[:3]
    bag = write_bag(tmp_path / "odom_only", False, ranges=r, scan_topics=())
    assert main([str(bag), str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "no sensor_msgs/LaserScan topic")
    two = write_bag(tmp_path / "two.bag", True, ranges=r, scan_topics=("/front", "/rear"))
    assert main([str(two), str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "several sensor_msgs/LaserScan topics", "/front", "/rear", "--scan-topic")
    assert main([str(two), str(tmp_path / "o"), "--scan-topic", "/nope"]) == 2
    _one_line_error(capsys, "--scan-topic '/nope'")
    assert not (tmp_path / "o").exists()
    assert main([str(two), str(tmp_path / "o"), "--scan-topic", "/rear"]) == 0


@pytest.mark.parametrize("kind", ["ros1", "ros2-mcap"])
def test_truncated_bags_are_refused_and_nothing_is_written(tmp_path, capsys, kind):
    r = known_scans()[:6]
    if kind == "ros1":
        full = write_bag(tmp_path / "full.bag", True, ranges=r)
        data = full.read_bytes()
        bag = tmp_path / "cut.bag"
    else:
        folder = write_bag(tmp_path / "full", False, ranges=r, storage=StoragePlugin.MCAP)
        data = next(folder.glob("*.mcap")).read_bytes()
        bag = tmp_path / "cut.mcap"
    bag.write_bytes(data[: len(data) * 2 // 3])
    out = tmp_path / "out"
    assert main([str(bag), str(out)]) == 2
    _one_line_error(capsys, str(bag), "cannot read the bag")
    assert not out.exists()


def test_outputs_are_checked_first(bags, tmp_path, capsys):
    _, bag1, _ = bags
    out = tmp_path / "out"
    assert main([str(bag1), str(out)]) == 0
    capsys.readouterr()
    before = (out / "run.bag.csv").read_bytes()
    assert main([str(bag1), str(out)]) == 2
    _one_line_error(capsys, "exists", "--force")
    assert (out / "run.bag.csv").read_bytes() == before
    # --force --no-odom: the old odometry does not outlive the recording it belonged to
    assert main([str(bag1), str(out), "--force", "--no-odom"]) == 0
    assert not (out / "run.bag.odom2").exists() and drow.read_recording(out / "run.bag").odometry is None
    (tmp_path / "file").write_text("x")
    assert main([str(bag1), str(tmp_path / "file")]) == 2
    _one_line_error(capsys, "is not a folder")
    assert main([str(tmp_path / "missing.bag"), str(out)]) == 2
    _one_line_error(capsys, "no such bag")
    assert main([str(bag1), str(out), "--force", "--write-scanner", str(tmp_path / "x.json")]) == 2
    _one_line_error(capsys, "must end in .toml")
    assert main([str(bag1), str(out), "--force", "--angle-tolerance", "0"]) == 2
    _one_line_error(capsys, "--angle-tolerance")


def test_tilted_laser_and_missing_transform(tmp_path, capsys):
    r = known_scans()[:4]
    bag = write_bag(tmp_path / "nochain.bag", True, ranges=r, mount=[("base_link", "elsewhere", (0.0, 0.0, 0.0))])
    assert main([str(bag), str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "no transform chain", "'base_link'", "'laser'", "--no-odom")
    assert main([str(bag), str(tmp_path / "o"), "--no-odom"]) == 0
    s = math.sin(math.radians(30) / 2)
    statics = {"laser": ("base_link", _Transform(0.1, 0.0, (s, 0.0, 0.0, math.cos(math.radians(30) / 2))))}
    mount = conv._laser_mount(Path("b"), statics, "laser", "base_link")      # rolled 30 deg: neither level nor
    assert not mount.level and math.isclose(mount.tilt, math.radians(30))   # upside down
    rolled = {"laser": ("base_link", _Transform(0.1, 0.0, (1.0, 0.0, 0.0, 0.0)))}      # rolled 180 deg
    assert conv._laser_mount(Path("b"), rolled, "laser", "base_link").upside_down


class _Transform:
    """The fields of a geometry_msgs/Transform that the converter reads (translation, rotation x y z w)."""

    def __init__(self, x: float, y: float, q: tuple[float, float, float, float]) -> None:
        self.translation = type("V", (), {"x": x, "y": y, "z": 0.0})()
        self.rotation = type("Q", (), dict(zip("xyzw", q)))()


def test_simulated_bag_converts_back_to_its_drow_files(tmp_path):
    """crowdsim-generate --mcap: the bag of a recording converts to that recording's own DROW scans, times
    (relative to its first scan) and odometry (with the default odometry drift)."""
    from crowdsim.generate import main as generate

    out = tmp_path / "ds"
    assert generate([str(out), "--recordings", "1", "--scans", "25", "--scenarios", "aisle", "--split", "1,0,0",
                     "--mcap", "--no-progress"]) == 0
    (bag,) = (out / "train").glob("*.bag.mcap")
    assert main([str(bag), str(tmp_path / "conv"), "--name", "back"]) == 0
    gen = drow.read_recording(out / "train" / bag.name[: -len(".mcap")])
    back = drow.read_recording(tmp_path / "conv" / "back.bag")
    assert np.array_equal(back.scans, gen.scans)
    assert np.allclose(back.times, gen.times - gen.times[0], atol=1e-9, rtol=0)
    assert np.array_equal(back.odometry[:, 0], gen.odometry[:, 0])
    assert np.allclose(back.odometry[:, 2:], gen.odometry[:, 2:], atol=1e-9)
    shutil.rmtree(out)


# --- issue 26: outputs never partial, never an input, never foreign; the bag's own mounting -----------------
def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def test_a_failure_after_reading_leaves_nothing_and_the_retry_works(bags, tmp_path, capsys, monkeypatch):
    """Issue 26 class 2: a --write-scanner that cannot be written left OUT/<name>.bag.*, which then refused the
    corrected command. Now a folder that cannot take the file is found before the bag is read, a missing one
    is made, and a failure while writing removes everything, the folders it made included."""
    _, bag1, _ = bags
    (tmp_path / "file").write_text("x")
    out = tmp_path / "out"
    before = _tree(tmp_path)
    assert main([str(bag1), str(out), "--write-scanner", str(tmp_path / "file" / "s.toml")]) == 2
    _one_line_error(capsys, "--write-scanner", "is a file, not a folder")
    assert _tree(tmp_path) == before
    real = os.replace

    def fail_on_csv(src, dst):                  # the last rename fails (a full disk, a vanished folder)
        if str(dst).endswith(".bag.csv"):
            raise OSError(28, "No space left on device", str(dst))
        return real(src, dst)

    monkeypatch.setattr(conv.os, "replace", fail_on_csv)
    assert main([str(bag1), str(out / "deep"), "--write-scanner", str(tmp_path / "new" / "s.toml")]) == 2
    _one_line_error(capsys, "No space left on device")
    assert _tree(tmp_path) == before            # no recording file, no scanner file, no folder it made
    monkeypatch.setattr(conv.os, "replace", real)
    assert main([str(bag1), str(out / "deep"), "--write-scanner", str(tmp_path / "new" / "s.toml")]) == 0
    assert (out / "deep" / "run.bag.csv").exists() and (tmp_path / "new" / "s.toml").exists()
    assert not [p for p in (out / "deep").iterdir() if p.name.startswith(".")]


def test_outputs_are_never_inputs_nor_foreign(tmp_path, capsys):
    """Issue 26 classes 1 and 7: OUT or the scanner file inside a ROS 2 bag's folder, OUT in a crowdsim-generate
    data set, a scanner file this command did not write: refused before any work."""
    r = known_scans()[:3]
    bag2 = write_bag(tmp_path / "ros2bag", False, ranges=r, odom=False)
    before = _tree(tmp_path)
    assert main([str(bag2), str(bag2 / "out")]) == 2
    _one_line_error(capsys, "OUT", "lies inside the input data set folder")
    assert main([str(bag2), str(tmp_path / "o"), "--write-scanner", str(bag2 / "s.toml")]) == 2
    _one_line_error(capsys, "--write-scanner", "inside the input data set folder")
    own = tmp_path / "own.toml"
    own.write_text("name = 'mine'\n")
    assert main([str(bag2), str(tmp_path / "o"), "--force", "--write-scanner", str(own)]) == 2
    _one_line_error(capsys, "--write-scanner", "not written by crowdsim-convert", "not even with --force")
    assert own.read_text() == "name = 'mine'\n"
    ds = tmp_path / "ds"
    (ds / "train").mkdir(parents=True)
    (ds / "manifest.json").write_text('{"format": "crowdsim-generate/1", "recordings": []}')
    assert main([str(bag2), str(ds / "train")]) == 2
    _one_line_error(capsys, "OUT", "lies in the crowdsim-generate data set")
    assert _tree(tmp_path) == before | {"own.toml", "ds", "ds/train", "ds/manifest.json"}
    # its own scanner file is replaced with --force (and only then)
    toml = tmp_path / "g.toml"
    assert main([str(bag2), str(tmp_path / "g"), "--write-scanner", str(toml)]) == 0
    assert main([str(bag2), str(tmp_path / "g"), "--write-scanner", str(toml)]) == 2
    _one_line_error(capsys, "exists", "--force")
    assert main([str(bag2), str(tmp_path / "g"), "--write-scanner", str(toml), "--force"]) == 0


@pytest.mark.parametrize("field, value, needle", [
    ("angle_increment", math.nan, "angle_increment = nan: must be a finite number"),
    ("range_max", math.nan, "range_max = nan: must be a finite number"),
    ("range_min", math.inf, "range_min = inf: must be a finite number"),
    ("range_min", 40.0, "range_min = 40.0, range_max = 30.0"),
])
def test_a_non_finite_grid_or_range_limit_names_the_field(tmp_path, capsys, field, value, needle):
    """Issue 26 classes 10 and 11: a NaN angle increment was called "the beam grid changes"; a NaN range_max
    let every reading through as a return."""
    bag = write_bag(tmp_path / "b.bag", True, ranges=known_scans()[:3], odom=False, fields={field: value})
    assert main([str(bag), str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "/scan message 0", needle)
    assert not (tmp_path / "o").exists()


def _flipped(yaw: float = 0.0) -> tuple[float, float, float, float]:
    """The rotation Rz(yaw) Rx(180 deg) as (x, y, z, w): a laser mounted upside down."""
    return tuple(conv._qmul(np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]), np.array([1.0, 0, 0, 0])))


@pytest.mark.parametrize("odom", [False, True])
def test_an_upside_down_laser_is_mirrored_with_or_without_odometry(tmp_path, capsys, odom):
    """Issue 26, ROS conventions: an upside-down laser without odometry converted silently in mirrored beam
    order (and with odometry it was refused). Seen from above its beam ``a`` points at ``-a``: the recording
    holds the mirrored scan, and the odometry the laser's pose (the direction of its x axis)."""
    r = known_scans()
    bag = write_bag(tmp_path / "flip.bag", True, ranges=r, odom=odom, tf_static=True,
                    laser_quat=_flipped(MOUNT[-1][2][2]))       # the same yaw as the upright mount
    assert main([str(bag), str(tmp_path / "o")]) == 0
    assert "upside down" in capsys.readouterr().out
    rec = drow.read_recording(tmp_path / "o" / "flip.bag")
    assert np.array_equal(rec.scans, expected_drow(r[:, ::-1]))
    if odom:
        mid_ns = round((FIRST + 449 / 2) * float(np.float32(TIME_INCREMENT)) * 1e9)
        inside, laser = expected_odometry(T0 + SCAN_NS + np.arange(S) * SCAN_NS + mid_ns)
        assert np.allclose(rec.odometry[:, 2:], laser, atol=1e-9)
    # a real point seen from above: beam ``a`` of the message at ``-a`` (a return 2 m away at +60 deg in the
    # laser frame lies at -60 deg)
    one = np.full((2, N_BAG), 29.0, np.float32)
    k = int(round((math.radians(60) + (N_BAG - 1) / 2 * INC) / INC))
    one[:, k] = 2.0
    bag = write_bag(tmp_path / "pt.bag", True, ranges=one, odom=False, tf_static=True, laser_quat=_flipped())
    assert main([str(bag), str(tmp_path / "p")]) == 0
    scans = drow.read_recording(tmp_path / "p" / "pt.bag").scans
    phi = drow.laser_phi(450)
    assert np.isclose(phi[int(np.argmin(scans[0]))], -(-(N_BAG - 1) / 2 * INC + k * INC), atol=1e-6)


def test_write_scanner_takes_the_mounting_height_from_tf_static(tmp_path, capsys):
    """Issue 26, ROS conventions: --write-scanner wrote the drow preset's 0.37 m where the bag's /tf_static puts
    the laser elsewhere (here 0.3 m + 0.3 m above base_link); without a transform it keeps 0.37 and says so."""
    r = np.round(np.random.default_rng(1).uniform(0.5, 20, (3, 541)), 2).astype(np.float32)
    bag = write_bag(tmp_path / "h.bag", True, ranges=r, angle_min=-math.radians(135), odom=False, tf_static=True)
    assert main([str(bag), str(tmp_path / "o"), "--write-scanner", str(tmp_path / "h.toml")]) == 0
    assert "mounting_height 0.6 m (the laser above 'base_link' in /tf_static)" in capsys.readouterr().out
    assert ScannerSpec.from_file(tmp_path / "h.toml").mounting_height == pytest.approx(0.6)
    bag = write_bag(tmp_path / "n.bag", True, ranges=r, angle_min=-math.radians(135), odom=False)
    assert main([str(bag), str(tmp_path / "p"), "--write-scanner", str(tmp_path / "n.toml")]) == 0
    assert "mounting_height 0.37 m (the drow preset's" in capsys.readouterr().out
    assert ScannerSpec.from_file(tmp_path / "n.toml").mounting_height == 0.37


def test_the_time_column_starts_at_zero_as_documented(bags, tmp_path):
    """Issue 26, ROS conventions: the converted time column starts at 0.0 at the first scan (the module
    docstring says so, and how crowdsim-generate's differs)."""
    _, bag1, _ = bags
    assert main([str(bag1), str(tmp_path / "o")]) == 0
    assert drow.read_recording(tmp_path / "o" / "run.bag").times[0] == 0.0
    assert "the time column starts at 0.0" in " ".join(conv.__doc__.split())


def test_a_crowdsim_bag_gives_back_its_scanner_height(tmp_path):
    """The mounting height --write-scanner reads is the one a crowdsim bag's /tf_static holds, as
    mcap-ros2-support's decoder reads it (a DROW scanner mounted at 0.3 m instead of 0.37 m)."""
    import io

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from crowdsim.env import make_world
    from crowdsim.io.ros2 import McapBagWriter

    world = make_world("corridor", get_scanner("drow").replace(mounting_height=0.3), seed=0)
    buf = io.BytesIO()
    with McapBagWriter.for_world(buf, world) as w:
        for _ in range(3):
            w.write_world(world, *world.step())
    bag = tmp_path / "sim.mcap"
    bag.write_bytes(buf.getvalue())
    reader = make_reader(io.BytesIO(buf.getvalue()), decoder_factories=[DecoderFactory()])
    (tf,) = [m for _, ch, _, m in reader.iter_decoded_messages(topics=["/tf_static"])]
    assert tf.transforms[0].transform.translation.z == 0.3
    assert main([str(bag), str(tmp_path / "o"), "--write-scanner", str(tmp_path / "s.toml")]) == 0
    spec = ScannerSpec.from_file(tmp_path / "s.toml")
    assert spec.mounting_height == 0.3 and spec.num_beams == 450
