"""crowdsim.io.ros2 and ``crowdsim-sim --mcap``: simulations as ROS 2 MCAP bags.

Oracles: ``mcap-ros2-support``'s decoder (every message read back and compared with the simulated scan and
ground truth) and ``rosbags``' CDR serializer (an independent encoder: every message's bytes must be what it
writes for the decoded message). Frames are checked by composing the TF chain with ``crowdsim.sim.robot``.
"""
from __future__ import annotations

import io
import math

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_typestore

from crowdsim.io import ros2
from crowdsim.cli import main as sim_main
from crowdsim.env import make_world
from detector.data.labels import AgentClass
from crowdsim.sim.robot import OdometryNoise, compose, relative
from crowdsim.sensor.scanner import get_scanner
from crowdsim.sim.world import World

STORE = get_typestore(Stores.ROS2_HUMBLE)


def _read(data: bytes):
    """Every message of a bag: (topic, log_time, publish_time, decoded, raw bytes, schema name), in file order."""
    reader = make_reader(io.BytesIO(data), decoder_factories=[DecoderFactory()])
    return [(ch.topic, m.log_time, m.publish_time, dec, m.data, sc.name)
            for sc, ch, m, dec in reader.iter_decoded_messages(log_time_order=False)]


def _by_topic(msgs):
    out: dict[str, list] = {}
    for rec in msgs:
        out.setdefault(rec[0], []).append(rec)
    return out


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _yaw(q) -> float:
    assert q.x == 0.0 and q.y == 0.0
    return 2.0 * math.atan2(q.z, q.w)


def _pose(tf) -> np.ndarray:
    t = tf.transform
    return np.array([t.translation.x, t.translation.y, _yaw(t.rotation)])


def _simulate(scenario: str, seconds: float, seed: int = 0, scanner="drow"):
    world = make_world(scenario, scanner, seed=seed)
    steps = int(round(seconds / world.scanner.scan_period))
    return world, [world.step() for _ in range(steps)]


def test_sim_mcap_round_trip(tmp_path, capsys):
    """A bag written by crowdsim-sim holds exactly the simulated scans and ground truth (aisle: every class;
    a DROW scanner that sees 6 m, so that beams without a return are plenty)."""
    scanner = tmp_path / "short.toml"
    scanner.write_text('base = "drow"\nname = "short"\nmax_range = 6.0\n')
    out = tmp_path / "out"
    out.mkdir()
    path = out / "run.mcap"
    assert sim_main(["--scenario", "aisle", "--seconds", "1.6", "--seed", "3", "--scanner", str(scanner),
                     "--mcap", str(path), "--no-progress"]) == 0
    assert f"ROS 2 bag: {path}" in capsys.readouterr().out
    assert [p.name for p in out.iterdir()] == ["run.mcap"]                # no temporary left behind
    world, steps = _simulate("aisle", 1.6, seed=3, scanner=str(scanner))   # the same run, in process
    spec = world.scanner
    data = path.read_bytes()
    msgs = _read(data)
    topics = _by_topic(msgs)
    assert set(topics) == set(ros2.TOPICS)
    for topic, _, _, _, _, schema in msgs:
        assert schema == ros2.TOPICS[topic]
    # every message is what an independent CDR encoder writes for its decoded content
    for topic, _, _, _, raw, schema in msgs:
        assert bytes(STORE.serialize_cdr(STORE.deserialize_cdr(raw, schema), schema)) == raw, topic

    assert len(topics["/scan"]) == len(steps) == 20
    log_times = [m[1] for m in topics["/scan"]]
    assert np.all(np.diff(log_times) == 80_000_000)                     # 0.08 s apart, exactly
    angles = spec.beam_angles()
    classes_seen = set()
    for k, (scan, gt) in enumerate(steps):
        t_ns = round(scan.time * 1e9)
        # the scan: ranges with the no-return mapping, grid, stamps
        _, log, pub, m, _, _ = topics["/scan"][k]
        assert log == pub == t_ns
        assert m.header.frame_id == "laser"
        first = scan.time - (spec.num_beams - 1) / 2 * spec.beam_period
        assert abs(_ns(m.header.stamp) * 1e-9 - first) < 1e-6
        assert _ns(m.header.stamp) == round(first * 1e9)
        r = np.array(m.ranges, dtype=np.float32)
        expect = scan.ranges.astype(np.float32)
        nr = scan.ranges == spec.no_return
        assert 20 < nr.sum() < spec.num_beams - 20
        assert np.array_equal(r[~nr], expect[~nr]) and np.all(np.isposinf(r[nr]))    # (min_range 0: none too near)
        assert np.float32(m.angle_min) == np.float32(angles[0]) and np.float32(m.angle_max) == np.float32(angles[-1])
        assert np.float32(m.angle_increment) == np.float32(spec.angle_increment)
        assert np.float32(m.time_increment) == np.float32(spec.beam_period)
        assert np.float32(m.scan_time) == np.float32(0.08)
        assert (np.float32(m.range_min), np.float32(m.range_max)) == (np.float32(spec.min_range), np.float32(spec.max_range))
        assert len(m.intensities) == 0
        # ground truth: one PoseArray per class, equal to the truth, stamped at the reference time
        for cls, topic in ros2.CLASS_TOPICS.items():
            _, log, _, pa, _, _ = topics[topic][k]
            assert log == t_ns and _ns(pa.header.stamp) == t_ns and pa.header.frame_id == "laser"
            sel = gt.classes == int(cls)
            classes_seen.add(int(cls)) if sel.any() else None
            xy = np.array([[p.position.x, p.position.y, p.position.z] for p in pa.poses]).reshape(-1, 3)
            assert np.array_equal(xy[:, :2], gt.centers[sel]) and np.all(xy[:, 2] == 0.0)
            yaw = np.array([_yaw(p.orientation) for p in pa.poses])
            assert np.allclose(np.angle(np.exp(1j * (yaw - gt.headings[sel]))), 0.0, atol=1e-12)
        # markers: persistent ids per agent, every leg in one sphere list
        _, _, _, ma, _, _ = topics["/ground_truth/markers"][k]
        legs, agents = ma.markers[0], ma.markers[1:]
        assert (legs.ns, legs.id, legs.type) == ("legs", 0, ros2.MARKER_SPHERE_LIST)
        pts = np.array([[p.x, p.y, p.z] for p in legs.points])
        assert np.array_equal(pts[:, :2], gt.legs.reshape(-1, 2)) and np.all(pts[:, 2] == 0.0)
        assert [a.id for a in agents] == gt.ids.tolist() and {a.ns for a in agents} == {"agents"}
        assert {a.action for a in ma.markers} == {0} and {a.type for a in agents} == {ros2.MARKER_CYLINDER}
        assert np.array_equal([[a.pose.position.x, a.pose.position.y] for a in agents], gt.centers)
        assert all(_ns(a.header.stamp) == t_ns and a.header.frame_id == "laser" for a in ma.markers)
        # odometry and TF (crowdsim-sim: exact odometry, so map -> odom is the identity)
        _, _, _, tf, _, _ = topics["/tf"][k + 1]         # (the first /tf: at the first scan's first beam)
        frames = [(t.header.frame_id, t.child_frame_id) for t in tf.transforms]
        assert frames == [("map", "odom"), ("odom", "base_link")]
        assert np.allclose(_pose(tf.transforms[0]), 0.0, atol=1e-12)
        base = compose(gt.odom_pose, relative(world.robot.scanner_offset, np.zeros(3)))
        assert np.allclose(_pose(tf.transforms[1]), base, atol=1e-12)
        _, _, _, od, _, _ = topics["/odom"][k]
        assert (od.header.frame_id, od.child_frame_id, _ns(od.header.stamp)) == ("odom", "base_link", t_ns)
        assert np.allclose([od.pose.pose.position.x, od.pose.pose.position.y, _yaw(od.pose.pose.orientation)], base,
                           atol=1e-12)
    assert classes_seen == {int(c) for c in AgentClass}
    # the base's twist at the last scan, in its own frame
    vx, vy, w = world.robot.twist
    c, s = math.cos(world.robot.pose[2]), math.sin(world.robot.pose[2])
    tw = topics["/odom"][-1][3].twist.twist
    assert np.allclose([tw.linear.x, tw.linear.y, tw.angular.z], [c * vx + s * vy, -s * vx + c * vy, w], atol=1e-12)

    # static topics: once, at time 0, transient-local
    (_, log, _, st, _, _), = topics["/tf_static"]
    assert log == 0 and [(t.header.frame_id, t.child_frame_id) for t in st.transforms] == [("base_link", "laser")]
    tr = st.transforms[0].transform
    assert np.allclose(_pose(st.transforms[0]), world.robot.scanner_offset, atol=1e-15)
    assert tr.translation.z == spec.mounting_height
    (_, log, _, walls, _, _), = topics["/walls"]
    line = walls.markers[0]
    assert log == 0 and line.header.frame_id == "map" and line.type == ros2.MARKER_LINE_LIST
    seg = np.array([[p.x, p.y] for p in line.points]).reshape(-1, 2, 2)
    assert np.array_equal(seg, world.map.segments)
    summary = make_reader(io.BytesIO(data)).get_summary()
    for ch in summary.channels.values():
        qos = ch.metadata["offered_qos_profiles"]
        assert ("durability: 1" in qos) == (ch.topic in ros2.LATCHED) and "reliability: 1" in qos
    assert summary.statistics.message_count == len(msgs)


def test_tf_chain_with_odometry_drift():
    """With odometry noise: map -> odom -> base_link -> laser composes to the true laser pose, and
    odom -> base_link -> laser to the odometry's estimate of it (checked with crowdsim.sim.robot.compose)."""
    from crowdsim.scenes.presets import make_scenario

    world = World(make_scenario("hall", seed=1), get_scanner("drow"), seed=1,
                  odometry_noise=OdometryNoise(sigma_per_metre=0.2, sigma_per_radian=0.2))
    buf = io.BytesIO()
    writer = ros2.McapBagWriter.for_world(buf, world)
    steps = []
    for _ in range(30):
        scan, gt = world.step()
        writer.write_world(world, scan, gt)
        steps.append(gt)
    writer.finish()
    topics = _by_topic(_read(buf.getvalue()))
    offset = world.robot.scanner_offset
    drift = 0.0
    assert len(topics["/tf"]) == len(steps) + 2          # and one each at the first and the last beam
    for gt, (_, _, _, tf, _, _) in zip(steps, topics["/tf"][1:]):
        map_odom, odom_base = _pose(tf.transforms[0]), _pose(tf.transforms[1])
        laser_odom = compose(odom_base, offset)
        laser_map = compose(map_odom, laser_odom)
        assert np.allclose(laser_odom[:2], gt.odom_pose[:2], atol=1e-9)
        assert np.allclose(laser_map[:2], gt.scanner_pose[:2], atol=1e-9)
        assert abs(np.angle(np.exp(1j * (laser_map[2] - gt.scanner_pose[2])))) < 1e-9
        drift = max(drift, float(np.hypot(*map_odom[:2])))
    assert drift > 1e-3          # the correction is not the identity: the odometry did drift


def _stream_bytes(steps, spec, offset, **kw) -> bytes:
    buf = io.BytesIO()
    with ros2.McapBagWriter(buf, spec, scanner_offset=offset, **kw) as w:
        for scan, gt in steps:
            w.write(scan, gt, (0.5, 0.0, 0.1))
    return buf.getvalue()


def test_agents_coming_and_going_and_batches(monkeypatch):
    """Scans whose agents change (none, one, an odd and an even number) encode as the independent encoder
    reads them; the bytes do not depend on the batch size, and the same scans give the same file."""
    world, steps = _simulate("crossing", 1.2, seed=2)
    spec, offset = world.scanner, world.robot.scanner_offset
    keep = [np.zeros(world.num_agents, bool)] + [np.arange(world.num_agents) < n for n in (1, 3, 4, 0, 5, 5, 5)]
    mixed = [(scan, gt.select(keep[k % len(keep)])) for k, (scan, gt) in enumerate(steps)]
    data = _stream_bytes(mixed, spec, offset)
    topics = _by_topic(_read(data))
    for (scan, gt), (_, _, _, ma, raw, schema) in zip(mixed, topics["/ground_truth/markers"]):
        assert bytes(STORE.serialize_cdr(STORE.deserialize_cdr(raw, schema), schema)) == raw
        assert [a.id for a in ma.markers[1:]] == gt.ids.tolist()
        assert len(ma.markers[0].points) == 2 * gt.num_agents
    for topic in ros2.CLASS_TOPICS.values():
        for (scan, gt), (_, _, _, pa, raw, schema) in zip(mixed, topics[topic]):
            assert bytes(STORE.serialize_cdr(STORE.deserialize_cdr(raw, schema), schema)) == raw
    monkeypatch.setattr(ros2, "BATCH_SCANS", 1)
    assert _stream_bytes(mixed, spec, offset) == data
    monkeypatch.setattr(ros2, "BATCH_SCANS", 4)
    assert _stream_bytes(mixed, spec, offset) == data


def test_layouts_are_the_field_by_field_encoding():
    """The templates give the bytes of the field-by-field encoders, for P = 0..5 agents (both alignments)."""
    rng = np.random.default_rng(0)
    for P in range(6):
        ids = rng.permutation(100)[:P]
        poses, scales, colors = rng.random((P, 7)), rng.random((P, 3)), rng.random((P, 4)).astype(np.float32)
        legs, diam, t = rng.random((2 * P, 3)), 0.113, 1_234_567_890_123
        kinds = {f"stamp{k}": "stamp" for k in range(P + 1)} | {f"pose{k + 1}": ros2._POSE for k in range(P)}
        kinds["legs_scale"] = ("<f8", (3,))
        if P:
            kinds["legs"] = ("<f8", (2 * P, 3))
        layout = ros2._Layout(kinds, ros2._ground_truth_markers, 0, ids, np.zeros((P, 7)), scales, colors,
                              np.zeros((2 * P, 3)), 0.0)
        values = {f"stamp{k}": np.array([t]) for k in range(P + 1)} | {f"pose{k + 1}": poses[None, k] for k in range(P)}
        values["legs_scale"] = np.full((1, 3), diam)
        if P:
            values["legs"] = legs[None]
        (fast,) = layout.fill(1, values)
        assert fast == ros2._encoded(ros2._ground_truth_markers, t, ids, poses, scales, colors, legs, diam)


def test_first_beam_time():
    spec = get_scanner("drow")
    assert ros2.first_beam_time(1.0, spec) == 1.0 - 224.5 * spec.beam_period
    assert abs(spec.beam_period - 55.5556e-6) < 1e-10
    assert ros2.first_beam_time(1.0, spec.replace(time_skew=False)) == 1.0     # every beam at the reference time


def test_no_return_mapping_both_ways():
    spec = get_scanner("drow")
    r = np.array([0.0, 1.25, 29.95, 29.96, 29.94])
    out = ros2.ranges_to_ros(r, spec)
    assert out.dtype == np.float32
    assert np.array_equal(out[[0, 1, 2, 4]], r[[0, 1, 2, 4]].astype(np.float32)) and np.isposinf(out[3])
    back = ros2.ranges_from_ros(np.array([np.inf, -np.inf, np.nan, 0.05, 0.1, 2.5, 30.0, 30.5], np.float32),
                                0.1, 30.0, spec.no_return)
    nr = np.float32(29.96)
    assert back.tolist() == [nr, nr, nr, nr, np.float32(0.1), 2.5, 30.0, nr]
    # round trip: a DROW scan survives out and back (no-return as no-return)
    assert np.array_equal(ros2.ranges_from_ros(out, spec.min_range, spec.max_range, spec.no_return),
                          r.astype(np.float32))


def test_bag_file_is_atomic(tmp_path):
    world = make_world("empty", "drow", seed=0)
    path = tmp_path / "run.mcap"
    with pytest.raises(RuntimeError, match="stop"):
        with ros2.McapBagFile(path, world) as bag:
            bag.write_world(world, *world.step())
            raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []                     # neither the bag nor its temporary
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with ros2.McapBagFile(path, world):
            raise RuntimeError("stop")
    assert path.read_bytes() == b"old"                        # an existing file is untouched by a failed run
    with ros2.McapBagFile(tmp_path / "new" / "run.mcap", world) as bag:   # a missing folder is made
        bag.write_world(world, *world.step())
    assert (tmp_path / "new" / "run.mcap").is_file()
    with pytest.raises(OSError):                                            # one below a file cannot be
        ros2.McapBagFile(tmp_path / "run.mcap" / "x.mcap", world)


def test_sim_mcap_bad_folder(tmp_path, capsys):
    # a folder that does not exist yet is made; one below a file cannot be, and is refused before any work
    assert sim_main(["--seconds", "0.2", "--mcap", str(tmp_path / "new" / "run.mcap"), "--no-progress"]) == 0
    assert (tmp_path / "new" / "run.mcap").read_bytes()[:8] == b"\x89MCAP0\r\n"
    capsys.readouterr()
    (tmp_path / "file").write_text("x")
    assert sim_main(["--seconds", "0.2", "--mcap", str(tmp_path / "file" / "run.mcap"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--mcap" in err[0]
    assert sim_main(["--seconds", "0.2", "--mcap", str(tmp_path / "run.bag"), "--no-progress"]) == 2
    assert "ending in .mcap" in capsys.readouterr().err


def test_writer_rejects_wrong_input():
    world, [(scan, gt)] = _simulate("empty", 0.08)
    w = ros2.McapBagWriter.for_world(io.BytesIO(), world)
    with pytest.raises(TypeError, match="Scan and a GroundTruth"):
        w.write(gt, scan)
    with pytest.raises(TypeError, match="ScannerSpec"):
        ros2.McapBagWriter(io.BytesIO(), "drow")
    with pytest.raises(ValueError, match="compression"):
        ros2.McapBagWriter(io.BytesIO(), world.scanner, compression="gzip")
    w.finish()
    with pytest.raises(RuntimeError, match="after finish"):
        w.write(scan, gt)


def test_perf_mcap_smoke(tmp_path):
    from benchmarks import perf_mcap

    r = perf_mcap.measure_overhead("hall", seconds=0.4, folder=tmp_path)
    assert r["steps"] == 5 and r["bag_bytes"] > 1000
    for k in ("loop_s", "loop_with_bag_s", "write_s"):
        assert math.isfinite(r[k]) and r[k] > 0
    assert math.isfinite(r["overhead"]) and r["write_share"] > 0
    assert list(tmp_path.iterdir()) == []


# --- issue 26: the ROS conventions, each read back through both decoders ------------------------------------
def _decoded_both(data: bytes):
    """Per topic, every message as mcap-ros2-support's decoder and as rosbags' deserializer read it."""
    out: dict[str, list] = {}
    for topic, log, _, dec, raw, schema in _read(data):
        out.setdefault(topic, []).append((log, dec, STORE.deserialize_cdr(raw, schema)))
    return out


def _bag(world, steps) -> bytes:
    buf = io.BytesIO()
    with ros2.McapBagWriter.for_world(buf, world) as w:
        for scan, gt in steps:
            w.write_world(world, scan, gt)
    return buf.getvalue()


def test_rep117_readings_nearer_than_min_range_are_minus_inf():
    """REP 117: a detection nearer than ``range_min`` is -inf, no detection within range +inf (both were +inf)."""
    from detector.data.labels import ReturnCause

    world = make_world("corridor", get_scanner("drow").replace(min_range=1.5), seed=0)
    steps = [world.step() for _ in range(5)]
    near = np.stack([scan.beam_return == int(ReturnCause.TOO_NEAR) for scan, _ in steps])
    gone = np.stack([scan.ranges == world.scanner.no_return for scan, _ in steps]) & ~near
    assert near.sum() > 20 and gone.sum() > 20                  # both kinds are there
    topics = _decoded_both(_bag(world, steps))
    for k, (scan, _) in enumerate(steps):
        for m in topics["/scan"][k][1:]:                        # mcap-ros2-support, then rosbags
            r = np.asarray(m.ranges, dtype=np.float32)
            assert np.all(np.isneginf(r[near[k]])) and np.all(np.isposinf(r[gone[k]]))
            ok = ~near[k] & ~gone[k]
            assert np.array_equal(r[ok], scan.ranges[ok].astype(np.float32)) and np.isfinite(r[ok]).all()
            assert np.float32(m.range_min) == np.float32(1.5)
            # and back: every reading that is not a return is the no-return value again
            back = ros2.ranges_from_ros(r, m.range_min, m.range_max, world.scanner.no_return)
            assert np.array_equal(back, scan.ranges.astype(np.float32))


def test_every_scan_lies_inside_the_transforms_it_needs():
    """The first LaserScan was stamped 0.0675 s and the first /tf 0.08 s: a tf2 lookup at the first scan's
    stamp extrapolated into the past. Every scan's first beam (its stamp) and last beam (stamp + (N - 1)
    time_increment, what laser_geometry looks up) now lie within the /tf stamps, and the added transforms
    are the nearest scan's pose moved on with the base's twist."""
    world = make_world("hall", "drow", seed=1)
    steps = [world.step() for _ in range(6)]
    data = _bag(world, steps)
    topics = _decoded_both(data)
    for j in (1, 2):                                            # mcap-ros2-support, then rosbags
        tf_stamps = np.array([_ns(m[j].transforms[1].header.stamp) for m in topics["/tf"]])
        assert np.all(np.diff(tf_stamps) > 0)
        for log, *ms in topics["/scan"]:
            m = ms[j - 1]
            first = _ns(m.header.stamp)
            last = first + round((len(m.ranges) - 1) * float(m.time_increment) * 1e9)
            assert tf_stamps[0] <= first and last <= tf_stamps[-1] + 1000     # (float32 time_increment)
            assert first < log < last
        assert tf_stamps[0] == _ns(topics["/scan"][0][j].header.stamp)
    # the added ones: the first and last scan's base pose moved on by half a sweep with the twist (at rest
    # at the start of a run, moving at its end)
    half = (world.scanner.num_beams - 1) / 2 * world.scanner.beam_period
    for tf_k, scan_k, dt in ((0, 1, -half), (-1, -2, half)):
        lead, ref = topics["/tf"][tf_k][2], topics["/tf"][scan_k][2]
        od = topics["/odom"][0 if tf_k == 0 else -1][2].twist.twist
        x, y, th = _pose(ref.transforms[1])
        c, s = math.cos(th), math.sin(th)
        want = [x + dt * (c * od.linear.x - s * od.linear.y), y + dt * (s * od.linear.x + c * od.linear.y),
                th + dt * od.angular.z]
        assert np.allclose(_pose(lead.transforms[1]), want, atol=1e-12)
        assert np.allclose(_pose(lead.transforms[0]), _pose(ref.transforms[0]), atol=0)
    assert np.hypot(od.linear.x, od.linear.y) > 0.05              # the robot moves: the extrapolation matters


def test_ground_truth_poses_lie_in_the_scan_plane_as_documented():
    """The PoseArray ground truth lies at z = 0 of ``laser`` (the scanner's height above the floor, where the
    scan's points lie); the module docstring said "on the floor plane" and now says this."""
    world = make_world("aisle", "drow", seed=3)
    steps = [world.step() for _ in range(3)]
    topics = _decoded_both(_bag(world, steps))
    for k, (scan, gt) in enumerate(steps):
        for cls, topic in ros2.CLASS_TOPICS.items():
            for pa in topics[topic][k][1:]:
                assert pa.header.frame_id == "laser"
                xyz = np.array([[p.position.x, p.position.y, p.position.z] for p in pa.poses]).reshape(-1, 3)
                assert np.array_equal(xyz[:, :2], gt.centers[gt.classes == int(cls)]) and np.all(xyz[:, 2] == 0.0)
    doc = " ".join(ros2.__doc__.split())
    assert "z = 0 of ``laser``, so ``ScannerSpec.mounting_height`` above the floor" in doc
    assert "on the floor plane" not in doc


def test_odometry_covariance_is_unknown_by_convention():
    """Odometry covariances were all zero (a claim of perfect certainty); not modelled, they are now unknown:
    -1 in element 0 of the pose and twist covariances (sensor_msgs' convention), as documented."""
    world = make_world("hall", "drow", seed=0)
    topics = _decoded_both(_bag(world, [world.step() for _ in range(3)]))
    for _, *ms in topics["/odom"]:
        for m in ms:
            for cov in (np.asarray(m.pose.covariance), np.asarray(m.twist.covariance)):
                assert cov.shape == (36,) and cov[0] == -1.0 and np.all(cov[1:] == 0.0)
    assert "element 0 of both ``pose.covariance`` and ``twist.covariance`` is -1" in " ".join(ros2.__doc__.split())


# --- issue 25: tracks out to the robot -------------------------------------------------------------------
def test_tracks_markers_carry_ids_and_velocities():
    """A writer made with tracks=True: /tracks/markers per scan, read back by both decoders: a DELETEALL, then per
    track an arrow from its position along its velocity (1 s) with the track's id, and the id as text; the other
    topics' bytes are those of a bag without tracks (the topic is only registered when asked for)."""
    from detector.track.kalman import Tracker

    world, steps = _simulate("hall", 0.4, seed=3)
    tracker = Tracker()
    states = [tracker.step(gt.centers[:4], np.ones(min(4, len(gt.ids))), world.scanner.scan_period, gt.odom_pose)
              for _, gt in steps]
    assert any(len(s) for s in states)
    buf = io.BytesIO()
    with ros2.McapBagWriter.for_world(buf, world, tracks=True) as w:
        for (scan, gt), st in zip(steps, states):
            w.write_world(world, scan, gt, st)
    got = _decoded_both(buf.getvalue())
    msgs = got[ros2.TRACKS_TOPIC]
    assert len(msgs) == len(steps)
    for (log, dec, ros), st, (scan, _) in zip(msgs, states, steps):
        assert log == ros2.to_nanoseconds(scan.time)
        for m in (dec, ros):
            first, rest = m.markers[0], m.markers[1:]
            assert first.action == ros2.MARKER_DELETEALL and len(rest) == 2 * len(st)
            arrows, texts = rest[0::2], rest[1::2]
            assert [a.id for a in arrows] == st.ids.tolist() == [int(t.text) for t in texts]
            for a, xy, v in zip(arrows, st.xy, st.velocity):
                assert a.type == ros2.MARKER_ARROW and a.header.frame_id == ros2.LASER_FRAME
                p0, p1 = a.points
                np.testing.assert_allclose([p0.x, p0.y, p1.x - p0.x, p1.y - p0.y], [*xy, *v], atol=1e-12)
    plain = _bag(world, steps)
    assert ros2.TRACKS_TOPIC not in _decoded_both(plain)
    with pytest.raises(ValueError, match="tracks=True"):
        with ros2.McapBagWriter.for_world(io.BytesIO(), world) as w:
            w.write_world(world, *steps[0], states[0])
