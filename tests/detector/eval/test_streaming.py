"""detector.eval.streaming: what the streaming protocol feeds a detector for each annotated scan (a fresh
context of ``context`` scans at ``stride``, or with ``context = 0`` every scan of a phase in one sequence).
Oracle: a stand-in detector that logs every reset / observe / predict, fed a recording whose beam 0 carries the
row number, against the rows listed by hand from the protocol's definition."""
from __future__ import annotations

import numpy as np
import pytest

from detector.data.drow import read_recording
from detector.eval.streaming import context_rows, predict_recording


def test_context_rows():
    assert context_rows(10, 3, 4) == [1, 4, 7, 10]
    assert context_rows(4, 3, 4) == [1, 4]
    assert context_rows(0, 1, 10) == [0]
    assert context_rows(7, 1, 1) == [7]


class FeedRecorder:
    """A stand-in detector that logs what it is fed."""

    def __init__(self):
        self.log = []            # ("reset",) / ("observe", row) / ("predict", row)

    def reset(self):
        self.log.append(("reset",))

    def check_scan(self, scan):
        return np.asarray(scan, np.float32)

    def observe(self, scan):
        self.log.append(("observe", int(scan[0])))

    def predict(self, scan):
        self.log.append(("predict", int(scan[0])))
        return np.zeros(len(scan), np.float32), np.zeros((len(scan), 2), np.float32)


def _row_tagged_recording(tmp_path, num_scans=23, annotated=(0, 3, 4, 9, 16, 22)):
    from detector.data.drow import write_recording
    scans = np.full((num_scans, 8), 5.0, np.float32)
    scans[:, 0] = np.arange(num_scans)                         # beam 0 carries the row number
    seqs = np.arange(num_scans) + 100
    ann = [np.zeros((0, 2))] * len(annotated)
    write_recording(tmp_path, "tagged", seqs, np.arange(num_scans) * 0.08, scans, {"persons": ann},
                    seqs[list(annotated)])
    return read_recording(tmp_path / "tagged.bag.csv"), list(annotated)


@pytest.mark.parametrize("stride, context", [(1, 1), (1, 4), (2, 3), (3, 10)])
def test_each_annotated_scan_gets_fresh_context_at_stride(tmp_path, stride, context):
    rec, annotated = _row_tagged_recording(tmp_path)
    fake = FeedRecorder()
    preds = predict_recording(fake, rec, stride=stride, context=context)
    assert [p.row for p in preds.scans] == annotated
    expected = []
    for j in annotated:
        rows = [r for r in range(j - (context - 1) * stride, j + 1, stride) if r >= 0]
        expected += [("reset",)] + [("observe", r) for r in rows[:-1]] + [("predict", j)]
    assert fake.log == expected


@pytest.mark.parametrize("stride", [1, 2, 3])
def test_streaming_context_zero_runs_phase_sequences(tmp_path, stride):
    rec, annotated = _row_tagged_recording(tmp_path)
    fake = FeedRecorder()
    preds = predict_recording(fake, rec, stride=stride, context=0)
    assert [p.row for p in preds.scans] == annotated
    # split the log into sequences at each reset
    seqs, cur = [], None
    for e in fake.log:
        if e == ("reset",):
            cur = []
            seqs.append(cur)
        else:
            cur.append(e)
    phases = sorted({j % stride for j in annotated})
    assert len(seqs) == len(phases)
    for p, s in zip(phases, seqs):
        last = max(j for j in annotated if j % stride == p)
        assert [r for _, r in s] == list(range(p, last + 1, stride))      # every scan of the phase, in order
        assert {r for k, r in s if k == "predict"} == {j for j in annotated if j % stride == p}
