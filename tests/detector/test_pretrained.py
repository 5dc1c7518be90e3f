"""The shipped detectors (detector/weights/): present, small, self-describing, and they have learned.

The learning check is a user's CI test (crowdsim.testing) on a stream that is not in the benchmark suite:
untrained networks score an AP0.5 of at most 0.01 there, the shipped ones 0.90-0.92 (192 counted persons),
each bounded 0.03 below its measured AP: a file that was never trained, saved without its weights, or run
through a degraded pipeline fails.
"""
from __future__ import annotations

import pytest

from crowdsim.testing import score_detections, scenario_stream
from detector.runtime.checkpoint import load_checkpoint
from detector.runtime.modelfile import canonical_model_name
from detector.pretrained import PRETRAINED, available, load_pretrained, pretrained_path

BURN_IN = 10     # DR-SPAAM's template and DROW's five scans fill up first
# AP0.5 of each shipped model on the stream below (float32, one torch thread, x86-64 CPU), measured with
#   python -c "import torch; torch.set_num_threads(1); from crowdsim.testing import score_detections, \
#   scenario_stream; from detector.pretrained import load_pretrained; s = list(scenario_stream('crossing', \
#   seed=11, num_scans=30)); [print(n, score_detections([d(x.ranges)[:2] for x, _ in s][10:], \
#   [g for _, g in s][10:], radius=0.5, min_beams=3).ap) for n in ('DR-SPAAM', 'DROW3', 'DROW') \
#   for d in [load_pretrained(n, precision='float32')]]"
# DR-SPAAM 0.9021, DROW3 0.9013, DROW 0.9201 (192 counted persons; issue 24's models, 14,400 supervised scans each;
# the 1,440-scan models before them: 0.9114, 0.8705, 0.9162). The floor is 0.03 below: float32 summation
# order on another CPU moves it by far less (the weights rounded to bfloat16 move it by 0.0004), while a
# detector that merely works does not pass (distance NMS at 1 m instead of 0.5 m: DROW3 0.74, DR-SPAAM 0.79).
MEASURED_AP = {"DR-SPAAM": 0.9021, "DROW3": 0.9013, "DROW": 0.9201}
AP_MARGIN = 0.03


@pytest.fixture(scope="module")
def stream():
    return list(scenario_stream("crossing", seed=11, num_scans=30))


def test_all_shipped_models_are_present():
    assert available() == list(PRETRAINED)


@pytest.mark.parametrize("name", list(PRETRAINED))
def test_shipped_file_is_small_half_precision_and_self_describing(name):
    path = pretrained_path(name)
    assert path.stat().st_size < 10 * 2**20
    ck = load_checkpoint(path)
    assert ck["half"] is True and ck.get("optimizer_state") is None
    assert canonical_model_name(ck["model"]) == PRETRAINED[name][1]
    assert {"num_scans", "window_size", "cutout"} <= set(ck["model_config"])
    assert ck["global_step"] > 0 and ck["train_set"]["recordings"]
    # issue 24: each network's budget, ten times the 1,440 scans of the models before, and its selection log
    assert ck["supervised_scans"] >= 14_400
    assert ck["selected_step"] in [h["global_step"] for h in ck["history"]]


@pytest.mark.parametrize("name", list(PRETRAINED))
def test_shipped_model_has_learned(name, stream, one_torch_thread):
    det = load_pretrained(name, precision="float32")
    dets = [det(scan.ranges)[:2] for scan, _ in stream]
    score = score_detections(dets[BURN_IN:], [gt for _, gt in stream][BURN_IN:], radius=0.5, min_beams=3)
    assert score.num_ground_truth > 100
    floor = MEASURED_AP[name] - AP_MARGIN
    assert score.ap >= floor, (f"{name}: AP0.5 {score.ap:.4f} on a crossing stream, measured {MEASURED_AP[name]}: "
                               "has this model or its detector pipeline lost something?")


def test_shipped_ablations_are_what_their_names_say():
    """The two ablations beside the models: DR-AM attends to the same beam only; the frozen gate's parameters
    are the seeded initialisation of a fresh DR-SPAAM (the run's seed), exactly (to float16)."""
    import torch

    from detector import Detector
    from detector.runtime.modelfile import build_model
    from detector.train.diagnostics import gate_parameters

    weights = pretrained_path("DR-SPAAM").parent
    am = Detector(weights / "dr_am_crowdsim.pt")
    assert am.name == "DR-AM" and am.window_size == 1
    ck = load_checkpoint(weights / "dr_spaam_frozen_gate_crowdsim.pt")
    assert ck["name"] == "DR-SPAAM (frozen gate)" and ck["args"]["freeze_gate"] and ck["half"] is True
    for f in (weights / "dr_am_crowdsim.pt", weights / "dr_spaam_frozen_gate_crowdsim.pt"):
        sel = load_checkpoint(f)
        assert sel["selected_step"] in [h["global_step"] for h in sel["history"]]     # the selection log
        assert sel["best_val_ap"] == max(h["val_ap_0_5"] for h in sel["history"])
    torch.manual_seed(ck["args"]["seed"])                  # the trainer seeds, then builds
    init = gate_parameters(build_model("DR-SPAAM", window_size=ck["model_config"]["window_size"]))
    assert init and all(torch.equal(ck["model_state"][k], v.half()) for k, v in init.items())


def test_the_recipe_change_is_marked_as_such():
    """DR-SPAAM trained on chunks at random strides (issue 24's recipe change) ships beside the reference rows,
    never as one: its name and metadata say what it is, and it was selected on stride-1 validation as they were."""
    from detector import Detector

    f = pretrained_path("DR-SPAAM").parent / "dr_spaam_chunk_strides_crowdsim.pt"
    det = Detector(f)
    assert det.name == "DR-SPAAM (chunk strides 1,2,3)" and det.window_size == 11
    ck = load_checkpoint(f)
    assert ck["train_set"]["chunk_strides"] == [1, 2, 3] and ck["args"]["chunk_strides"] == "1,2,3"
    assert ck["supervised_scans"] == 24 * ck["selected_step"] and ck["supervised_scans"] >= 9_600
    assert ck["best_val_ap"] == max(h["val_ap_0_5"] for h in ck["history"])
