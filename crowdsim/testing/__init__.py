"""Exact ground truth for a detector's CI: deterministic scan streams, DROW-protocol scores, readable assertions.

A typical test of a 2D-lidar person detector::

    from crowdsim.testing import assert_min_ap, scenario_stream

    def test_my_detector_in_a_hall():
        scans, truth = zip(*scenario_stream("hall", num_scans=50, seed=3))
        detections = [my_detector(scan.ranges) for scan in scans]      # each (dets_xy (K, 2), scores (K,))
        assert_min_ap(detections, truth, 0.6, min_beams=3)

With the pytest plugin (installed with the package: ``crowdsim.testing.plugin``) the same pieces are
fixtures: ``crowd_stream``, ``score_detections``, ``oracle_detector`` and ``crowd_assert``.

Conventions (SPEC sections 2 and 7):

- Detections and ground truth are ``(x, y)`` in the laser frame of their scan (x forward, y left), metres.
- The ground truth of a scan is every agent of the scored ``classes``. It is *counted* when it lies inside
  the scanner's field of view and within ``max_range`` (15 m, like the DROW annotations) and is hit by at
  least ``min_beams`` beams; otherwise it is *ignored* ("don't care", ``gt_ignore`` of
  :func:`detector.eval.evaluation.precision_recall`): it is never a miss, and a detection on it is neither
  true nor false. Agents of other classes are not ground truth, so detecting a wheelchair user when
  scoring persons is a false positive, as in the DROW protocol.
- AP, peak-F1 and EER follow the DROW protocol exactly (:mod:`detector.eval.evaluation`): trapezoidal area
  under the recall-precision curve, no interpolation.
- The per-scan details (:attr:`DetectionScore.missed`, :attr:`DetectionScore.false_detections`) describe
  one operating point, every detection with a score of at least ``threshold`` (default: all detections):
  exactly the curve's point there (its true and false positives), with the missed agents being the counted
  ones that a one-to-one matching of those true positives within ``radius`` leaves over.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from crowdsim.sensor.ground_truth import GroundTruth
from detector.data.labels import AgentClass, NO_OBJECT
from crowdsim.sensor.scanner import ScannerSpec, get_scanner

__all__ = [
    "ScenarioStream", "scenario_stream", "DetectionScore", "MissedAgent", "FalseDetection", "ScanResult",
    "score_detections", "oracle_detector", "assert_detects_all", "assert_min_ap", "assert_no_false_positives",
    "load_detector",
]

DEFAULT_MAX_RANGE = 15.0   # DROW annotates people up to 15 m
_MAX_LISTED = 10           # failure messages list at most this many misses / false detections


# --- deterministic streams ----------------------------------------------------------------------------
@dataclass(frozen=True)
class ScenarioStream:
    """A deterministic, re-iterable stream of ``(Scan, GroundTruth)`` pairs from one simulated scenario.

    Every iteration builds a fresh :class:`~crowdsim.sim.world.World` from the seed, so iterating twice gives
    bit-identical scans and ground truth. ``len(stream) == num_scans``.

    Args:
        scenario: a scenario preset name (``"hall"``, ``"corridor"``, ...), a scenario ``.toml`` file or a
            :class:`~crowdsim.sim.scenario.Scenario`.
        scanner: a scanner preset name (``"drow"``), a scanner ``.toml``/``.json`` file or a
            :class:`~crowdsim.sensor.scanner.ScannerSpec`.
        seed: seeds the scenario (map variation, crowd) and the world (walking, sensor noise).
        num_scans: how many scans the stream yields (one scan period each, 0.08 s for DROW).
        num_pedestrians: override the scenario's crowd size.
        ideal: use the scanner's imperfection-free variant (:meth:`ScannerSpec.ideal`: no noise, bias,
            quantisation, echoes across surfaces, reflectivity limit or dropout), so ranges are exact.
    """

    scenario: Any = "hall"
    scanner: Any = "drow"
    seed: int = 0
    num_scans: int = 100
    num_pedestrians: int | None = None
    ideal: bool = False

    def __post_init__(self) -> None:
        for name in ("seed", "num_scans"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool):
                raise ValueError(f"ScenarioStream: field {name!r} = {v!r}: must be an integer")
        if self.num_scans < 0:
            raise ValueError(f"ScenarioStream: field 'num_scans' = {self.num_scans!r}: must not be negative")
        if self.num_pedestrians is not None and (not isinstance(self.num_pedestrians, (int, np.integer))
                                                 or self.num_pedestrians < 0):
            raise ValueError(f"ScenarioStream: field 'num_pedestrians' = {self.num_pedestrians!r}: "
                             "must be None or an integer >= 0")
        self.scanner_spec  # validates the scanner argument now rather than at the first iteration

    @property
    def scanner_spec(self) -> ScannerSpec:
        spec = get_scanner(self.scanner if isinstance(self.scanner, ScannerSpec) else str(self.scanner))
        return spec.ideal() if self.ideal else spec

    def make_world(self):
        """The fresh :class:`~crowdsim.sim.world.World` the stream steps (for access to the map, robot, ...)."""
        from crowdsim.scenes.presets import resolve_scenario
        from crowdsim.sim.world import World

        scenario = self.scenario
        if isinstance(scenario, Path):
            scenario = str(scenario)
        scn = resolve_scenario(scenario, seed=int(self.seed), num_pedestrians=self.num_pedestrians)
        # World's default odometry is exact (no OdometryNoise), which is what an exact-truth test wants.
        return World(scn, scanner=self.scanner_spec, seed=int(self.seed))

    def __iter__(self) -> Iterator[tuple[Any, GroundTruth]]:
        world = self.make_world()
        for _ in range(self.num_scans):
            yield world.step()

    def __len__(self) -> int:
        return int(self.num_scans)

    def collect(self) -> tuple[list, list[GroundTruth]]:
        """All scans and ground truths as two lists ``(scans, truths)``."""
        pairs = list(self)
        return [p[0] for p in pairs], [p[1] for p in pairs]


def scenario_stream(scenario: Any = "hall", scanner: Any = "drow", seed: int = 0, num_scans: int = 100,
                    num_pedestrians: int | None = None, ideal: bool = False) -> Iterator[tuple[Any, GroundTruth]]:
    """Yield ``num_scans`` deterministic ``(Scan, GroundTruth)`` pairs; see :class:`ScenarioStream` for the arguments.

    ``scan.ranges`` is the (N,) float64 range of each beam (beam 0 rightmost); the ground truth holds every
    agent's exact centre in the laser frame at the scan's reference time and what each beam hit.
    """
    return iter(ScenarioStream(scenario, scanner, seed, num_scans, num_pedestrians, ideal))


# --- loading a detector by name -----------------------------------------------------------------------
def load_detector(target: str | None = None, *, ckpt: str | Path | None = None, scanner: Any = "drow",
                  name: str | None = None, **kwargs: Any):
    """A detector by the names ``crowdsim-bench --detector`` takes (:mod:`detector.runtime.protocol`), built for ``scanner``.

    ``target``: ``"package.module:factory"``, an installed ``crowdsim.detectors`` entry point or a built-in
    (``"legs"``, ``"DR-SPAAM"``, ``"DROW3"``, ``"DROW"``); or ``ckpt=`` a checkpoint file (as ``--ckpt``).
    ``kwargs`` go to the factory (``--detector-arg``). The factory gets the scanner's beam angles and scan
    period. Returns a :class:`detector.runtime.protocol.CheckedDetector`: ``det(scan.ranges)`` gives checked
    ``(xy (K, 2), scores (K,))`` and a misbehaving detector raises a :class:`detector.runtime.protocol.DetectorError`
    naming it. A network detector imports torch when it is built.
    """
    from detector.runtime.protocol import DetectorSpec

    if (target is None) == (ckpt is None):
        raise ValueError("load_detector: give exactly one of target and ckpt=")
    spec_target = f"ckpt:{ckpt}" if ckpt is not None else str(target)
    spec = get_scanner(scanner if isinstance(scanner, ScannerSpec) else str(scanner))
    return DetectorSpec(name or (str(target) if target is not None else Path(ckpt).stem), spec_target,
                        kwargs).build(spec.beam_angles(), spec.scan_period)


# --- the oracle ---------------------------------------------------------------------------------------
def oracle_detector(scan: Any, gt: GroundTruth, classes: Sequence[AgentClass] | None = (AgentClass.PERSON,)
                    ) -> tuple[np.ndarray, np.ndarray]:
    """An ORACLE, not a detector: it reads the simulator's per-beam labels, which no real detector has.

    For every agent of ``classes`` (``None``: all classes) that at least one beam of ``gt.beam_object``
    hit, it reports that agent's exact ground-truth centre. The score is ``hits / (hits + 1)`` (in (0, 1),
    higher for better-seen agents), so the ranking is deterministic. Use it to check a test harness or a
    scoring pipeline: against the same ground truth it has precision 1 at every threshold, and recall 1
    when every counted agent is hit by a beam.

    Args:
        scan: the scan (unused: the oracle needs only the labels; accepted so it has a detector's signature).
        gt: the scan's ground truth.
        classes: which agent classes to report.

    Returns:
        ``(dets_xy (K, 2) float64, dets_cls (K,) float64)``, agents in the order of ``gt.ids``.
    """
    del scan
    hit = np.isin(gt.ids, gt.beam_object[gt.beam_object != NO_OBJECT])
    if classes is not None:
        hit &= np.isin(gt.classes, [int(c) for c in classes])
    # Count the beams from the labels themselves (gt.beam_hits says the same; this keeps the oracle label-only).
    hits = (gt.beam_object[None, :] == gt.ids[hit][:, None]).sum(axis=1).astype(np.float64)
    return gt.centers[hit].astype(np.float64).copy(), hits / (hits + 1.0)


# --- scoring ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MissedAgent:
    """A counted ground-truth agent no accepted detection matched."""

    scan: int        # index of the scan in the sequence scored
    id: int          # GroundTruth.ids
    cls: AgentClass
    x: float         # laser frame, m
    y: float
    beams: int       # how many beams hit it

    def __str__(self) -> str:
        return (f"scan {self.scan}: {self.cls.name.lower()} id {self.id} at ({self.x:.2f}, {self.y:.2f}) m, "
                f"r = {np.hypot(self.x, self.y):.2f} m, {self.beams} beam{'s' if self.beams != 1 else ''}")


@dataclass(frozen=True)
class FalseDetection:
    """An accepted detection that is a false positive (no counted agent for it, no ignored agent within the radius)."""

    scan: int
    index: int       # index of the detection within its scan's detections
    x: float
    y: float
    score: float
    nearest_id: int | None        # nearest ground-truth agent of any class in the scan, if any
    nearest_distance: float | None

    def __str__(self) -> str:
        near = "" if self.nearest_id is None else f", nearest agent id {self.nearest_id} at {self.nearest_distance:.2f} m"
        return f"scan {self.scan}: detection {self.index} at ({self.x:.2f}, {self.y:.2f}) m, score {self.score:.3g}{near}"


@dataclass(frozen=True)
class ScanResult:
    """The operating-point result of one scan."""

    scan: int
    num_detections: int               # accepted detections
    matched: tuple[tuple[int, int, float], ...]   # (detection index, agent id, distance)
    missed: tuple[int, ...]           # agent ids
    false: tuple[int, ...]            # detection indices
    ignored_ids: tuple[int, ...]      # ignored agents (out of view or range, below min_beams)
    ignored_detections: tuple[int, ...]  # detections dropped near ignored agents (neither true nor false)


@dataclass(frozen=True, eq=False)
class DetectionScore:
    """DROW-protocol scores of a detector over a sequence of scans, plus what went wrong where.

    ``precisions``, ``recalls`` and ``thresholds`` are the curve of :func:`detector.eval.evaluation.precision_recall`
    (one point per detection, highest score first). ``missed``, ``false_detections`` and ``per_scan``
    describe the operating point ``threshold`` (``None``: every detection accepted).
    """

    radius: float
    ap: float
    peak_f1: float
    eer: float
    precisions: np.ndarray
    recalls: np.ndarray
    thresholds: np.ndarray
    num_scans: int
    num_ground_truth: int      # counted agents (ignored ones excluded)
    num_ignored: int           # agents of the scored classes that are ignored (out of view or range, < min_beams)
    num_detections: int        # all detections
    threshold: float | None
    true_positives: int        # at the operating point
    missed: tuple[MissedAgent, ...]
    false_detections: tuple[FalseDetection, ...]
    per_scan: tuple[ScanResult, ...]

    @property
    def num_accepted(self) -> int:
        return sum(s.num_detections for s in self.per_scan)

    @property
    def precision(self) -> float:
        """TP / accepted detections at the operating point (1.0 when nothing was accepted)."""
        acc = self.num_accepted - sum(len(s.ignored_detections) for s in self.per_scan)
        return self.true_positives / acc if acc else 1.0

    @property
    def recall(self) -> float:
        """TP / counted ground truth at the operating point (1.0 when there is none)."""
        return self.true_positives / self.num_ground_truth if self.num_ground_truth else 1.0

    def summary(self, max_listed: int = _MAX_LISTED) -> str:
        """A few readable lines: the scores, then the first misses and false detections."""
        op = "all detections" if self.threshold is None else f"score >= {self.threshold:g}"
        lines = [f"AP@{self.radius:g} m = {self.ap:.4f}, peak-F1 = {self.peak_f1:.4f}, EER = {self.eer:.4f} "
                 f"over {self.num_scans} scans, {self.num_ground_truth} agents ({self.num_ignored} ignored), "
                 f"{self.num_detections} detections",
                 f"at {op}: precision {self.precision:.4f}, recall {self.recall:.4f}, "
                 f"{len(self.missed)} missed, {len(self.false_detections)} false"]
        lines += _listing("missed", self.missed, max_listed)
        lines += _listing("false detections", self.false_detections, max_listed)
        return "\n".join(lines)

    __str__ = summary


def _listing(title: str, items: Sequence[Any], max_listed: int) -> list[str]:
    if not items or max_listed <= 0:
        return []
    out = [f"{title}:"] + [f"  {it}" for it in items[:max_listed]]
    if len(items) > max_listed:
        out.append(f"  ... and {len(items) - max_listed} more")
    return out


def _as_detections(entry: Any, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(xy (K,2) float64, scores (K,) float64) from a detector's ``(dets_xy, dets_cls[, ...])``."""
    try:
        xy, scores = entry[0], entry[1]
    except (TypeError, IndexError, KeyError):
        raise ValueError(f"detections[{k}]: expected a tuple (dets_xy (K, 2), dets_cls (K,)), got {type(entry).__name__}") from None
    xy = np.asarray(xy, dtype=np.float64)
    scores = np.asarray(scores, dtype=np.float64)
    if xy.size == 0:
        xy = xy.reshape(0, 2)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"detections[{k}]: dets_xy has shape {xy.shape}, expected (K, 2)")
    scores = scores.reshape(-1) if scores.ndim == 2 and scores.shape[-1] == 1 or scores.ndim == 0 else scores
    if scores.shape != (xy.shape[0],):
        raise ValueError(f"detections[{k}]: dets_cls has shape {np.shape(entry[1])}, expected ({xy.shape[0]},)")
    if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(scores))):
        raise ValueError(f"detections[{k}]: detections must be finite")
    return xy, scores


def _fov(scanner: Any) -> float | None:
    if scanner is None:
        return None
    if isinstance(scanner, (int, float)) and not isinstance(scanner, bool):
        return float(scanner)
    return get_scanner(scanner).fov


def _max_matching(det_xy: np.ndarray, gt_xy: np.ndarray, radius: float) -> list[tuple[int, int, float]]:
    """Maximum one-to-one matching of detections to ground truth at distance <= ``radius`` (least total distance)."""
    if len(det_xy) == 0 or len(gt_xy) == 0:
        return []
    from scipy.optimize import linear_sum_assignment

    d = np.linalg.norm(det_xy[:, None, :] - gt_xy[None, :, :], axis=2)
    ok = d <= radius
    if not ok.any():
        return []
    # Pairs outside the radius cost more than all valid pairs together, so the assignment maximises the
    # number of valid pairs first (maximum matching), then minimises their distance.
    big = radius * (min(d.shape) + 1) + 1.0
    rows, cols = linear_sum_assignment(np.where(ok, d, big))
    return [(int(r), int(c), float(d[r, c])) for r, c in zip(rows, cols) if ok[r, c]]


def _ignored(truth: GroundTruth, fov: float | None, max_range: float, min_beams: int) -> np.ndarray:
    """Don't-care agents: outside the field of view, beyond ``max_range`` or hit by fewer than ``min_beams`` beams."""
    return ~truth.in_view(np.inf if fov is None else fov, max_range) | (truth.beam_hits < min_beams)


def score_detections(detections: Sequence[Any], ground_truth: Sequence[GroundTruth], radius: float = 0.5,
                     classes: Sequence[AgentClass] = (AgentClass.PERSON,), min_beams: int = 0, *,
                     threshold: float | None = None, max_range: float = DEFAULT_MAX_RANGE,
                     scanner: Any = "drow") -> DetectionScore:
    """Score detections against exact ground truth with the DROW protocol (SPEC section 7).

    Args:
        detections: one entry per scan, ``(dets_xy (K, 2), dets_cls (K,))`` in that scan's laser frame
            (``dets_cls`` are scores, higher is more confident; ``(K, 1)`` and extra tuple items such as
            an instance mask are accepted).
        ground_truth: the :class:`GroundTruth` of each scan, same length as ``detections``.
        radius: association radius, m (DROW reports 0.3 and 0.5); a pair matches at distance <= radius.
        classes: which agent classes are ground truth.
        min_beams: agents hit by fewer beams are ignored: not counted, and a detection that is no true
            positive but lies within ``radius`` of one is dropped (neither true nor false).
        threshold: the operating point of the per-scan details (``None``: all detections).
        max_range: agents farther from the scanner are ignored (15 m, DROW).
        scanner: whose field of view bounds the counted ground truth (agents outside it are ignored): a
            scanner name, file or spec, a field of view in radians, or ``None`` for no angular limit.

    Returns:
        a :class:`DetectionScore`. Its curve and which detection is a true positive come from
        :func:`detector.eval.evaluation.precision_recall` (the protocol's incremental maximum matching, so the
        operating point is exactly the curve's point at ``threshold``); which agents were missed comes
        from a maximum matching of those true positives to the scan's counted agents.
    """
    from detector.eval.evaluation import ap_f1_eer

    if len(detections) != len(ground_truth):
        raise ValueError(f"score_detections: {len(detections)} detection entries for {len(ground_truth)} scans")
    if not (isinstance(radius, (int, float)) and radius > 0):
        raise ValueError(f"score_detections: radius = {radius!r} must be a positive number")
    if not isinstance(min_beams, (int, np.integer)) or min_beams < 0:
        raise ValueError(f"score_detections: min_beams = {min_beams!r} must be an integer >= 0")
    fov = _fov(scanner)
    cls_codes = [int(AgentClass(c)) for c in classes]

    dets, truths = [], []
    for k, (entry, gt) in enumerate(zip(detections, ground_truth)):
        if not isinstance(gt, GroundTruth):
            raise ValueError(f"ground_truth[{k}]: expected a GroundTruth, got {type(gt).__name__}")
        dets.append(_as_detections(entry, k))
        truths.append(gt.select(np.isin(gt.classes, cls_codes)))
    ignores = [_ignored(t, fov, max_range, min_beams) for t in truths]
    curve, det_sc = _sequence_curve(dets, truths, ignores, float(radius))
    ap, f1, eer = ap_f1_eer(curve)

    # The operating point: a prefix of the curve (scores sorted, ties contiguous).
    status = np.zeros(len(det_sc), np.int8)                     # 0 dropped, 1 TP, 2 FP
    status[curve.det_indices] = np.where(curve.is_tp, 1, 2)
    accepted = np.ones(len(det_sc), bool) if threshold is None else det_sc >= threshold
    starts = np.concatenate([[0], np.cumsum([len(xy) for xy, _ in dets], dtype=np.int64)]).astype(np.int64)
    missed, false, per_scan = [], [], []
    for k, (det, truth, gt, ignore) in enumerate(zip(dets, truths, ground_truth, ignores)):
        lo, hi = starts[k], starts[k + 1]
        result = _scan_result(k, det, truth, gt, ignore, status[lo:hi], accepted[lo:hi], float(radius))
        missed += result[0]
        false += result[1]
        per_scan.append(result[2])

    return DetectionScore(
        radius=float(radius), ap=float(ap), peak_f1=float(f1), eer=float(eer),
        precisions=curve.precisions, recalls=curve.recalls, thresholds=curve.thresholds,
        num_scans=len(ground_truth), num_ground_truth=int(curve.num_gt),
        num_ignored=int(sum(int(i.sum()) for i in ignores)), num_detections=int(len(det_sc)), threshold=threshold,
        true_positives=int(sum(len(s.matched) for s in per_scan)),
        missed=tuple(missed), false_detections=tuple(false), per_scan=tuple(per_scan))


def _sequence_curve(dets: list[tuple[np.ndarray, np.ndarray]], truths: list[GroundTruth], ignores: list[np.ndarray],
                    radius: float):
    """The DROW curve of the whole sequence (:func:`detector.eval.evaluation.precision_recall`, scan ``k`` = frame
    ``k``) and the stacked detection scores, whose order the curve's ``det_indices`` index.

    The persons go in as their exact ``(x, y)`` centres (:func:`~detector.eval.evaluation.stack_frames`), not
    through DROW's ``(r, phi)`` as :func:`~detector.eval.evaluation.evaluate_frames` takes them: that round trip
    moves most centres by an ulp, and with them a match at exactly ``radius``."""
    from detector.eval.evaluation import precision_recall, stack_frames

    det_xy, det_sc, det_fr, gt_xy, gt_fr, _ = stack_frames(
        (xy, sc, t.centers, ign) for (xy, sc), t, ign in zip(dets, truths, ignores))
    gt_ign = np.concatenate(ignores) if ignores else np.zeros(0, bool)
    return precision_recall(det_xy, det_sc, det_fr, gt_xy, gt_fr, radius, gt_ignore=gt_ign), det_sc


def _scan_result(k: int, det: tuple[np.ndarray, np.ndarray], truth: GroundTruth, gt: GroundTruth, ignore: np.ndarray,
                 status: np.ndarray, accepted: np.ndarray, radius: float
                 ) -> tuple[list[MissedAgent], list[FalseDetection], ScanResult]:
    """Scan ``k`` at the operating point: its missed agents, false detections and :class:`ScanResult`.

    ``truth`` is the scan's ground truth of the scored classes (``gt`` all of it: the nearest agent of a false
    detection may be of any class); ``status`` and ``accepted`` are its detections' outcome on the curve (0 dropped,
    1 true, 2 false positive) and whether they are at or above the threshold."""
    xy, sc = det
    counted = np.flatnonzero(~ignore)
    tp = np.flatnonzero(accepted & (status == 1))
    pairs = [(int(tp[d]), int(counted[g]), dist) for d, g, dist in _max_matching(xy[tp], truth.centers[counted], radius)]
    hit = {g for _, g, _ in pairs}
    miss_idx = [int(g) for g in counted if int(g) not in hit]
    false_idx = np.flatnonzero(accepted & (status == 2)).tolist()
    missed = [MissedAgent(k, int(truth.ids[g]), AgentClass(int(truth.classes[g])), float(truth.centers[g, 0]),
                          float(truth.centers[g, 1]), int(truth.beam_hits[g])) for g in miss_idx]
    false = []
    for d in false_idx:
        nid = ndist = None
        if gt.num_agents:
            dd = np.linalg.norm(gt.centers - xy[d], axis=1)
            j = int(np.argmin(dd))
            nid, ndist = int(gt.ids[j]), float(dd[j])
        false.append(FalseDetection(k, int(d), float(xy[d, 0]), float(xy[d, 1]), float(sc[d]), nid, ndist))
    result = ScanResult(
        scan=k, num_detections=int(accepted.sum()),
        matched=tuple((d, int(truth.ids[g]), dist) for d, g, dist in sorted(pairs)),
        missed=tuple(int(truth.ids[g]) for g in miss_idx), false=tuple(int(d) for d in false_idx),
        ignored_ids=tuple(int(i) for i in truth.ids[ignore]),
        ignored_detections=tuple(np.flatnonzero(accepted & (status == 0)).tolist()))
    return missed, false, result


# --- assertions ---------------------------------------------------------------------------------------
def _score_for(detections: Any, ground_truth: Any, kwargs: dict) -> DetectionScore:
    if isinstance(detections, DetectionScore):
        if ground_truth is not None or kwargs:
            raise ValueError("pass either a DetectionScore alone or detections and ground truth with options")
        return detections
    if ground_truth is None:
        raise ValueError("ground_truth is required unless a DetectionScore is passed")
    return score_detections(detections, ground_truth, **kwargs)


def assert_detects_all(detections: Any, ground_truth: Sequence[GroundTruth] | None = None, **kwargs: Any) -> DetectionScore:
    """Fail unless every counted agent of every scan is matched by an accepted detection.

    Takes the arguments of :func:`score_detections` (``radius``, ``classes``, ``min_beams``, ``threshold``,
    ...) or a :class:`DetectionScore`. The message lists each miss by scan, agent id, position and beams.
    Returns the score so a test can check more.
    """
    s = _score_for(detections, ground_truth, kwargs)
    if s.missed:
        raise AssertionError(f"{len(s.missed)} of {s.num_ground_truth} agents missed "
                             f"(radius {s.radius:g} m):\n" + "\n".join(_listing("missed", s.missed, _MAX_LISTED)[1:])
                             + f"\n{s.summary(0)}")
    return s


def assert_min_ap(detections: Any, ground_truth: Sequence[GroundTruth] | None = None, min_ap: float | None = None,
                  **kwargs: Any) -> DetectionScore:
    """Fail unless the DROW average precision is at least ``min_ap``; the message shows what went wrong where.

    ``assert_min_ap(detections, truth, 0.7, radius=0.3)`` or ``assert_min_ap(score, min_ap=0.7)``.
    """
    if min_ap is None:
        raise ValueError("assert_min_ap: min_ap is required")
    s = _score_for(detections, ground_truth, kwargs)
    if not s.ap >= min_ap:
        raise AssertionError(f"AP@{s.radius:g} m = {s.ap:.4f} is below the required {min_ap:.4f}\n{s.summary()}")
    return s


def assert_no_false_positives(detections: Any, ground_truth: Sequence[GroundTruth] | None = None,
                              **kwargs: Any) -> DetectionScore:
    """Fail if any accepted detection (score >= ``threshold``, default all) matches no agent within ``radius``."""
    s = _score_for(detections, ground_truth, kwargs)
    if s.false_detections:
        raise AssertionError(f"{len(s.false_detections)} false detection(s) of {s.num_accepted} accepted "
                             f"(radius {s.radius:g} m):\n"
                             + "\n".join(_listing("false", s.false_detections, _MAX_LISTED)[1:]) + f"\n{s.summary(0)}")
    return s
