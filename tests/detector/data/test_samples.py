"""Training samples (detector.data.samples): the scans around each annotated scan, targets, the LRU cache, flips."""
from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from detector.data import samples
from detector.data.drow import laser_phi, write_recording
from detector.data.samples import DrowSample, DrowSamples, flip_sample
from detector.nets.targets import flip_targets, regression_targets


def known_scans(s: int, n: int, rec_id: int) -> np.ndarray:
    """Scan j of recording k is k + j/100 on every beam."""
    scans = np.full((s, n), 0.0, np.float32) + (rec_id + np.arange(s)[:, None] / 100).astype(np.float32)
    return scans


@pytest.fixture
def dataset(tmp_path):
    """Two recordings of 8 beams: 'a' 23 scans annotated every 5th from row 2, 'b' 9 scans annotated at rows 0, 8."""
    root = tmp_path / "ds"
    n = 8
    phi = laser_phi(n, np.radians(20.0))
    for rec_id, (name, s, rows) in enumerate([("a", 23, [2, 7, 12, 17, 22]), ("b", 9, [0, 8])]):
        seqs = 100 * rec_id + np.arange(s) * 2
        scans = known_scans(s, n, rec_id + 1)
        # one person right in front of beam 5 of every annotated scan, at the scan's range + 0.1
        persons = [np.array([[scans[j, 5] + 0.1, phi[5] + 0.001]]) for j in rows]
        walkers = [np.array([[3.0, -0.5]]) for _ in rows]
        write_recording(root / "train", name, seqs, np.arange(s) * 0.08, scans, {"persons": persons, "walkers": walkers},
                        seqs[rows])
    return root, phi


def test_samples_index_and_content(dataset):
    root, phi = dataset
    ds = DrowSamples(root, "train", num_scans=1, angle_increment=np.radians(20.0))
    assert len(ds) == 7 and list(ds.counts) == [5, 2]
    s = ds[1]
    assert s.recording == "a" and s.row == 7 and s.seq == 14 and s.annotated
    assert s.scans.shape == (1, 8) and s.scans.dtype == np.float32
    assert np.all(s.scans[0] == np.float32(1.07))
    np.testing.assert_allclose(s.persons, [[1.07 + 0.1, phi[5] + 0.001]], atol=1e-6)
    assert np.array_equal(s.phi, phi)
    cls, reg = regression_targets(s.scans[-1], phi, s.persons)
    assert np.array_equal(s.target_cls, cls) and np.array_equal(s.target_reg, reg)
    assert s.target_cls[5] == 1 and s.target_cls.sum() >= 1
    t = ds[-1]
    assert t.recording == "b" and t.row == 8 and t.seq == 116
    with pytest.raises(IndexError):
        ds[7]


@pytest.mark.parametrize("T, stride, index, rows", [
    (5, 1, 2, [8, 9, 10, 11, 12]),      # a, row 12
    (3, 5, 3, [7, 12, 17]),             # a, row 17
    (4, 2, 0, [0, 0, 0, 2]),            # a, row 2: rows -4, -2 clipped to the first scan
    (3, 4, 1, [0, 3, 7]),               # a, row 7: row -1 clipped
    (2, 1, 5, [0, 0]),                  # b, row 0: the first scan repeated
    (10, 1, 6, [0, 0, 1, 2, 3, 4, 5, 6, 7, 8]),
])
def test_samples_temporal_context(dataset, T, stride, index, rows):
    root, _ = dataset
    ds = DrowSamples(root, "train", num_scans=T, stride=stride, angle_increment=np.radians(20.0))
    s = ds[index]
    assert list(s.rows) == rows and s.rows[-1] == s.row
    rec_id = 1 if s.recording == "a" else 2
    expected = known_scans(50, 8, rec_id)[rows]
    assert s.scans.shape == (T, 8) and np.array_equal(s.scans, expected)
    # the targets are those of the newest scan
    assert np.array_equal(s.target_cls, regression_targets(s.scans[-1], s.phi, s.persons)[0])


def test_all_scans_mode(dataset):
    root, _ = dataset
    ds = DrowSamples(root, "train", num_scans=2, all_scans=True, angle_increment=np.radians(20.0))
    assert len(ds) == 23 + 9
    annotated = [i for i in range(len(ds)) if ds[i].annotated]
    assert annotated == [2, 7, 12, 17, 22, 23, 31]
    s = ds[3]
    assert s.row == 3 and list(s.rows) == [2, 3] and s.target_cls is None and s.persons.shape == (0, 2)
    assert ds[7].target_cls is not None and ds[7].persons.shape == (1, 2)


def test_person_only_false_and_walkers(dataset):
    root, _ = dataset
    ds = DrowSamples(root, "train", person_only=False, angle_increment=np.radians(20.0))
    s = ds[0]
    assert s.walkers.shape == (1, 2) and s.target_cls[5] == 3   # DROW label of a person


def test_lru_cache_parses_each_recording_once(dataset, monkeypatch):
    root, _ = dataset
    calls = []
    real = samples.read_recording
    monkeypatch.setattr(samples, "read_recording", lambda p: calls.append(Path(p).name) or real(p))
    ds = DrowSamples(root, "train", angle_increment=np.radians(20.0))
    assert calls == []                               # indexing does not parse
    for i in [0, 5, 1, 6, 2, 3, 4]:
        ds[i]
    assert calls == ["a.bag.csv", "b.bag.csv"]
    small = DrowSamples(root, "train", cache_size=1, angle_increment=np.radians(20.0))
    calls.clear()
    for i in [0, 1, 5, 6, 0]:
        small[i]
    assert calls == ["a.bag.csv", "b.bag.csv", "a.bag.csv"]
    calls.clear()
    for i in small.cache_friendly_order(seed=3):
        small[int(i)]
    assert len(calls) <= 2
    order = small.cache_friendly_order(seed=3)
    assert sorted(order.tolist()) == list(range(7))
    # the cache is not pickled
    clone = pickle.loads(pickle.dumps(small))
    assert clone._cache == {} and np.array_equal(clone[3].scans, small[3].scans)


def test_samples_validation(dataset):
    root, _ = dataset
    with pytest.raises(ValueError, match="num_scans"):
        DrowSamples(root, "train", num_scans=0)
    with pytest.raises(ValueError, match="stride"):
        DrowSamples(root, "train", stride=1.5)
    ds = DrowSamples(root, "train", phi=np.zeros(450))
    with pytest.raises(ValueError, match="8 beams but phi"):
        ds[0]


def test_flip_sample(dataset):
    root, phi = dataset
    ds = DrowSamples(root, "train", num_scans=3, angle_increment=np.radians(20.0))
    s = ds[2]
    f = flip_sample(s)
    assert f.flipped and not s.flipped
    assert np.array_equal(f.scans, s.scans[:, ::-1])
    assert np.array_equal(f.persons[:, 0], s.persons[:, 0]) and np.array_equal(f.persons[:, 1], -s.persons[:, 1])
    # the targets of the flipped sample are the flipped targets
    cls, reg = regression_targets(f.scans[-1], f.phi, f.persons)
    assert np.array_equal(f.target_cls, cls) and np.array_equal(f.target_reg, reg)
    ecls, ereg = flip_targets(s.target_cls, s.target_reg)
    assert np.array_equal(f.target_cls, ecls) and np.array_equal(f.target_reg, ereg)
    assert f.target_cls[2] == 1                   # beam 5 -> beam 2
    ff = flip_sample(f)
    assert np.array_equal(ff.scans, s.scans) and np.array_equal(ff.persons, s.persons)
    asym = DrowSample(**{**s.__dict__, "phi": phi + 0.01})
    with pytest.raises(ValueError, match="not symmetric"):
        flip_sample(asym)
