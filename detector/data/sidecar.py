"""The label sidecar ``<name>.bag.labels.npz`` that ``crowdsim-generate`` writes beside each DROW recording: the
exact per-beam and per-agent truth of every scan (its fields are listed in :mod:`crowdsim.generate`). DROW
readers open only the five DROW files, so they ignore it; the bench, the trainer's validation and
``crowdsim-generate``'s own checks read it here."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from detector.data.drow import npz_bytes, read_sidecar
from detector.data.labels import AgentClass

__all__ = ["LABELS_SUFFIX", "read_labels", "labels_bytes", "person_beams", "SceneTruth", "scene_truth"]

#: the file suffix of the label sidecar, after the recording's prefix ``<name>.bag``
LABELS_SUFFIX = "labels.npz"


def read_labels(prefix: str | Path) -> dict[str, np.ndarray]:
    """The label sidecar of the recording at ``prefix`` (``.../<name>.bag`` or its ``.csv``) as a dict of arrays;
    :class:`~detector.data.drow.DrowFormatError` naming the file if it is missing or not a valid ``.npz``."""
    return read_sidecar(prefix, LABELS_SUFFIX)


def labels_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """The bytes of a label sidecar holding ``arrays`` (compressed ``.npz``), for ``write_recording``'s extras."""
    return npz_bytes(arrays)


def person_beams(side: Mapping[str, np.ndarray], annotated_seqs: Sequence[int],
                 persons: Sequence[np.ndarray]) -> list[np.ndarray] | None:
    """How many beams hit each annotated person: ``[(P_a,) int64 per annotated scan a]`` from a
    ``crowdsim-generate`` label sidecar (:func:`read_sidecar`), whose ``agent_*`` fields are matched to the
    persons of each scan (``(P_a, 2)`` ``(r, phi)``, as the ``.wp`` file holds them) by their exact ``(r, phi)``.
    None if the sidecar has no ``agent_*`` fields or does not describe every person (a foreign or altered file)."""
    if any(k not in side for k in ("agent_seq", "agent_rphi", "agent_beams")):
        return None
    a_seq = np.asarray(side["agent_seq"], dtype=np.int64)
    a_rphi = np.asarray(side["agent_rphi"], dtype=np.float64).reshape(-1, 2)
    a_beams = np.asarray(side["agent_beams"], dtype=np.int64)
    out = []
    for s, ps in zip(annotated_seqs, persons):
        m = a_seq == int(s)
        table = {r.tobytes(): b for r, b in zip(a_rphi[m], a_beams[m])}
        got = [table.get(p.tobytes()) for p in np.asarray(ps, dtype=np.float64).reshape(-1, 2)]
        if any(g is None for g in got):
            return None
        out.append(np.asarray(got, dtype=np.int64))
    return out


@dataclass(frozen=True, eq=False)
class SceneTruth:
    """What the simulator knew about one recording beyond the DROW files (its label sidecar), for the breakdowns
    of :mod:`detector.eval.breakdown`.

    Fields (A scored scans, S scans, N beams):
        attrs: per scored scan, the attributes of its persons in the order of ``BenchSequence.persons``: ``id``
            (k,) int64, ``xy`` (k, 2) world-frame centre, ``velocity`` (k, 2) m/s, ``walking`` (k,) bool, ``group``
            (k,) int64 (-1: alone), ``occluded`` (k,) float64 (crowdsim.sensor.occlusion, NaN: no beam would
            reach the legs). None where the sidecar predates these fields (then only distance and beams are binned).
        person_seq, person_id, person_xy: every person the sidecar describes on any annotated scan (burn-in
            scans included): its scan's seq, id and world-frame centre, for the motion between two scans of a stream.
        scanner_pose: (S, 3) the true scanner pose of every scan (x, y, theta).
        beam_object: (S, N) int32, the agent each beam's echo came from (-1: wall or none); beam_part (S, N) int8
            (:class:`detector.data.labels.Part`), beam_return (S, N) int8 (``ReturnCause``).
        agent_class: ``{agent id: AgentClass}`` of every agent the sidecar lists.
    """

    attrs: list | None
    person_seq: np.ndarray
    person_id: np.ndarray
    person_xy: np.ndarray
    scanner_pose: np.ndarray
    beam_object: np.ndarray
    beam_part: np.ndarray
    beam_return: np.ndarray
    agent_class: dict


#: the sidecar fields of a person's attributes (crowdsim.generate), by SceneTruth.attrs key
_ATTR_FIELDS = {"id": "agent_id", "xy": "agent_xy", "velocity": "agent_velocity", "walking": "agent_walking",
                "group": "agent_group", "occluded": "agent_occluded"}


def scene_truth(side: Mapping[str, np.ndarray], seqs: Sequence[int], keep: np.ndarray,
                num_scans: int) -> SceneTruth | None:
    """The :class:`SceneTruth` of a recording from its sidecar (:func:`read_labels`): ``seqs`` its annotated scans'
    seqs, ``keep`` which of them are scored, ``num_scans`` the scans read. None for a sidecar without the per-beam
    and per-agent fields (a foreign or very old one)."""
    if any(k not in side for k in ("scanner_pose", "beam_object", "beam_part", "beam_return", "agent_seq", "agent_id",
                                   "agent_class", "agent_rphi", "agent_written")):
        return None
    person = side["agent_class"] == int(AgentClass.PERSON)
    attrs = None
    if all(f in side for f in _ATTR_FIELDS.values()):
        written = side["agent_written"] & person
        attrs = []
        for s, k in zip(seqs, keep):
            if k:
                m = written & (side["agent_seq"] == s)
                attrs.append({key: np.asarray(side[f][m]) for key, f in _ATTR_FIELDS.items()})
    has_xy = "agent_xy" in side
    pose = np.asarray(side["scanner_pose"], np.float64)[:num_scans]
    if not has_xy:        # older sidecars: the world positions from the laser-frame (r, phi) and the true pose
        rphi = np.asarray(side["agent_rphi"], np.float64)
        th = np.asarray(side["scanner_pose"], np.float64)[side["agent_seq"]]
        xy = th[:, :2] + np.stack([rphi[:, 0] * np.cos(rphi[:, 1] + th[:, 2]),
                                   rphi[:, 0] * np.sin(rphi[:, 1] + th[:, 2])], axis=1)
    else:
        xy = np.asarray(side["agent_xy"], np.float64)
    return SceneTruth(attrs, np.asarray(side["agent_seq"][person], np.int64),
                      np.asarray(side["agent_id"][person], np.int64), xy[person], pose,
                      np.asarray(side["beam_object"][:num_scans], np.int32),
                      np.asarray(side["beam_part"][:num_scans], np.int8),
                      np.asarray(side["beam_return"][:num_scans], np.int8),
                      dict(zip(np.asarray(side["agent_id"]).tolist(), np.asarray(side["agent_class"]).tolist())))
