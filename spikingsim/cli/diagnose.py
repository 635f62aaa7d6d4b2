"""``spikingsim diagnose``: where the sim-to-real gap of a recording lies, which effect explains it,
and the fitted camera (:func:`spikingsim.diagnosis.fit.diagnose`)."""
from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np

from spikingsim.cli.argtypes import positive_int


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Arguments of ``spikingsim diagnose REC [--image IMG] --model M --json OUT [--report DIR] [--seed S]``."""
    parser.add_argument("recording", metavar="REC", help="spike recording (.npz, .dat, .h5[#i])")
    parser.add_argument("--image", default=None,
                        help="true scene luminance: an image file (read as BT.601 luminance / 255) or a .npy/.npz "
                             "float array [H, W] in [0, 1] (gamma removed); default: the recording's own `image`")
    parser.add_argument("--model", required=True,
                        help="model to diagnose: pss, ifm, spikingsim, any preset, or PATH.yaml")
    parser.add_argument("--json", default=None, metavar="OUT.json",
                        help="write the diagnosis JSON here (give at least one of --json, --report, --camera-out; "
                             "missing folders are created)")
    parser.add_argument("--report", default=None, metavar="DIR", help="write report.md, diagnosis.json and plots into DIR")
    parser.add_argument("--seed", type=int, default=0, help="simulation seed")
    parser.add_argument("--camera-out", default=None, metavar="CAM.yaml",
                        help="also write the fitted camera as YAML (with a comment header)")
    parser.add_argument("--method", choices=("joint", "greedy"), default="joint",
                        help="joint (default): forward selection, then every plausible effect fitted together "
                             "(CMA-ES) and backward elimination on held-out data; greedy: forward selection alone "
                             "(about half the time)")
    parser.add_argument("--keep-scene-change", action="store_true",
                        help="without --image: score every pixel, also where the scene itself changes during the "
                             "recording (by default such regions are found and left out; see split.scene_change_* "
                             "in the JSON)")
    parser.add_argument("--region", type=region, default=None, metavar="R0:R1,C0:C1",
                        help="diagnose only rows R0..R1-1 and columns C0..C1-1 of the recording (and of --image), "
                             "e.g. 100:250,0:400 for the part of a scene that holds still; an empty end is the "
                             "edge (':' = all); default: the whole recording")
    parser.add_argument("--threads", type=positive_int, default=None, metavar="N",
                        help="threads of the compiled simulation kernel and feature library (default: every "
                             "CPU this process may use); the result does not depend on it")
    parser.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    return parser


def region(text: str) -> tuple[tuple[int | None, int | None], tuple[int | None, int | None]]:
    """``R0:R1,C0:C1`` (ends exclusive, either end may be empty) -> ((r0, r1), (c0, c1))."""
    parts = text.replace(" ", "").split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected ROWS,COLS as R0:R1,C0:C1 (e.g. 100:250,0:400), got {text!r}")
    out = []
    for part in parts:
        ends = part.split(":")
        try:
            if len(ends) != 2:
                raise ValueError
            a, b = (int(e) if e else None for e in ends)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected R0:R1,C0:C1 with integer ends (e.g. 100:250,0:400), "
                                             f"got {text!r}") from None
        if (a is not None and a < 0) or (b is not None and b < 0) or (a is not None and b is not None and b <= a):
            raise argparse.ArgumentTypeError(f"expected 0 <= start < end in each of R0:R1,C0:C1, got {text!r}")
        out.append((a, b))
    return out[0], out[1]


def crop_to_region(spikes: np.ndarray, image: np.ndarray | None, reg) -> tuple[np.ndarray, np.ndarray | None, dict]:
    """``spikes`` [T, H, W] and ``image`` [H, W] cut to ``reg`` (:func:`region`), and the part kept
    (``{"rows": [start, end), "cols": [start, end)}``); refuses a region beyond the recording,
    naming ``--region``."""
    (r0, r1), (c0, c1) = reg
    H, W = spikes.shape[1:]
    for lo, hi, n, what in ((r0, r1, H, "rows"), (c0, c1, W, "columns")):
        if (lo or 0) >= n or (hi is not None and hi > n):
            raise ValueError(f"--region: {what} {'' if lo is None else lo}:{'' if hi is None else hi} reach beyond "
                             f"the recording's {n} {what}")
    rows, cols = slice(r0, r1), slice(c0, c1)
    where = {"rows": list(rows.indices(H)[:2]), "cols": list(cols.indices(W)[:2])}
    return (np.ascontiguousarray(spikes[:, rows, cols]),
            None if image is None else np.ascontiguousarray(image[rows, cols]), where)


def _region_text(reg) -> str:
    return ",".join(f"{'' if a is None else a}:{'' if b is None else b}" for a, b in reg)


def _read_image(path: str, shape: tuple[int, int]) -> np.ndarray:
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"--image: no such file {path!r}")
    if p.suffix.lower() in (".npy", ".npz"):
        a = np.load(p)
        if hasattr(a, "files"):
            key = "image" if "image" in a.files else a.files[0]
            a = a[key]
        a = np.asarray(a, dtype=np.float32)
    else:
        from spikingsim.formats.image import read_luminance
        a = read_luminance(p, name="--image").numpy()
    if a.ndim != 2:
        raise ValueError(f"--image: expected a 2-D luminance [H, W], got shape {a.shape}")
    if a.shape != shape:
        raise ValueError(f"--image: shape {a.shape} differs from the recording's (H, W) = {shape}")
    if not np.isfinite(a).all() or a.min() < 0 or a.max() > 1:
        raise ValueError(f"--image: values must be finite and in [0, 1], got [{a.min():.3g}, {a.max():.3g}]")
    return a


def load_recording(path: str) -> tuple[np.ndarray, np.ndarray | None, float]:
    """(spikes bool [T, H, W], image or None, frame period s) via spikingsim.formats.io when available."""
    try:
        from spikingsim.formats.io import read_recording
    except ImportError:  # pragma: no cover - io is part of the package
        read_recording = None
    if read_recording is not None:
        rec = read_recording(path)
        img = None if rec.image is None else rec.image.numpy()
        return rec.spikes.numpy(), img, float(rec.frame_period_s)
    a = np.load(path)  # pragma: no cover
    return a["arr_0"].transpose(2, 0, 1).astype(bool), None, 25e-6  # pragma: no cover


def camera_header(result: dict, command: str) -> str:
    sel = ", ".join(f"{s['action']} {s['name']}" for s in result["selected"]) or "nothing"
    how = "Joint fit and backward elimination" if result.get("method") == "joint" else "Forward selection"
    return (f"# Fitted by `spikingsim diagnose` against model '{result['model']}' (reference: {result['reference']}).\n"
            f"# Command: {command}\n"
            f"# {how}: {sel}; held-out gap {result['gap_before']:.2f} -> {result['gap_after']:.2f} "
            f"(same-camera simulations score {result['null_gap']['mean']:.2f}).\n"
            + (f"# Not identifiable from this recording (no reference image), left as in the model: "
               f"{', '.join(k for k, v in result['identifiable'].items() if not v['identifiable'])}.\n"
               if result["reference"] != "image" else "")
            + f"# Exposure gain: {result['calibration']['method']}.\n")


def main(args: argparse.Namespace) -> int:
    """Entry point of ``spikingsim diagnose``; returns 0 on success."""
    from spikingsim.diagnosis.fit import diagnose
    from spikingsim.diagnosis.report import write_json, write_report
    from spikingsim.formats.atomic import write_text
    if not (args.json or args.report or args.camera_out):
        raise ValueError("--json: no output asked for; give at least one of --json OUT.json, --report DIR, "
                         "--camera-out CAM.yaml")
    if args.json and not str(args.json).lower().endswith(".json"):
        raise ValueError(f"--json: expected a file name ending in .json, got {args.json!r}")
    for opt, val in (("--json", args.json), ("--camera-out", args.camera_out)):
        if val and Path(val).parent.exists() and not Path(val).parent.is_dir():
            raise ValueError(f"{opt}: {str(Path(val).parent)!r} is a file, not a folder")
    spikes, image, fp = load_recording(args.recording)
    if args.image is not None:
        image = _read_image(args.image, spikes.shape[1:])
    if args.region is not None:
        spikes, image, where = crop_to_region(spikes, image, args.region)
    log = None if args.no_progress else (lambda m: print(m, file=sys.stderr, flush=True))
    result = diagnose(spikes, args.model, image=image, seed=args.seed, frame_period_s=fp, progress=log,
                      method=args.method, scene_change=not args.keep_scene_change, threads=args.threads)
    command = (f"spikingsim diagnose {shlex.quote(str(args.recording))} --model {shlex.quote(str(args.model))}"
               + (f" --json {shlex.quote(str(args.json))}" if args.json else "")
               + (f" --report {shlex.quote(str(args.report))}" if args.report else "")
               + (f" --seed {args.seed}" if args.seed else "")
               + (f" --method {args.method}" if args.method != "joint" else "")
               + (" --keep-scene-change" if args.keep_scene_change else "")
               + (f" --region {_region_text(args.region)}" if args.region is not None else "")
               + (f" --camera-out {shlex.quote(str(args.camera_out))}" if args.camera_out else ""))
    result["command"] = command
    if args.region is not None:
        result["region"] = where  # the part of the recording diagnosed (rows, cols: [start, end))
    if args.json:
        write_json(result, args.json)
    if args.report:
        write_report(result, args.report, command=command)
    if args.camera_out:
        import yaml
        cam = yaml.safe_load(result["camera_yaml"])
        cam["name"] = Path(args.camera_out).stem
        sel = "; ".join(f"{s['action']} {s['name']}" + (f" {s.get('params')}" if s.get("params") else "")
                        for s in result["selected"]) or "no change"
        cam["reading"] = (f"Calibrated to {Path(args.recording).name} by `spikingsim diagnose` against model "
                          f"'{result['model']}' (reference: {result['reference']}): {sel}. Held-out gap "
                          f"{result['gap_before']:.1f} -> {result['gap_after']:.1f}.")
        text = camera_header(result, command) + yaml.safe_dump(cam, sort_keys=False)
        write_text(args.camera_out, text)
    top = result["effects"][0] if result["effects"] else None
    print(json.dumps({"gap_before": round(result["gap_before"], 3), "gap_after": round(result["gap_after"], 3),
                      "selected": [f"{s['action']} {s['name']}" for s in result["selected"]],
                      "top": top and {"name": top["name"], "action": top["action"],
                                      "significant": top["significant"]}}))
    return 0

