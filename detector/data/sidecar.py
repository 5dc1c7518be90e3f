"""The label sidecar ``<name>.bag.labels.npz`` that ``crowdsim-generate`` writes beside each DROW recording: the
exact per-beam and per-agent truth of every scan (its fields are listed in :mod:`crowdsim.generate`). DROW
readers open only the five DROW files, so they ignore it; the bench, the trainer's validation and
``crowdsim-generate``'s own checks read it here."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from detector.data.drow import npz_bytes, read_sidecar

__all__ = ["LABELS_SUFFIX", "read_labels", "labels_bytes", "person_beams"]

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
