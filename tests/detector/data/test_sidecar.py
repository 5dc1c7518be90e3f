"""detector.data.sidecar: the label sidecar written beside a DROW recording and read back. Oracle: arrays written
with write_recording's extras come back equal; person_beams against counts written by hand for persons given in
the .wp's own (r, phi)."""
from __future__ import annotations

import numpy as np
import pytest

from detector.data.drow import DrowFormatError, write_recording
from detector.data.sidecar import LABELS_SUFFIX, labels_bytes, person_beams, read_labels


def _recording(tmp_path, extra=None):
    scans = np.full((3, 450), 5.0)
    return write_recording(tmp_path, "rec", [0, 1, 2], [0.0, 0.08, 0.16], scans, {"wp": [[(2.0, 0.1)]]},
                           [1], extra_suffixes=extra)


def test_labels_round_trip_beside_the_recording(tmp_path):
    arrays = {"beam_object": np.arange(12, dtype=np.int64).reshape(3, 4) - 1, "agent_seq": np.array([1])}
    csv = _recording(tmp_path, {LABELS_SUFFIX: labels_bytes(arrays)})
    assert (tmp_path / f"rec.bag.{LABELS_SUFFIX}").is_file()
    for prefix in (csv, tmp_path / "rec.bag"):            # the .csv path or the prefix
        got = read_labels(prefix)
        assert sorted(got) == sorted(arrays)
        for k in arrays:
            np.testing.assert_array_equal(got[k], arrays[k])
            assert got[k].dtype == arrays[k].dtype


def test_a_missing_or_damaged_sidecar_names_the_file(tmp_path):
    csv = _recording(tmp_path)
    with pytest.raises(DrowFormatError, match=r"rec\.bag\.labels\.npz"):
        read_labels(csv)
    (tmp_path / f"rec.bag.{LABELS_SUFFIX}").write_bytes(b"not a zip")
    with pytest.raises(DrowFormatError, match=r"rec\.bag\.labels\.npz: not a valid \.npz"):
        read_labels(csv)


def test_person_beams_matches_persons_by_their_exact_position():
    side = {"agent_seq": np.array([4, 4, 7]), "agent_rphi": np.array([[2.0, 0.1], [3.5, -0.2], [2.0, 0.1]]),
            "agent_beams": np.array([6, 2, 9])}
    persons = [np.array([[3.5, -0.2], [2.0, 0.1]]), np.array([[2.0, 0.1]])]
    got = person_beams(side, [4, 7], persons)
    assert [g.tolist() for g in got] == [[2, 6], [9]]          # per scan, in the persons' order
    assert person_beams(side, [4], [np.array([[2.0, 0.1000001]])]) is None     # a person the sidecar lacks
    assert person_beams({"agent_seq": side["agent_seq"]}, [4], persons[:1]) is None   # no agent fields
    assert [g.tolist() for g in person_beams(side, [5], [np.zeros((0, 2))])] == [[]]
