"""What the ``progress`` argument means, everywhere in the API.

``progress=True`` shows progress, ``False`` (or None) keeps quiet; the command line's switch is
``--no-progress``. Work that advances by countable items (conversion, training) draws a tqdm bar;
work that advances by stages (validation, diagnosis, the withheld-effect study) writes one line
per stage on stderr. A callable ``progress`` receives those lines instead (e.g. a logger).
"""
from __future__ import annotations

import sys
from typing import Any, Callable


def line_sink(progress: Any, prefix: str = "") -> Callable[[str], None]:
    """The callable that stage lines go to, for a ``progress`` argument (bool, None or callable)."""
    if callable(progress):
        return progress
    if progress:
        return lambda msg: print(f"{prefix}{msg}", file=sys.stderr, flush=True)
    return lambda msg: None


__all__ = ["line_sink"]
