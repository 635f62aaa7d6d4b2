"""``spikingsim simulate``: images, a video or a folder of frames to spike files (:func:`spikingsim.simulate`)."""
from __future__ import annotations

import argparse
from pathlib import Path

import torch

from spikingsim.cli.argtypes import positive_int, size_hw

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")


def add_arguments(p: argparse.ArgumentParser) -> None:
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


def main(args: argparse.Namespace) -> int:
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
            clip = video.VideoFrames(first, fps=args.fps, timestamps=args.timestamps, size=args.size)
        except ValueError as e:  # its ``path`` is the IMAGE argument here, not --out
            msg = str(e)
            raise ValueError("IMAGE" + msg[4:] if msg.startswith("path:") else msg) from None
        spikes = torch.cat(list(video.simulate_video(clip, cam, seed=args.seed, frames=args.frames,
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
