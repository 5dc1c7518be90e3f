"""rerun recording of a real World, read back with rerun.chunk.RrdReader."""
from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest
from rerun.chunk import RrdReader

from crowdsim.env import make_world
from detector.data.labels import Part
from crowdsim.io.recording import SimRecorder
from closed_forms import beam_points_world

FRAMES = 10
TURNING = (0.3, 1.0)             # the robot's command (v m/s, omega rad/s)


def _read(path):
    """entity path -> (rows, {column: [per-row list lengths]}, [chunk record batches])."""
    rows = defaultdict(int)
    batches = defaultdict(list)
    timelines = defaultdict(set)
    for ch in RrdReader(path).stream():
        rows[ch.entity_path] += ch.num_rows
        batches[ch.entity_path].append(ch.to_record_batch())
        timelines[ch.entity_path] |= set(ch.timeline_names)
    return rows, batches, timelines


def _column(batches, name):
    out = []
    for b in batches:
        if name in b.schema.names:
            out += b.column(name).to_pylist()
    return out


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.rrd"
    world = make_world("aisle", seed=2, num_pedestrians=6)          # aisle: walkers and wheelchairs (aids)
    logged = []
    with SimRecorder(path) as rec:
        for k in range(FRAMES):
            scan, gt = world.step(TURNING)          # the scanner turns: its frame is not the world's
            rec.log_world(world, scan, gt)
            det = gt.centers_world[:2] + 0.05
            rec.log_detections("oracle", det, np.linspace(0.9, 0.5, len(det)))
            if k % 2 == 0:
                rec.log_detections("other.method", np.zeros((0, 2)), np.zeros(0))
            logged.append((scan, gt))
    return path, world, logged


def test_entities_rows_and_timelines(recording):
    path, world, logged = recording
    rows, _, timelines = _read(path)
    per_frame = ["/world/legs", "/world/aids", "/world/torsos", "/world/robot", "/world/robot/heading",
                 "/world/goal", "/world/scan", "/world/people", "/detections/oracle", "/metrics/beams_on_agents",
                 "/metrics/agents_hit", "/metrics/agents_in_view"]
    for e in per_frame:
        assert rows[e] == FRAMES, e
        assert {"sim_time", "frame"} <= timelines[e], e
    assert rows["/detections/other.method"] == FRAMES // 2
    for e in ("/world", "/world/map/walls", "/world/map/pillars"):
        assert rows.get(e, 0) == (1 if e != "/world/map/pillars" or len(world.map.circles) else 0), e
        assert not (timelines[e] - {"log_time"}), e                   # static: no sim timeline


def test_scan_points_are_the_returned_beams_in_the_world_frame(recording):
    path, _, logged = recording
    _, batches, _ = _read(path)
    positions = _column(batches["/world/scan"], "Points2D:positions")
    class_ids = _column(batches["/world/scan"], "Points2D:class_ids")
    assert len(positions) == FRAMES
    assert [len(p) for p in positions] == [int(np.count_nonzero(s.beam_part != Part.NOTHING)) for s, _ in logged]
    scan, gt = logged[-1]
    assert abs(gt.scanner_pose[2]) > 0.2                                    # turned: a rotation error shows
    keep = scan.beam_part != Part.NOTHING
    want = beam_points_world(scan.ranges, scan.beam_angles, gt.scanner_pose)[keep]    # written independently
    np.testing.assert_allclose(np.array(positions[-1]), want, atol=1e-5)       # stored as float32
    np.testing.assert_array_equal(class_ids[-1], scan.beam_part[keep])
    assert set(np.concatenate(class_ids).tolist()) >= {int(Part.WALL), int(Part.LEFT_LEG), int(Part.RIGHT_LEG)}


def test_walls_people_and_detections_read_back(recording):
    path, world, logged = recording
    _, batches, _ = _read(path)
    strips = _column(batches["/world/map/walls"], "LineStrips2D:strips")
    assert len(strips) == 1 and len(strips[0]) == len(world.map.segments)
    np.testing.assert_allclose(np.array(strips[0]), world.map.segments, atol=1e-5)
    labels = _column(batches["/world/people"], "Points2D:labels")
    gt = logged[0][1]
    assert labels[0] == [f"{i} {('person', 'walker', 'wheelchair')[c]}" for i, c in zip(gt.ids, gt.classes)]
    assert {lab.split()[1] for lab in labels[0]} >= {"walker", "wheelchair"}
    aids = _column(batches["/world/aids"], "Points2D:positions")
    assert len(aids[0]) > 0
    det = _column(batches["/detections/oracle"], "Points2D:positions")
    np.testing.assert_allclose(np.array(det[3]), logged[3][1].centers_world[:2] + 0.05, atol=1e-5)
    assert _column(batches["/detections/oracle"], "Points2D:labels")[0] == ["0.90", "0.50"]
    scal = _column(batches["/metrics/beams_on_agents"], "Scalars:scalars")
    assert [s[0] for s in scal] == [float(np.count_nonzero(s.beam_object >= 0)) for s, _ in logged]


def test_footer_is_written_on_exit(recording):
    path, _, _ = recording
    store = RrdReader(path).store()          # raises RuntimeError on a file without a footer
    assert "/world/scan" in str(store.summary())


def test_log_frame_from_geometry_and_errors(tmp_path):
    world = make_world("hall", seed=0, num_pedestrians=2)
    scan, gt = world.step()
    path = tmp_path / "g.rrd"
    rec = SimRecorder(path, app_id="test")
    rec.log_frame(world.sweep_geometry(), scan, gt)
    with pytest.raises(ValueError, match="name"):
        rec.log_detections("bad/name", np.zeros((1, 2)), np.ones(1))
    with pytest.raises(ValueError, match="2 positions but 1 scores"):
        rec.log_detections("x", np.zeros((2, 2)), np.ones(1))
    rec.close()
    rec.close()                               # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        rec.log_frame(world.sweep_geometry(), scan, gt)
    rows, _, _ = _read(path)
    assert rows["/world/scan"] == 1 and rows["/world/map/walls"] == 1
    assert "/world/torsos" not in rows                    # no World: no torso sizes
    with pytest.raises(ValueError, match="does not exist"):
        SimRecorder(tmp_path / "missing" / "x.rrd")


def test_tracks_read_back_with_ids_and_velocity_arrows(tmp_path):
    """log_tracks: tracks/<name> holds the positions labelled by id, a colour per id that stays the id's, and
    tracks/<name>/velocity the velocity arrows; mismatched inputs are refused."""
    path = tmp_path / "t.rrd"
    world = make_world("hall", seed=1, num_pedestrians=3)
    logged = []
    with SimRecorder(path) as rec:
        for k in range(3):
            scan, gt = world.step()
            rec.log_world(world, scan, gt)
            ids = np.array([4, 9]) if k < 2 else np.array([9])
            xy, v = gt.centers_world[:len(ids)], np.full((len(ids), 2), 0.5 + k)
            rec.log_tracks("DR-SPAAM", ids, xy, v)
            logged.append((ids, xy, v))
        with pytest.raises(ValueError, match="2 ids, 1 positions"):
            rec.log_tracks("x", [1, 2], [[0.0, 0.0]], [[0.0, 0.0]])
    _, batches, _ = _read(path)
    labels = _column(batches["/tracks/DR-SPAAM"], "Points2D:labels")
    assert labels == [["4", "9"], ["4", "9"], ["9"]]
    pos = _column(batches["/tracks/DR-SPAAM"], "Points2D:positions")
    np.testing.assert_allclose(np.array(pos[1]), logged[1][1], atol=1e-5)
    colors = _column(batches["/tracks/DR-SPAAM"], "Points2D:colors")
    assert colors[0][1] == colors[2][0] != colors[0][0]                     # id 9 keeps its colour
    vec = _column(batches["/tracks/DR-SPAAM/velocity"], "Arrows2D:vectors")
    np.testing.assert_allclose(np.array(vec[2]), [[2.5, 2.5]])
