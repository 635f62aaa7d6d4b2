#!/usr/bin/env python
"""Pipeline benchmarks: offline conversion vs the engine alone, and on-the-fly vs preloaded training.

1. Convert MNIST train + test (70,000 digits, or --limit per split) at T = 40 with the spikingsim
   model; print wall time, samples/s, file size, and the ratio (engine-only time for the same
   images, bit-packed output as convert asks for) / (conversion time) -- target >= 0.7 (packing, compression and I/O cost less than half
   of the simulation).
2. A LeNet-5 training loop fed by SpikeDataset through a DataLoader (simulation in --workers worker
   processes, one torch thread each) vs the same loop over preloaded spike tensors; ratio of
   steps/s (target >= 0.9 on the same device), the median of --rounds alternated rounds.

Usage: python scripts/bench_pipeline.py [--limit N] [--steps 150] [--workers 1] [--rounds 3] [--out DIR]

After the conversion it also prints the HDF5 chunk compression of the converted test split:
the writer's deflate (libdeflate) against zlib at the same level, MB/s on one thread and ratio.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import zlib
from pathlib import Path

import torch
from torch.utils.data import DataLoader

# training/ runs from the checkout (it is not installed): import it from the repository root
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import spikingsim  # noqa: E402
from spikingsim.data.convert import convert
from spikingsim.data.datasets import get_dataset
from spikingsim.data.transforms import SpikeDataset


def bench_convert(limit: int | None, out: Path) -> None:
    total_rows = total_s = total_bytes = 0.0
    engine_s = 0.0
    for split in ("train", "test"):
        path = out / f"mnist_{split}.h5"
        r = convert("mnist", split, path, model="spikingsim", frames=40, seed=0, limit=limit, progress=True)
        total_rows += r["rows"]
        total_s += r["seconds"]
        total_bytes += r["bytes"]
        ds = get_dataset("mnist", split)
        n = r["rows"]
        t = time.perf_counter()
        for b0 in range(0, n, 256):  # the engine alone on the same images, same batches
            idx = torch.arange(b0, min(n, b0 + 256))
            x, _ = ds.batch(idx)
            spikingsim.simulate(x, 40, "spikingsim", seed=0, index=idx, packed=True)  # as convert calls it
        engine_s += time.perf_counter() - t
    print(f"convert: {int(total_rows)} digits in {total_s:.1f} s ({total_rows / total_s:.0f} samples/s), "
          f"{total_bytes / 1e6:.1f} MB; engine alone {engine_s:.1f} s; "
          f"ratio engine/convert = {engine_s / total_s:.2f} (target >= 0.7)")
    bench_deflate(out / "mnist_test.h5")


def bench_deflate(path: Path) -> None:
    """The file's gzip chunks as the writer compresses them (libdeflate, spikingsim.formats.hdf5.deflate)
    against zlib at the same level: MB/s of raw packed spikes on one thread and compression ratio."""
    import h5py

    from spikingsim.formats.hdf5 import H5_COMPRESSION_LEVEL, _libdeflate, deflate
    with h5py.File(path, "r") as f:
        ds = f["spikes"]
        rows = ds.chunks[0]
        raw = ds[: min(len(ds), 40 * rows)]
    chunks = [raw[i:i + rows].tobytes() for i in range(0, len(raw), rows)]
    level = H5_COMPRESSION_LEVEL
    res = {}
    for name, fn in (("deflate (libdeflate)" if _libdeflate is not None else "deflate (zlib: libdeflate missing)", deflate),
                     ("zlib", zlib.compress)):
        ts = []
        for _ in range(4):  # the first is a warm-up
            t = time.perf_counter()
            size = sum(len(fn(c, level)) for c in chunks)
            ts.append(time.perf_counter() - t)
        n = sum(len(c) for c in chunks)
        res[name] = (n / statistics.median(ts[1:]) / 1e6, n / size)
    print("HDF5 chunk compression, level " + str(level) + ", one thread: "
          + ", ".join(f"{k} {v[0]:.0f} MB/s, ratio {v[1]:.2f}" for k, v in res.items()))


def lenet() -> torch.nn.Module:
    from training.models import build_model
    return build_model("ann", input_scale=2.0)


def steps_per_s(batches, steps: int) -> float:
    model = lenet()
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    it = iter(batches)
    done, t = 0, None
    while done < steps:
        x, y = next(it)
        loss = torch.nn.functional.cross_entropy(model(x), torch.as_tensor(y))
        opt.zero_grad()
        loss.backward()
        opt.step()
        done += 1
        if done == 5:  # skip start-up (worker spawn, first batches)
            t = time.perf_counter()
    return (steps - 5) / (time.perf_counter() - t)


def bench_training(steps: int, workers: int, batch: int, rounds: int) -> None:
    torch.set_num_threads(1)
    train = get_dataset("mnist", "train")
    n = (steps + 10) * batch
    sds = SpikeDataset(torch.utils.data.Subset(train, range(n)), 40, "spikingsim", seed=0)
    dl = DataLoader(sds, batch_size=batch, num_workers=workers, shuffle=False,
                    worker_init_fn=lambda _: torch.set_num_threads(1), persistent_workers=workers > 0)
    x, _ = train.batch(torch.arange(n))
    spikes = spikingsim.simulate(x, 40, "spikingsim", seed=0, index=torch.arange(n))
    labels = train.labels[:n]
    pre = [(spikes[i:i + batch], labels[i:i + batch]) for i in range(0, n, batch)]
    # rounds alternate the two loops, so a drift of the machine's speed (these vCPUs ramp, and
    # other processes come and go) falls on both; the ratio is the median of the rounds' ratios
    fly, loaded = [], []
    for _ in range(max(1, rounds)):
        fly.append(steps_per_s(dl, steps))
        loaded.append(steps_per_s(pre, steps))
    ratios = sorted(f / p for f, p in zip(fly, loaded))
    print(f"training loop (LeNet-5 ann, batch {batch}, 1 torch thread, {workers} worker(s)), {len(ratios)} alternated "
          f"rounds: on the fly {statistics.median(fly):.1f} steps/s, preloaded {statistics.median(loaded):.1f} "
          f"steps/s (medians), ratio {statistics.median(ratios):.2f} (rounds {', '.join(f'{r:.2f}' for r in ratios)}; "
          "target >= 0.9)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--limit", type=int, default=None, help="digits per split (default: all)")
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--skip-convert", action="store_true")
    ap.add_argument("--rounds", type=int, default=3, help="alternated on-the-fly / preloaded rounds (default 3)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        if not args.skip_convert:
            bench_convert(args.limit, out)
    bench_training(args.steps, args.workers, args.batch_size, args.rounds)


if __name__ == "__main__":
    main()
