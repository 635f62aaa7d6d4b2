#!/usr/bin/env python
"""Diagnosis speed: a 160 x 240 x 800-frame recording, against one simulation of it in the same run.

The recording is pseudo-real (``ifm`` + threshold noise sigma 0.05 + 2 % pixel gain spread,
looking at the generated test chart, which needs no download); it is diagnosed against ``ifm``
with the chart as reference image, so every library effect is a candidate. Printed: the wall
time of the diagnosis, of simulating the recording once (the reference), their ratio (how many
simulations' worth of time the diagnosis costs) and the number of simulations it ran; medians
over ``--repeat`` runs (the diagnosis is deterministic, so every run does the same work).

Every thread count gets the same diagnosis (the result does not depend on it); the statistics'
per-pixel ISI features run in the compiled library of spikingsim/diagnosis/csrc, on the same
threads as the simulation kernel.

Usage:  python scripts/bench_diagnosis.py [--height 160 --width 240 --frames 800] [--threads 1,2] [--method joint]
Targets: under 2 minutes (issue #12) and at most 30 s (issue #11) on the 2-core development machine.
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch

from spikingsim.simulation.camera import load_camera
from spikingsim.data.chart import test_chart
from spikingsim.diagnosis import statistics as st
from spikingsim.diagnosis.fit import diagnose, simulate_np
from spikingsim.effects import build_effect


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--height", type=int, default=160)
    ap.add_argument("--width", type=int, default=240)
    ap.add_argument("--frames", type=int, default=800)
    ap.add_argument("--threads", default="1,2", help="comma-separated thread counts, each timed (default 1,2)")
    ap.add_argument("--method", choices=("joint", "greedy"), default="joint")
    ap.add_argument("--repeat", type=int, default=3, help="diagnoses per thread count; the median is printed (default 3)")
    args = ap.parse_args()
    counts = [int(x) for x in args.threads.split(",")]
    img = test_chart(args.height, args.width).numpy().astype("float32")
    cam = load_camera("ifm").with_effects([build_effect({"name": "threshold_noise", "sigma": 0.05}),
                                           build_effect({"name": "gain_fpn", "sigma": 0.02})])
    print(f"recording {args.height}x{args.width}x{args.frames}, method {args.method}; median of {max(1, args.repeat)} "
          "diagnoses per thread count (after a warm-up simulation)")
    # the statistics' per-pixel ISI features of one fit window: compiled library vs numpy reference
    win = simulate_np(cam.replace(sensor_seed=7), img, args.frames, 11)[: args.frames // 2]
    feat = {}
    for name, fn in (("numpy reference", st._sums_numpy), ("compiled, 1 thread", lambda w: st._sums_compiled(w, 1))):
        fn(win)
        ts = []
        for _ in range(5):
            t = time.perf_counter()
            fn(win)
            ts.append(time.perf_counter() - t)
        feat[name] = statistics.median(ts)
    print(f"pixel features of a {win.shape[0]}-frame window: " + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in feat.items())
          + f" (ratio {feat['numpy reference'] / feat['compiled, 1 thread']:.1f}; median of 5)")
    print("| threads | one simulation (reference), s | diagnosis, s | simulations | joint / greedy stage, s "
          "| diagnosis / one simulation | < 120 s (#12) | <= 30 s (#11) |\n|---|---|---|---|---|---|---|---|")
    results = []
    for n in counts:
        torch.set_num_threads(n)
        simulate_np(cam.replace(sensor_seed=7), img, 40, 11)  # warm-up (the vCPUs ramp up after idling)
        t_sims, t_diags = [], []
        for _ in range(max(1, args.repeat)):
            t = time.perf_counter()
            spikes = simulate_np(cam.replace(sensor_seed=7), img, args.frames, 11)
            t_sims.append(time.perf_counter() - t)
            t = time.perf_counter()
            r = diagnose(spikes, "ifm", image=img, seed=0, threads=n, method=args.method)
            t_diags.append(time.perf_counter() - t)
        t_sim, t_diag = statistics.median(t_sims), statistics.median(t_diags)
        stages = (f"{r['joint']['seconds']:.1f} / {r['greedy']['seconds']:.1f}" if r["joint"] else "-")
        print(f"| {n} | {t_sim:.2f} | {t_diag:.1f} | {r['timing']['simulations']} | {stages} | {t_diag / t_sim:.0f} "
              f"| {'met' if t_diag < 120 else 'MISSED'} | {'met' if t_diag <= 30 else 'MISSED'} |")
        results.append(r)
    for n, r in zip(counts, results):
        sel = ", ".join(s["name"] for s in r["selected"]) or "none"
        print(f"{n} thread(s): selected {sel}; held-out gap {r['gap_before']:.1f} -> {r['gap_after']:.1f}")


if __name__ == "__main__":
    main()
