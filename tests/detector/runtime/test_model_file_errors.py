"""Issue 26 classes 10 and 11 for checkpoints (detector.runtime.modelfile): a checkpoint naming a model that is none
of ours is refused, and the refusal names the file. Oracle: the message a user gets from the entry points that ask a
checkpoint for its model (checkpoint_model, the protocol's ckpt: factory, crowdsim-eval --detector ckpt:). The ONNX
side: test_onnx.py."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from detector.runtime.checkpoint import CheckpointError, save_checkpoint
from detector.runtime.modelfile import build_model, checkpoint_model


def _with_model(path, model):
    """DROW3's weights in a checkpoint whose ``model`` entry is ``model`` (any value, as a foreign file may hold)."""
    save_checkpoint(path, build_model("DROW3").state_dict(), model="DROW3")
    ck = torch.load(path, weights_only=True)
    ck["model"] = model
    torch.save(ck, path)
    return path


@pytest.mark.parametrize("model", ["DROW7", "", "DROW 5", 3, "DR-AM"])   # DR-AM: a run name, not a network
def test_a_checkpoints_unknown_model_is_refused_naming_the_file(tmp_path, model):
    path = _with_model(tmp_path / "m.pt", model)
    with pytest.raises(CheckpointError, match=rf"checkpoint {path}: model = {model!r}: not one of DR-SPAAM, DROW3, "
                                              "DROW"):
        checkpoint_model(str(path))


def test_the_plugin_path_names_the_file(tmp_path, capsys):
    """The protocol's factory said "unknown model 'DROW7'" without the file."""
    from detector.eval import cli as eval_cli
    from detector.runtime.protocol import DetectorError, DetectorSpec
    from dettrain_data import write_dataset

    path = _with_model(tmp_path / "drow7.pt", "DROW7")
    want = f"checkpoint {path}: model = 'DROW7'"
    with pytest.raises(DetectorError, match=rf"detector 'x': its factory ckpt:{path} failed: CheckpointError: {want}"):
        DetectorSpec("x", f"ckpt:{path}").build(np.linspace(-2, 2, 450), 0.08)
    data = write_dataset(tmp_path / "data", {"test": 1}, seed=3, num_scans=4)
    assert eval_cli.main([str(data), "--detector", f"x=ckpt:{path}", "--out", str(tmp_path / "o"),
                          "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and want in err, err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("asked", [None, "DROW3"])
def test_the_detector_refuses_a_checkpoints_unknown_model(tmp_path, asked):
    """Detector(ckpt) ran a file naming 'DROW7' as DR-SPAAM (asked for nothing) or as whatever was asked for: the
    same refusal as checkpoint_model's now, naming the file."""
    from detector.runtime.detector import Detector

    path = _with_model(tmp_path / "m.pt", "DROW7")
    with pytest.raises(CheckpointError, match=rf"checkpoint {path}: model = 'DROW7': not one of DR-SPAAM, DROW3, DROW"):
        Detector(str(path), model=asked)
    # the same weights under their own name load
    assert Detector(str(_with_model(tmp_path / "ok.pt", "DROW3")), model=asked).model_name == "DROW3"
