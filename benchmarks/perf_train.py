"""Training throughput: supervised scans per second of the shipped DR-SPAAM recipe against a plain step.

Run: ``OMP_NUM_THREADS=2 .venv/bin/python -m benchmarks.perf_train [--repeats 5]``

Both steps train the same network (DR-SPAAM, window 11) on the same input (crops of ``--crop-points``
cutouts of 56 samples) with the same optimizer (Adam, amsgrad), forward, loss, backward and step
included, interleaved step by step in this process:

* **plain**: the published recipe's step, ``--batch-size`` samples of ``T = --num-scans`` scans each,
  every scan's blocks 1-2 and the gate run, the loss on the newest scan only: ``batch`` supervised
  scans per step;
* **shipped**: the shipped recipe's step (the Makefile's ``make models``): ``--chunks`` chunks of
  ``--sequence`` consecutive scans streamed with the template carried
  (:meth:`detector.nets.models.DrSpaam.forward_frames`), the loss on every scan after ``--burn-in``, the
  first ``--freeze-blocks`` conv blocks frozen: ``chunks * (sequence - burn_in)`` supervised scans.

The inputs are random cutouts and labels (the time does not depend on their values). Prints the median
step time (p10-p90), supervised scans per second of each and their ratio. Compare ratios within one
run: this machine's timings vary between runs and more when other jobs share the cores.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from detector.runtime.modelfile import build_model
from detector.nets.loss import detection_loss


def _batch(gen: torch.Generator, B: int, N: int, T: int, M: int):
    x = torch.rand(B, N, T, M, generator=gen) * 2 - 1
    cls = (torch.rand(B, N, generator=gen) < 0.05).long()
    reg = torch.randn(B, N, 2, generator=gen) * 0.2
    return x, cls, reg


def plain_step(net, opt, x, cls, reg) -> int:
    logits, off, _ = net(x)
    loss = detection_loss(logits, off, cls, reg)[0]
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=5, help="timed steps of each (after one warm-up step)")
    p.add_argument("--crop-points", type=int, default=224, help="cutouts per scan (the shipped recipe's crop)")
    p.add_argument("--batch-size", type=int, default=8, help="plain: samples per step (published: 8)")
    p.add_argument("--num-scans", type=int, default=10, help="plain: T scans per sample (published: 10)")
    p.add_argument("--chunks", type=int, default=4, help="shipped: chunks per step")
    p.add_argument("--sequence", type=int, default=8, help="shipped: scans per chunk")
    p.add_argument("--burn-in", type=int, default=2, help="shipped: scans per chunk without a loss")
    p.add_argument("--freeze-blocks", type=int, default=2, help="shipped: frozen conv blocks")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    nets, opts = {}, {}
    for name in ("plain", "shipped"):
        net = build_model("DR-SPAAM", window_size=11).train()
        if name == "shipped":
            for i in range(1, a.freeze_blocks + 1):
                getattr(net, f"conv_block_{i}").requires_grad_(False).eval()
        nets[name] = net
        opts[name] = torch.optim.Adam([q for q in net.parameters() if q.requires_grad], lr=1e-4, amsgrad=True)
    N, M = a.crop_points, 56
    plain_in = _batch(gen, a.batch_size, N, a.num_scans, M)
    x, _, _ = _batch(gen, a.chunks, N, a.sequence, M)
    seq_cls = (torch.rand(a.chunks, a.sequence, N, generator=gen) < 0.05).long()
    seq_reg = torch.randn(a.chunks, a.sequence, N, 2, generator=gen) * 0.2
    times = {"plain": [], "shipped": []}
    scans = {}
    for r in range(a.repeats + 1):
        for name in ("plain", "shipped"):
            t0 = time.perf_counter()
            if name == "plain":
                scans[name] = plain_step(nets[name], opts[name], *plain_in)
            else:
                scans[name] = shipped_step(nets[name], opts[name], x, seq_cls, seq_reg, a.burn_in)
            if r:
                times[name].append(time.perf_counter() - t0)
    print(f"DR-SPAAM (window 11) training step, crops of {N} cutouts x {M} samples, float32, "
          f"{torch.get_num_threads()} torch threads, median of {a.repeats} steps (p10-p90):")
    rate = {}
    for name, what in (("plain", f"{a.batch_size} samples x T={a.num_scans}, loss on the newest scan"),
                       ("shipped", f"{a.chunks} chunks x {a.sequence} scans, burn-in {a.burn_in}, "
                                   f"blocks 1-{a.freeze_blocks} frozen")):
        t = np.asarray(times[name])
        rate[name] = scans[name] / float(np.median(t))
        print(f"  {name:8s} {np.median(t):7.2f} s ({np.percentile(t, 10):.2f}-{np.percentile(t, 90):.2f})  "
              f"{scans[name]:3d} supervised scans  {rate[name]:6.2f} scans/s   ({what})")
    print(f"  shipped / plain: x{rate['shipped'] / rate['plain']:.2f} supervised scans per second")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
