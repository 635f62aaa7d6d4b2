#!/usr/bin/env python
"""Engine speed in pixel-frames per second, against references measured in the same run.

References: (1) a vectorised numpy noise-free integrate-and-fire loop (V += u; s = V >= 1;
V -= s, one frame at a time, spikes stored as bool) -- the ratio column; (2) the slow literal
Algorithm 1 of tests/reference.py (substep loop), measured on a small pixel subset.

Shapes: MNIST (B = 256 test digits, T = 40, 28 x 28) and camera (B = 1, T = 400, 250 x 400,
the generated test chart). Usage:  python scripts/bench_engine.py [--device cuda] [--repeats 3]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import spikingsim  # noqa: E402
from spikingsim.data.chart import test_chart  # noqa: E402


def mnist_batch(n: int = 256) -> tuple[torch.Tensor, str]:
    try:
        from spikingsim.data.datasets import get_dataset
        ds = get_dataset("mnist", "test")
        return torch.stack([ds[i][0] for i in range(n)]), "MNIST test digits"
    except Exception as e:  # no MNIST files: same shape, uniform random content
        print(f"(MNIST unavailable: {e}; using uniform random images)")
        return torch.rand(n, 1, 28, 28, generator=torch.Generator().manual_seed(0)), "uniform random"


def numpy_if(u: np.ndarray, frames: int) -> float:
    v = np.random.default_rng(0).random(u.shape, dtype=np.float32)
    out = np.empty((frames,) + u.shape, dtype=bool)
    t = time.perf_counter()
    for n in range(frames):
        v += u
        s = v >= 1.0
        v -= s
        out[n] = s
    return time.perf_counter() - t


def best_of(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    dev = torch.device(args.device)
    mnist, content = mnist_batch()
    shapes = {
        f"MNIST B=256 T=40 28x28 ({content})": (mnist, 40),
        "camera B=1 T=400 250x400 (test chart)": (test_chart(250, 400).view(1, 1, 250, 400), 400),
    }
    models = ["pss", "ifm", "spikingsim", "released-code"]
    print(f"torch {torch.__version__}, device {dev}, threads {torch.get_num_threads()}")
    print(f"{'shape':44s} {'model':14s} {'Mpix-frames/s':>14s} {'x numpy IF':>11s} {'x Algorithm 1':>14s}")
    from reference import algorithm1
    for label, (imgs, T) in shapes.items():
        imgs = imgs.to(dev)
        pf = imgs.shape[0] * T * imgs.shape[-1] * imgs.shape[-2]
        cam = spikingsim.load_camera("ifm")
        u = cam.drive(imgs.float().cpu()).clamp(0, 1).numpy().astype(np.float32)
        t_np = min(numpy_if(u, T) for _ in range(args.repeats))
        r_np = pf / t_np
        # slow reference on 200 pixels of the same content, scaled to pixel-frames/s
        g = imgs.float().cpu().reshape(-1)[:200].numpy()
        t0 = time.perf_counter()
        algorithm1(g, T, rate_per_lum=cam.sensor.rate_per_lum, dark=None, seed=0)
        r_ref = 200 * T / (time.perf_counter() - t0)
        print(f"{label:44s} {'numpy IF':14s} {r_np / 1e6:14.1f} {1.0:11.2f} {r_np / r_ref:14.0f}")
        print(f"{label:44s} {'Algorithm 1':14s} {r_ref / 1e6:14.4f} {r_ref / r_np:11.4f} {1.0:14.0f}")
        for m in models:
            def run():
                s = spikingsim.simulate(imgs, T, m, seed=0)
                if s.is_cuda:
                    torch.cuda.synchronize()
            t = best_of(run, args.repeats)
            r = pf / t
            print(f"{label:44s} {m:14s} {r / 1e6:14.1f} {r / r_np:11.2f} {r / r_ref:14.0f}")


if __name__ == "__main__":
    main()
