"""The torch adapter of the DROW samples: cutouts, left-right flip, collate."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from detector.data.drow import laser_phi, write_recording
from detector.data.samples import DrowSamples
from detector.nets import cutout
from detector.nets.targets import flip_targets
from detector.train.torch_data import DrowTorchDataset, collate_samples
from testpaths import GOLDEN

GOLDEN_IO = GOLDEN / "golden_io.npz"


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """The golden scans as one 10-scan recording, persons annotated on scans 3, 6 and 9."""
    with np.load(GOLDEN_IO) as z:
        scans, xy = z["scans"], z["persons_xy"]
    rphi = np.stack([np.hypot(xy[..., 0], xy[..., 1]), np.arctan2(xy[..., 1], xy[..., 0])], axis=-1)
    root = tmp_path_factory.mktemp("drow")
    rows = [3, 6, 9]
    write_recording(root / "val", "golden", np.arange(10), np.arange(10) * 0.08, scans,
                    {"persons": [rphi[j] for j in rows]}, rows)
    return root


def test_item_and_collate(root):
    torch.set_num_threads(1)
    ds = DrowTorchDataset(DrowSamples(root, "val", num_scans=4, stride=2))
    assert len(ds) == 3
    item = ds[2]
    assert item["input"].shape == (450, 4, 56) and item["input"].dtype == torch.float32
    assert item["target_cls"].dtype == torch.int64 and item["target_reg"].shape == (450, 2)
    assert item["seq"] == 9 and item["recording"] == "golden" and not item["flipped"]
    s = ds.samples[2]
    assert list(s.rows) == [3, 5, 7, 9]
    np.testing.assert_array_equal(item["input"].numpy(), cutout.scans_to_cutout(s.scans, s.phi))
    batch = collate_samples([ds[i] for i in range(3)])
    assert batch["input"].shape == (3, 450, 4, 56)
    assert batch["target_cls"].shape == (3, 450) and batch["target_reg"].shape == (3, 450, 2)
    assert batch["seq"].tolist() == [3, 6, 9] and len(batch["persons"]) == 3
    loader = torch.utils.data.DataLoader(ds, batch_size=2, collate_fn=collate_samples)
    assert [b["input"].shape[0] for b in loader] == [2, 1]


def test_flip_consistency(root):
    samples = DrowSamples(root, "val", num_scans=3)
    plain, flipped = DrowTorchDataset(samples), DrowTorchDataset(samples, flip_prob=1.0)
    a, b = plain[2], flipped[2]
    assert b["flipped"] and a["target_cls"].sum() > 0
    s = samples[2]
    # the flipped input is the cutout of the mirrored scans, and its targets the flipped targets
    np.testing.assert_array_equal(b["input"].numpy(), cutout.scans_to_cutout(s.scans[:, ::-1].copy(), s.phi))
    ecls, ereg = flip_targets(a["target_cls"].numpy(), a["target_reg"].numpy())
    np.testing.assert_array_equal(b["target_cls"].numpy(), ecls)
    np.testing.assert_array_equal(b["target_reg"].numpy(), ereg)
    np.testing.assert_array_equal(b["persons"].numpy(), a["persons"].numpy() * [1.0, -1.0])
    # with an antisymmetric phi the cutout itself is mirror-equivariant (to float32 rounding)
    np.testing.assert_allclose(b["input"].numpy(), a["input"].numpy()[::-1, :, ::-1], rtol=0, atol=1e-4)


def test_random_flip_and_options(root):
    g = torch.Generator().manual_seed(0)
    ds = DrowTorchDataset(DrowSamples(root, "val"), flip_prob=0.5, generator=g)
    flips = [ds[i % 3]["flipped"] for i in range(40)]
    assert 5 < sum(flips) < 35
    strided = DrowTorchDataset(DrowSamples(root, "val"), stride=2)
    item = strided[0]
    full = DrowTorchDataset(DrowSamples(root, "val"))[0]
    assert item["input"].shape == (225, 1, 56)
    np.testing.assert_array_equal(item["target_cls"].numpy(), full["target_cls"].numpy()[::2])
    with pytest.raises(ValueError, match="flip_prob"):
        DrowTorchDataset(DrowSamples(root, "val"), flip_prob=2.0)


def test_unannotated_scans_collate_without_targets(root):
    ds = DrowTorchDataset(DrowSamples(root, "val", all_scans=True))
    assert len(ds) == 10 and ds[0]["target_cls"] is None
    batch = collate_samples([ds[0], ds[3]])
    assert batch["target_cls"] is None and batch["input"].shape == (2, 450, 1, 56)
    assert np.array_equal(laser_phi(450), ds.samples[0].phi)
