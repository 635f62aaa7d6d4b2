"""Argument checks shared by every module: one message format, naming the argument.

Each check returns the value converted to a plain Python type or raises ``ValueError`` whose
message starts with the argument's name (``frames: expected an int >= 1, got 0``); the CLI maps
those names to the flags the user typed. ``bool`` is refused where a number is expected (``True``
is an int to Python, but never a frame count).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

SEED_LIMIT = 1 << 63


def is_int(value: Any) -> bool:
    """True for Python / numpy integers, False for bools and everything else."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def check_int(value: Any, name: str, minimum: int | None = 1, maximum: int | None = None) -> int:
    """``value`` as an int in [minimum, maximum] (either bound may be None).

    Example:
        >>> check_int(40, "frames")
        40
        >>> check_int(0, "frames")
        Traceback (most recent call last):
        ...
        ValueError: frames: expected an int >= 1, got 0
    """
    ok = is_int(value) and (minimum is None or value >= minimum) and (maximum is None or value <= maximum)
    if not ok:
        if minimum is not None and maximum is not None:
            want = f"an int in [{minimum}, {maximum}]"
        elif minimum is not None:
            want = f"an int >= {minimum}"
        elif maximum is not None:
            want = f"an int <= {maximum}"
        else:
            want = "an int"
        raise ValueError(f"{name}: expected {want}, got {value!r}")
    return int(value)


def check_seed(value: Any, name: str = "seed") -> int:
    """A seed: an int in [0, 2**63)."""
    if not is_int(value) or not 0 <= value < SEED_LIMIT:
        raise ValueError(f"{name}: expected an int in [0, 2**63), got {value!r}")
    return int(value)


def check_number(value: Any, name: str, lo: float | None = None, hi: float | None = None, *,
                 lo_open: bool = False, hi_open: bool = False, unit: str = "") -> float:
    """``value`` as a finite float within the bounds (open or closed), else a ValueError naming ``name``."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    v = float(value) if ok else math.nan
    ok = ok and math.isfinite(v)
    if ok and lo is not None:
        ok = v > lo if lo_open else v >= lo
    if ok and hi is not None:
        ok = v < hi if hi_open else v <= hi
    if not ok:
        interval = f"{'(' if lo_open else '['}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{')' if hi_open or hi is None else ']'}"
        raise ValueError(f"{name}: expected a finite number in {interval}{' ' + unit if unit else ''}, got {value!r}")
    return v


def check_period(value: Any, name: str = "frame_period_s") -> float:
    """A positive, finite duration in seconds (strings of numbers accepted, as HDF5 attributes may be)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a positive number of seconds, got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name}: expected a positive finite number of seconds, got {value!r}")
    return v


def check_frame_range(start_frame: Any, num_frames: Any, total: int, source: str | Path) -> tuple[int, int]:
    """Frames [start, stop) of a recording of ``total`` frames (``num_frames=None``: to the end)."""
    start = check_int(start_frame, "start_frame", minimum=0)
    if start >= total:
        raise ValueError(f"start_frame: {start} is beyond the {total} frames of {str(source)!r}")
    if num_frames is None:
        return start, total
    n = check_int(num_frames, "num_frames")
    if start + n > total:
        raise ValueError(f"num_frames: {n} frames from start_frame {start} run past the {total} frames of "
                         f"{str(source)!r}")
    return start, start + n


def error_line(e: BaseException) -> str:
    """The one line that says what went wrong; for an error re-raised from a DataLoader worker
    (``Caught ValueError in DataLoader worker process 0.`` + traceback) the original's last line."""
    lines = [x for x in str(e).splitlines() if x.strip()]
    if not lines:
        return type(e).__name__
    if lines[0].startswith("Caught ") and "DataLoader worker" in lines[0] and len(lines) > 1:
        last = lines[-1]
        return last.split(": ", 1)[1] if ": " in last else last
    return lines[0]


__all__ = ["error_line", "is_int", "check_int", "check_seed", "check_number", "check_period", "check_frame_range"]
