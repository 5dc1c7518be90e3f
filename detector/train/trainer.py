"""``crowdsim-train``: train DR-SPAAM, DROW3 or DROW (T=5) on a DROW-format dataset.

    crowdsim-train DATA_DIR --model DR-SPAAM --out runs/dr_spaam.pt --epochs 40

One readable loop, top to bottom (CleanRL style): parse the arguments, build the data, the network
and the optimizer, optionally resume, then ``for epoch: for batch: lr, forward, loss, backward,
step, checkpoint``; validate at the end of each epoch.

The recipe is the paper's (SPEC section 6): Adam with amsgrad, the learning rate decayed
exponentially after every step from 1e-3 to 1e-6 over the whole run, batches of 8 annotated scans,
each with its T - 1 previous scans as context (T = 10 for DR-SPAAM, 5 for DROW, 1 for DROW3), binary
cross-entropy on the person class plus the mean Euclidean offset error of the points near a person
(:func:`detector.nets.loss.detection_loss`), left-right flip augmentation (probability 0.5). To fit CPU
memory, each sample is cropped to a random window of ``--crop-points`` contiguous cutouts (the
published trainer's trick); the window is the same for all T frames, so that DR-SPAAM's attention
band sees the same neighbours in every frame. ``--crop-points 0`` trains on whole scans.

Reproducibility: every random choice of the data (epoch order, flip, crop) is drawn from
``numpy.random.default_rng([seed, epoch, index])``, independent of worker processes and of where a
run was resumed; dropout uses torch's global RNG, whose state is checkpointed. Same seed and data
give the same losses, and a resumed run ends with the same weights as an uninterrupted one, on the
same device with the same number of torch threads (the thread count changes the float summation
order of the CPU kernels; CUDA runs set ``cudnn.deterministic``).

The shipped recipe adds what a CPU budget needs to teach DR-SPAAM's attention (all off by default, so
the defaults stay the published recipe):

* ``--sequence L --burn-in B``: sequence training (:class:`detector.train.train_data.ChunkItems`): chunks of
  ``L`` consecutive scans streamed through the network as at inference, the template carried from scan
  to scan (:meth:`detector.nets.models.DrSpaam.forward_frames`), the loss on every annotated scan after the
  first ``B``. One forward pass per supervised scan instead of ``T``.
* ``--gate-lr-scale``: the attention gate's learning rate, relative to the backbone's.
* ``--freeze-blocks K --freeze-steps S``: the backbone's first ``K`` conv blocks frozen (no gradient,
  BatchNorm statistics kept) for the first ``S`` steps (default: the whole run).
* ``--lr-hold F``: the rate held at ``--lr-start`` for the first fraction ``F`` of the steps, then the
  exponential decay to ``--lr-end``; ``--steps N`` sets the run's length (the schedule spans it).
* ``--val-every N``: validation snapshots every ``N`` steps (and at step 0, the starting point); the best
  AP0.5 on the validation split is ``<out>.best.pt``, whose metadata holds the selection log
  (``history``: every snapshot's scores and diagnostics, ``selected_step``).
* ``--gate-bn-batches N`` (optional, off in ``make models``): before every validation snapshot, the
  attention gate's BatchNorm statistics are re-estimated with dropout off on ``N`` fixed training batches
  (:func:`recompute_gate_bn`); training itself is unchanged.
* ``--sample-negatives N --near-beams K`` (DROW3, DROW): per scan only every positive cutout, the negatives
  within ``K`` beams of one and ``N`` of the other negatives (drawn for each step from ``[seed, step]``) run
  through the network, the drawn ones weighted by the inverse of their inclusion probability, so that the
  loss's expectation is the full scan's (:mod:`detector.train.sampling`); with ``--crop-points 0`` whole scans
  for the price of a few dozen cutouts each (``benchmarks/perf_train.py``).
* ``--init-from`` a DROW3 or DROW (T) checkpoint applies a function-preserving map
  (:mod:`detector.train.warmstart`): DROW (T') from DROW3 gives DROW3's outputs on T' identical scans, DR-SPAAM
  from DROW3 gives DROW3's on the first scan of each stream (its gate fresh, seeded).
* the ablations ``--model DR-AM`` (the paper's DR-AM: the template blended at the same beam, i.e.
  DR-SPAAM with an attention window of 1) and ``--freeze-gate`` (DR-SPAAM with its gate frozen at its
  initialisation; BatchNorm's statistics still follow the data). Their checkpoints say so in ``name``
  (``"DR-AM"``, ``"DR-SPAAM (frozen gate)"``), which :class:`detector.Detector`, ``crowdsim-eval`` and the
  bench show.

Every network is validated as the bench runs it (:func:`detector.train.diagnostics.stream_validate`: every
validation recording streamed scan by scan, the same scored scans and don't-care rule for every model),
with the gate's distance from its initialisation and the same-agent attention share logged per snapshot.

Checkpoints (:mod:`detector.runtime.checkpoint`, atomic writes): ``--out`` is rewritten every
``--checkpoint-every`` steps, at the end of every epoch, when ``--max-steps`` is reached and on
SIGINT/SIGTERM (after the step in flight), with the optimizer state, the RNG states and the position
in the epoch; ``--resume`` continues from it. The best validation AP0.5 so far is kept, model only
(loadable by :class:`detector.Detector` and the published code), in ``<out>.best.pt``
(``--half`` stores it in float16), and a final model-only copy in ``<out>.final.pt``.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import torch
from tqdm import tqdm

from detector.runtime.checkpoint import load_checkpoint, load_model_state, save_checkpoint
from detector.nets.cutout import CutoutConfig
from detector.runtime.modelfile import build_model, canonical_model_name
from detector.data.drow import list_recordings
from detector.data.samples import DrowSamples
from detector.train.torch_data import DrowTorchDataset, collate_samples
from detector.train.train_data import ChunkItems, SampleItems, collate_chunks, cut_windows, epoch_batches
from detector.train.sampling import NEAR_BEAMS, sample_cutouts, sampled_detection_loss, step_rng

__all__ = ["TrainArgs", "build_parser", "parse_args", "check_args", "check_paths", "output_paths", "train", "main",
           "lr_at", "DEFAULT_NUM_SCANS", "run_name", "MODEL_CHOICES", "recompute_gate_bn",
           "recompute_gate_bn_checkpoint"]

DEFAULT_NUM_SCANS = {"DR-SPAAM": 10, "DROW3": 1, "DROW": 5, "DR-AM": 10}
MODEL_CHOICES = ("DR-SPAAM", "DROW3", "DROW", "DR-AM")
# arguments that change the trajectory: a resumed run must use the same ones
_RESUME_FIXED = ("model", "num_scans", "scan_stride", "epochs", "batch_size", "crop_points", "precision",
                 "seed", "lr_start", "lr_end", "window_size", "flip_prob", "train_split", "init_from", "sequence",
                 "burn_in", "gate_lr_scale", "freeze_blocks", "freeze_steps", "freeze_gate", "lr_hold", "steps",
                 "gate_bn_batches", "sample_negatives", "near_beams", "chunk_strides")


PROG = "crowdsim-train"

#: the largest value of each size-like option, checked before the work (the message gives it)
LIMITS = {
    "--num-scans": 100,                 # T scans per sample (the paper: 5 for DROW, 10 for DR-SPAAM)
    "--scan-stride": 1_000,
    "--epochs": 1_000_000,
    "--batch-size": 4_096,              # samples held at once
    "--crop-points": 100_000,           # cutouts per sample (a scan has one per beam)
    "--workers": 256,                   # DataLoader processes
    "--checkpoint-every": 10**9,
    "--window-size": 1_001,             # DR-SPAAM's attention window, in cutouts
    "--seed": 2**63 - 1,                # torch.manual_seed's range
    "--sequence": 100_000,              # scans per chunk, held at once
    "--burn-in": 100_000,
    "--val-burn-in": 1_000_000,         # rows: crowdsim-generate's longest recording
    "--val-min-beams": 100_000,         # beams on one person: more than any scanner has
    "--gate-bn-batches": 100_000,
    "--steps": 10**9, "--freeze-steps": 10**9, "--val-every": 10**9, "--max-steps": 10**9,
    "--val-scans": 1_000_000,
    "--val-max-samples": 1_000_000,     # recordings
    "--sample-negatives": 100_000,      # cutouts per scan (a scan has one per beam)
    "--near-beams": 100_000,
}


def _opt(default: Any, help: str, **meta: Any) -> Any:
    """A :class:`TrainArgs` field: its default and the help of its command-line option (``--<name>``)."""
    return dataclasses.field(default=default, metadata={"help": help, **meta})


@dataclasses.dataclass(frozen=True)
class TrainArgs:
    """One training run, as ``crowdsim-train`` takes it: one command-line option per field (``--num-scans`` for
    ``num_scans``), its help and default written once, here (:func:`build_parser` reads them).

    Validated on construction: a bad value raises :class:`~detector.cli.UsageError` (a ValueError)
    naming the option and the value. The file system (data, checkpoints, output paths) is checked by
    :func:`check_paths`, which :func:`train` calls before it starts.
    """

    data_dir: str = _opt(None, "DROW-format dataset root (with train/ and optionally val/)", positional=True)
    model: str = _opt("DR-SPAAM", "DR-SPAAM, DROW3, DROW (T scans), or DR-AM (DR-SPAAM without spatial attention: "
                                  "window 1)")
    num_scans: int | None = _opt(None, "T scans per sample, the newest annotated (default: 10 DR-SPAAM, 5 DROW, "
                                       "1 DROW3)", type=int)
    scan_stride: int = _opt(1, "temporal stride between the T scans")
    out: str = _opt("checkpoints/model.pt", "checkpoint path (resume source); also <out>.best.pt and .final.pt")
    epochs: int = _opt(40, "epochs of the learning-rate schedule")
    batch_size: int = _opt(8, "annotated scans per optimizer step")
    crop_points: int = _opt(64, "contiguous cutouts per sample; 0: whole scans")
    precision: str = _opt("fp32", "fp32, or bf16 autocast (fast only with bf16 units or a GPU)",
                          choices=("fp32", "bf16"))
    device: str = _opt("cpu", "torch device: cpu or cuda")
    seed: int = _opt(0, "seed of the data order, augmentation, initialisation and dropout")
    resume: bool = _opt(False, "continue from --out if it exists")
    workers: int = _opt(0, "DataLoader worker processes")
    max_steps: int | None = _opt(None, "stop (with a checkpoint) after this many steps", type=int)
    checkpoint_every: int = _opt(500, "steps between checkpoints")
    lr_start: float = _opt(1e-3, "learning rate at the first step")
    lr_end: float = _opt(1e-6, "learning rate at the last step (exponential decay)")
    window_size: int = _opt(11, "DR-SPAAM attention window (paper: 11)")
    flip_prob: float = _opt(0.5, "left-right flip augmentation probability")
    train_split: str = _opt("train", "the split trained on")
    val_split: str = _opt("val", "validated each epoch when DATA_DIR/<split> exists")
    val_max_samples: int | None = _opt(None, "validate on the first N validation recordings only (0: no "
                                             "validation; default: all)", type=int)
    half: bool = _opt(False, "store the model-only .best/.final copies in float16")
    progress: bool = _opt(True, "no tqdm progress bar", option="--no-progress")
    init_from: str | None = _opt(None, "start from these weights (a fresh optimizer and schedule: fine-tuning, "
                                       "warm starts)", type=str, metavar="CKPT")
    steps: int | None = _opt(None, "the run's length in optimizer steps, which the schedule spans (default: "
                                   "--epochs passes over the data)", type=int)
    lr_hold: float = _opt(0.0, "fraction of the steps at --lr-start before the exponential decay")
    gate_lr_scale: float = _opt(1.0, "the attention gate's learning rate relative to the backbone's")
    freeze_blocks: int = _opt(0, "freeze the backbone's first K conv blocks (0-4; BatchNorm statistics kept)")
    freeze_steps: int | None = _opt(None, "steps the --freeze-blocks stay frozen (default: the whole run)", type=int)
    freeze_gate: bool = _opt(False, "ablation: DR-SPAAM's gate frozen at its initialisation")
    sequence: int = _opt(0, "sequence training: chunks of L consecutive scans streamed as at inference, the loss on "
                            "each annotated scan after --burn-in (0: the published samples)")
    burn_in: int = _opt(2, "with --sequence: scans at the start of each chunk without a loss")
    chunk_strides: str = _opt("1", "with --sequence: each chunk's scans lie s apart, s drawn per chunk from these "
                                   "strides (comma-separated; a recipe change, marked in the checkpoint; default 1: "
                                   "consecutive scans, so that the bench's stride test stays the paper's experiment)")
    val_every: int | None = _opt(None, "validation snapshots every N steps and at step 0 (default: each epoch's "
                                       "end)", type=int)
    val_scans: int | None = _opt(None, "streamed validation: at most this many scans of each recording (default: "
                                       "all)", type=int)
    val_burn_in: int = _opt(10, "streamed validation: scans of each recording fed before the first scored one")
    val_strides: str = _opt("1", "streamed validation at these strides (comma-separated, 1 first): stride 1 "
                                 "selects the snapshot, the others are logged beside it (s<k>_val_ap_0_5, ...), "
                                 "as the bench's --stride streams them")
    val_min_beams: int = _opt(0, "streamed validation: persons hit by fewer beams (per the sidecar) are don't-care, "
                                 "as in crowdsim-bench --min-beams (0: everyone counts, the plain DROW rule)")
    gate_bn_batches: int = _opt(0, "DR-SPAAM: before every validation snapshot, re-estimate the attention gate's "
                                   "BatchNorm statistics with dropout off on N fixed training batches (0: off, the "
                                   "published running averages)")
    sample_negatives: int = _opt(0, "per scan only the positive and near-positive cutouts and N of the other "
                                    "negatives run (DROW3 / DROW: the whole network; DR-SPAAM / DR-AM with "
                                    "--sequence: blocks 3-4 and the heads, after the memory has seen every "
                                    "cutout), reweighted so that the loss's expectation is the full scan's "
                                    "(detector.train.sampling; 0: every cutout)", metavar="N")
    near_beams: int = _opt(NEAR_BEAMS, "with --sample-negatives: the negatives within this many beams of a positive "
                                       "are always kept", metavar="K")

    def __post_init__(self) -> None:
        from detector.cli import UsageError

        key = str(self.model).upper().replace("_", "").replace("-", "").replace(" ", "")
        try:
            model = "DR-AM" if key == "DRAM" else canonical_model_name(self.model)
        except ValueError:
            raise UsageError(f"--model = {self.model!r}: must be one of {', '.join(MODEL_CHOICES)}") from None
        object.__setattr__(self, "model", model)
        if model == "DR-AM":
            object.__setattr__(self, "window_size", 1)
        if self.num_scans is None:
            object.__setattr__(self, "num_scans", DEFAULT_NUM_SCANS[model])
        check_args(self)


def build_parser() -> argparse.ArgumentParser:
    """The command line of :class:`TrainArgs`: one option per field, with the field's default and help."""
    from detector.cli import ArgumentParser

    p = ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0].replace("``", ""))
    for f in dataclasses.fields(TrainArgs):
        m = f.metadata
        if m.get("positional"):
            p.add_argument(f.name, help=m["help"])
        elif isinstance(f.default, bool):
            p.add_argument(m.get("option", "--" + f.name.replace("_", "-")), dest=f.name, help=m["help"],
                           action="store_false" if f.default else "store_true")
        else:
            p.add_argument(m.get("option", "--" + f.name.replace("_", "-")), dest=f.name, default=f.default,
                           type=m.get("type", type(f.default)), choices=m.get("choices"), metavar=m.get("metavar"),
                           help=m["help"])
    return p


def parse_args(argv: Sequence[str] | None = None) -> TrainArgs:
    """The command line as a validated :class:`TrainArgs` (the file system is :func:`check_paths`'s).

    Raises:
        UsageError: a bad option or value, naming it.
    """
    return TrainArgs(**vars(build_parser().parse_args(argv)))


def check_args(a: TrainArgs) -> None:
    """Every value of ``a`` in range (see :class:`TrainArgs`); raises UsageError naming the option."""
    from detector.cli import UsageError, check_int, check_number
    from detector.runtime.detector import parse_device

    def opt(name: str) -> str:
        return "--" + name.replace("_", "-")

    for name, low in (("num_scans", 1), ("scan_stride", 1), ("epochs", 1), ("batch_size", 1), ("crop_points", 0),
                      ("workers", 0), ("checkpoint_every", 1), ("window_size", 1), ("seed", 0), ("sequence", 0),
                      ("burn_in", 0), ("val_burn_in", 0), ("val_min_beams", 0), ("gate_bn_batches", 0)):
        check_int(opt(name), getattr(a, name), lo=low, hi=LIMITS.get(opt(name)))
    check_int("--freeze-blocks", a.freeze_blocks, lo=0, hi=4)
    for name in ("steps", "freeze_steps", "val_every", "val_scans"):
        if getattr(a, name) is not None:
            check_int(opt(name), getattr(a, name), lo=1, hi=LIMITS.get(opt(name)))
    if check_number("--lr-hold", a.lr_hold, lo=0.0, hi=1.0) == 1.0:
        raise UsageError("--lr-hold = 1.0: must be below 1 (the run must decay at some point)")
    check_number("--gate-lr-scale", a.gate_lr_scale, lo=0.0)
    spaam = a.model in ("DR-SPAAM", "DR-AM")
    if a.freeze_gate and not spaam:
        raise UsageError(f"--freeze-gate: {a.model} has no attention gate")
    if a.gate_bn_batches and not spaam:
        raise UsageError(f"--gate-bn-batches = {a.gate_bn_batches}: {a.model} has no attention gate")
    if a.model == "DR-AM" and a.window_size != 1:
        raise UsageError(f"--window-size = {a.window_size}: DR-AM attends to the same beam only (window 1)")
    if a.sequence:
        if a.model == "DROW":
            raise UsageError(f"--sequence = {a.sequence}: DROW places every scan's cutouts by the newest scan, so its "
                             "scans cannot be streamed; use DR-SPAAM, DR-AM or DROW3")
        if a.burn_in >= a.sequence:
            raise UsageError(f"--burn-in = {a.burn_in}: must be smaller than --sequence = {a.sequence}")
        if a.scan_stride != 1:
            raise UsageError(f"--scan-stride = {a.scan_stride}: sequence training streams consecutive scans (stride 1)")
    try:
        strides = [int(v) for v in str(a.val_strides).split(",")]
    except ValueError:
        strides = []
    if not strides or strides[0] != 1 or any(not 1 <= v <= 100 for v in strides) or len(set(strides)) < len(strides):
        raise UsageError(f"--val-strides = {a.val_strides}: distinct integers in 1-100, comma-separated, 1 first "
                         "(stride 1 selects the snapshot)")
    try:
        chunk = [int(v) for v in str(a.chunk_strides).split(",")]
    except ValueError:
        chunk = []
    if not chunk or any(not 1 <= v <= 100 for v in chunk) or len(set(chunk)) < len(chunk):
        raise UsageError(f"--chunk-strides = {a.chunk_strides}: distinct integers in 1-100, comma-separated")
    if chunk != [1] and not a.sequence:
        raise UsageError(f"--chunk-strides = {a.chunk_strides}: needs --sequence (chunks to draw strides for)")
    check_int("--sample-negatives", a.sample_negatives, lo=0, hi=LIMITS["--sample-negatives"])
    check_int("--near-beams", a.near_beams, lo=0, hi=LIMITS["--near-beams"])
    if a.sample_negatives and spaam and not a.sequence:
        raise UsageError(f"--sample-negatives = {a.sample_negatives}: {a.model}'s attention needs every cutout of "
                         "every scan of a sample; sample its cutouts with --sequence (blocks 3-4 on the kept ones)")
    if a.sample_negatives and a.sequence and not spaam:
        raise UsageError(f"--sample-negatives = {a.sample_negatives} with --sequence = {a.sequence}: a stateless "
                         "network gains nothing from chunks; drop --sequence (every annotated scan is a sample)")
    if a.model == "DROW3" and a.num_scans != 1:
        raise UsageError(f"--num-scans = {a.num_scans}: DROW3 is the single-scan model; use --model DROW for T > 1")
    if a.val_max_samples is not None:
        check_int("--val-max-samples", a.val_max_samples, lo=0, hi=LIMITS["--val-max-samples"])
    if a.max_steps is not None:
        check_int("--max-steps", a.max_steps, lo=1, hi=LIMITS["--max-steps"])
    lr_start = check_number("--lr-start", a.lr_start, lo=0.0, lo_open=True)
    check_number("--lr-end", a.lr_end, lo=0.0, hi=lr_start, lo_open=True)
    check_number("--flip-prob", a.flip_prob, lo=0.0, hi=1.0)
    if a.precision not in ("fp32", "bf16"):
        raise UsageError(f"--precision = {a.precision!r}: must be fp32 or bf16")
    try:
        parse_device(a.device)
    except ValueError as e:
        raise UsageError(f"--device = {a.device!r}: {e}") from None
    for name in ("data_dir", "out", "train_split", "val_split"):
        if not isinstance(getattr(a, name), str) or not getattr(a, name):
            raise UsageError(f"{opt(name) if name != 'data_dir' else 'DATA_DIR'} = {getattr(a, name)!r}: "
                             "must be a non-empty path or name")


def output_paths(a: TrainArgs) -> tuple[Path, Path, Path]:
    """``--out``, its best-validation copy ``<stem>.best.pt`` and its final copy ``<stem>.final.pt``."""
    out = Path(a.out)
    return out, out.with_name(out.stem + ".best.pt"), out.with_name(out.stem + ".final.pt")


def check_paths(a: TrainArgs) -> None:
    """The file system before training starts: the data set, the checkpoint to start from, every output path.

    An existing ``--out`` is only ever continued (``--resume``), never overwritten: a checkpoint there
    without ``--resume``, or a file that is not a checkpoint, is refused. So are its best and final copies: an
    earlier run's are replaced only by a ``--resume``d run, a file crowdsim-train did not write never is. No
    output may be ``--init-from`` or lie inside DATA_DIR.

    Raises:
        UsageError: naming the option and the path. DatasetError: an unfinished or damaged generated data set.
    """
    from detector.cli import UsageError, check_input_file, check_not_input, check_output_file, check_replaceable
    from detector.runtime.checkpoint import CheckpointError
    from detector.data.manifest import check_dataset

    root = Path(a.data_dir)
    if not root.is_dir():
        raise UsageError(f"DATA_DIR = {a.data_dir!r}: no such folder")
    # first: an unfinished or damaged generated data set says what is missing
    check_dataset(root, [a.train_split] + ([a.val_split] if a.val_max_samples != 0 else []))
    if not (root / a.train_split).is_dir() or not list_recordings(root / a.train_split):
        raise UsageError(f"--train-split = {a.train_split!r}: no recordings (*.bag.csv) in {root / a.train_split}")
    if a.init_from is not None:
        check_input_file("--init-from", a.init_from)
    out, best, final = output_paths(a)
    for what, path in (("--out", out), ("--out's best copy", best), ("--out's final copy", final)):
        check_output_file(what, path)
        check_not_input(what, path, [a.init_from] if a.init_from is not None else [], folders=[root])
    if out.exists() and not a.resume:
        try:
            load_checkpoint(out)
            what = "holds a checkpoint"
        except CheckpointError as e:
            what = f"exists and is not a readable checkpoint ({str(e).split(': ', 1)[-1]})"
        raise UsageError(f"--out = {str(out)!r}: {what}; it is not overwritten: --resume continues a checkpoint, "
                         "or choose another --out")
    for what, path in (("--out's best copy", best), ("--out's final copy", final)):
        try:
            check_replaceable(what, path, force=a.resume, ours=_written_by_train, prog=PROG)
        except UsageError as e:
            raise UsageError(str(e).replace("--force replaces it", "--resume continues its run, or choose "
                                                                   "another --out")) from None


def _written_by_train(path: Path) -> bool:
    """Whether ``path`` is a checkpoint crowdsim-train wrote (its metadata holds the run's arguments)."""
    ck = load_checkpoint(path)
    return ck.get("format") is not None and isinstance(ck.get("args"), dict)


def lr_at(step: int, total_steps: int, lr_start: float, lr_end: float, hold: float = 0.0) -> float:
    """``lr_start`` for the first ``hold`` fraction of the steps ``H = int(hold * total_steps)``, then the
    exponential decay from ``lr_start`` at step ``H`` to ``lr_end`` at the last step ``total_steps - 1``
    (``hold = 0``: the published schedule, decaying from step 0)."""
    held = int(hold * total_steps)
    if step < held:
        return lr_start
    progress = (step - held) / max(total_steps - 1 - held, 1)
    return lr_start * (lr_end / lr_start) ** min(progress, 1.0)


def run_name(args: TrainArgs) -> str:
    """The name a run's checkpoints carry (``name`` in their metadata), shown by the Detector and the bench."""
    if args.model == "DROW":
        return f"DROW (T={args.num_scans})"
    return (args.model + (" (frozen gate)" if args.freeze_gate else "")
            + (f" (chunk strides {args.chunk_strides})" if args.chunk_strides != "1" else ""))


def architecture(args: TrainArgs) -> str:
    """The network a run trains: DR-AM is DR-SPAAM with a window of 1."""
    return "DR-SPAAM" if args.model == "DR-AM" else args.model


def forward(net: torch.nn.Module, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(logits (B, N, 1), offsets (B, N, 2)); DR-SPAAM runs its T frames as one fresh sequence."""
    out = net(x)
    return out[0], out[1]


def autocast(device: torch.device, precision: str):
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


def rng_state(device: torch.device) -> dict[str, Any]:
    st: dict[str, Any] = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def set_rng_state(st: dict[str, Any], device: torch.device) -> None:
    torch.set_rng_state(st["torch"])
    if device.type == "cuda" and st.get("cuda") is not None:
        torch.cuda.set_rng_state_all(st["cuda"])


@torch.no_grad()
def _freeze(net: torch.nn.Module, args: TrainArgs, step: int) -> None:
    """The run's frozen parts at ``step``: no gradient, and BatchNorm of frozen backbone blocks in eval mode
    (its statistics kept); call after every ``net.train()``."""
    frozen = args.freeze_blocks if (args.freeze_steps is None or step < args.freeze_steps) else 0
    for i in range(1, 5):
        block = getattr(net, f"conv_block_{i}")
        block.requires_grad_(i > frozen)
        if i <= frozen and net.training:
            block.eval()
        elif net.training:
            block.train()
    if args.freeze_gate:
        net.gate.requires_grad_(False)     # BatchNorm's statistics still follow the data (train mode)


def _param_groups(net: torch.nn.Module, args: TrainArgs) -> list[dict]:
    """Adam's groups: the backbone, and the attention gate at ``--gate-lr-scale`` times its rate."""
    gate = [p for k, p in net.named_parameters() if k.startswith("gate.")]
    rest = [p for k, p in net.named_parameters() if not k.startswith("gate.")]
    groups = [{"params": rest, "lr_scale": 1.0, "name": "backbone"}]
    if gate:
        groups.append({"params": gate, "lr_scale": float(args.gate_lr_scale), "name": "gate"})
    return groups


def _warm_start(net: torch.nn.Module, args: TrainArgs, train_set: dict) -> None:
    """``--init-from``: the weights of another run or the published files.

    From a DROW3 or DROW (T) file the function-preserving map of :mod:`detector.train.warmstart` is applied
    (recorded as ``train_set["init_map"]``): DROW (T') gets block 3's first weight times ``T / T'``, so that on
    ``T'`` identical scans it computes what the source does; DR-SPAAM gets the backbone (rescaled to one scan) and
    keeps its own fresh, seeded gate (``init_fresh``), so that on the first scan of a stream it is the source. A
    file without a model name and without gate keys is taken as DROW3 (T=1), as :class:`detector.Detector` takes
    it."""
    from detector.runtime.checkpoint import CheckpointError
    from detector.train.warmstart import FUSION_KEY, dr_spaam_from_drow, rescale_fusion

    src = load_checkpoint(args.init_from)
    state = src["model_state"]
    src_model = canonical_model_name(src["model"]) if src.get("model") else None
    if src_model is None and not any(k.startswith("gate.") for k in state):
        src_model = "DROW3"
    src_scans = None
    if src_model in ("DROW3", "DROW"):
        src_scans = int((src.get("model_config") or {}).get("num_scans", 5)) if src_model == "DROW" else 1
    src_name = "DROW3" if src_scans == 1 else f"DROW (T={src_scans})"
    fresh, init_map = [], None
    if src_scans is not None and architecture(args) == "DR-SPAAM":
        try:
            state = dr_spaam_from_drow(state, net.state_dict(), src_scans)
        except ValueError as e:
            raise CheckpointError(f"checkpoint {args.init_from}: {e}") from None
        fresh = [k for k in state if k.startswith("gate.")]
        init_map = (f"{src_name} -> {run_name(args)}: backbone copied"
                    + (f", {FUSION_KEY} x {src_scans}/1" if src_scans != 1 else "") + ", gate fresh")
    elif src_scans is not None:
        scans = args.num_scans if args.model == "DROW" else 1
        if scans != src_scans and FUSION_KEY in state:
            state = rescale_fusion(state, src_scans, scans)
            init_map = f"{src_name} -> {run_name(args)}: {FUSION_KEY} x {src_scans}/{scans}"
    load_model_state(net, state, args.init_from)
    train_set["init_from"] = Path(args.init_from).name
    if init_map is not None:
        train_set["init_map"] = init_map
    if fresh:
        train_set["init_fresh"] = sorted({k.split(".")[0] for k in fresh})
    print(f"{PROG}: initialised from {args.init_from} ({src.get('model') or 'published'} weights"
          + (f", step {src['global_step']}" if src.get("global_step") is not None else "")
          + (f"; {init_map}" if init_map else "")
          + (f"; kept fresh: {', '.join(train_set['init_fresh'])}" if fresh and not init_map else "") + ")",
          file=sys.stderr)


class _Data:
    """The run's training items, loader settings and validation data (see :func:`_build_data`)."""

    def __init__(self, items, collate, val, supervised_per_item: int, num_recordings: int,
                 cutout: CutoutConfig) -> None:
        self.items, self.collate, self.val = items, collate, val
        self.supervised_per_item, self.num_recordings = supervised_per_item, num_recordings
        self.cutout = cutout            # the network's cutout, for training and validation alike


def _cutout(args: TrainArgs) -> CutoutConfig:
    """The network's cutout: DROW (T > 1) places every scan's windows by the newest scan (not fixed)."""
    return CutoutConfig(fixed=args.model != "DROW")


def _build_data(args: TrainArgs, root: Path, cutout: CutoutConfig) -> _Data:
    """Training items (published samples, or chunks with ``--sequence``) and the validation data: whole
    recordings to stream, for every model. Every recording is read now: a malformed line fails here,
    naming its file, not an hour into an epoch."""
    from detector.train.diagnostics import check_beam_counts, read_validation

    if args.sequence:
        samples = DrowSamples(root, args.train_split, num_scans=1, all_scans=True)
        samples.read_all(keep=args.workers == 0)
        items = ChunkItems(samples, cutout, length=args.sequence, burn_in=args.burn_in, seed=args.seed,
                           crop_points=args.crop_points, flip_prob=args.flip_prob,
                           strides=chunk_strides(args))
        if len(items) == 0:
            raise ValueError(f"{root / args.train_split}: no recording has --sequence = {args.sequence} scans")
        data = _Data(items, collate_chunks, None, args.sequence - args.burn_in, len(samples.paths), cutout)
    else:
        samples = DrowSamples(root, args.train_split, num_scans=args.num_scans, stride=args.scan_stride)
        if len(samples) == 0:
            raise ValueError(f"no annotated scans in {root / args.train_split}")
        samples.read_all(keep=args.workers == 0)
        items = SampleItems(DrowTorchDataset(samples, cutout), args.seed, args.crop_points, args.flip_prob)
        data = _Data(items, collate_samples, None, 1, len(samples.paths), cutout)
    if args.val_max_samples != 0 and (root / args.val_split).is_dir() and list_recordings(root / args.val_split):
        data.val = read_validation(root, args.val_split)[:args.val_max_samples]
        # the don't-care rule asked for is applied or refused now, never dropped at the first snapshot
        check_beam_counts(data.val, args.val_min_beams, "--val-min-beams")
    return data


def chunk_strides(args: TrainArgs) -> tuple[int, ...]:
    """``--chunk-strides`` as integers (checked by :func:`check_args`)."""
    return tuple(int(v) for v in args.chunk_strides.split(","))


def val_strides(args: TrainArgs) -> tuple[int, ...]:
    """``--val-strides`` as integers (checked by :func:`check_args`)."""
    return tuple(int(v) for v in args.val_strides.split(","))


def _run_validation(net, data: _Data, args: TrainArgs, device, gate_init) -> tuple[dict[str, Any], float]:
    """One validation snapshot: AP0.3 / AP0.5, and for DR-SPAAM the gate's distance and attention share."""
    from detector.train.diagnostics import gate_distance, stream_validate

    t0 = time.perf_counter()
    rec: dict[str, Any] = {}
    for stride in val_strides(args):
        res = stream_validate(net, data.val, device, args.precision, burn_in=args.val_burn_in,
                              max_scans=args.val_scans, min_beams=args.val_min_beams,
                              num_scans=args.num_scans if args.model == "DROW" else 1, scan_stride=args.scan_stride,
                              cutout=data.cutout, stride=stride)
        pre = "" if stride == 1 else f"s{stride}_"
        rec.update({f"{pre}val_ap_0_3": res["0.3"]["ap"], f"{pre}val_ap_0_5": res["0.5"]["ap"]})
        for k in ("scored", "dont_care", "attention_share", "uniform_share", "template_distance"):
            if k in res:
                rec[pre + k] = res[k]
    dist = gate_distance(net, gate_init) if gate_init else None
    if dist is not None:
        rec["gate_distance"], rec["gate_cosine"] = dist["relative"], dist["cosine"]
    return rec, time.perf_counter() - t0     # the time is printed, not logged: the log is reproducible


#: the data order of ``--gate-bn-batches``: an epoch no run reaches, so that the batches (their crops and
#: flips) are fixed by the seed alone, the same at every snapshot
_BN_EPOCH = 1_000_000


def _bn_batches(data: _Data, args: TrainArgs):
    """The ``--gate-bn-batches`` batches of training items, the same at every snapshot."""
    keys = epoch_batches(len(data.items), args.batch_size, args.seed, _BN_EPOCH)[:args.gate_bn_batches]
    # its own generator: the loader would otherwise draw its base seed from torch's global RNG (dropout's)
    return torch.utils.data.DataLoader(data.items, batch_sampler=keys, num_workers=0, collate_fn=data.collate,
                                       generator=torch.Generator().manual_seed(args.seed))


@torch.no_grad()
def recompute_gate_bn(net: torch.nn.Module, batches, device, sequence: bool) -> int:
    """Re-estimate DR-SPAAM's attention-gate BatchNorm statistics as the gate sees its inputs at inference.

    In training the gate embeds block 2's features after dropout (p = 0.5, rescaled by 2), so its running
    mean and variance are those of dropped-out features; at inference dropout is off and the features'
    variance is smaller, which puts the attention logits on another scale than the one the gate was
    trained at. This replaces the gate's running averages by the plain average (BatchNorm's cumulative
    mode) of the batch statistics over ``batches`` with the rest of the network as at inference: dropout
    off, every other BatchNorm on its running averages, the frames of a chunk (``sequence``) or of a
    sample streamed with the template carried over. Training-mode passes never read running averages, so
    a run that calls this at its snapshots trains exactly as one that does not.

    Args:
        net: a :class:`~detector.nets.models.DrSpaam`; left in eval mode.
        batches: training batches (``{"input": (B, N, T, M), ...}``, chunks when ``sequence``).

    Returns:
        The number of BatchNorm batches averaged (per frame after the first: the new features' map and
        the templates' map, each ``B N`` cutouts).
    """
    bns = [m for m in net.gate.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    fast, gate_fast, momenta = net.use_fast_path, net.gate.use_fast_path, [bn.momentum for bn in bns]
    net.eval()
    # the module path: BatchNorm as a layer, not folded into the weights (forward_frames leaves the gate's
    # flag as it finds it)
    net.use_fast_path = net.gate.use_fast_path = False
    try:
        for bn in bns:
            bn.reset_running_stats()
            bn.momentum = None          # cumulative average over every batch
            bn.train()
        for batch in batches:
            x = batch["input"].to(device).float()
            net.forward_frames(x) if sequence else forward(net, x)
    finally:
        for bn, m in zip(bns, momenta):
            bn.momentum = m
        net.eval()
        net.use_fast_path, net.gate.use_fast_path = fast, gate_fast
        net.clear_fast_cache()          # the folded weights of the fast path hold the old statistics
    return int(bns[0].num_batches_tracked) if bns else 0


def recompute_gate_bn_checkpoint(src: str | os.PathLike, dst: str | os.PathLike, num_batches: int,
                                 data_dir: str | os.PathLike | None = None) -> int:
    """:func:`recompute_gate_bn` on a finished run's checkpoint ``src``, written to ``dst`` (``name`` + " + gate
    BN"): the run's own ``--gate-bn-batches num_batches`` batches (its data, seed and batch size, from its
    metadata; ``data_dir`` where the data has moved), so ``dst`` equals the snapshot at the same step of a
    run with the option on. Returns the number of BatchNorm batches averaged."""
    ck = load_checkpoint(src)
    fields = {f.name for f in dataclasses.fields(TrainArgs)}
    a = {k: v for k, v in (ck.get("args") or {}).items() if k in fields}
    if not a:
        raise ValueError(f"{src}: no training arguments in its metadata (not written by {PROG})")
    args = TrainArgs(**{**a, "gate_bn_batches": num_batches,
                        **({"data_dir": str(data_dir)} if data_dir is not None else {})})
    data = _build_data(args, Path(args.data_dir), _cutout(args))
    net = build_model(architecture(args), window_size=args.window_size)
    load_model_state(net, {k: v.float() for k, v in ck["model_state"].items()}, src)
    maps = recompute_gate_bn(net, _bn_batches(data, args), "cpu", sequence=bool(args.sequence))
    keys = ("model", "model_config", "epoch", "global_step", "seed", "train_set", "best_val_ap", "scheduler_state")
    extra = {k: v for k, v in ck.items() if k not in set(keys) | {"model_state", "format", "optimizer_state",
                                                                   "rng_state", "half"}}
    extra.update(name=f"{ck.get('name') or run_name(args)} + gate BN", gate_bn_maps=maps)
    save_checkpoint(dst, net.state_dict(), **{k: ck.get(k) for k in keys}, half=bool(ck.get("half")), extra=extra)
    return maps


def _step_loss(net, batch: dict, args: TrainArgs, device, step: int = 0
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """Forward and loss of one batch: ``(loss, cls_loss, reg_loss, supervised scans)``; with ``--sample-negatives``
    only the cutouts drawn for optimizer step ``step`` run (:mod:`detector.train.sampling`)."""
    x = batch["input"].to(device, non_blocking=True)
    target_cls = batch["target_cls"].to(device, non_blocking=True)
    target_reg = batch["target_reg"].to(device, non_blocking=True)
    sample = None
    if args.sequence:
        B, L, N = target_cls.shape
        target_cls, target_reg = target_cls.reshape(B * L, N), target_reg.reshape(B * L, N, 2)
    if args.sample_negatives:
        # chunks: the draw over the B x L scans (burn-in scans carry -1 labels, so none of theirs is kept)
        sample = sample_cutouts(target_cls, args.sample_negatives, step_rng(args.seed, step), args.near_beams)
    with autocast(device, args.precision):
        if args.sequence and sample is not None:
            select = sample.batch * N + sample.point                      # rows b L + t of (B L, N)
            logits, reg, _ = net.forward_frames(x, select=select)         # (1, K, 1), (1, K, 2)
            supervised = int(batch["supervised"].sum())
        elif args.sequence:
            logits, reg, _ = net.forward_frames(x)                       # (B, L, N, 1), (B, L, N, 2)
            logits, reg = logits.reshape(B * L, N, 1), reg.reshape(B * L, N, 2)
            supervised = int(batch["supervised"].sum())
        else:
            logits, reg = forward(net, x if sample is None else sample.take(x))
            supervised = int(x.shape[0])
    if sample is not None:
        loss, cls_loss, reg_loss = sampled_detection_loss(logits.float(), reg.float(), target_cls, target_reg, sample)
    else:
        loss, cls_loss, reg_loss = detection_loss(logits.float(), reg.float(), target_cls, target_reg)
    return loss, cls_loss, reg_loss, supervised


@dataclasses.dataclass(frozen=True)
class _Run:
    """What a run fixes before its first step and every stage of the loop reads."""

    args: TrainArgs
    device: torch.device
    data: _Data
    net: torch.nn.Module
    opt: torch.optim.Optimizer
    model_config: dict[str, Any]
    train_set: dict[str, Any]
    steps_per_epoch: int
    total_steps: int
    num_epochs: int
    out: Path
    best_path: Path
    final_path: Path


@dataclasses.dataclass
class _Progress:
    """Where a run stands: the position and selection log that a checkpoint holds and ``--resume`` restores,
    then what this invocation alone has seen (its return value)."""

    gate_init: dict[str, torch.Tensor]
    epoch: int = 0
    epoch_step: int = 0
    global_step: int = 0
    best_ap: float | None = None
    history: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    # the best snapshot's weights: the finished run rewrites <out>.best.pt with the complete selection log
    best_state: dict[str, torch.Tensor] | None = None
    losses: list[float] = dataclasses.field(default_factory=list)
    supervised_total: int = 0
    # the supervised scans of the whole run so far, every invocation (saved, and restored by --resume)
    supervised_run: int = 0
    train_seconds: float = 0.0
    status: str = "finished"


class _StopRequest:
    """A stop request (Ctrl-C, SIGTERM) finishes the step in flight, checkpoints and returns."""

    def __init__(self) -> None:
        self.requested = False
        self._main_pid = os.getpid()
        self._previous: dict = {}

    def _handle(self, signum, frame) -> None:  # noqa: ARG002
        if os.getpid() != self._main_pid:     # a forked DataLoader worker: keep serving, the main process stops
            return
        if self.requested:                    # a second Ctrl-C: give up at once (last checkpoint stays)
            raise KeyboardInterrupt
        self.requested = True
        print(f"{PROG}: stopping after this step (again to abort)", file=sys.stderr)

    def install(self) -> None:
        if hasattr(signal, "SIGTERM") and _in_main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._previous[s] = signal.signal(s, self._handle)

    def restore(self) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)


def _prepare(args: TrainArgs) -> torch.device:
    """The checks, then determinism and the seed, before anything draws from torch's RNG."""
    check_args(args)
    check_paths(args)
    device = torch.device(args.device)
    if device.type == "cuda":
        torch.backends.cudnn.deterministic = True
        torch.backends.cudnn.benchmark = False
    torch.manual_seed(args.seed)
    if args.precision == "bf16" and device.type == "cpu":
        from detector.nets.models import cpu_has_bf16

        if not cpu_has_bf16():
            print("crowdsim-train: note: this CPU has no bf16 units (AVX512-BF16 / AMX); bf16 autocast is "
                  "emulated and slower than fp32 here", file=sys.stderr)
    return device


def _train_set(args: TrainArgs, root: Path, data: _Data) -> dict[str, Any]:
    """The ``train_set`` metadata of the run's checkpoints: what it was trained on."""
    train_set = {"root": str(root.resolve()), "split": args.train_split, "num_items": len(data.items),
                 "num_samples": len(data.items) * data.supervised_per_item,
                 "recordings": [p.name[: -len(".bag.csv")] for p in data.items.samples.paths]
                 if hasattr(data.items, "samples") else None,
                 "num_scans": args.num_scans, "scan_stride": args.scan_stride,
                 "sequence": args.sequence or None,
                 "chunk_strides": list(chunk_strides(args)) if args.sequence else None}
    if train_set["recordings"] is None:
        train_set["recordings"] = [p.name[: -len(".bag.csv")] for p in data.items.base.samples.paths]
    return train_set


def _build_run(args: TrainArgs, device: torch.device) -> _Run:
    """The data (every recording read now), the schedule's length, the network (with ``--init-from``'s weights)
    and Adam; the data first, as the network's initialisation draws from the seeded RNG."""
    root = Path(args.data_dir)
    data = _build_data(args, root, _cutout(args))
    steps_per_epoch = math.ceil(len(data.items) / args.batch_size)
    total_steps = args.steps if args.steps is not None else args.epochs * steps_per_epoch
    train_set = _train_set(args, root, data)
    net = build_model(architecture(args), window_size=args.window_size).to(device)
    opt = torch.optim.Adam(_param_groups(net, args), lr=args.lr_start, amsgrad=True)
    model_config = {"num_scans": args.num_scans if args.model == "DROW" else 1, "window_size": args.window_size,
                    "dropout": 0.5, "cutout": dataclasses.asdict(data.cutout)}
    if args.init_from is not None:
        _warm_start(net, args, train_set)
    out, best_path, final_path = output_paths(args)
    return _Run(args=args, device=device, data=data, net=net, opt=opt, model_config=model_config,
                train_set=train_set, steps_per_epoch=steps_per_epoch, total_steps=total_steps,
                num_epochs=math.ceil(total_steps / steps_per_epoch), out=out, best_path=best_path,
                final_path=final_path)


def _supervised_at(st: _Progress, step: int) -> int | None:
    """The supervised scans at snapshot ``step`` (its log record), for the files saved with another step's weights."""
    return next((h.get("supervised_scans") for h in st.history if h.get("global_step") == step), None)


def _resume(run: _Run, st: _Progress) -> None:
    """``--resume``: the weights, Adam's state, the RNG states and the position saved in ``--out``; refused where
    it was trained with other trajectory settings (``_RESUME_FIXED``) or holds no optimizer / RNG state."""
    args, out = run.args, run.out
    ck = load_checkpoint(out)
    old = ck.get("args") or {}
    # a setting the checkpoint predates had its default then
    defaults = {f.name: f.default for f in dataclasses.fields(TrainArgs)}
    diff = {k: (old.get(k, defaults[k]), getattr(args, k)) for k in _RESUME_FIXED
            if old.get(k, defaults[k]) != getattr(args, k)}
    if diff:
        raise ValueError(f"--resume: {out} was trained with other settings (checkpoint vs now): {diff}")
    if ck.get("optimizer_state") is None or ck.get("rng_state") is None:
        raise ValueError(f"--resume: {out} has no optimizer / RNG state (a model-only file?)")
    load_model_state(run.net, ck["model_state"], out)
    run.opt.load_state_dict(ck["optimizer_state"])
    set_rng_state(ck["rng_state"], run.device)
    st.epoch, st.epoch_step, st.global_step = ck["epoch"], ck["epoch_step"], ck["global_step"]
    st.best_ap, st.history = ck["best_val_ap"], list(ck.get("history") or [])
    st.supervised_run = int(ck.get("supervised_scans") or 0)
    if ck.get("gate_init"):
        st.gate_init = {k: v.float() for k, v in ck["gate_init"].items()}
    if run.best_path.is_file():
        st.best_state = load_checkpoint(run.best_path)["model_state"]
    print(f"{PROG}: resumed {out} at epoch {st.epoch}, step {st.global_step}/{run.total_steps}", file=sys.stderr)


def _announce(run: _Run) -> None:
    from detector.cli import torch_summary

    args, data = run.args, run.data
    root = Path(args.data_dir)
    cut = cut_windows(args.crop_points, 450, args.window_size) if architecture(args) == "DR-SPAAM" else 0.0
    detail = (f"sequences of {args.sequence} scans, burn-in {args.burn_in}"
              + (f", chunk strides {args.chunk_strides}" if args.chunk_strides != "1" else "") if args.sequence
              else f"T={args.num_scans}")
    name = run_name(args)
    print(f"{PROG}: {name}" + (f" ({detail})" if detail not in name else "")
          + f" in {args.precision} on {torch_summary(run.device)}; {root / args.train_split}: {data.num_recordings} "
          f"recordings, {len(data.items)} items"
          + (f"; crops of {args.crop_points} cut {100 * cut:.1f} % of the attention windows" if cut else "")
          + (f"; per scan the positives, the negatives within {args.near_beams} beams of one and "
             f"{args.sample_negatives} others run (sampled loss)" if args.sample_negatives else "")
          + (f"; validating on {root / args.val_split}" if data.val is not None else "; no validation")
          + f"; {run.steps_per_epoch} steps/epoch, {run.total_steps} steps -> {run.out}", file=sys.stderr)


def _selected_step(st: _Progress) -> int | None:
    """The step of the snapshot the selection rule kept (the first with the best AP0.5)."""
    return next((h["global_step"] for h in st.history if h.get("val_ap_0_5") == st.best_ap), None)


def _save(run: _Run, st: _Progress, path: Path | None = None, model_only: bool = False, half: bool = False,
          state=None, step=None) -> None:
    """The run as it stands to ``path`` (default ``--out``); ``model_only``: without the optimizer and RNG
    states that ``--resume`` needs."""
    args = run.args
    path = run.out if path is None else path
    state = run.net.state_dict() if state is None else state
    bad = next((k for k, v in state.items() if v.is_floating_point() and not torch.isfinite(v).all()), None)
    if bad is not None:   # never write a checkpoint that a later run would refuse to load
        raise ValueError(f"step {st.global_step}: the weights are no longer finite ({bad}); not saved to {path}; "
                         "lower --lr-start or check the data")
    save_checkpoint(
        path, state, model=architecture(args), model_config=run.model_config, epoch=st.epoch,
        global_step=st.global_step if step is None else step,
        optimizer_state=None if model_only else run.opt.state_dict(),
        scheduler_state={"kind": "hold-exponential" if args.lr_hold else "exponential", "lr_start": args.lr_start,
                         "lr_end": args.lr_end, "hold": args.lr_hold, "total_steps": run.total_steps,
                         "global_step": st.global_step, "gate_lr_scale": args.gate_lr_scale,
                         "lr": lr_at(min(st.global_step, run.total_steps - 1), run.total_steps, args.lr_start,
                                     args.lr_end, args.lr_hold)},
        rng_state=None if model_only else rng_state(run.device), seed=args.seed, train_set=run.train_set,
        best_val_ap=st.best_ap, half=half,
        extra={"epoch_step": st.epoch_step, "args": dataclasses.asdict(args), "history": st.history,
               "supervised_scans": st.supervised_run if step is None else _supervised_at(st, step),
               "steps_per_epoch": run.steps_per_epoch, "name": run_name(args), "selected_step": _selected_step(st),
               **({} if model_only or not st.gate_init else {"gate_init": st.gate_init})})


def _snapshot(run: _Run, st: _Progress, record: dict[str, Any], bar) -> None:
    """Validate, log, and keep the best on the validation split (the selection rule)."""
    args, net = run.args, run.net
    if args.gate_bn_batches:
        record["gate_bn_maps"] = recompute_gate_bn(net, _bn_batches(run.data, args), run.device,
                                                   sequence=bool(args.sequence))
    scores, seconds = _run_validation(net, run.data, args, run.device, st.gate_init)
    record.update(scores)
    ap = record["val_ap_0_5"]
    st.history.append(record)
    if ap is not None and (st.best_ap is None or ap > st.best_ap):
        st.best_ap = ap
        st.best_state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
        _save(run, st, run.best_path, model_only=True, half=args.half)
    extra = "".join(f", {k.replace('_', ' ')} {record[k]:.3f}" for k in
                    ("gate_distance", "attention_share", "uniform_share") if record.get(k) is not None)
    for stride in val_strides(args)[1:]:
        v, sh = record.get(f"s{stride}_val_ap_0_5"), record.get(f"s{stride}_attention_share")
        extra += f"; stride {stride}: AP0.5 {v if v is not None else float('nan'):.4f}" + (
            f", attention share {sh:.3f}" if sh is not None else "")
    bar.write(f"step {record['global_step']}: val AP0.5 {ap if ap is not None else float('nan'):.4f} (best "
              f"{st.best_ap if st.best_ap is not None else float('nan'):.4f}{extra}; {seconds:.0f} s)")


def _train_step(run: _Run, st: _Progress, batch: dict, bar) -> None:
    """One optimizer step at the scheduled rate, with the parts frozen at this step."""
    args, net, opt = run.args, run.net, run.opt
    t_step = time.perf_counter()
    lr = lr_at(st.global_step, run.total_steps, args.lr_start, args.lr_end, args.lr_hold)
    for group in opt.param_groups:
        group["lr"] = lr * group.get("lr_scale", 1.0)
    _freeze(net, args, st.global_step)
    loss, cls_loss, reg_loss, supervised = _step_loss(net, batch, args, run.device, st.global_step)
    if not bool(torch.isfinite(loss)):   # refused before it reaches the weights (STYLE.md section 6)
        raise ValueError(f"step {st.global_step + 1}: the loss is {float(loss.detach())} (classification "
                         f"{float(cls_loss.detach())}, offsets {float(reg_loss.detach())}); stopped "
                         f"before the optimizer step: the last checkpoint in {run.out} is kept; lower "
                         "--lr-start or check the data")
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()

    st.global_step += 1
    st.epoch_step += 1
    st.losses.append(float(loss.detach()))
    st.supervised_total += supervised
    st.supervised_run += supervised
    st.train_seconds += time.perf_counter() - t_step
    bar.update(1)
    bar.set_postfix(loss=f"{st.losses[-1]:.4f}", cls=f"{float(cls_loss.detach()):.4f}",
                    reg=f"{float(reg_loss.detach()):.4f}", lr=f"{lr:.2e}")


def _train_epoch(run: _Run, st: _Progress, bar, stop: _StopRequest,
                 step_callback: Callable[[int, float], None] | None) -> bool:
    """The rest of epoch ``st.epoch`` (from ``st.epoch_step``, no further than the run goes), with the snapshots
    and checkpoints due on the way. False: stopped inside the epoch, and checkpointed there."""
    args = run.args
    batches = epoch_batches(len(run.data.items), args.batch_size, args.seed, st.epoch)[st.epoch_step:]
    batches = batches[:run.total_steps - st.global_step]
    # an explicit generator: DataLoader would otherwise draw its base seed from the global RNG
    loader = torch.utils.data.DataLoader(
        run.data.items, batch_sampler=batches, num_workers=args.workers, collate_fn=run.data.collate,
        generator=torch.Generator().manual_seed(args.seed), pin_memory=run.device.type == "cuda")
    run.net.train()
    for batch in loader:
        _train_step(run, st, batch, bar)
        if step_callback is not None:
            step_callback(st.global_step, st.losses[-1])
        if args.max_steps is not None and st.global_step >= args.max_steps and st.global_step < run.total_steps:
            stop.requested = True
            st.status = "max_steps"
        if stop.requested:
            if st.status == "finished":
                st.status = "interrupted"
            break
        if (args.val_every is not None and run.data.val is not None and st.global_step % args.val_every == 0
                and st.global_step < run.total_steps):
            _snapshot(run, st, {"epoch": st.epoch + 1, "global_step": st.global_step,
                                "supervised_scans": st.supervised_run, "train_loss_last": st.losses[-1]}, bar)
            run.net.train()
        if st.global_step % args.checkpoint_every == 0:
            _save(run, st)
    if stop.requested and st.epoch_step < run.steps_per_epoch and st.global_step < run.total_steps:
        _save(run, st)
        return False
    return True


def _end_epoch(run: _Run, st: _Progress, bar) -> None:
    """The end of an epoch (or of the run): its snapshot (or, without validation, its log record), then a
    checkpoint at the start of the next."""
    args = run.args
    record: dict[str, Any] = {"epoch": st.epoch + 1, "global_step": st.global_step,
                              "supervised_scans": st.supervised_run,
                              "train_loss_last": st.losses[-1] if st.losses else None}
    if run.data.val is not None and (args.val_every is None or st.global_step >= run.total_steps):
        _snapshot(run, st, record, bar)
    elif args.val_every is None:
        st.history.append(record)
    st.epoch += 1
    st.epoch_step = 0
    bar.set_description(f"{run_name(args)} epoch {min(st.epoch + 1, run.num_epochs)}/{run.num_epochs}")
    _save(run, st)


def _save_final(run: _Run, st: _Progress) -> None:
    _save(run, st, run.final_path, model_only=True, half=run.args.half)
    if st.best_state is not None:        # the selection log complete in the selected snapshot
        _save(run, st, run.best_path, model_only=True, half=run.args.half, state=st.best_state,
              step=_selected_step(st))


def _result(run: _Run, st: _Progress) -> dict[str, Any]:
    return {"status": st.status, "losses": st.losses, "global_step": st.global_step, "epoch": st.epoch,
            "total_steps": run.total_steps, "best_val_ap": st.best_ap, "history": st.history,
            "checkpoint": str(run.out), "best_checkpoint": str(run.best_path) if run.best_path.is_file() else None,
            "final_checkpoint": str(run.final_path) if st.global_step >= run.total_steps else None,
            "supervised_scans": st.supervised_total, "train_seconds": st.train_seconds}


def train(args: TrainArgs, step_callback: Callable[[int, float], None] | None = None) -> dict[str, Any]:
    """Run (or resume) a training run; returns ``{"losses": [...this invocation's steps...], ...}``.

    Raises:
        ValueError: bad paths or data (:func:`check_paths`, a malformed recording: every one is read before
            the first step), an unreadable, non-finite or unfitting checkpoint, a ``--resume`` with other
            settings, or a non-finite loss (before its optimizer step; the last checkpoint is kept).
    """
    from detector.train.diagnostics import gate_parameters

    device = _prepare(args)
    run = _build_run(args, device)
    # the gate's starting point, for its distance from it (fresh or warm-started, before any step)
    st = _Progress(gate_init=gate_parameters(run.net))
    if args.resume and run.out.is_file():
        _resume(run, st)
    _announce(run)

    stop = _StopRequest()
    stop.install()
    bar = tqdm(total=run.total_steps, initial=st.global_step, disable=not args.progress, dynamic_ncols=True,
               desc=f"{run_name(args)} epoch {st.epoch + 1}/{run.num_epochs}")
    try:
        if args.val_every is not None and run.data.val is not None and st.global_step == 0 and not st.history:
            # the starting point
            _snapshot(run, st, {"epoch": 0, "global_step": 0, "supervised_scans": 0, "train_loss_last": None}, bar)
        while st.epoch < run.num_epochs and st.global_step < run.total_steps:
            if not _train_epoch(run, st, bar, stop, step_callback):
                break
            _end_epoch(run, st, bar)
            if stop.requested:
                break
        if st.global_step >= run.total_steps:
            _save_final(run, st)
    finally:
        bar.close()
        stop.restore()
    return _result(run, st)


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def detection_loss(logits, reg, target_cls, target_reg):
    from detector.nets.loss import detection_loss as _loss

    return _loss(logits, reg, target_cls, target_reg)


def main(argv: Sequence[str] | None = None) -> int:
    from detector.cli import run_main

    def body(argv) -> int:
        args = parse_args(argv)
        t0 = time.perf_counter()
        res = train(args)
        print(f"{PROG}: {res['status']} at step {res['global_step']}/{res['total_steps']} "
              f"(epoch {res['epoch']}) in {time.perf_counter() - t0:.1f} s; checkpoint "
              f"{res['checkpoint']}" + (f"; best val AP0.5 {res['best_val_ap']:.4f} in {res['best_checkpoint']}"
                                        if res["best_val_ap"] is not None else ""), file=sys.stderr)
        return 130 if res["status"] == "interrupted" else 0

    return run_main(PROG, body, argv, interrupted="the last checkpoint in --out is kept (--resume continues it)")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
