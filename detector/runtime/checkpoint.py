"""Saving and loading detector checkpoints.

File format (one ``torch.save`` dict, readable with ``torch.load(path, weights_only=True)``):

* ``"model_state"``: the network's ``state_dict``. This is the one key the published DR-SPAAM /
  DROW3 code reads (``torch.load(path)["model_state"]``), so our checkpoints load there too.
* everything else is our metadata, in plain types only (str, int, float, bool, None, lists, tuples,
  dicts, tensors), so that the safe ``weights_only`` unpickler accepts it:
  ``"format"`` (``"crowdsim-detector/1"``), ``"model"`` (``"DR-SPAAM"``, ``"DROW3"`` or ``"DROW"``),
  ``"model_config"`` (constructor kwargs plus ``num_scans``), ``"epoch"``, ``"global_step"``,
  ``"optimizer_state"``, ``"scheduler_state"``, ``"rng_state"``, ``"seed"``, ``"train_set"``,
  ``"best_val_ap"``, ``"half"`` and any ``extra`` keys.

``half=True`` stores the floating-point tensors of ``model_state`` as float16, which halves the file
(DR-SPAAM: 7.9 MB -> 4.0 MB); :func:`load_checkpoint` converts them back to float32. An optimizer
state stays float32: Adam's step count and its tiny second moments do not survive float16. The published loader copes with it as well: ``load_state_dict`` copies into the
float32 parameters. Rounding to float16 moves weights by up to 2^-11 relative, so a half checkpoint
is for shipping, not for resuming a training run exactly.

Writes are atomic: the dict goes to a temporary file in the target's directory, is fsync'ed and
then ``os.replace``'d over the target, so an interrupted save never leaves a truncated checkpoint.
"""
from __future__ import annotations

import os
import tempfile
import warnings
import zipfile
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch

__all__ = ["FORMAT", "save_checkpoint", "load_checkpoint", "load_model_state", "CheckpointError"]

FORMAT = "crowdsim-detector/1"

_META_KEYS = ("model", "model_config", "epoch", "global_step", "optimizer_state", "scheduler_state",
              "rng_state", "seed", "train_set", "best_val_ap")


class CheckpointError(ValueError):
    """A checkpoint file is unreadable or does not fit the network it is loaded into."""


def _map_floats(obj: Any, dtype: torch.dtype, only: torch.dtype | None = None) -> Any:
    """Recursively cast floating tensors (optionally only those of dtype ``only``) inside containers."""
    if isinstance(obj, torch.Tensor):
        if obj.is_floating_point() and (only is None or obj.dtype == only):
            return obj.to(dtype)
        return obj
    if isinstance(obj, Mapping):
        return {k: _map_floats(v, dtype, only) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_map_floats(v, dtype, only) for v in obj]
    if isinstance(obj, tuple):
        return tuple(_map_floats(v, dtype, only) for v in obj)
    return obj


def save_checkpoint(path: str | os.PathLike, model_state: Mapping[str, torch.Tensor], *, model: str,
                    model_config: Mapping[str, Any] | None = None, epoch: int | None = None,
                    global_step: int | None = None, optimizer_state: Mapping[str, Any] | None = None,
                    scheduler_state: Mapping[str, Any] | None = None, rng_state: Mapping[str, Any] | None = None,
                    seed: int | None = None, train_set: Mapping[str, Any] | None = None,
                    best_val_ap: float | None = None, half: bool = False,
                    extra: Mapping[str, Any] | None = None) -> Path:
    """Write a checkpoint atomically and return its path.

    Args:
        path: target file; its directory is created if needed.
        model_state: ``model.state_dict()``; tensors are detached and moved to the CPU.
        model: ``"DR-SPAAM"``, ``"DROW3"`` or ``"DROW"``.
        model_config: plain-typed constructor kwargs (and ``num_scans``) of the network.
        epoch, global_step: training progress (completed epochs / optimizer steps).
        optimizer_state: ``optimizer.state_dict()``.
        scheduler_state: plain dict describing the learning-rate schedule and its position.
        rng_state: plain dict of RNG states (torch ByteTensors, numpy bit-generator dicts, ...).
        seed: the run's seed. train_set: description of the training data (root, split, sizes).
        best_val_ap: best validation AP0.5 so far.
        half: store floating tensors as float16 (see module doc).
        extra: more plain-typed keys; must not clash with the ones above.
    """
    path = Path(path)
    state = {k: v.detach().cpu() for k, v in model_state.items()}
    ckpt: dict[str, Any] = {
        "model_state": state,
        "format": FORMAT,
        "model": str(model),
        "model_config": dict(model_config or {}),
        "epoch": epoch,
        "global_step": global_step,
        "optimizer_state": optimizer_state,
        "scheduler_state": dict(scheduler_state) if scheduler_state is not None else None,
        "rng_state": dict(rng_state) if rng_state is not None else None,
        "seed": seed,
        "train_set": dict(train_set) if train_set is not None else None,
        "best_val_ap": None if best_val_ap is None else float(best_val_ap),
        "half": bool(half),
    }
    if extra:
        clash = sorted(set(extra) & set(ckpt))
        if clash:
            raise ValueError(f"save_checkpoint({path}): extra keys {clash} clash with the standard keys")
        ckpt.update(extra)
    if half:
        ckpt["model_state"] = _map_floats(ckpt["model_state"], torch.float16, only=torch.float32)

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(ckpt, f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _file_mode())            # mkstemp makes 0600; give it the usual umask mode
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def _file_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _unreadable(path: Path, why: str) -> CheckpointError:
    return CheckpointError(f"checkpoint {path}: {why}")


def _diagnose(path: Path) -> None:
    """Refuse, with a reason, a file that is not a readable torch checkpoint (before ``torch.load`` sees it).

    ``torch.save`` writes a zip archive (``PK\\x03\\x04``) whose entries carry CRC-32 checksums, so a
    truncated or damaged file is found here without unpickling anything; the legacy (torch < 1.6) format is
    a pickle and is left to ``torch.load``.
    """
    size = path.stat().st_size
    if size == 0:
        raise _unreadable(path, "the file is empty (0 bytes): an interrupted copy or write?")
    with open(path, "rb") as f:
        head = f.read(512)
    if head.startswith(b"PK\x03\x04"):
        try:
            with zipfile.ZipFile(path) as z:
                bad = z.testzip()
        except (zipfile.BadZipFile, EOFError, OSError) as e:
            raise _unreadable(path, f"the file is truncated or damaged ({size} bytes; its zip archive is "
                                    f"incomplete: {e})") from None
        if bad is not None:
            raise _unreadable(path, f"the file is damaged: entry {bad!r} fails its CRC check")
        return
    if head.startswith(b"\x80"):   # a pickle: the legacy torch format
        return
    try:
        head.decode("utf-8")
        kind = "a text file"
    except UnicodeDecodeError:
        kind = f"unrecognised bytes (starting {head[:8]!r})"
    raise _unreadable(path, f"not a torch checkpoint: {kind}")


def _torch_reason(e: Exception) -> str:
    """The one line of torch's (often many-line) ``torch.load`` error that says what is wrong."""
    text = str(e)
    if "WeightsUnpickler error:" in text:
        reason = text.split("WeightsUnpickler error:", 1)[1].split("Check the documentation")[0]
        reason = " ".join(reason.split()).split(" was not an allowed global")[0]
        return f"it holds objects the safe weights_only loader refuses ({reason})"
    first = text.strip().splitlines()[0] if text.strip() else ""
    return f"{type(e).__name__}: {first[:200]}" if first else type(e).__name__


def _first_non_finite(obj: Any, where: str) -> str | None:
    """The first ``key: count`` of a floating tensor with NaN/inf inside nested containers, or None."""
    if isinstance(obj, torch.Tensor):
        if obj.is_floating_point() or obj.is_complex():
            bad = int((~torch.isfinite(obj)).sum())
            if bad:
                return f"{where} ({bad} of {obj.numel()} values)"
        return None
    items = obj.items() if isinstance(obj, Mapping) else enumerate(obj) if isinstance(obj, (list, tuple)) else ()
    for k, v in items:
        hit = _first_non_finite(v, f"{where}[{k!r}]" if where else str(k))
        if hit is not None:
            return hit
    return None


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint with the safe ``weights_only`` unpickler.

    Works for ours and for the published ``{"model_state": ...}`` files (whose missing metadata keys
    come back as ``None``). Tensors stored as float16 by ``save_checkpoint(..., half=True)`` are
    converted back to float32.

    Raises:
        CheckpointError: the file is missing, empty, truncated or damaged, not a torch checkpoint, holds
        objects the safe loader refuses, has no ``model_state`` dict of tensors, or has a NaN or infinite
        value in its weights or optimizer state (a diverged run is never loaded silently). The message
        names the file and, for non-finite values, the first such tensor.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    _diagnose(path)
    try:
        with warnings.catch_warnings():   # a plain pickle's protocol note: the error below says more
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - re-raised with the file name
        raise _unreadable(path, f"cannot be read with torch.load(weights_only=True): {_torch_reason(e)}") from None
    if not isinstance(ckpt, dict) or not isinstance(ckpt.get("model_state"), Mapping):
        keys = sorted(map(str, ckpt))[:10] if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(f"checkpoint {path}: expected a dict with a 'model_state' state dict, got {keys}")
    not_tensors = [str(k) for k, v in ckpt["model_state"].items() if not isinstance(v, torch.Tensor)]
    if not_tensors:
        raise CheckpointError(f"checkpoint {path}: model_state[{not_tensors[0]!r}] is not a tensor "
                              f"({len(not_tensors)} such entries)")
    for key in ("model_state", "optimizer_state"):
        bad = _first_non_finite(ckpt.get(key) or {}, "")
        if bad is not None:
            raise CheckpointError(f"checkpoint {path}: non-finite values in {key} {bad}: a diverged or damaged "
                                  "run; use an earlier checkpoint")
    out = dict(ckpt)
    for k in _META_KEYS + ("format", "half"):
        out.setdefault(k, None)
    if out.get("half"):
        out["model_state"] = _map_floats(out["model_state"], torch.float32, only=torch.float16)
    return out


def load_model_state(module: torch.nn.Module, state: Mapping[str, torch.Tensor], source: str | os.PathLike,
                     *, keep_fresh: Sequence[str] = ()) -> list[str]:
    """``module.load_state_dict(state, strict=True)`` with an error that names the file and the keys.

    ``keep_fresh``: key prefixes that the file may lack; those tensors keep the module's own (fresh)
    values. This is how DR-SPAAM starts from a trained DROW backbone: every other key must still be there
    with its shape, so a wrong file cannot slip through half-loaded. Returns the keys kept fresh.

    Raises:
        CheckpointError: missing or unexpected keys, or tensors of the wrong shape; the message lists
        them (up to 10 of each) and names ``source``.
    """
    own = module.state_dict()
    fresh = [k for k in own if k not in state and any(k.startswith(p) for p in keep_fresh)]
    missing = [k for k in own if k not in state and k not in fresh]
    unexpected = [k for k in state if k not in own]
    shapes = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
              for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or shapes:
        def some(items: list[str]) -> str:
            return ", ".join(items[:10]) + (f", ... ({len(items)} in all)" if len(items) > 10 else "")

        parts = []
        if missing:
            parts.append(f"missing keys: {some(missing)}")
        if unexpected:
            parts.append(f"unexpected keys: {some(unexpected)}")
        if shapes:
            parts.append(f"shape mismatch: {some(shapes)}")
        raise CheckpointError(f"checkpoint {source} does not fit {type(module).__name__}: " + "; ".join(parts))
    if fresh:
        state = {**own, **state}
    module.load_state_dict(state, strict=True)
    return fresh


def export_model(src: str | os.PathLike, dst: str | os.PathLike, *, half: bool = True) -> Path:
    """A model-only copy of a (training) checkpoint, for shipping: no optimizer or RNG state.

    Keeps the model name and config, epoch, step, seed, training set, supervised scans and best validation AP; ``half``
    stores the weights in float16 (about half the size; :func:`load_checkpoint` restores float32).
    """
    ck = load_checkpoint(src)
    if ck.get("model") is None:
        raise CheckpointError(f"checkpoint {src}: no 'model' name in it (not one of ours); cannot export")
    # the selection log (history, selected_step), the run's name, its recipe (args) and budget (supervised_scans)
    # travel with the model
    extra = {k: ck[k] for k in ("history", "name", "selected_step", "args", "supervised_scans")
             if ck.get(k) is not None}
    if "args" in extra:       # without the trainer's directories
        extra["args"] = {k: (Path(str(v)).name if k in ("data_dir", "out", "init_from") and v else v)
                         for k, v in dict(extra["args"]).items()}
    train_set = dict(ck.get("train_set") or {})
    if "root" in train_set:   # a shipped file should not carry the trainer's directories
        train_set["root"] = Path(str(train_set["root"])).name
    return save_checkpoint(dst, ck["model_state"], model=ck["model"], model_config=ck.get("model_config"),
                           epoch=ck.get("epoch"), global_step=ck.get("global_step"), seed=ck.get("seed"),
                           train_set=train_set or None, best_val_ap=ck.get("best_val_ap"), half=half,
                           extra=extra or None)

