#!/usr/bin/env python
"""Engine speed in pixel-frames per second, against references measured in the same run.

Reference (the ratio column): a vectorised numpy noise-free integrate-and-fire loop (V += u;
s = V >= 1; V -= s, one frame at a time, spikes stored as bool), one thread. Also shown: the slow
literal Algorithm 1 of tests/reference.py on a 200-pixel subset, and the torch engine (rng
version 1, the fallback for devices without the kernel).

Shapes: MNIST (B = 256 test digits, T = 40, 28 x 28) and camera (B = 1, T = 400, 250 x 400, the
generated test chart). Models: spikingsim, ifm, pss, released-code; bool and bit-packed output;
1 and 2 kernel threads. Every figure is the median of --repeats runs after one warm-up. Then
where one call's time goes (``spikingsim.simulation.kernel.profile``: torch pre-work, Python and
ctypes, and the C library's own timers for thread start, output zeroing, pixel walks and the
wait for the other thread) and the kernel's micro-costs: ns per budget draw (Gamma(N)/N), per
crossing of a noise-free, a spikingsim and an ifm + threshold-noise walk (the diagnosis's most
common camera), and per pixel-frame of output zeroing.

With ``--device cuda`` it measures the Triton kernel instead (spikingsim/simulation/triton_kernel.py,
the backend a CUDA device gets): MNIST B = 1024 and camera B = 8, every model, bool and packed,
against a noise-free torch IF loop on the same GPU and the torch engine there, and says whether
the issue's goal of 1e10 pixel-frames/s is met.

Usage:  python scripts/bench_engine.py [--device cpu|cuda] [--repeats 3] [--quick] [--cpu-time] [--split-only]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import spikingsim  # noqa: E402
from spikingsim import Simulator
from spikingsim.simulation import kernel  # noqa: E402
from spikingsim.data.chart import test_chart  # noqa: E402


def mnist_batch(n: int = 256) -> tuple[torch.Tensor, str]:
    try:
        from spikingsim.data.datasets import get_dataset
        ds = get_dataset("mnist", "test")
        return torch.stack([ds[i][0] for i in range(n)]), "MNIST test digits"
    except Exception as e:  # no MNIST files: same shape, uniform random content
        print(f"(MNIST unavailable: {e}; using uniform random images)")
        return torch.rand(n, 1, 28, 28, generator=torch.Generator().manual_seed(0)), "uniform random"


# the clock of the throughput table: wall time, or (--cpu-time) the process's CPU time, which a
# shared machine's other processes barely change (for 1 thread; 2 threads then show their sum)
CLOCK = time.perf_counter


def numpy_if(u: np.ndarray, frames: int) -> float:
    v = np.random.default_rng(0).random(u.shape, dtype=np.float32)
    out = np.empty((frames,) + u.shape, dtype=bool)
    t = CLOCK()
    for n in range(frames):
        v += u
        s = v >= 1.0
        v -= s
        out[n] = s
    return CLOCK() - t


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = CLOCK()
        fn()
        times.append(CLOCK() - t)
    return statistics.median(times)


def paired_time(fn, reference, repeats: int) -> tuple[float, float]:
    """``fn``'s median time and its speed relative to ``reference`` (a function returning its own
    time), the two timed alternately after a warm-up: the median of per-pair time ratios, so a
    change of machine speed during the run (the reference itself swings 1.5x on a shared host)
    moves both sides of each pair alike. Each side runs twice per pair and its second run is
    timed: a 2-thread call right after the 1-thread numpy loop otherwise starts on a vCPU that
    idled through it and is still ramping up (10-30 ms on these vCPUs, longer than an MNIST call)."""
    fn()
    reference()
    times, ratios = [], []
    for _ in range(repeats):
        reference()
        t_ref = reference()
        fn()
        t = CLOCK()
        fn()
        times.append(CLOCK() - t)
        ratios.append(t_ref / times[-1])
    return statistics.median(times), statistics.median(ratios)


def call_split(imgs: torch.Tensor, T: int, model: str, packed: bool, threads: int, repeats: int) -> dict:
    """One ``simulate`` call split into its parts (seconds, medians over ``repeats`` calls after a
    warm-up): torch pre-work (checks, luminance, drive maps: everything outside
    ``KernelStream.run``), Python + ctypes inside ``run`` (parameters, output allocation), and in
    C the thread start, output zeroing and pixel walks (both summed over threads) and the wait."""
    torch.set_num_threads(threads)
    rows = []
    for r in range(repeats + 1):
        with kernel.profile() as rec:
            t = time.perf_counter()
            s = spikingsim.simulate(imgs, T, model, seed=0, packed=packed)
            total = time.perf_counter() - t
        (k,) = rec
        if r:
            rows.append(dict(k, total=total, torch=total - k["before"] - k["ctypes"] - k["wall"] - k["after"],
                             python=k["before"] + k["ctypes"] + k["after"]))
    med = {key: statistics.median(row[key] for row in rows) for key in rows[0]}
    med["spikes"] = int(s.sum()) if not packed else int(np.unpackbits(s.numpy()).sum())
    return med


def where_the_time_goes(shapes: dict, repeats: int) -> None:
    """Each call's split (ms), then the kernel's micro-costs (ns, 1 thread)."""
    print("where one simulate() call's time goes (ms, median; C zeroing and walks summed over threads):")
    print(f"  {'shape':8s} {'model':11s} {'out':6s} {'thr':>3s} {'total':>8s} {'torch':>7s} {'python':>7s} "
          f"{'C start':>7s} {'zeroing':>8s} {'walks':>8s} {'wait':>6s}   ns/spike (walks)  ns/pf (zeroing)")
    for label, (imgs, T) in shapes.items():
        short = label.split()[0]
        for model in ("spikingsim", "ifm"):
            for packed in (False, True):
                for thr in (1, 2):
                    m = call_split(imgs, T, model, packed, thr, repeats)
                    ms = {k: v * 1e3 for k, v in m.items() if isinstance(v, float)}
                    print(f"  {short:8s} {model:11s} {'packed' if packed else 'bool':6s} {thr:3d} {ms['total']:8.2f} "
                          f"{ms['torch']:7.2f} {ms['python']:7.2f} {ms['threads_start']:7.3f} {ms['zero']:8.2f} "
                          f"{ms['walk']:8.2f} {ms['wait']:6.2f}   {m['walk'] / max(m['spikes'], 1) * 1e9:8.2f}"
                          f"{m['zero'] / m['pixel_frames'] * 1e9:17.3f}")
    torch.set_num_threads(1)
    print("kernel micro-costs (1 thread, camera shape):")
    n = 2_000_000
    t = median_time(lambda: kernel.budgets(12345, 0, n, photons=187245.0), repeats)
    print(f"  budget draw Gamma(N)/N, N = 187245 (ziggurat + Marsaglia-Tsang): {t / n * 1e9:6.2f} ns/draw")
    t = median_time(lambda: kernel.budgets(12345, 0, n, sigma=0.05), repeats)
    print(f"  budget draw 1 + sigma z (threshold noise):                       {t / n * 1e9:6.2f} ns/draw")
    ifm_threshold = {"base": "integrate-and-fire", "reset": "subtract", "init": "uniform-potential",
                     "effects": [{"name": "threshold_noise", "sigma": 0.05}]}  # the diagnosis's usual camera
    for model, what in (("ifm", "noise-free walk, per crossing (G = 1, u = 0.496)"),
                        ("spikingsim", "spikingsim walk, per crossing incl. draw + dark"),
                        (ifm_threshold, "ifm + threshold noise walk, per crossing incl. draw")):
        img = torch.full((1, 250, 400), 1.0)
        m = call_split(img, 400, model, True, 1, repeats)
        print(f"  {what:62s} {m['walk'] / m['spikes'] * 1e9:6.2f} ns")
    for packed in (False, True):
        m = call_split(torch.zeros(1, 250, 400), 400, "ifm", packed, 1, repeats)
        print(f"  output zeroing at zero drive ({'packed' if packed else 'bool'}), per pixel-frame:"
              f"{'':14s} {m['zero'] / m['pixel_frames'] * 1e9:6.3f} ns (whole call {m['total'] / m['pixel_frames'] * 1e9:.3f})")


def torch_if_gpu(u: torch.Tensor, frames: int) -> None:
    """The noise-free IF loop of numpy_if, as torch ops on the GPU (the reference of the CUDA table)."""
    v = torch.rand(u.shape, generator=torch.Generator(u.device).manual_seed(0), device=u.device)
    out = torch.empty((frames,) + u.shape, dtype=torch.bool, device=u.device)
    for n in range(frames):
        v += u
        s = v >= 1.0
        v -= s.float()
        out[n] = s
    torch.cuda.synchronize()


def bench_cuda(args, dev: torch.device) -> None:
    """The Triton kernel at MNIST B = 1024 and camera B = 8 (pixel-frames/s, ratio to a torch IF loop)."""
    from spikingsim.simulation import triton_kernel
    from spikingsim.simulation.engine import backend_for
    triton_kernel.BLOCK = args.block or triton_kernel.BLOCK
    triton_kernel.NUM_WARPS = args.warps or triton_kernel.NUM_WARPS
    mnist, content = mnist_batch(1024)
    shapes = {
        f"MNIST B=1024 T=40 28x28 ({content})": (mnist, 40),
        "camera B=8 T=400 250x400 (test chart)": (test_chart(250, 400).expand(8, 1, 250, 400), 400),
    }
    models = ["spikingsim", "ifm", "pss", "released-code"]
    print(f"torch {torch.__version__}, device {torch.cuda.get_device_name(dev)}, "
          f"backend {backend_for('spikingsim', dev)} (rng version 2), BLOCK {triton_kernel.BLOCK}, "
          f"warps {triton_kernel.NUM_WARPS}")
    print(f"{'shape':40s} {'model':14s} {'backend':8s} {'out':6s} {'Gpix-frames/s':>14s} {'x torch IF':>11s}")
    best = 0.0
    for label, (imgs, T) in shapes.items():
        imgs = imgs.to(dev).contiguous()
        pf = imgs.shape[0] * T * imgs.shape[-1] * imgs.shape[-2]
        u = spikingsim.load_camera("ifm").drive(imgs.float()).clamp(0, 1)
        r_ref = pf / median_time(lambda: torch_if_gpu(u, T), args.repeats)

        def row(model, backend, out, r):
            print(f"{label:40s} {model:14s} {backend:8s} {out:6s} {r / 1e9:14.2f} {r / r_ref:11.2f}")

        row("torch IF loop", "torch", "bool", r_ref)
        for m in models:
            for packed in (False, True):
                def run():
                    spikingsim.simulate(imgs, T, m, seed=0, packed=packed)
                    torch.cuda.synchronize()
                r = pf / median_time(run, args.repeats)
                best = max(best, r) if m == "spikingsim" else best
                row(m, backend_for(m, dev), "packed" if packed else "bool", r)
        if not args.quick:
            def run_torch():
                spikingsim.simulate(imgs, T, "spikingsim", seed=0, backend="torch")
                torch.cuda.synchronize()
            row("spikingsim", "torch", "bool", pf / median_time(run_torch, args.repeats))
    print(f"goal >= 1e10 pixel-frames/s for spikingsim: {'met' if best >= 1e10 else 'MISSED'} "
          f"(best {best / 1e9:.2f} G)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="skip Algorithm 1 and the torch engine at camera shape")
    ap.add_argument("--block", type=int, default=None, help="cuda: pixels per Triton program (power of two >= 8)")
    ap.add_argument("--warps", type=int, default=None, help="cuda: warps per Triton program")
    ap.add_argument("--split-only", action="store_true", help="only where the time goes (no throughput table)")
    ap.add_argument("--cpu-time", action="store_true",
                    help="time the throughput table by process CPU time (robust on a shared machine; "
                         "2-thread rows then show the CPU time of both threads)")
    args = ap.parse_args()
    global CLOCK
    if args.cpu_time:
        CLOCK = time.process_time
    dev = torch.device(args.device)
    if dev.type == "cuda":
        return bench_cuda(args, dev)
    mnist, content = mnist_batch()
    shapes = {
        f"MNIST B=256 T=40 28x28 ({content})": (mnist, 40),
        "camera B=1 T=400 250x400 (test chart)": (test_chart(250, 400).view(1, 1, 250, 400), 400),
    }
    models = ["spikingsim", "ifm", "pss", "released-code"]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"torch {torch.__version__}, device {dev}, usable CPUs {cpus}, load average (1 min) {load:.2f}, "
          f"clock {'process CPU time' if args.cpu_time else 'wall'}, "
          f"kernel {'built' if kernel.available() else 'NOT built'}"
          f"{', AVX2' if kernel.available() and kernel.has_avx2() else ''}")
    print("kernel rows: x numpy IF = median of per-pair ratios; a pair: two numpy-loop runs then two kernel calls, "
          "the second of each timed")
    print(f"{'shape':40s} {'model':14s} {'backend':8s} {'out':6s} {'thr':>3s} {'Mpix-frames/s':>14s} {'x numpy IF':>11s}")
    from reference import algorithm1
    for label, (imgs, T) in shapes.items() if not args.split_only else ():
        imgs = imgs.to(dev)
        pf = imgs.shape[0] * T * imgs.shape[-1] * imgs.shape[-2]
        cam = spikingsim.load_camera("ifm")
        u = cam.drive(imgs.float().cpu()).clamp(0, 1).numpy().astype(np.float32)
        torch.set_num_threads(1)
        numpy_if(u, T)  # warm-up (before this, the first of the runs below counted)
        t_np = statistics.median(numpy_if(u, T) for _ in range(args.repeats))
        r_np = pf / t_np

        def row(model, backend, out, thr, r, ratio=None):
            ratio = r / r_np if ratio is None else ratio
            print(f"{label:40s} {model:14s} {backend:8s} {out:6s} {thr:3d} {r / 1e6:14.1f} {ratio:11.2f}")

        row("numpy IF", "numpy", "bool", 1, r_np)
        if not args.quick:
            g = imgs.float().cpu().reshape(-1)[:200].numpy()
            t0 = time.perf_counter()
            algorithm1(g, T, rate_per_lum=cam.sensor.rate_per_lum, dark=None, seed=0)
            row("Algorithm 1", "python", "bool", 1, 200 * T / (time.perf_counter() - t0))
        sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
        if dev.type == "cpu" and kernel.available():
            for m in models:
                for packed in (False, True):
                    for thr in (1, 2):
                        torch.set_num_threads(thr)
                        t, ratio = paired_time(lambda: spikingsim.simulate(imgs, T, m, seed=0, packed=packed),
                                               lambda: numpy_if(u, T), args.repeats)
                        row(m, "kernel", "packed" if packed else "bool", thr, pf / t, ratio)
        torch.set_num_threads(1 if dev.type == "cpu" else torch.get_num_threads())
        for m in models if (dev.type != "cpu" or not args.quick or T == 40) else ():
            def run():
                spikingsim.simulate(imgs, T, m, seed=0, backend="torch")
                sync()
            row(m, "torch", "bool", torch.get_num_threads(), pf / median_time(run, args.repeats))
    if dev.type == "cpu" and kernel.available():
        where_the_time_goes(shapes, args.repeats)
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        print(f"load average (1 min) at the end: {load:.2f}")


if __name__ == "__main__":
    main()
