"""Record a simulation to a rerun ``.rrd`` file, headless (rerun-sdk 0.41).

:class:`SimRecorder` owns one ``rr.RecordingStream`` saving to a file; it never touches rerun's global
recording, so several recorders (or worker processes) can write at once. The footer that makes the
file readable with ``rerun.chunk.RrdReader(...).store()`` is written when the recorder is closed
(leaving the ``with`` block, or :meth:`SimRecorder.close`); STACK.md section 4.

Entity layout (world frame, metres; timelines ``sim_time`` (duration, s) and ``frame`` (sequence)):

====================== ===================== =============================================================
entity                 archetype             content
====================== ===================== =============================================================
``world``              AnnotationContext     static: beam-part class ids -> labels and colours
``world/map/walls``    LineStrips2D          static: one strip per wall segment
``world/map/pillars``  Points2D (radii)      static: round pillars (only if the map has any)
``world/legs``         Points2D (radii)      every leg circle (left and right)
``world/aids``         Points2D (radii)      walker tubes, wheelchair wheels and frames (when present)
``world/torsos``       Points2D (radii)      torso disks, class colours (only when a World is logged)
``world/robot``        Ellipses2D            robot footprint
``world/robot/heading`` Arrows2D             robot heading
``world/goal``         Points2D              the robot's goal (when it has one)
``world/scan``         Points2D              returned beams in the world frame, coloured by beam part
                                             (``class_ids`` = :class:`~detector.data.labels.Part`)
``world/people``       Points2D (labels)     ground-truth centres, label ``"<id> <class>"``, class colours
``detections/<name>``  Points2D (labels)     one method's detections, label = score (:meth:`log_detections`)
``tracks/<name>``      Points2D (labels)     one tracker's tracks, label = the track id, a colour per id
``tracks/<name>/velocity`` Arrows2D          each track's velocity (the way it goes in 1 s) (:meth:`log_tracks`)
``metrics/*``          Scalars               beams on agents, agents hit, agents in view per scan
====================== ===================== =============================================================
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from crowdsim.sensor.ground_truth import GroundTruth
from detector.data.labels import AgentClass, NO_OBJECT, Part
from crowdsim.io.render import CLASS_COLORS, PART_COLORS, class_colors, part_colors, scene_arrays

_SAFE = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-.")


class SimRecorder:
    """Log scans, ground truth and detections per scan to ``path`` (a ``.rrd`` file).

    Use as a context manager::

        with SimRecorder("run.rrd") as rec:
            for _ in range(100):
                scan, gt = world.step()
                rec.log_world(world, scan, gt)
                rec.log_detections("dr_spaam", xy_world, scores)   # optional, same frame

    Each :meth:`log_world` / :meth:`log_frame` call advances the ``frame`` sequence by one and sets
    ``sim_time`` to the scan's reference time; :meth:`log_detections` logs at the current frame.

    Args:
        path: the ``.rrd`` file to write (its folder must exist).
        app_id: rerun application id.
        recording_id: optional fixed recording id (default: a random one).
        fov: scanner field of view for the ``agents_in_view`` metric (radians, default: DROW's).
    """

    def __init__(self, path: str | Path, app_id: str = "crowdsim", *, recording_id: str | None = None,
                 fov: float | None = None) -> None:
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise ValueError(f"{self.path}: folder {str(self.path.parent)!r} does not exist")
        self.rec = rr.RecordingStream(app_id, recording_id=recording_id)
        self.rec.save(self.path)
        self.frame = -1
        self.fov = fov
        self._map_logged = False
        self._closed = False
        self.rec.log("world", rr.AnnotationContext(
            [rr.ClassDescription(info=rr.AnnotationInfo(id=int(p), label=p.name.lower(), color=PART_COLORS[int(p)]))
             for p in Part]), static=True)

    # --- lifecycle ---------------------------------------------------------------------------------------
    def __enter__(self) -> "SimRecorder":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Flush and write the footer. Idempotent."""
        if not self._closed:
            self._closed = True
            self.rec.flush()
            self.rec.disconnect()

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"SimRecorder({str(self.path)!r}) is closed")

    # --- static map ---------------------------------------------------------------------------------------
    def log_map(self, segments: np.ndarray, circles: np.ndarray | None = None) -> None:
        """Log the static map once: ``segments`` (S, 2, 2), ``circles`` (K, 3) pillars ``(x, y, r)``."""
        self._check_open()
        segments = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2)
        self.rec.log("world/map/walls", rr.LineStrips2D(segments, colors=[(25, 25, 30)], radii=0.03), static=True)
        if circles is not None and len(circles):
            circles = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
            self.rec.log("world/map/pillars", rr.Points2D(circles[:, :2], radii=circles[:, 2], colors=[(25, 25, 30)]),
                         static=True)
        self._map_logged = True

    # --- per scan -------------------------------------------------------------------------------------------
    def log_world(self, world: Any, scan: Any, gt: GroundTruth) -> None:
        """Log one scan of a World (map on the first call, torsos, robot, goal, scan, ground truth)."""
        if self.fov is None:
            self.fov = float(world.scanner.fov)
        self._log_scene(scene_arrays(world, scan, gt), scan, gt)

    def log_frame(self, geometry: Any, scan: Any, gt: GroundTruth) -> None:
        """Log one scan from its sweep geometry (no World needed: the map comes from the geometry)."""
        scene = scene_arrays((geometry, scan, gt))
        scene["torsos"] = None      # the geometry holds no torso sizes; world/people shows the centres
        self._log_scene(scene, scan, gt)

    def _log_scene(self, scene: dict[str, Any], scan: Any, gt: GroundTruth) -> None:
        self._check_open()
        if not self._map_logged:
            self.log_map(scene["segments"], scene["pillars"])
        self.frame += 1
        rec = self.rec
        rec.set_time("frame", sequence=self.frame)
        rec.set_time("sim_time", duration=float(gt.time))
        for name, color in (("legs", (70, 70, 70)), ("aids", (120, 60, 160))):
            c = scene[name]
            if c is not None and (len(c) or name == "legs"):
                rec.log(f"world/{name}", rr.Points2D(c[:, :2], radii=c[:, 2], colors=[color]))
        if scene["torsos"] is not None and scene.get("torso_classes") is not None:
            t = scene["torsos"]
            col = np.concatenate([class_colors(scene["torso_classes"]), np.full((len(t), 1), 70, np.uint8)], axis=1)
            rec.log("world/torsos", rr.Points2D(t[:, :2], radii=t[:, 2], colors=col))
        pose = scene["robot_pose"]
        r = float(scene["robot_radius"])
        rec.log("world/robot", rr.Ellipses2D(centers=[pose[:2]], half_sizes=[[r, r]], colors=[(20, 20, 20)]))
        rec.log("world/robot/heading", rr.Arrows2D(origins=[pose[:2]],
                                                   vectors=[[1.4 * r * np.cos(pose[2]), 1.4 * r * np.sin(pose[2])]],
                                                   colors=[(230, 0, 0)]))
        if scene["goal"] is not None:
            rec.log("world/goal", rr.Points2D([scene["goal"]], radii=0.15, colors=[(0, 160, 0)], labels=["goal"]))
        parts = np.asarray(scan.beam_part, dtype=np.int64)
        keep = parts != int(Part.NOTHING)
        xy = scene["scan_xy"][keep]
        rec.log("world/scan", rr.Points2D(xy, radii=0.03, colors=part_colors(parts[keep]),
                                          class_ids=parts[keep].astype(np.uint16)))
        names = {int(c): c.name.lower() for c in AgentClass}
        labels = [f"{int(i)} {names.get(int(c), str(int(c)))}" for i, c in zip(gt.ids, gt.classes)]
        rec.log("world/people", rr.Points2D(gt.centers_world, radii=0.08, colors=class_colors(gt.classes),
                                            labels=labels))
        on_agents = int(np.count_nonzero(np.asarray(scan.beam_object) != NO_OBJECT))
        rec.log("metrics/beams_on_agents", rr.Scalars(float(on_agents)))
        rec.log("metrics/agents_hit", rr.Scalars(float(np.count_nonzero(gt.beam_hits > 0))))
        if self.fov is not None:
            rec.log("metrics/agents_in_view", rr.Scalars(float(np.count_nonzero(gt.in_view(self.fov)))))

    def log_detections(self, name: str, xy_world: np.ndarray, scores: np.ndarray | None = None) -> None:
        """Log one method's detections at the current frame under ``detections/<name>``.

        ``xy_world`` (D, 2) world-frame centres, ``scores`` (D,) in [0, 1] (colour from blue to red, label).
        """
        self._check_open()
        if not name or not set(name) <= _SAFE:
            raise ValueError(f"log_detections: name {name!r} must be non-empty and use only letters, digits, '_-.'")
        xy = np.asarray(xy_world, dtype=np.float64).reshape(-1, 2)
        if scores is None:
            scores = np.ones(len(xy))
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        if scores.shape[0] != xy.shape[0]:
            raise ValueError(f"log_detections({name!r}): {xy.shape[0]} positions but {scores.shape[0]} scores")
        s = np.clip(np.nan_to_num(scores, nan=0.0), 0.0, 1.0)
        colors = np.stack([255 * s, 40 * np.ones_like(s), 255 * (1 - s)], axis=1).astype(np.uint8)
        self.rec.log(f"detections/{name}", rr.Points2D(xy, radii=0.1, colors=colors,
                                                       labels=[f"{v:.2f}" for v in scores]))


    def log_tracks(self, name: str, ids: np.ndarray, xy_world: np.ndarray, velocity_world: np.ndarray) -> None:
        """Log one tracker's tracks at the current frame under ``tracks/<name>``: ``ids`` (T,), world-frame
        positions ``xy_world`` (T, 2) and velocities ``velocity_world`` (T, 2) m/s, drawn as arrows."""
        self._check_open()
        if not name or not set(name) <= _SAFE:
            raise ValueError(f"log_tracks: name {name!r} must be non-empty and use only letters, digits, '_-.'")
        ids = np.asarray(ids, np.int64).reshape(-1)
        xy = np.asarray(xy_world, np.float64).reshape(-1, 2)
        v = np.asarray(velocity_world, np.float64).reshape(-1, 2)
        if not (len(ids) == len(xy) == len(v)):
            raise ValueError(f"log_tracks({name!r}): {len(ids)} ids, {len(xy)} positions, {len(v)} velocities")
        # a fixed colour per identity (golden-angle hues): a switch shows as a change of colour
        hue = (ids * 0.618033988749895) % 1.0
        colors = (255 * np.stack([0.5 + 0.5 * np.cos(2 * np.pi * (hue + o)) for o in (0.0, 1 / 3, 2 / 3)],
                                 axis=1)).astype(np.uint8)
        self.rec.log(f"tracks/{name}", rr.Points2D(xy, radii=0.14, colors=colors, labels=[str(i) for i in ids]))
        self.rec.log(f"tracks/{name}/velocity", rr.Arrows2D(origins=xy, vectors=v, colors=colors))


__all__ = ["SimRecorder", "CLASS_COLORS", "PART_COLORS"]


def written_by_crowdsim(path: str | Path) -> bool:
    """Whether the rerun recording at ``path`` was written by one of crowdsim's commands (its application id
    starts with ``crowdsim``: ``crowdsim-sim``, ``crowdsim-bench``): an earlier output ``--force`` may replace."""
    from rerun.chunk import RrdReader

    return any(str(r.application_id).startswith("crowdsim") for r in RrdReader(Path(path)).recordings())
