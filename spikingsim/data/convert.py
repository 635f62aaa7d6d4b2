"""Offline conversion: a labelled image dataset -> an HDF5 spike dataset (docs/design.md schema).

Row ``i`` of the file is ``SpikeDataset(get_dataset(name, split), T, model, seed)[i]`` bit for
bit: both simulate image ``i`` with the stream ``(seed, i)``. The file's ``rng_version`` attribute
records which random stream drew it (2: the compiled kernel; 1: the torch engine). Batches are simulated in the main
process (CPU or GPU) while DataLoader workers decode images; the writer
(:class:`spikingsim.formats.h5store.SpikeH5Writer`) compresses in a background thread and makes the
conversion crash-safe: ``kill -9`` then the same command with ``--resume`` gives the identical file.
Memory stays bounded by one batch plus the writer's in-flight chunks, whatever N is.
Under ``torchrun`` each rank converts one chunk-aligned shard and rank 0 joins them into the same
file (:mod:`spikingsim.data.distributed`).
"""
from __future__ import annotations

import contextlib
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader, Subset

from spikingsim.checks import check_int, error_line
from spikingsim.formats.atomic import refuse_overwrite
from spikingsim.simulation.camera import load_camera
from spikingsim.simulation.engine import check_memory, rng_version_for, simulate, torch_on_one_thread
from spikingsim.data.transforms import IndexedDataset


def _collate_same_size(batch: list) -> Any:
    """DataLoader collation that names ``size`` (not torch.stack) when images differ in size."""
    from torch.utils.data import default_collate
    shapes = sorted({tuple(item[0].shape) for item in batch})
    if len(shapes) > 1:
        raise ValueError(f"size: the dataset's images have different sizes ({', '.join(map(str, shapes[:3]))}); "
                         "resize them all with --size HxW (Python: size=(H, W))")
    return default_collate(batch)


@contextlib.contextmanager
def _unresumable(w: Any):
    """Mark the partial conversion failed when bad data or settings stop it (resuming repeats them).

    Interruptions (Ctrl-C, kill) and OS errors (disk full) stay resumable.
    """
    try:
        yield
    except (ValueError, TypeError, IndexError, RuntimeError) as e:
        w.mark_failed(error_line(e))
        raise


@dataclass(frozen=True)
class ConversionPlan:
    """What a conversion makes, known before simulating: the source, the camera, the rows and the
    file's layout and attributes (the unsharded file's; a shard adds its shard attributes)."""
    ds: Any             # the source dataset
    cam: Any            # the camera model
    n_total: int        # rows of the whole conversion (the first ``limit`` items)
    height: int
    width: int
    chunk_rows: int     # rows per HDF5 chunk; shards are cut on multiples of it
    attrs: dict         # the file's attributes (SpikeH5Writer ``attrs``)


def plan_conversion(dataset: Any, split: str, *, model: Any = "spikingsim", frames: int = 40, seed: int = 0,
                    root: str | Path | None = None, limit: int | None = None, size: tuple[int, int] | None = None,
                    labels_csv: str | Path | None = None, device: str | torch.device | None = None
                    ) -> ConversionPlan:
    """Check the conversion arguments and open the source (see :func:`convert` for them).

    Raises:
        ValueError: bad arguments (named).
    """
    from spikingsim.data.datasets import describe, get_dataset
    from spikingsim.formats.h5store import default_chunk_rows

    frames = check_int(frames, "frames", minimum=1)
    seed = check_int(seed, "seed", minimum=0)
    cam = load_camera(model)
    ds = get_dataset(dataset, split, root, size=size,
                     **({"labels_csv": labels_csv} if labels_csv is not None else {}))
    n_total = len(ds)
    if limit is not None:
        limit = check_int(limit, "limit", minimum=1)
        n_total = min(n_total, limit)
    img0, _ = ds[0]
    H, W = int(img0.shape[-2]), int(img0.shape[-1])
    attrs = {"model": cam.name, "config": cam.to_json(), "seed": seed, "source": describe(ds),
             "split": split, "frame_period_s": cam.frame_period_s,
             "dataset_rows": n_total, "rng_version": rng_version_for(cam, device or "cpu")}
    return ConversionPlan(ds, cam, n_total, H, W, default_chunk_rows(frames, H, W), attrs)


def shard_count(n_rows: int, chunk_rows: int, wanted: int) -> int:
    """How many of ``wanted`` chunk-aligned shards of ``n_rows`` rows have rows: min(wanted, chunks).

    Example:
        >>> shard_count(100, 16, 4), shard_count(20, 16, 4)
        (4, 2)
    """
    return min(wanted, -(-n_rows // chunk_rows))


def convert(dataset: Any, split: str, out: str | Path, *, model: Any = "spikingsim", frames: int = 40,
            seed: int = 0, root: str | Path | None = None, limit: int | None = None, resume: bool = False,
            batch_size: int = 256, workers: int = 0, shard: tuple[int, int] | None = None,
            device: str | torch.device | None = None, progress: bool = True, overwrite: bool = False,
            size: tuple[int, int] | None = None, labels_csv: str | Path | None = None) -> dict[str, Any]:
    """Convert ``dataset``/``split`` (first ``limit`` items; shard ``shard = (I, N)``) to ``out``.

    ``overwrite`` lets a new conversion replace a finished ``out`` (default: refuse before any
    work). ``size`` (H, W) resizes every image; ``labels_csv`` labels a flat image folder (see
    :func:`spikingsim.data.datasets.get_dataset`). An error that resuming would repeat (bad data or
    settings) is recorded in the partial conversion, so readers do not advise ``--resume``.

    Returns:
        dict with ``path``, ``rows``, ``seconds``, ``sim_seconds`` (time inside the engine),
        ``bytes`` and ``resumed_from``.
    Raises:
        ValueError: bad arguments (named), an empty shard, a resume that does not match the
            partial file. FileExistsError: ``out`` is finished and ``overwrite`` is false.
    """
    from spikingsim.formats.h5store import SpikeH5Writer, shard_range

    batch_size = check_int(batch_size, "batch_size", minimum=1)
    workers = check_int(workers, "workers", minimum=0)
    if not (resume and Path(out).exists()):  # with --resume, a finished identical file counts as done
        refuse_overwrite(out, overwrite, "out")
    plan = plan_conversion(dataset, split, model=model, frames=frames, seed=seed, root=root, limit=limit,
                           size=size, labels_csv=labels_csv, device=device)
    ds, cam, n_total, H, W, chunk_rows = plan.ds, plan.cam, plan.n_total, plan.height, plan.width, plan.chunk_rows
    check_memory(min(batch_size, n_total), frames, H * W, what="batch_size", packed=True)
    start, stop = (0, n_total) if shard is None else shard_range(n_total, shard[0], shard[1], align=chunk_rows)
    if start == stop:
        raise ValueError(f"--shard: shard {shard[0]}/{shard[1]} is empty: {n_total} rows are cut in chunks of "
                         f"{chunk_rows}, so at most {shard_count(n_total, chunk_rows, shard[1])} shards have rows")
    attrs = dict(plan.attrs)
    if shard is not None:
        attrs.update(shard_index=shard[0], shard_count=shard[1], row_offset=start, total_rows=n_total)
    t_start = time.perf_counter()
    sim_s = 0.0
    with SpikeH5Writer(out, n_rows=stop - start, height=H, width=W, frames=frames, attrs=attrs,
                       resume=resume, chunk_rows=chunk_rows, overwrite=overwrite) as w, _unresumable(w):
        first = w.rows_done
        todo = range(start + first, stop)
        if len(todo):
            direct = hasattr(ds, "batch") and workers == 0
            if direct:  # in-memory tensors: slice batches directly
                def batches():
                    for b0 in range(todo.start, todo.stop, batch_size):
                        idx = torch.arange(b0, min(todo.stop, b0 + batch_size))
                        # one torch thread: the writer's compression thread keeps a core busy, and
                        # OpenMP workers of a two-thread copy wait for it
                        with torch_on_one_thread(True):
                            x, y = ds.batch(idx)
                        yield x, y, idx
                it = batches()
            else:
                it = DataLoader(IndexedDataset(Subset(ds, list(todo))), batch_size=batch_size,
                                num_workers=workers, shuffle=False, collate_fn=_collate_same_size)
            bar = None
            if progress:
                from tqdm import tqdm
                bar = tqdm(total=stop - start, initial=first, unit="sample", desc=f"convert {Path(out).name}",
                           dynamic_ncols=True, smoothing=0.1)
            for x, y, idx in it:
                # the DataLoader yields Subset positions; the stream needs dataset indices
                gidx = idx if direct else torch.as_tensor(idx) + todo.start
                t0 = time.perf_counter()
                # bit-packed by the kernel in the file's layout: the writer stores the words as they are
                spikes = simulate(x, frames, cam, seed=seed, index=gidx, device=device, packed=True)
                sim_s += time.perf_counter() - t0
                w.write(spikes, y)
                if bar is not None:
                    bar.update(len(gidx))
            if bar is not None:
                bar.close()
        path = w.finish()
    seconds = time.perf_counter() - t_start
    return {"path": str(path), "rows": stop - start, "resumed_from": first, "seconds": seconds,
            "sim_seconds": sim_s, "bytes": Path(path).stat().st_size}


def report(r: dict[str, Any]) -> None:
    """Print the one-line summary of a :func:`convert` result."""
    rate = r["rows"] / r["seconds"] if r["seconds"] > 0 else float("inf")
    ratio = r["sim_seconds"] / r["seconds"] if r["seconds"] > 0 else float("nan")
    line = (f"{r['path']}: {r['rows']} rows ({r['resumed_from']} already done) in {r['seconds']:.1f} s "
            f"({rate:.0f} samples/s), {r['bytes'] / 1e6:.1f} MB; engine time / total = {ratio:.2f}\n")
    # One write with its newline: torchrun's ranks share one pipe and run Python with -u, where
    # print() writes the text and the newline separately, so two ranks' reports ran into one line.
    sys.stdout.write(line)
    sys.stdout.flush()
