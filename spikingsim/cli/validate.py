"""``spikingsim validate``: the paper's Table II experiment on a real recording (:mod:`spikingsim.analysis.validate`)."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from spikingsim.analysis.validate import (DEFAULT_MODELS, DEFAULT_WINDOWS_MS, _fmt, _json_default, _jsonable,
                                          _models_arg, _windows_arg, markdown_report, plot_report, validate)
from spikingsim.cli.argtypes import nonneg_int, positive_int
from spikingsim.formats.atomic import write_text
from spikingsim.simulation.camera import load_camera


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Arguments of ``spikingsim validate`` (see :func:`main`)."""
    parser.add_argument("recording", metavar="REC", help="real recording: .npz (spikes/arr_0/spk), .dat or .h5[#i]")
    parser.add_argument("--height", type=positive_int, default=None, help="frame height (.dat; checked for others)")
    parser.add_argument("--width", type=positive_int, default=None, help="frame width (.dat; checked for others)")
    parser.add_argument("--header-cols", type=nonneg_int, default=0, help=".dat: extra columns per stored row")
    parser.add_argument("--windows", type=_windows_arg, default=list(DEFAULT_WINDOWS_MS),
                        help="window lengths in ms, comma-separated (default 2.5,5,7.5,10)")
    parser.add_argument("--models", type=_models_arg, default=list(DEFAULT_MODELS),
                        help="comma-separated preset names and/or camera .yaml paths "
                             f"(default {','.join(DEFAULT_MODELS)})")
    parser.add_argument("--seed", type=nonneg_int, default=0, help="seed of rate curves and simulations (default 0)")
    parser.add_argument("--json", default=None, metavar="OUT.json",
                        help="write the full result here (give at least one of --json, --plot, --markdown; "
                             "missing folders are created)")
    parser.add_argument("--plot", default=None, metavar="OUT.png", help="bar charts and ISI histograms")
    parser.add_argument("--markdown", default=None, metavar="OUT.md", help="tables beside the paper's Table II")
    parser.add_argument("--curve-frames", type=positive_int, default=250,
                        help="frames per level when measuring each model's rate curve (default 250)")
    parser.add_argument("--curve-pixels", type=positive_int, default=1024,
                        help="pixels per level when measuring each model's rate curve (default 1024)")
    parser.add_argument("--device", default=None, help="simulate on this device (cpu, cuda, ...)")
    parser.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    return parser


def _command_line(args: argparse.Namespace) -> str:
    parts = ["spikingsim validate", str(args.recording)]
    if args.height is not None:
        parts += ["--height", str(args.height)]
    if args.width is not None:
        parts += ["--width", str(args.width)]
    if args.header_cols:
        parts += ["--header-cols", str(args.header_cols)]
    parts += ["--windows", ",".join(f"{w:g}" for w in args.windows), "--models", ",".join(args.models),
              "--seed", str(args.seed)]
    if (args.curve_frames, args.curve_pixels) != (250, 1024):
        parts += ["--curve-frames", str(args.curve_frames), "--curve-pixels", str(args.curve_pixels)]
    if args.json:
        parts += ["--json", str(args.json)]
    if args.plot:
        parts += ["--plot", str(args.plot)]
    if args.markdown:
        parts += ["--markdown", str(args.markdown)]
    return " ".join(parts)


def main(args: argparse.Namespace) -> int:
    """``spikingsim validate``: run :func:`validate` on a file and write JSON (+ PNG, Markdown).

    Returns 0; raises ValueError / FileNotFoundError naming the argument for bad input (the CLI
    turns them into one line on stderr and exit status 1).
    """
    from spikingsim.formats import io

    outputs = (("--json", args.json, ".json"), ("--plot", args.plot, ".png"), ("--markdown", args.markdown, ".md"))
    if all(val is None for _, val, _ in outputs):
        raise ValueError("--json: no output asked for; give at least one of --json OUT.json, --plot OUT.png, "
                         "--markdown OUT.md")
    for opt, val, suffix in outputs:
        if val is None:
            continue
        if not str(val).lower().endswith(suffix):
            raise ValueError(f"{opt}: expected a file name ending in {suffix}, got {val!r}")
        folder = Path(val).parent
        if folder.exists() and not folder.is_dir():
            raise ValueError(f"{opt}: {str(folder)!r} is a file, not a folder")
    for m in args.models:  # fail before reading a large file
        try:
            load_camera(m)
        except ValueError as e:
            raise ValueError(f"--models: {e}") from None
    rec = io.read_recording(args.recording, args.height, args.width, header_cols=args.header_cols)
    spikes = rec.spikes if args.device is None else rec.spikes.to(args.device)
    say = not args.no_progress
    try:
        report = validate(spikes, windows_ms=args.windows, models=args.models, seed=args.seed,
                          frame_period_s=rec.frame_period_s, recording=str(args.recording), progress=say,
                          curve_frames=args.curve_frames, curve_pixels=args.curve_pixels)
    except ValueError as e:
        msg = str(e)
        for name, opt in (("windows_ms", "--windows"), ("models", "--models"), ("seed", "--seed")):
            if msg.startswith(name + ":"):
                raise ValueError(opt + msg[len(name):]) from None
        raise
    command = _command_line(args)
    report["command"] = command
    for _, val, _ in outputs:
        if val is not None:
            Path(val).parent.mkdir(parents=True, exist_ok=True)
    if args.json:
        text = json.dumps(_jsonable(report), indent=1, default=_json_default, allow_nan=False)
        write_text(args.json, text + "\n")
    if args.plot:
        plot_report(report, args.plot)
    if args.markdown:
        write_text(args.markdown, markdown_report(report, command))
    for r in report["rows"]:
        print(f"{r['window_ms']:>5g} ms  {r['protocol']:<11s} {r['model']:<24s} M1 {_fmt(r['M1'])}  "
              f"M2/px {_fmt(r['M2_per_pixel'], 5)}  isi_w1 {_fmt(r['isi_w1'], 2)}  CV {_fmt(r['isi_cv'])}  "
              f"short {_fmt(r['short_isi_fraction'], 4)}")
    for n in report["notes"][:-3]:
        print(f"note: {n}")
    print("wrote " + ", ".join(str(v) for _, v, _ in outputs if v) + f" in {report['elapsed_s']:.1f} s")
    return 0
