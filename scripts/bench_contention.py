#!/usr/bin/env python
"""Throughput with one competing CPU-bound process vs without, measured back to back.

The kernel's threads block (pthread join, one atomic work counter) and never spin, so a busy
core slows the simulation in proportion instead of stalling it (OpenMP workers that spin-wait
for a descheduled peer are what made the torch engine 3-5x slower under load). For each engine
(the kernel with its default thread count, the torch engine with torch's threads, the numpy
noise-free loop) this prints pixel-frames/s idle and with one busy process, and the ratio
(target >= 0.4). "Idle" means without the extra process: the load average printed says what
else was running. Each figure is the median of --repeats runs after a warm-up.

Usage:  python scripts/bench_contention.py [--repeats 5] [--model spikingsim]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

import numpy as np
import torch

import spikingsim
from spikingsim.simulation import kernel


def median_rate(fn, pf: int, repeats: int) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return pf / statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--model", default="spikingsim")
    args = ap.parse_args()
    imgs = torch.rand(256, 1, 28, 28, generator=torch.Generator().manual_seed(0)) * 0.6
    T = 40
    pf = imgs.numel() * T
    u = spikingsim.load_camera("ifm").drive(imgs).clamp(0, 1).numpy()

    def numpy_loop():
        v = np.zeros_like(u)
        out = np.empty((T,) + u.shape, dtype=bool)
        for n in range(T):
            v += u
            s = v >= 1.0
            v -= s
            out[n] = s

    engines = {"numpy IF loop": numpy_loop,
               f"torch engine ({args.model})": lambda: spikingsim.simulate(imgs, T, args.model, seed=0, backend="torch")}
    if kernel.available():
        engines[f"kernel ({args.model}, {kernel.default_threads()} threads)"] = \
            lambda: spikingsim.simulate(imgs, T, args.model, seed=0)
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"usable CPUs {cpus}, torch threads {torch.get_num_threads()}, load average {os.getloadavg()[0]:.2f} "
          f"(before the competing process)")
    print(f"{'engine':44s} {'idle Mpf/s':>11s} {'busy Mpf/s':>11s} {'busy/idle':>10s}")
    for name, fn in engines.items():
        idle = median_rate(fn, pf, args.repeats)
        hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            time.sleep(0.5)  # let the scheduler see it
            busy = median_rate(fn, pf, args.repeats)
        finally:
            hog.kill()
            hog.wait()
        print(f"{name:44s} {idle / 1e6:11.1f} {busy / 1e6:11.1f} {busy / idle:10.2f}")


if __name__ == "__main__":
    main()
