"""What a model file is: the network names, the name a checkpoint or an exported ONNX model declares, and a fresh
network of that name. Imports neither torch nor ONNX until a function needs them, so that the plug-in protocol
(:mod:`detector.runtime.protocol`) can name a file's model without loading a framework."""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import torch

__all__ = ["MODEL_NAMES", "canonical_model_name", "build_model", "checkpoint_model"]


MODEL_NAMES = ("DR-SPAAM", "DROW3", "DROW")


def canonical_model_name(name: str) -> str:
    """``"dr_spaam"``, ``"DRSPAAM"``, ``"dr-spaam"`` -> ``"DR-SPAAM"``; likewise ``DROW3``, ``DROW``."""
    key = str(name).upper().replace("_", "").replace("-", "").replace(" ", "")
    table = {"DRSPAAM": "DR-SPAAM", "DROW3": "DROW3", "DROW": "DROW"}
    if key not in table:
        raise ValueError(f"unknown model {name!r}; expected one of {MODEL_NAMES}")
    return table[key]


def build_model(model: str, *, window_size: int = 17, panoramic_scan: bool = False,
                dropout: float = 0.5) -> "torch.nn.Module":
    """A fresh network for ``model`` ("DR-SPAAM" -> DrSpaam, "DROW3"/"DROW" -> DrowNet)."""
    from detector.nets.models import DrowNet, DrSpaam

    model = canonical_model_name(model)
    if model == "DR-SPAAM":
        return DrSpaam(dropout=dropout, num_pts=56, embedding_length=128, alpha=0.5,
                       window_size=int(window_size), panoramic_scan=bool(panoramic_scan))
    return DrowNet(dropout=dropout)


# ----------------------------------------------------------------------------------------------
# checkpoints (--ckpt): the shipped network family
# ----------------------------------------------------------------------------------------------
def file_model_name(model: Any, path: object) -> str:
    """The canonical name of the model a checkpoint file names (its ``model`` entry); a
    :class:`~detector.runtime.checkpoint.CheckpointError` naming the file if it is none of ours: never run as
    another network."""
    from detector.runtime.checkpoint import CheckpointError

    try:
        return canonical_model_name(model)
    except ValueError:
        raise CheckpointError(f"checkpoint {path}: model = {model!r}: not one of {', '.join(MODEL_NAMES)} (a file "
                              "of another program, or edited)") from None


def checkpoint_model(path: str) -> tuple[str, dict[str, Any]]:
    """The Detector model of a checkpoint and its kwargs: from its metadata, or from its keys (DR-SPAAM has a gate).

    An ``.onnx`` file (:mod:`detector.runtime.onnx`) names its model in its metadata; ONNX Runtime then runs it."""
    if str(path).endswith(".onnx"):
        from detector.runtime.onnx import read_metadata

        meta = read_metadata(path)          # checked there: a known model, whole numbers (the file named if not)
        model = canonical_model_name(meta["crowdsim.model"])
        return model, ({"num_scans": int(meta["crowdsim.num_scans"])} if model == "DROW" else {})
    from detector.runtime.checkpoint import load_checkpoint

    ckpt = load_checkpoint(path)
    model = ckpt.get("model")
    cfg = ckpt.get("model_config") or {}
    if model is None:
        model = "DR-SPAAM" if any(k.startswith("gate.") for k in ckpt["model_state"]) else "DROW3"
    model = file_model_name(model, path)
    kwargs: dict[str, Any] = {}
    if model == "DROW":
        kwargs["num_scans"] = int(cfg.get("num_scans", 5))
    if model == "DR-SPAAM" and "window_size" in cfg:
        kwargs["window_size"] = int(cfg["window_size"])
    return model, kwargs
