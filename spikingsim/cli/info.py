"""``spikingsim info``: shape, attributes and rate statistics of a spike file (:func:`spikingsim.formats.io.file_info`)."""
from __future__ import annotations

import json
from typing import Any

from spikingsim.formats.io import file_info, format_info


def add_arguments(parser: Any) -> Any:
    """Add the ``spikingsim info`` arguments to an ``argparse`` (sub)parser; returns it."""
    parser.add_argument("file", help="spike file: .npz, .dat, .h5 (FILE.h5#i for one row of a dataset)")
    parser.add_argument("--height", type=int, default=None, help=".dat frame height (default 250)")
    parser.add_argument("--width", type=int, default=None, help=".dat frame width (default 400)")
    parser.add_argument("--header-cols", type=int, default=0, help=".dat extra columns per row (e.g. 16)")
    parser.add_argument("--layout", choices=("THW", "HWT"), default=None, help=".npz array layout override")
    parser.add_argument("--index", type=int, default=None, help="row of a spike dataset .h5")
    parser.add_argument("--max-rows", type=int, default=None, help="rows of a dataset to compute rates over (default all)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    return parser


def main(args: Any) -> int:
    """Run ``spikingsim info`` for parsed ``args`` (see :func:`add_arguments`); returns 0.

    Raises:
        FileNotFoundError, ValueError: bad file or arguments (the CLI prints one line, exit 1).
    """
    info = file_info(args.file, args.height, args.width, args.layout, header_cols=args.header_cols,
                     index=args.index, max_rows=args.max_rows)
    print(json.dumps(info, indent=2, default=str) if args.json else format_info(info))
    return 0
