"""Per-stage timings of the detector's cutout and networks on the golden inputs.

Run: ``.venv/bin/python -m benchmarks.perf_nets [--repeats 10] [--threads N]``

Prints medians (and p10-p90) in ms of

* ``scans_to_cutout`` (numpy) for one 450-beam scan and for 10 scans cut jointly, and the torch twin
  on the CPU for one scan;
* DROW3 forward on one frame and DR-SPAAM (w17) forward on one new frame with warm memory
  (``inference=True``), each for a baseline and for ours, interleaved call by call in this process:
  the baseline is the module path (``nn.Conv1d`` / ``nn.BatchNorm1d`` calls, the published
  layout) and, for DR-SPAAM, the dense ``(N, N)`` masked softmax attention as published; ours is the
  fast inference path with band attention. On some CPUs the fast path is the slower one (the AVX-512 AMD
  EPYC: DROW3 0.58x); ``detector.Detector`` measures which to run (:mod:`detector.runtime.execution`;
  ``benchmarks/perf_detector.py`` times both and the choice);
* the same under ``torch.autocast("cpu", dtype=torch.bfloat16)``, and how far the bf16 outputs are
  from float32 (max |d sigmoid(cls)|, max |d reg|).

Reference figures of the published code on a 2-core machine (shared/reference/timings.md): cutout
3.90 ms per scan, DR-SPAAM forward 147 ms, DROW3 forward 166 ms. Compare ratios only within one run:
this VM's timings vary by +-25 % between runs and more when other jobs share the cores.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from detector.nets.cutout import scans_to_cutout, scans_to_cutout_torch
from detector.nets.models import DrowNet, DrSpaam, _band_columns

GOLDEN = Path(__file__).resolve().parent.parent / "tests" / "golden"


def dense_attend(gate):
    """The published attention: masked softmax over the full (N, N) logits, dense weighted sum.

    The speed baseline here and the exactness reference of tests/detector/nets/test_models.py."""
    def attend(emb_x, emb_t, memory):
        B, N, _ = emb_x.shape
        mask = gate.neighbor_mask(N).to(emb_x.dtype)
        sim = emb_x @ emb_t.transpose(1, 2)
        sim = sim - 1e10 * (1.0 - mask)
        e = torch.exp(sim - sim.max(dim=-1, keepdim=True)[0]) * mask
        sim = e / e.sum(dim=-1, keepdim=True)
        atten = (sim @ memory.reshape(B, N, -1).to(sim.dtype)).view(memory.shape)
        cols, valid = _band_columns(N, gate.window_size, gate.panoramic_scan, None)
        return atten, torch.gather(sim, 2, cols.expand(B, N, -1)) * valid
    return attend


def stats(ts):
    a = np.asarray(ts) * 1e3
    return float(np.median(a)), float(np.percentile(a, 10)), float(np.percentile(a, 90))


def fmt(label, ts, base=None):
    med, p10, p90 = stats(ts)
    extra = f"   x{stats(base)[0] / med:.2f} vs baseline" if base is not None else ""
    return f"  {label:<46s} {med:9.3f} ms  (p10 {p10:8.3f}, p90 {p90:8.3f}){extra}"


def time_one(fn, repeats, warmup=3):
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return ts


def time_interleaved(fns, repeats, warmup=2):
    """fns: dict label -> callable; the calls alternate so that both see the same machine state."""
    for _ in range(warmup):
        for f in fns.values():
            f()
    ts = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            ts[k].append(time.perf_counter() - t0)
    return ts


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10, help="timed calls per network item (default 10)")
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    ap.add_argument("--no-bf16", action="store_true", help="skip the bfloat16 items (slow without AMX)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    with np.load(GOLDEN / "golden_io.npz") as f:
        g = {k: f[k] for k in f.files}
    from detector.nets.models import cpu_has_bf16
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, numpy {np.__version__}, "
          f"native bf16 (AVX512-BF16/AMX): {cpu_has_bf16()}"
          + ("" if cpu_has_bf16() else " -> under bf16 autocast 'ours' runs the module path"
             " (+ band attention for DR-SPAAM)"))

    # --- cutouts --------------------------------------------------------------------------------
    scans, phi = g["scans"], g["phi"]
    one = scans[-1:]
    print("cutout (golden scans, area branch on):")
    print(fmt("numpy, 1 scan (reference 3.90 ms)", time_one(lambda: scans_to_cutout(one, phi), 200, 10)))
    print(fmt("numpy, 10 scans joint (reference 36.9 ms)", time_one(lambda: scans_to_cutout(scans, phi), 30)))
    t_one, t_phi = torch.from_numpy(one), torch.from_numpy(phi)
    print(fmt("torch CPU, 1 scan", time_one(lambda: scans_to_cutout_torch(t_one, t_phi), 100, 10)))

    # --- networks -------------------------------------------------------------------------------
    drow = DrowNet()
    drow.load_state_dict(torch.load(GOLDEN / "golden_drow3_state.pt", weights_only=True)["model_state"])
    sd = torch.load(GOLDEN / "golden_dr_spaam_state.pt", weights_only=True)["model_state"]
    spaam, spaam_base = DrSpaam(window_size=17), DrSpaam(window_size=17)
    spaam.load_state_dict(sd)
    spaam_base.load_state_dict(sd)
    for m in (drow, spaam, spaam_base):
        m.eval()
    spaam_base.use_fast_path = False
    spaam_base.gate._attend = dense_attend(spaam_base.gate)
    cpf = torch.from_numpy(g["cutouts_per_frame"])
    frames = [cpf[:, t:t + 1][None] for t in range(10)]
    x9 = frames[9]

    def drow_call(fast):
        def f():
            drow.use_fast_path = fast
            return drow(x9)
        return f

    def spaam_call(model):
        state = {"t": 0}

        def f():                                  # the next frame each call: the memory stays warm
            state["t"] = state["t"] % 9 + 1
            return model(frames[state["t"]], inference=True)
        return f

    results = {}
    with torch.inference_mode():
        for m in (spaam, spaam_base):
            m(frames[0], inference=True)
        for precision in ("fp32", "bf16"):
            if precision == "bf16" and args.no_bf16:
                continue
            ctx = torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")
            with ctx:
                td = time_interleaved({"base": drow_call(False), "ours": drow_call(True)}, args.repeats)
                ts = time_interleaved({"base": spaam_call(spaam_base), "ours": spaam_call(spaam)}, args.repeats)
            results[precision] = (td, ts)
            print(f"DROW3 forward, 1 frame, {precision} (reference fp32 166 ms):")
            print(fmt("baseline (module path)", td["base"]))
            print(fmt("ours (fast path)", td["ours"], td["base"]))
            print(f"DR-SPAAM w17 forward, 1 new frame, warm memory, {precision} (reference fp32 147 ms):")
            print(fmt("baseline (module path, dense N x N attention)", ts["base"]))
            print(fmt("ours (fast path, band attention)", ts["ours"], ts["base"]))
        if "bf16" in results:
            print("bf16 speed vs fp32 (ours): DROW3 x%.2f, DR-SPAAM x%.2f (>1 = bf16 faster)" % (
                stats(results["fp32"][0]["ours"])[0] / stats(results["bf16"][0]["ours"])[0],
                stats(results["fp32"][1]["ours"])[0] / stats(results["bf16"][1]["ours"])[0]))

            # accuracy of bf16 on the golden inputs: DROW3 frame 9; DR-SPAAM frames 0..9 in sequence
            def spaam_seq(autocast):
                spaam.reset()
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
                    for fr in frames:
                        cls, reg, _ = spaam(fr, inference=True)
                return torch.sigmoid(cls), reg
            drow.use_fast_path = True
            c32, r32 = drow(x9)
            with torch.autocast("cpu", dtype=torch.bfloat16):
                c16, r16 = drow(x9)
            print("bf16 - fp32 on golden inputs:")
            print(f"  DROW3 frame 9:         max |d sigmoid(cls)| {(torch.sigmoid(c16) - torch.sigmoid(c32)).abs().max():.2e}"
                  f", max |d reg| {(r16 - r32).abs().max():.2e} m")
            (s32, q32), (s16, q16) = spaam_seq(False), spaam_seq(True)
            print(f"  DR-SPAAM w17 frame 9:  max |d sigmoid(cls)| {(s16 - s32).abs().max():.2e}"
                  f", max |d reg| {(q16 - q32).abs().max():.2e} m  (after 10 frames of memory)")


if __name__ == "__main__":
    main()
