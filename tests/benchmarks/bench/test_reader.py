"""One reader of scored recordings (detector.eval.scored.read_scored): the bench's load_sequences is it, and a
simulated suite's damaged sidecar is refused, never scored as if whole. Oracle: the DROW files and the sidecar
read directly (drow.read_recording, sidecar.read_labels)."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from benchmarks.bench.suite import load_sequences
from detector.data import drow, sidecar
from detector.data.labels import AgentClass
from detector.eval.scored import read_scored
from sim_folders import simulated_folder


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    return simulated_folder(tmp_path_factory.mktemp("reader") / "data", 2, 14, seed=8, density=(2.0, 2.5)) / "test"


def test_the_bench_reads_what_eval_reads(split):
    paths = drow.list_recordings(split)
    ours = load_sequences(split, with_beams=True, burn_in=4)
    theirs = read_scored(paths, burn_in=4)                   # crowdsim-eval's call: the sidecar where there is one
    assert len(ours) == len(theirs) == 2
    for b, e, p in zip(ours, theirs, paths):
        rec = drow.read_recording(p)
        assert b.name == e.name == rec.name
        np.testing.assert_array_equal(b.scans, rec.scans)
        np.testing.assert_array_equal(b.annotated_rows, np.arange(4, 14))     # every scan annotated, 4 burnt in
        np.testing.assert_array_equal(e.rows, b.annotated_rows)
        for i, row in enumerate(b.annotated_rows):
            np.testing.assert_array_equal(b.persons[i], rec.persons[row])
            np.testing.assert_array_equal(e.persons[i], b.persons[i])
            np.testing.assert_array_equal(e.beams[i], b.beams[i])
        assert b.truth is not None and e.truth is not None
        np.testing.assert_array_equal(b.odometry, e.odometry)
        assert b.odometry.shape == (14, 3)


def test_max_scans_keeps_the_first_scans(split):
    (b, _) = load_sequences(split, with_beams=True, max_scans=9, burn_in=3)
    assert b.scans.shape[0] == 9 and b.odometry.shape == (9, 3)
    np.testing.assert_array_equal(b.annotated_rows, np.arange(3, 9))


def test_the_real_drow_split_reads_no_sidecar(split):
    (b, _) = load_sequences(split, with_beams=False)
    assert b.beams is None and b.truth is None


def test_a_suite_without_its_sidecar_or_with_other_persons_is_refused(split, tmp_path):
    copy = tmp_path / "test"
    shutil.copytree(split, copy)
    first = next(p for p in drow.list_recordings(copy) if len(drow.read_recording(p).persons.data))
    labels = f"{drow.recording_prefix(first)}.{sidecar.LABELS_SUFFIX}"
    side = dict(sidecar.read_labels(first))
    moved = side["agent_rphi"].copy()
    person = np.flatnonzero(side["agent_written"] & (side["agent_class"] == int(AgentClass.PERSON)))[0]
    moved[person, 0] += 0.01                                       # one person 1 cm further than the .wp file says
    np.savez_compressed(labels, **{**side, "agent_rphi": moved})
    with pytest.raises(ValueError, match=rf"{first}: the sidecar's persons of seq \d+ differ from the .wp file's"):
        load_sequences(copy, with_beams=True)
    (e,) = read_scored([first])                                  # crowdsim-eval: that recording counts everyone
    assert e.beams is None and e.truth is None
    np.savez_compressed(labels, **{k: v for k, v in side.items() if k != "agent_beams"})
    with pytest.raises(ValueError, match=rf"{first}: its label sidecar has no beam counts"):
        load_sequences(copy, with_beams=True)
    (copy / labels.split("/")[-1]).unlink()
    with pytest.raises(drow.DrowFormatError, match=str(copy)):
        load_sequences(copy, with_beams=True)
