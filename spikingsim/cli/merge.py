"""``spikingsim merge``: join the shard files of a conversion (:func:`spikingsim.formats.h5store.merge_shards`)."""
from __future__ import annotations

from typing import Any

from spikingsim.formats.h5store import h5_info, merge_shards


def add_arguments(parser: Any) -> Any:
    """Add the ``spikingsim merge`` arguments to an ``argparse`` (sub)parser; returns it."""
    parser.add_argument("shards", nargs="+", help="shard files written by `spikingsim convert --shard I/N`")
    parser.add_argument("--out", required=True, help="merged output .h5")
    parser.add_argument("--virtual", action="store_true",
                        help="write an HDF5 virtual dataset referring to the shards instead of copying them")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    return parser


def main(args: Any) -> int:
    """Run ``spikingsim merge`` for parsed ``args`` (see :func:`add_arguments`); returns 0."""
    out = merge_shards(args.shards, args.out, virtual=args.virtual, overwrite=args.overwrite)
    info = h5_info(out, max_rows=1)
    print(f"merged {len(args.shards)} shards -> {out} ({info['n_rows']} rows"
          f"{', virtual' if args.virtual else ''})")
    return 0
