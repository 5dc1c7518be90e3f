"""detector.runtime.modelfile: what a model file declares. Oracles: the spellings the CLI and checkpoints use,
checkpoints written with and without a model name (the published ones have none: DR-SPAAM is told by its gate's
keys), an exported ONNX model's metadata, and the networks' own classes and state-dict keys."""
from __future__ import annotations

import pytest
import torch

from detector.nets.models import DrowNet, DrSpaam
from detector.pretrained import pretrained_path
from detector.runtime.checkpoint import save_checkpoint
from detector.runtime.modelfile import MODEL_NAMES, build_model, canonical_model_name, checkpoint_model


@pytest.mark.parametrize("name, canonical", [("dr_spaam", "DR-SPAAM"), ("DRSPAAM", "DR-SPAAM"),
                                             ("dr-spaam", "DR-SPAAM"), ("drow3", "DROW3"), ("DROW", "DROW"),
                                             ("Drow 3", "DROW3")])
def test_canonical_model_name(name, canonical):
    assert canonical_model_name(name) == canonical in MODEL_NAMES


def test_unknown_model_names_the_choices():
    with pytest.raises(ValueError, match=r"unknown model 'DROW7'.*DR-SPAAM"):
        canonical_model_name("DROW7")


def test_build_model_gives_each_network():
    spaam = build_model("dr_spaam", window_size=11)
    assert isinstance(spaam, DrSpaam) and spaam.gate.window_size == 11
    assert type(build_model("DROW3")) is DrowNet and type(build_model("DROW")) is DrowNet
    assert any(k.startswith("gate.") for k in spaam.state_dict())


def test_checkpoint_model_from_metadata_and_from_keys(tmp_path):
    spaam = build_model("DR-SPAAM", window_size=11).state_dict()
    drow = build_model("DROW3").state_dict()
    save_checkpoint(tmp_path / "t5.pt", drow, model="DROW", model_config={"num_scans": 7})
    save_checkpoint(tmp_path / "w11.pt", spaam, model="dr_spaam", model_config={"window_size": 11})
    assert checkpoint_model(str(tmp_path / "t5.pt")) == ("DROW", {"num_scans": 7})
    assert checkpoint_model(str(tmp_path / "w11.pt")) == ("DR-SPAAM", {"window_size": 11})
    torch.save({"model_state": spaam}, tmp_path / "published_spaam.pt")        # the published form: no name
    torch.save({"model_state": drow}, tmp_path / "published_drow3.pt")
    assert checkpoint_model(str(tmp_path / "published_spaam.pt")) == ("DR-SPAAM", {})
    assert checkpoint_model(str(tmp_path / "published_drow3.pt")) == ("DROW3", {})


def test_checkpoint_model_of_the_shipped_files():
    assert checkpoint_model(str(pretrained_path("DROW")))[0] == "DROW"
    assert checkpoint_model(str(pretrained_path("DR-SPAAM")))[0] == "DR-SPAAM"
