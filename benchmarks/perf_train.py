"""Training throughput: supervised scans per second of each network's recipes against today's recipe (issue 24).

Run: ``OMP_NUM_THREADS=2 .venv/bin/python -m benchmarks.perf_train [--repeats 5] [--networks DR-SPAAM,DROW3,DROW]``

Every recipe's step trains its own network on fixed inputs with the same optimizer (Adam, amsgrad), forward, loss,
backward and step included (and, for the sampled recipes, the draw), all steps interleaved one after another in
this process, so that load on the machine hits every recipe alike. The ratios are against *today's* recipe of the
same network, the Makefile's ``make models`` (blocks 1-``--freeze-blocks`` frozen, crops of ``--crop-points``):

* DR-SPAAM (window 11):

  * **plain**: the published recipe's step, ``--batch-size`` samples of ``T = --num-scans`` scans each, every
    scan's blocks 1-2 and the gate run, the loss on the newest scan only: ``batch`` supervised scans per step;
    nothing frozen;
  * **shipped** (today): ``--chunks`` chunks of ``--sequence`` consecutive scans streamed with the template
    carried (:meth:`detector.nets.models.DrSpaam.forward_frames`), the loss on every scan after ``--burn-in``:
    ``chunks * (sequence - burn_in)`` supervised scans;
  * **sampled**: the same chunks of whole scans (``--scan-points``), blocks 1-2 and the memory on every cutout,
    blocks 3-4 and the heads on the loss scans' kept cutouts only (``crowdsim-train --sequence
    --sample-negatives``).

* DROW3:

  * **shipped** (today): the same chunks as DR-SPAAM's (``make models`` trains DROW3 with ``--sequence``); the
    burn-in scans run without a loss;
  * **samples**: the published samples (T = 1), ``--drow-batch-size`` scans per step, every cutout of the crop;
  * **sampled**: ``--drow-batch-size`` whole scans of ``--scan-points`` cutouts, only the positives, the
    near-positives (``--near-beams``) and ``--sample-negatives`` other negatives per scan run, the loss
    reweighted (:mod:`detector.train.sampling`, ``crowdsim-train --sample-negatives``).

* DROW (T=5):

  * **shipped** (today): ``--drow-batch-size`` samples of five scans, every cutout of the crop;
  * **sampled**: the same batch of whole scans, sampled as DROW3's.

The inputs are random cutouts (the time does not depend on their values). The labels of the sampled recipes
decide how many cutouts run: each scan has ``--persons`` runs of ``--person-beams`` positive beams at random
places (the defaults, 2 runs of 6, match crowdsim-generate's DROW-like defaults: 11.8 positives in 2.0 runs per
scan, 28 cutouts kept for sure with ``--near-beams 5``, measured on 400 scans). Prints, per recipe, the median
step time (p10-p90), the supervised scans and the cutouts fed per supervised scan (each of its T scans' counted),
supervised scans per second,
and the ratio to today's recipe. The data loader's work (cutouts of every scan, in both recipes: about 0.5 ms a
scan, 5 ms a five-scan sample on this machine) is not in the step. Compare ratios within one run: this
machine's timings vary between runs and more when other jobs share the cores.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from typing import Callable

import numpy as np
import torch

from detector.nets.loss import detection_loss
from detector.runtime.modelfile import build_model
from detector.train.sampling import (NEAR_BEAMS, near_positive_mask, sample_cutouts, sampled_detection_loss,
                                     sampled_forward_loss)

NETWORKS = ("DR-SPAAM", "DROW3", "DROW")
TODAY = "shipped"           # today's recipe of every network (the Makefile's make models)
M = 56                      # samples per cutout


def _batch(gen: torch.Generator, B: int, N: int, T: int, M: int):
    x = torch.rand(B, N, T, M, generator=gen) * 2 - 1
    cls = (torch.rand(B, N, generator=gen) < 0.05).long()
    reg = torch.randn(B, N, 2, generator=gen) * 0.2
    return x, cls, reg


def person_labels(rng: np.random.Generator, B: int, N: int, persons: int, person_beams: int) -> torch.Tensor:
    """``(B, N)`` class targets with ``persons`` runs of ``person_beams`` positives per scan at random places."""
    cls = np.zeros((B, N), np.int64)
    for b in range(B):
        for s in rng.integers(0, max(N - person_beams, 1), persons):
            cls[b, s:s + person_beams] = 1
    return torch.from_numpy(cls)


def plain_step(net, opt, x, cls, reg) -> int:
    out = net(x)
    loss = detection_loss(out[0], out[1], cls, reg)[0]
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return x.shape[0]


def shipped_step(net, opt, x, cls, reg, burn_in: int) -> int:
    B, N, L, _ = x.shape
    logits, off, _ = net.forward_frames(x)
    keep = torch.arange(L) >= burn_in                                      # (L,)
    target = torch.where(keep[None, :, None], cls, torch.full_like(cls, -1))
    loss = detection_loss(logits.reshape(B * L, N, 1), off.reshape(B * L, N, 2), target.reshape(B * L, N),
                          reg.reshape(B * L, N, 2))[0]
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return B * int(keep.sum())


def sampled_chunk_step(net, opt, x, cls, reg, burn_in: int, num_negatives: int, near_beams: int,
                       rng: np.random.Generator) -> int:
    """DR-SPAAM's sampled recipe: chunks streamed whole through blocks 1-2 and the memory, blocks 3-4 and the heads
    on the kept cutouts of the loss scans only (``crowdsim-train --sequence --sample-negatives``)."""
    B, N, L, _ = x.shape
    keep = torch.arange(L) >= burn_in
    target = torch.where(keep[None, :, None], cls, torch.full_like(cls, -1)).reshape(B * L, N)
    sample = sample_cutouts(target, num_negatives, rng, near_beams)
    logits, off, _ = net.forward_frames(x, select=sample.batch * N + sample.point)
    loss = sampled_detection_loss(logits, off, target, reg.reshape(B * L, N, 2), sample)[0]
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return B * int(keep.sum())


def sampled_step(net, opt, x, cls, reg, num_negatives: int, near_beams: int, rng: np.random.Generator) -> int:
    """One step of the sampled recipe (a new draw every step, as in training); returns the supervised scans."""
    loss, _, _, _ = sampled_forward_loss(net, x, cls, reg, num_negatives, rng, near_beams)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return x.shape[0]


@dataclasses.dataclass
class Recipe:
    """One timed step: its network, a closure doing one step (returns the supervised scans) and its description."""

    network: str
    name: str
    what: str
    step: Callable[[], int]
    cutouts_per_scan: float         # cutouts into the network (each of the T scans') per supervised scan
    times: list = dataclasses.field(default_factory=list)
    scans: int = 0


def _net(model: str, frozen: int):
    net = build_model(model, window_size=11).train()
    for i in range(1, frozen + 1):
        getattr(net, f"conv_block_{i}").requires_grad_(False).eval()
    opt = torch.optim.Adam([q for q in net.parameters() if q.requires_grad], lr=1e-4, amsgrad=True)
    return net, opt


def build_recipes(a: argparse.Namespace) -> list[Recipe]:
    """The recipes of ``a.networks``, each with its own network, optimizer and fixed input."""
    gen = torch.Generator().manual_seed(0)
    N, F = a.crop_points, a.freeze_blocks
    recipes = []

    def chunk_inputs():
        x, _, _ = _batch(gen, a.chunks, N, a.sequence, M)
        seq_cls = (torch.rand(a.chunks, a.sequence, N, generator=gen) < 0.05).long()
        seq_reg = torch.randn(a.chunks, a.sequence, N, 2, generator=gen) * 0.2
        return x, seq_cls, seq_reg

    def shipped(model: str) -> Recipe:
        """Today's chunked recipe (the burn-in scans run without a loss) of ``model``."""
        net, opt = _net(model, F)
        seq = chunk_inputs()
        return Recipe(model, "shipped", f"{a.chunks} chunks x {a.sequence} scans, burn-in {a.burn_in}, blocks 1-{F} "
                                        "frozen", lambda: shipped_step(net, opt, *seq, a.burn_in),
                      N * a.sequence / (a.sequence - a.burn_in))

    def sampled(model: str, T: int) -> Recipe:
        net, opt = _net(model, F)
        x, _, reg = _batch(gen, a.drow_batch_size, a.scan_points, T, M)
        cls = person_labels(np.random.default_rng(1), a.drow_batch_size, a.scan_points, a.persons, a.person_beams)
        rng = np.random.default_rng(2)
        sure = near_positive_mask(cls, a.near_beams)
        far = ((cls == 0).numpy() & ~sure).sum(axis=1)
        per_scan = float((sure.sum(axis=1) + np.minimum(far, a.sample_negatives)).mean())
        return Recipe(model, "sampled", f"{a.drow_batch_size} whole scans of {a.scan_points} x T={T}, "
                                        f"{per_scan:.0f} cutouts run each (N={a.sample_negatives}, near "
                                        f"{a.near_beams}), blocks 1-{F} frozen",
                      lambda: sampled_step(net, opt, x, cls, reg, a.sample_negatives, a.near_beams, rng), per_scan * T)

    if "DR-SPAAM" in a.networks:
        net_p, opt_p = _net("DR-SPAAM", 0)
        plain_in = _batch(gen, a.batch_size, N, a.num_scans, M)
        recipes.append(Recipe("DR-SPAAM", "plain", f"{a.batch_size} samples x T={a.num_scans}, loss on the newest "
                                                    "scan, nothing frozen",
                              lambda: plain_step(net_p, opt_p, *plain_in), float(N * a.num_scans)))
        recipes.append(shipped("DR-SPAAM"))
        net_w, opt_w = _net("DR-SPAAM", F)
        P, L = a.scan_points, a.sequence
        xw, _, _ = _batch(gen, a.chunks, P, L, M)
        cls_w = person_labels(np.random.default_rng(3), a.chunks * L, P, a.persons, a.person_beams).view(a.chunks, L, P)
        reg_w = torch.randn(a.chunks, L, P, 2, generator=gen) * 0.2
        rng_w = np.random.default_rng(4)
        recipes.append(Recipe("DR-SPAAM", "sampled", f"{a.chunks} chunks x {L} whole scans of {P}, burn-in "
                                                      f"{a.burn_in}, blocks 3-4 on the kept cutouts (N="
                                                      f"{a.sample_negatives}, near {a.near_beams}), blocks 1-{F} "
                                                      "frozen",
                              lambda: sampled_chunk_step(net_w, opt_w, xw, cls_w, reg_w, a.burn_in,
                                                         a.sample_negatives, a.near_beams, rng_w),
                              P * L / (L - a.burn_in)))
    if "DROW3" in a.networks:
        recipes.append(shipped("DROW3"))
        net_1, opt_1 = _net("DROW3", F)
        one = _batch(gen, a.drow_batch_size, N, 1, M)
        recipes.append(Recipe("DROW3", "samples", f"{a.drow_batch_size} samples x T=1, crops of {N}, blocks 1-{F} "
                                                   "frozen", lambda: plain_step(net_1, opt_1, *one), float(N)))
        recipes.append(sampled("DROW3", 1))
    if "DROW" in a.networks:
        net_5, opt_5 = _net("DROW", F)
        five = _batch(gen, a.drow_batch_size, N, 5, M)
        recipes.append(Recipe("DROW", "shipped", f"{a.drow_batch_size} samples x T=5, crops of {N}, blocks 1-{F} "
                                                  "frozen", lambda: plain_step(net_5, opt_5, *five), float(5 * N)))
        recipes.append(sampled("DROW", 5))
    return recipes


def measure(recipes: list[Recipe], repeats: int) -> list[dict]:
    """Time every recipe's step ``repeats`` times (after one warm-up step each), interleaved; one row per recipe."""
    for r in range(repeats + 1):
        for rec in recipes:
            t0 = time.perf_counter()
            rec.scans = rec.step()
            if r:
                rec.times.append(time.perf_counter() - t0)
    rows = []
    for rec in recipes:
        t = np.asarray(rec.times)
        rows.append({"network": rec.network, "recipe": rec.name, "what": rec.what, "median_s": float(np.median(t)),
                     "p10_s": float(np.percentile(t, 10)), "p90_s": float(np.percentile(t, 90)),
                     "supervised_scans": rec.scans, "cutouts_per_scan": rec.cutouts_per_scan,
                     "scans_per_s": rec.scans / float(np.median(t))})
    today = {row["network"]: row["scans_per_s"] for row in rows if row["recipe"] == TODAY}
    for row in rows:
        row["vs_today"] = row["scans_per_s"] / today[row["network"]] if row["network"] in today else None
    return rows


def print_rows(rows: list[dict], a: argparse.Namespace) -> None:
    names = {"DR-SPAAM": "DR-SPAAM (window 11)", "DROW3": "DROW3", "DROW": "DROW (T=5)"}
    print(f"training steps, crops of {a.crop_points} cutouts x {M} samples, float32, {torch.get_num_threads()} torch "
          f"threads, median of {a.repeats} steps (p10-p90); x: supervised scans per second against today's recipe "
          f"({TODAY}) of the same network:")
    for net in NETWORKS:
        mine = [r for r in rows if r["network"] == net]
        if not mine:
            continue
        print(f" {names[net]}")
        for r in mine:
            print(f"  {r['recipe']:8s} {r['median_s']:7.2f} s ({r['p10_s']:.2f}-{r['p90_s']:.2f})  "
                  f"{r['supervised_scans']:3d} supervised scans, {r['cutouts_per_scan']:4.0f} cutouts/scan  "
                  f"{r['scans_per_s']:6.2f} scans/s  x{r['vs_today']:.2f}   ({r['what']})")
    by = {(r["network"], r["recipe"]): r["scans_per_s"] for r in rows}
    if ("DR-SPAAM", "plain") in by and ("DR-SPAAM", "shipped") in by:
        print(f"  shipped / plain: x{by['DR-SPAAM', 'shipped'] / by['DR-SPAAM', 'plain']:.2f} supervised scans per "
              "second (DR-SPAAM)")


def _networks(text: str) -> tuple[str, ...]:
    nets = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [n for n in nets if n not in NETWORKS]
    if bad or not nets:
        raise argparse.ArgumentTypeError(f"{text!r}: a comma-separated list of {', '.join(NETWORKS)}")
    return nets


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=5, help="timed steps of each (after one warm-up step)")
    p.add_argument("--networks", type=_networks, default=NETWORKS, help="comma-separated: DR-SPAAM, DROW3, DROW")
    p.add_argument("--crop-points", type=int, default=224, help="cutouts per scan (the shipped recipe's crop)")
    p.add_argument("--batch-size", type=int, default=8, help="DR-SPAAM plain: samples per step (published: 8)")
    p.add_argument("--num-scans", type=int, default=10, help="DR-SPAAM plain: T scans per sample (published: 10)")
    p.add_argument("--chunks", type=int, default=4, help="shipped DR-SPAAM / DROW3: chunks per step")
    p.add_argument("--sequence", type=int, default=8, help="shipped DR-SPAAM / DROW3: scans per chunk")
    p.add_argument("--burn-in", type=int, default=2, help="shipped DR-SPAAM / DROW3: scans per chunk without a loss")
    p.add_argument("--freeze-blocks", type=int, default=2, help="frozen conv blocks (every recipe but plain)")
    p.add_argument("--drow-batch-size", type=int, default=24,
                   help="DROW (T=5) shipped, DROW3 samples and both sampled recipes: scans per step (make models: 24)")
    p.add_argument("--scan-points", type=int, default=450, help="sampled: cutouts of a whole scan")
    p.add_argument("--sample-negatives", type=int, default=32, help="sampled: far negatives run per scan")
    p.add_argument("--near-beams", type=int, default=NEAR_BEAMS, help="sampled: negatives within this many beams "
                                                                      "of a positive always run")
    p.add_argument("--persons", type=int, default=2, help="sampled: runs of positive beams per scan")
    p.add_argument("--person-beams", type=int, default=6, help="sampled: positive beams per run")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    rows = measure(build_recipes(a), a.repeats)
    print_rows(rows, a)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
