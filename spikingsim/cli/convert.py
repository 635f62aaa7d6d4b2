"""``spikingsim convert``: a labelled image dataset to an HDF5 spike dataset (:mod:`spikingsim.data.convert`).

Under ``torchrun`` each rank converts its part and rank 0 assembles the file
(:mod:`spikingsim.data.distributed`).
"""
from __future__ import annotations

import argparse

from spikingsim.data.convert import convert, report


def _parse_shard(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard: expected I/N (e.g. 0/4), got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise ValueError(f"--shard: expected 0 <= I < N, got {text!r}")
    return i, n


def add_arguments(p: argparse.ArgumentParser) -> None:
    from spikingsim.cli.argtypes import nonneg_int, positive_int, size_hw
    from spikingsim.simulation.camera import preset_names
    from spikingsim.data.datasets import DATASET_NAMES, SPLITS
    p.add_argument("--dataset", required=True, help=f"{', '.join(DATASET_NAMES)}")
    p.add_argument("--split", default="train", choices=SPLITS,
                   help="valid = the last 10,000 images of train (it overlaps train); all = train then test")
    p.add_argument("--root", default=None,
                   help="dataset folder (image-folder: the images; default for MNIST: the per-user cache, see README)")
    p.add_argument("--labels", default=None, metavar="LABELS.csv",
                   help="image-folder without class sub-folders: a CSV of filename,label (default: label -1)")
    p.add_argument("--size", type=size_hw, default=None, metavar="HxW",
                   help="resize every image to HxW (e.g. 28x28); needed when the images' sizes differ")
    p.add_argument("--limit", type=positive_int, default=None, help="convert only the first N samples")
    p.add_argument("--model", default="spikingsim",
                   help=f"preset ({', '.join(preset_names())}) or camera .yaml")
    p.add_argument("--frames", type=positive_int, required=True, help="readout frames per sample (1 ms = 40)")
    p.add_argument("--seed", type=nonneg_int, required=True, help="sample i uses the random stream (seed, i)")
    p.add_argument("--out", required=True, help="output .h5")
    p.add_argument("--overwrite", action="store_true", help="replace an existing finished --out file")
    p.add_argument("--resume", action="store_true", help="continue an interrupted conversion")
    p.add_argument("--batch-size", type=positive_int, default=256, help="samples simulated per engine call")
    p.add_argument("--workers", type=nonneg_int, default=0, help="DataLoader workers decoding images")
    p.add_argument("--shard", default=None, help="I/N: convert the I-th of N contiguous slices")
    p.add_argument("--device", default=None,
                   help="simulation device (cpu, cuda); under torchrun cuda means each rank's cuda:LOCAL_RANK")
    p.add_argument("--dist-timeout", type=float, default=None,
                   help="torchrun only: seconds a rank waits for the others at each agreement point "
                        "(default 1800; the last one waits for the slowest rank to finish its part)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    from spikingsim.data import distributed

    launch = distributed.torchrun_env()
    if launch is not None:  # started by torchrun: each rank converts its part, rank 0 assembles
        return distributed.convert_main(args, launch)
    if args.dist_timeout is not None:
        raise ValueError("--dist-timeout: only for conversions launched by torchrun")
    r = convert(args.dataset, args.split, args.out, model=args.model, frames=args.frames, seed=args.seed,
                root=args.root, limit=args.limit, resume=args.resume, batch_size=args.batch_size,
                workers=args.workers, shard=_parse_shard(args.shard), device=args.device,
                progress=not args.no_progress, overwrite=args.overwrite, size=args.size, labels_csv=args.labels)
    report(r)
    return 0
