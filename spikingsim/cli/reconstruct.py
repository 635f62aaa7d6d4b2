"""``spikingsim reconstruct``: intensity images or videos from a spike recording (TFW, TFI, TFP).

A thin wrapper over :mod:`spikingsim.analysis.reconstruct`: read the recording, pick the frames, call
``tfw`` / ``tfi`` / ``tfp`` and write a PNG (one image) or a GIF / MP4 / AVI (a sequence).

What each output means (rates in spikes per readout frame; 1 = saturation):

- ``.png``: one image. ``tfw``: spikes per frame over ``--window-ms`` starting at ``--start-ms``
  (default: the whole recording from ``--start-ms``). ``tfp``: the same window (TFP's frame at
  that time). ``tfi``: 1 / the inter-spike interval around frame ``--start-ms``.
- ``.gif`` / ``.mp4`` / ``.avi``: a sequence from ``--start-ms`` on. ``tfw``: consecutive
  non-overlapping windows of ``--window-ms`` (a last incomplete window is dropped, and the
  command says so); ``tfp``: the window sliding one frame at a time; ``tfi``: one image per frame.
"""
from __future__ import annotations

import argparse
import math
import sys

from spikingsim.cli.argtypes import positive_float, positive_int
from spikingsim.analysis import reconstruct as R

__all__ = ["add_arguments", "main", "reconstruct_file"]


def _ms(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected milliseconds, got {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected milliseconds >= 0, got {text!r}")
    return v


def _percentiles(text: str):
    if text.lower() == "none":
        return None
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI (e.g. 1,99) or 'none', got {text!r}") from None
    if not 0 <= lo < hi <= 100:
        raise argparse.ArgumentTypeError(f"expected 0 <= LO < HI <= 100, got {text!r}")
    return lo, hi


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Arguments of ``spikingsim reconstruct`` (see the module docstring)."""
    parser.add_argument("recording", metavar="REC", help="spike file: .npz, .dat or .h5[#i]")
    parser.add_argument("--method", choices=R.METHODS, default="tfw",
                        help="tfw: spike count in a window; tfi: 1 / inter-spike interval; tfp: sliding window")
    parser.add_argument("--window-ms", type=_ms, default=None,
                        help="window length in ms (tfw: default the whole recording; tfp: required)")
    parser.add_argument("--start-ms", type=_ms, default=0.0, help="start of the reconstruction in ms (default 0)")
    parser.add_argument("--out", required=True, metavar="IMAGE",
                        help="output .png (one image) or .gif/.mp4/.avi; missing folders are created")
    parser.add_argument("--height", type=positive_int, default=None, help="frame height (.dat; checked for others)")
    parser.add_argument("--width", type=positive_int, default=None, help="frame width (.dat; checked for others)")
    parser.add_argument("--percentiles", type=_percentiles, default=(1.0, 99.0),
                        help="contrast stretch LO,HI (default 1,99); 'none' maps 0..1 spikes/frame to black..white")
    parser.add_argument("--fps", type=positive_float, default=25.0, help="playback frames per second of a video")
    return parser


def _frames(ms: float, period: float) -> int:
    return int(round(ms * 1e-3 / period)) if ms else 0


def reconstruct_file(path, method: str, out, *, window_ms: float | None = None, start_ms: float = 0.0,
                     height: int | None = None, width: int | None = None, percentiles=(1.0, 99.0),
                     fps: float = 25.0) -> tuple:
    """Read ``path``, reconstruct with ``method`` and write ``out``; returns ``(path, shape, message)``.

    Raises:
        ValueError: naming ``--window-ms``, ``--start-ms`` or ``--out`` for impossible requests,
            or as :func:`spikingsim.formats.io.read_recording` / :mod:`spikingsim.analysis.reconstruct`.
        FileNotFoundError: no such recording.
    """
    from pathlib import Path

    from spikingsim.formats import io

    suffix = Path(out).suffix.lower()
    if suffix not in (".png", ".gif", ".mp4", ".avi"):
        raise ValueError(f"--out: expected a .png, .gif, .mp4 or .avi file name, got {str(out)!r}")
    folder = Path(out).parent
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"--out: {str(folder)!r} is a file, not a folder")
    rec = io.read_recording(path, height, width)
    folder.mkdir(parents=True, exist_ok=True)  # as validate and diagnose do
    s = rec.spikes
    T, fp = s.shape[0], rec.frame_period_s
    t0 = _frames(start_ms, fp)
    if t0 >= T:
        raise ValueError(f"--start-ms: {start_ms:g} ms (frame {t0}) is at or beyond the end of the recording "
                         f"({T} frames = {T * fp * 1e3:g} ms)")
    w = None
    if window_ms is not None:
        w = _frames(window_ms, fp)
        if w < 1:
            raise ValueError(f"--window-ms: {window_ms:g} ms is shorter than one frame ({fp * 1e3:g} ms)")
        if t0 + w > T:
            raise ValueError(f"--window-ms: {window_ms:g} ms ({w} frames) from frame {t0} runs past the end of the "
                             f"recording ({T} frames); it is not truncated silently")
        if method == "tfi":
            raise ValueError("--window-ms: not used by --method tfi (it uses each pixel's inter-spike interval)")
    elif method == "tfp":
        raise ValueError("--window-ms: required for --method tfp")
    s = s[t0:]
    msg = ""
    if suffix == ".png":
        if method == "tfw":
            img = R.tfw(s[:w] if w else s)
        elif method == "tfp":
            img = R.tfp(s[:w], w)[0]
        else:
            img = R.tfi(s)[0]
        R.save_png(img, out, percentiles=percentiles)
        return Path(out), tuple(img.shape), msg
    if method == "tfw":
        if w is None:
            raise ValueError("--window-ms: a tfw video needs a window length (one image per window)")
        n = s.shape[0] // w
        if n * w != s.shape[0]:
            msg = f"dropped the last {s.shape[0] - n * w} frames (an incomplete {w}-frame window)"
        seq = R.tfw(s, w, drop_last=True)
    elif method == "tfp":
        seq = R.tfp(s, w)
    else:
        seq = R.tfi(s)
    R.save_video(seq, out, fps=fps, percentiles=percentiles)
    return Path(out), tuple(seq.shape), msg


def main(args: argparse.Namespace) -> int:
    """``spikingsim reconstruct``; returns 0 (errors raise, and the CLI prints one line)."""
    p, shape, msg = reconstruct_file(args.recording, args.method, args.out, window_ms=args.window_ms,
                                     start_ms=args.start_ms, height=args.height, width=args.width,
                                     percentiles=args.percentiles, fps=args.fps)
    if msg:
        print(f"spikingsim reconstruct: note: {msg}", file=sys.stderr)
    kind = "image" if len(shape) == 2 else f"{shape[0]} frames"
    print(f"{p}: {args.method} {kind} of {shape[-2]}x{shape[-1]}")
    return 0
