"""The ``spikingsim`` command line: ``spikingsim SUBCOMMAND --help``.

User errors print one line on stderr and exit with 2 (usage, from argparse) or 1 (bad data);
``--debug`` shows the traceback instead.
"""
from __future__ import annotations

import argparse
import sys
import traceback
from pathlib import Path
from typing import Callable

import torch

from spikingsim.cli.argtypes import DefaultsHelpFormatter, error_line, positive_int, size_hw


VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")


# -- simulate ------------------------------------------------------------------------------------
def _simulate_args(p: argparse.ArgumentParser) -> None:
    from spikingsim.cli.argtypes import nonneg_int, positive_float
    from spikingsim.simulation.camera import preset_names
    p.add_argument("images", nargs="+", metavar="IMAGE",
                   help="image file(s) (RGB -> BT.601 luma), or one video file / folder of frames")
    p.add_argument("--frames", type=positive_int, default=None,
                   help="readout frames (1 ms = 40); required for images, default for a video: its length")
    p.add_argument("--fps", type=positive_float, default=None,
                   help="video: frame rate, if the file's timing is missing")
    p.add_argument("--timestamps", default=None, help="video: file of frame times in seconds")
    p.add_argument("--model", default="spikingsim", help=f"preset ({', '.join(preset_names())}) or camera .yaml")
    p.add_argument("--seed", type=nonneg_int, default=0, help="random seed: same seed, same spikes")
    p.add_argument("--size", type=size_hw, default=None, metavar="HxW", help="resize to HxW first, e.g. 250x400")
    p.add_argument("--normalize", action="store_true",
                   help="divide each image by its maximum (what the released script does)")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1, ...; default: cpu")
    p.add_argument("--out", required=True,
                   help="FILE.npz | FILE.dat | FILE.h5; with several images, FILE_<image stem>.ext each")
    p.add_argument("--overwrite", action="store_true", help="replace existing --out files")


def _simulate_main(args: argparse.Namespace) -> int:
    from spikingsim.formats import io
    from spikingsim.simulation.camera import load_camera
    from spikingsim.simulation.engine import simulate
    from spikingsim.formats.image import read_luminance

    from spikingsim.formats.atomic import refuse_overwrite
    cam = load_camera(args.model)
    out = Path(args.out)
    if out.suffix not in (".npz", ".dat", ".h5"):
        raise ValueError(f"--out: expected a .npz, .dat or .h5 file name, got {args.out!r}")
    dests = [out] if len(args.images) == 1 else [
        out.with_name(f"{out.stem}_{Path(p).stem}{out.suffix}") for p in args.images]
    for p in args.images:
        if not Path(p).exists():
            raise FileNotFoundError(f"IMAGE: no such file: {p}")
    for d in dests:  # before any simulation
        refuse_overwrite(d, args.overwrite, "out")
    from spikingsim.simulation import video
    first = Path(args.images[0])
    if first.is_dir() or first.suffix.lower() in VIDEO_SUFFIXES:
        if len(args.images) != 1:
            raise ValueError("IMAGE: give one video file or frame folder at a time")
        try:
            frames = video.VideoFrames(first, fps=args.fps, timestamps=args.timestamps, size=args.size)
        except ValueError as e:  # its ``path`` is the IMAGE argument here, not --out
            msg = str(e)
            raise ValueError("IMAGE" + msg[4:] if msg.startswith("path:") else msg) from None
        spikes = torch.cat(list(video.simulate_video(frames, cam, seed=args.seed, n_frames=args.frames,
                                                     device=args.device)))
        io.write_spikes(out, spikes[:, 0], frame_period_s=cam.frame_period_s, overwrite=args.overwrite,
                        **({} if out.suffix == ".dat" else {"metadata": {
                            "model": cam.name, "config": cam.to_dict(), "seed": args.seed, "source": str(first)}}))
        rate = spikes.float().mean().item()
        print(f"{out}: video {first.name}, {spikes.shape[0]} frames x {spikes.shape[-2]}x{spikes.shape[-1]}, "
              f"model {cam.name}, mean rate {rate:.4f} spikes/frame")
        return 0
    if args.frames is None:
        raise ValueError("--frames: required for images")
    for k, path in enumerate(args.images):
        g = read_luminance(path, args.size)
        if args.normalize and float(g.max()) > 0:
            g = g / g.max()
        spikes = simulate(g, args.frames, cam, seed=args.seed, device=args.device, index=torch.tensor([k]))
        dest = dests[k]
        meta = {"model": cam.name, "config": cam.to_dict(), "seed": args.seed, "source": str(path), "index": k}
        io.write_spikes(dest, spikes[:, 0], image=None if dest.suffix == ".dat" else g,
                        frame_period_s=cam.frame_period_s, overwrite=args.overwrite,
                        **({} if dest.suffix == ".dat" else {"metadata": meta}))
        rate = spikes.float().mean().item()
        print(f"{dest}: {args.frames} frames x {g.shape[-2]}x{g.shape[-1]}, model {cam.name}, "
              f"mean rate {rate:.4f} spikes/frame ({rate / cam.frame_period_s:.0f} Hz)")
    return 0


def _lazy(module: str, func: str) -> Callable:
    """``module.func``, imported on first call (``spikingsim --help`` stays fast)."""
    def call(arg):
        import importlib
        return getattr(importlib.import_module(module), func)(arg)
    return call


Command = tuple[str, Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], int]]
COMMANDS: dict[str, Command] = {
    "simulate": ("simulate images with a camera model and write spikes", _simulate_args, _simulate_main),
    "convert": ("convert a labelled image dataset to an HDF5 spike dataset (crash-safe, resumable)",
                _lazy("spikingsim.data.convert", "add_arguments"), _lazy("spikingsim.data.convert", "main")),
    "merge": ("join shard files of a conversion into one HDF5 file or a virtual dataset",
              _lazy("spikingsim.formats.h5store", "add_merge_arguments"), _lazy("spikingsim.formats.h5store", "cli_merge")),
    "reconstruct": ("reconstruct intensity (TFW/TFI/TFP) from a spike recording as PNG/GIF/MP4",
                    _lazy("spikingsim.cli.reconstruct", "add_arguments"), _lazy("spikingsim.cli.reconstruct", "main")),
    "validate": ("the paper's Table II experiment (M1, M2, ISI statistics) on a real recording",
                 _lazy("spikingsim.analysis.validate", "add_arguments"), _lazy("spikingsim.analysis.validate", "main")),
    "diagnose": ("sim-to-real gap diagnosis: where the gap lies, which effect explains it, fitted camera",
                 _lazy("spikingsim.diagnosis.cli", "add_arguments"),
                 _lazy("spikingsim.diagnosis.cli", "diagnose_main")),
    "diagnose-validate": ("check the diagnosis on pseudo-real recordings whose effect was withheld",
                          _lazy("spikingsim.diagnosis.cli", "add_validate_arguments"),
                          _lazy("spikingsim.diagnosis.cli", "diagnose_validate_main")),
    "info": ("print shape, attributes and rate statistics of a spike file",
             _lazy("spikingsim.formats.io", "add_info_arguments"), _lazy("spikingsim.formats.io", "cli_info")),
}


# API parameter names whose CLI flag is not simply ``--`` + the name with ``_`` -> ``-`` (the flags
# each subcommand defines are added automatically): API errors name Python parameters
# (``root: ...``), and :func:`cli_message` turns them into the flag the user typed.
PARAM_FLAGS: dict[str, dict[str, str]] = {
    "simulate": {"image": "IMAGE", "luminance": "IMAGE", "path": "--out"},
    "convert": {"name_or_dataset": "--dataset", "dataset": "--dataset", "path": "--out", "labels_csv": "--labels"},
    "merge": {"shard_paths": "SHARDS", "out_path": "--out"},
    "reconstruct": {"index": "REC", "path": "REC"},
    "validate": {"index": "REC", "path": "REC", "windows_ms": "--windows", "spikes": "REC"},
    "diagnose": {"index": "REC", "path": "REC", "spikes": "REC", "image": "--image"},
}


def flag_names(parser: argparse.ArgumentParser, command: str) -> dict[str, str]:
    """Parameter name -> what the user typed (``--batch-size``, ``IMAGE``) for one subcommand."""
    names: dict[str, str] = {}
    for a in parser._actions:
        if a.dest in (argparse.SUPPRESS, "help", "debug"):
            continue
        longs = [o for o in a.option_strings if o.startswith("--")]
        names[a.dest] = longs[0] if longs else (a.metavar if isinstance(a.metavar, str) else a.dest.upper())
    names.update(PARAM_FLAGS.get(command, {}))
    return names


def cli_message(msg: str, flags: dict[str, str]) -> str:
    """An API error message in the user's terms: ``name:`` and ``name=...`` hints become flags.

    ``"root: ..."`` -> ``"--root: ..."``; ``"needs fps=..."`` -> ``"needs --fps ..."``;
    ``"pass overwrite=True"`` -> ``"pass --overwrite"``; a hint for a parameter the command has
    no flag for (``pass index=i or the path 'F.h5#i'``) keeps only the part that applies.
    """
    import re
    msg = re.sub(r"pass index=i or (the path)", r"pass \1", msg) if "--index" not in flags.values() else msg
    m = re.match(r"([A-Za-z_][\w]*):", msg)
    if m and m.group(1) in flags:
        msg = flags[m.group(1)] + msg[m.end(1):]

    def hint(mm: re.Match) -> str:
        flag = flags.get(mm.group(1))
        if flag is None or not flag.startswith("--"):
            return mm.group(0)
        return flag if mm.group(2) == "True" else f"{flag} {mm.group(2)}"
    return re.sub(r"(?<![\w.-])([a-z_]+)=(?!\()(True|[^\s,;)]*)", hint, msg)


def build_parser() -> argparse.ArgumentParser:
    from spikingsim import __version__
    parser = argparse.ArgumentParser(prog="spikingsim", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"spikingsim {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (help_text, add_args, _) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_text, description=help_text, formatter_class=DefaultsHelpFormatter)
        sp.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
        add_args(sp)
    parser.subcommands = sub.choices  # type: ignore[attr-defined]  # for cli_message
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(COMMANDS[args.command][2](args) or 0)
    except KeyboardInterrupt:
        print(f"spikingsim {args.command}: interrupted", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, IsADirectoryError, PermissionError, OSError, RuntimeError) as e:
        if getattr(args, "debug", False):
            traceback.print_exc()
        msg = cli_message(error_line(e), flag_names(parser.subcommands[args.command], args.command))
        print(f"spikingsim {args.command}: error: {msg}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
