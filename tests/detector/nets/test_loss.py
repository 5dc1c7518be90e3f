"""detector.nets.loss against the golden loss of the published training function."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from detector.nets.loss import detection_loss
from detector.nets.models import DrSpaam
from testpaths import GOLDEN



pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize("fast", [True, False])
def test_golden_loss(golden_io, fast):
    # DR-SPAAM w17 golden weights, eval mode (no dropout), the 10-frame batch forward (it returns the
    # last frame's predictions), oracle targets of frame 9. N = 450 < max_num_pts = 1000: no crop.
    m = DrSpaam(window_size=17)
    m.load_state_dict(torch.load(GOLDEN / "golden_dr_spaam_state.pt", weights_only=True)["model_state"])
    m.eval()
    m.use_fast_path = fast
    with torch.no_grad():
        cls, reg, _ = m(torch.from_numpy(golden_io["cutouts"])[None])
    total, lc, lr = detection_loss(cls, reg, torch.from_numpy(golden_io["oracle_target_cls"])[None],
                                   torch.from_numpy(golden_io["oracle_target_reg"])[None])
    assert abs(lc.item() - float(golden_io["loss_eval_cls"])) < 1e-5
    assert abs(lr.item() - float(golden_io["loss_eval_reg"])) < 1e-5
    assert abs(total.item() - float(golden_io["loss_eval_total"])) < 1e-5


def test_terms_by_hand():
    logits = torch.tensor([[[2.0], [-1.0], [0.5], [3.0]]])
    reg = torch.tensor([[[0.0, 0.0], [1.0, 1.0], [3.0, 4.0], [9.0, 9.0]]])
    tcls = torch.tensor([[1, 0, 1, -1]])                       # the last point is ignored
    treg = torch.tensor([[[0.0, 1.0], [5.0, 5.0], [0.0, 0.0], [0.0, 0.0]]])
    total, lc, lr = detection_loss(logits, reg, tcls, treg, cls_weight=2.0)
    x, y = torch.tensor([2.0, -1.0, 0.5]), torch.tensor([1.0, 0.0, 1.0])
    expected_cls = -(y * F.logsigmoid(x) + (1 - y) * F.logsigmoid(-x)).mean()
    torch.testing.assert_close(lc, expected_cls)
    torch.testing.assert_close(lr, torch.tensor((1.0 + 5.0) / 2))   # norms 1 and 5 on the two fg points
    torch.testing.assert_close(total, 2.0 * expected_cls + lr)


def test_no_foreground_gives_zero_reg_loss_with_gradient():
    logits = torch.zeros(2, 5, 1, requires_grad=True)
    reg = torch.randn(2, 5, 2, requires_grad=True)
    total, lc, lr = detection_loss(logits, reg, torch.zeros(2, 5, dtype=torch.long), torch.zeros(2, 5, 2))
    assert lr.item() == 0.0
    torch.testing.assert_close(lc, torch.tensor(np.log(2.0), dtype=torch.float32))
    total.backward()
    assert reg.grad is not None and torch.all(reg.grad == 0)
    assert logits.grad is not None


def test_accepts_flat_logits_and_rejects_bad_shapes():
    reg = torch.zeros(1, 3, 2)
    detection_loss(torch.zeros(1, 3), reg, torch.ones(1, 3), torch.zeros(1, 3, 2))
    with pytest.raises(ValueError, match="reg"):
        detection_loss(torch.zeros(1, 3), torch.zeros(1, 3, 3), torch.ones(1, 3), torch.zeros(1, 3, 3))
    with pytest.raises(ValueError, match="target_cls"):
        detection_loss(torch.zeros(1, 3), reg, torch.ones(1, 4), torch.zeros(1, 3, 2))
    with pytest.raises(ValueError, match="target_reg"):
        detection_loss(torch.zeros(1, 3), reg, torch.ones(1, 3), torch.zeros(1, 4, 2))
