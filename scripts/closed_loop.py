#!/usr/bin/env python
"""The closed loop on every emulated test camera: record, diagnose, refit, retrain, compare.

For each test camera X (default: the family configs/test_cameras/*.yaml; any camera YAML or
preset, e.g. the emulated spike-MNIST camera ``emulated_vidar_monitor``, with ``--cameras``):

1. record an MNIST mosaic with X (test digits 0..79 in an 8 x 10 grid under a two-row step chart
   of uniform grey patches, 280 x 280 pixels, 800 frames = 20 ms, seed 99); the true scene (the
   digits' and patches' pixel values) is stored as the recording's ``image``;
2. ``spikingsim diagnose MOSAIC --model spikingsim --camera-out fitted_X.yaml`` (the CLI, so an
   improved diagnosis is picked up without changing this script);
3. train LeNet-5 (``--base-config``'s training settings and seeds) on the baseline ``spikingsim``,
   on every fitted camera and on every X itself (the oracle: other digits and another simulation
   seed than X's test set), all in one ``training.reproduce`` run (resumable), and test baseline,
   fitted_X and X on X's own test set (10,000 MNIST test digits converted by X);
4. gap = oracle - baseline accuracy; gap closed = (fitted - baseline) / gap; the gap's 95 %
   interval combines the seed spread (Student-t over seeds) and test sampling (binomial, n digits).
   The median gap closed is taken over the cameras whose gap exceeds its interval.

Writes ``results/closed_loop.csv`` (``--csv``) and its copy ``OUT/closed_loop.csv`` (DESIGN columns ``camera``, ``baseline``, ``baseline_accuracy``,
``fitted_accuracy``, ``oracle_accuracy``, ``gap_closed``, plus intervals, the diagnosed effects and
the camera's true effects), ``OUT/closed_loop.md``, ``OUT/closed_loop.png``, and per camera
``OUT/cameras/X/`` (diagnosis.json, report, fitted camera). Checkpoints and converted data go to
``--work`` (large; not for the repository).

Usage: python scripts/closed_loop.py --out results/closed_loop --work /tmp/closed_loop [--train-limit 10000]
       [--epochs 5] [--test-limit N] [--seeds 0 1 2] [--threads 1] [--tables-only]
       (results/closed_loop: --train-limit 10000 --epochs 5, all test digits)
Everything here is EMULATED: no real spike-MNIST recording exists on this machine.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch
import yaml

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import spikingsim  # noqa: E402
from spikingsim.data.datasets import get_dataset  # noqa: E402
from spikingsim.formats import io  # noqa: E402
from spikingsim.formats.atomic import save_figure, write_json, write_text  # noqa: E402
from spikingsim.simulation.camera import load_camera  # noqa: E402
from training.reproduce import seed_half_width, simulator_name  # noqa: E402

BASELINE = "spikingsim"
COLUMNS = ("camera", "baseline", "baseline_accuracy", "fitted_accuracy", "oracle_accuracy", "gap_closed",
           "gap", "gap_ci95_half", "gap_significant", "seeds", "n",
           "baseline_ci95_lo", "baseline_ci95_hi", "fitted_ci95_lo", "fitted_ci95_hi",
           "oracle_ci95_lo", "oracle_ci95_hi", "baseline_seed_ci95_lo", "baseline_seed_ci95_hi",
           "fitted_seed_ci95_lo", "fitted_seed_ci95_hi", "oracle_seed_ci95_lo", "oracle_seed_ci95_hi",
           "diagnosed", "fitted_effects", "true_effects", "missed_effects", "extra_effects",
           "diagnosis_gap_before", "diagnosis_gap_after")


#: Grey levels of the step chart above the digits (row 1 left to right; row 2 reversed).
CHART_LEVELS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0)


def mosaic(rows: int = 8, cols: int = 10, root: str | None = None, chart: bool = True) -> torch.Tensor:
    """The recorded scene: MNIST test digits 0 .. rows*cols-1 tiled row-major, float [H, cols*28].

    With ``chart`` (the default) two rows of uniform 28 x 28 grey patches (:data:`CHART_LEVELS`,
    the second row in reverse order) sit above the digits, like the step chart a camera person
    films beside the subject: digits alone are black and white with grey only at blurred stroke
    edges, so exposure, display curve and blur trade off against each other in the fit (on the
    dim monitor a digits-only mosaic was fitted with blur 4.9 px and exposure gain 19, white at
    1.0 spikes/frame against the true 0.30). ``H = (rows + 2) * 28`` with the chart."""
    ds = get_dataset("mnist", "test", root=root) if root else get_dataset("mnist", "test")
    x, _ = ds.batch(torch.arange(rows * cols))  # [N, 1, 28, 28]
    digits = x[:, 0].reshape(rows, cols, 28, 28).permute(0, 2, 1, 3).reshape(rows * 28, cols * 28)
    if not chart:
        return digits
    levels = torch.tensor([CHART_LEVELS[int(round(i * (len(CHART_LEVELS) - 1) / max(cols - 1, 1)))]
                           for i in range(cols)], dtype=digits.dtype)
    band = torch.stack([levels, levels.flip(0)]).repeat_interleave(28, 0).repeat_interleave(28, 1)
    return torch.cat([band, digits], 0)


def camera_effects(cam: Any) -> list[str]:
    """Effect names of a camera, plus its base and reset rule where they differ from the baseline's
    (``base:bernoulli``, ``reset:subtract``): what a fitted camera would have to get right."""
    c = load_camera(cam)
    ref = load_camera(BASELINE)
    out = sorted(e.name for e in c.effects)
    if c.base != ref.base:
        out.append(f"base:{c.base}")
    if c.reset != ref.reset:
        out.append(f"reset:{c.reset}")
    return out


def record_and_diagnose(cam: str, cdir: Path, *, frames: int, seed: int, log) -> Path:
    """Steps 1-2 for one camera; skipped when the fitted camera already exists (resume)."""
    name = simulator_name(cam)
    fitted = cdir / f"fitted_{name}.yaml"
    if fitted.is_file() and (cdir / "diagnosis.json").is_file():
        log(f"{name}: diagnosis found, skipped")
        return fitted
    cdir.mkdir(parents=True, exist_ok=True)
    g = mosaic()
    rec = cdir / "mosaic.npz"
    spikes = spikingsim.simulate(g, frames, cam, seed=seed)[:, 0]
    io.write_spikes(rec, spikes, image=g, overwrite=True)
    log(f"{name}: recorded {tuple(spikes.shape)} mosaic, diagnosing against {BASELINE}")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "spikingsim", "diagnose", str(rec), "--model", BASELINE,
                    "--json", str(cdir / "diagnosis.json"), "--report", str(cdir / "diagnosis"),
                    "--camera-out", str(fitted), "--no-progress"], check=True, cwd=ROOT)
    rec.unlink()  # 22 MB of regenerable spikes: the mosaic is re-recorded from (camera, seed)
    log(f"{name}: diagnosed in {time.perf_counter() - t0:.0f} s")
    return fitted


def loop_config(base: dict[str, Any], cams: list[str], fitted: dict[str, Path], test_limit: int | None,
                seeds: list[int] | None) -> dict[str, Any]:
    """The one training.reproduce config of step 3 (paths relative to the repository root)."""
    rel = lambda q: os.path.relpath(Path(q).resolve(), ROOT) if str(q).endswith(".yaml") else str(q)  # noqa: E731
    cfg = {k: base[k] for k in ("model", "train", "seeds", "training_data", "mnist_root", "cache_data", "threads")
           if k in base}
    if seeds is not None:
        cfg["seeds"] = seeds
    cfg["name"] = "closed_loop"
    cfg["description"] = ("Closed loop: LeNet-5 trained on the baseline, on each camera fitted by the "
                          "diagnosis and on each test camera itself (oracle); each tested on its camera.")
    cfg["simulators"] = [BASELINE] + [rel(fitted[c]) for c in cams] + [rel(c) for c in cams]
    cfg["test_sets"] = [{"name": f"{simulator_name(c)} (emulated)", "camera": rel(c), "split": "test",
                         "limit": test_limit, "subset_seed": 0, "frames": base["training_data"].get("frames", 40),
                         "seed": 7, "simulators": [BASELINE, f"fitted_{simulator_name(c)}", simulator_name(c)]}
                        for c in cams]
    return cfg


def gap_rows(runs_csv: Path, cams: list[str], cdirs: dict[str, Path]) -> list[dict[str, Any]]:
    """Step 4: one row per camera from the per-seed accuracies of ``runs.csv``."""
    from scipy.stats import norm
    from training.evaluate import wilson_interval

    runs = list(csv.DictReader(open(runs_csv)))
    out = []
    for cam in cams:
        name = simulator_name(cam)
        test = f"{name} (emulated)"

        def accs(sim: str) -> list[float]:
            return [float(r["accuracy"]) for r in runs if r["test_set"] == test and r["simulator"] == sim]

        a = {"baseline": accs(BASELINE), "fitted": accs(f"fitted_{name}"), "oracle": accs(name)}
        if not all(a.values()):
            continue
        n = int(next(r["n"] for r in runs if r["test_set"] == test))
        m = {k: statistics.fmean(v) for k, v in a.items()}
        row: dict[str, Any] = {"camera": name, "baseline": BASELINE, "baseline_accuracy": m["baseline"],
                               "fitted_accuracy": m["fitted"], "oracle_accuracy": m["oracle"],
                               "seeds": len(a["baseline"]), "n": n}
        for k, v in a.items():
            lo, hi = wilson_interval(int(round(m[k] * n)), n)
            h = seed_half_width(v)
            row.update({f"{k}_ci95_lo": lo, f"{k}_ci95_hi": hi,
                        f"{k}_seed_ci95_lo": m[k] - h, f"{k}_seed_ci95_hi": m[k] + h})
        # gap = oracle - baseline: seed spread (t over seeds, the two model sets independent) and test
        # sampling (binomial, counted as independent samples: conservative, both see the same digits)
        k = len(a["baseline"])
        se_seed2 = sum((statistics.stdev(v) ** 2 / len(v)) if len(v) > 1 else 0.0
                       for v in (a["oracle"], a["baseline"]))
        from scipy.stats import t as student_t
        t_q = student_t.ppf(0.975, max(2 * k - 2, 1)) if k > 1 else norm.ppf(0.975)
        se_bin2 = sum(p * (1 - p) / n for p in (m["oracle"], m["baseline"]))
        half = math.sqrt((t_q ** 2) * se_seed2 + norm.ppf(0.975) ** 2 * se_bin2)
        gap = m["oracle"] - m["baseline"]
        row.update({"gap": gap, "gap_ci95_half": half, "gap_significant": gap > half,
                    "gap_closed": (m["fitted"] - m["baseline"]) / gap if gap > 0 else float("nan")})
        diag = json.loads((cdirs[cam] / "diagnosis.json").read_text())
        fitted_cam = cdirs[cam] / f"fitted_{name}.yaml"
        true_e, fit_e = camera_effects(cam), camera_effects(fitted_cam)
        row.update({"diagnosed": "; ".join(f"{s['action']} {s['name']}" for s in diag.get("selected", [])) or "none",
                    "fitted_effects": " ".join(fit_e), "true_effects": " ".join(true_e),
                    "missed_effects": " ".join(e for e in true_e if e not in fit_e) or "none",
                    "extra_effects": " ".join(e for e in fit_e if e not in true_e) or "none",
                    "diagnosis_gap_before": diag.get("gap_before"), "diagnosis_gap_after": diag.get("gap_after")})
        out.append(row)
    return out


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in r.items()})


def median_closed(rows: list[dict[str, Any]]) -> float | None:
    vals = [r["gap_closed"] for r in rows if r["gap_significant"]]
    return statistics.median(vals) if vals else None


def closed_text(r: dict[str, Any], sep: str) -> str:
    """The gap-closed cell: the share where the gap is significant; otherwise "no gap" and the
    fitted camera's accuracy change against the baseline (a ratio of a gap within its interval
    says nothing; what retraining did still matters)."""
    if r["gap_significant"]:
        return f"{100 * r['gap_closed']:.0f} %"
    return f"no gap{sep}(fitted {100 * (r['fitted_accuracy'] - r['baseline_accuracy']):+.1f} pts)"


def write_markdown(path: Path, rows: list[dict[str, Any]], info: dict[str, Any]) -> None:
    med = median_closed(rows)
    L = ["# The closed loop on the emulated test cameras", "",
         f"Per camera: a mosaic of 80 MNIST test digits recorded by the camera ({info['frames']} frames), "
         f"`spikingsim diagnose --model {BASELINE} --camera-out`, LeNet-5 retrained on the fitted camera, "
         "compared with the baseline and with the oracle trained on the camera itself; all tested on "
         f"{info['n']} MNIST test digits converted by the camera (EMULATED, not recordings). "
         f"Training: {info['train']}. Accuracy: mean over seeds {info['seeds']}; gap = oracle - baseline, "
         "+- its 95 % half-width (seed spread and test sampling); gap closed = (fitted - baseline) / gap "
         "where the gap exceeds its interval, else the fitted camera's change against the baseline.", "",
         "| camera | baseline | fitted | oracle | gap (points) | gap closed | diagnosis selected | missed effects | extra |",
         "|---|---:|---:|---:|---:|---:|---|---|---|"]
    for r in rows:
        sig = "" if r["gap_significant"] else " (n.s.)"
        closed = closed_text(r, " ")
        L.append(f"| {r['camera']} | {100 * r['baseline_accuracy']:.2f} % | {100 * r['fitted_accuracy']:.2f} % | "
                 f"{100 * r['oracle_accuracy']:.2f} % | {100 * r['gap']:+.2f} +- {100 * r['gap_ci95_half']:.2f}{sig} | "
                 f"{closed} | {r['diagnosed']} | {r['missed_effects']} | {r['extra_effects']} |")
    sig = [r for r in rows if r["gap_significant"]]
    L += ["", f"Cameras whose gap exceeds its interval: {len(sig)} of {len(rows)}"
          + (f" ({', '.join(r['camera'] for r in sig)}); median gap closed over them: {100 * med:.0f} %."
             if med is not None else "; no median."), "",
          "`missed effects`: the camera's true effects (and base / reset rule where it differs from the "
          "baseline's) that the fitted camera lacks; `extra`: what the fitted camera has that the true one "
          "does not (the baseline's own shot_noise / dark_spikes when the diagnosis kept them).", "",
          f"Wall time {info['wall_s']:.0f} s over {info.get('invocations', 1)} invocation(s); {info['load']}.", ""]
    write_text(path, "\n".join(L))


def write_plot(path: Path, rows: list[dict[str, Any]]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(7.0, 1.3 * len(rows) + 2), 4.8))
    kinds = (("baseline", f"baseline ({BASELINE})"), ("fitted", "fitted by the diagnosis"),
             ("oracle", "oracle (the camera itself)"))
    w = 0.26
    lowest = 100.0
    for j, (k, label) in enumerate(kinds):
        xs = [i + (j - 1) * w for i in range(len(rows))]
        ys = [100 * r[f"{k}_accuracy"] for r in rows]
        lo = [100 * min(r[f"{k}_ci95_lo"], r[f"{k}_seed_ci95_lo"]) for r in rows]
        hi = [100 * max(r[f"{k}_ci95_hi"], r[f"{k}_seed_ci95_hi"]) for r in rows]
        lowest = min([lowest] + lo)
        ax.bar(xs, ys, w, yerr=[[y - a for y, a in zip(ys, lo)], [b - y for y, b in zip(ys, hi)]],
               capsize=2, label=label)
    for i, r in enumerate(rows):
        txt = closed_text(r, "\n")
        ax.text(i, 100 * max(r["oracle_ci95_hi"], r["baseline_ci95_hi"], r["fitted_ci95_hi"]) + 0.1, txt,
                ha="center", va="bottom", fontsize=7)
    ax.set_xticks(range(len(rows)))
    ax.set_xticklabels([r["camera"].replace("_", "\n", 1) for r in rows], fontsize=7)
    top = max(100 * max(r["oracle_ci95_hi"], r["baseline_ci95_hi"], r["fitted_ci95_hi"]) for r in rows)
    ax.set_ylim(max(0.0, lowest - 1.0), top + 2.5)  # room for the two-line labels above the bars
    ax.set_ylabel("test accuracy on the camera (%)")
    ax.set_title("Closed loop per emulated test camera: text = share of the gap closed, or (no significant "
                 "gap) what retraining on the fitted camera changed", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    ax.grid(axis="y", alpha=0.3)
    fig.text(0.01, 0.01, "error bars: 95 % interval, wider of Wilson (test digits) and Student-t (seeds); "
             "n.s.: oracle - baseline gap within its interval. All test sets EMULATED.", fontsize=7)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    save_figure(fig, path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "closed_loop", help="tables, plot, diagnoses")
    ap.add_argument("--csv", type=Path, default=ROOT / "results" / "closed_loop.csv",
                    help="the DESIGN table (default results/closed_loop.csv; a copy goes to OUT/)")
    ap.add_argument("--work", type=Path, required=True, help="checkpoints and converted data (large)")
    ap.add_argument("--cameras", nargs="+", help="camera YAMLs or presets (default: configs/test_cameras/*.yaml)")
    ap.add_argument("--base-config", type=Path, default=ROOT / "configs" / "reproduce_generalization.yaml",
                    help="reproduce config whose model / train / seeds / training_data are used")
    ap.add_argument("--seeds", type=int, nargs="+", help="override the base config's seeds")
    ap.add_argument("--train-limit", type=int, help="override the base config's training digits")
    ap.add_argument("--epochs", type=int, help="override the base config's epochs")
    ap.add_argument("--test-limit", type=int, default=None, help="test digits per camera (default: all 10,000)")
    ap.add_argument("--frames", type=int, default=800, help="frames of each mosaic recording (default 800)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--tables-only", action="store_true",
                    help="rebuild the CSVs, table and plot from OUT/runs.csv and OUT/run_info.json (no training)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()

    def log(msg: str) -> None:
        print(f"[closed_loop {time.perf_counter() - t0:7.1f} s] {msg}", file=sys.stderr, flush=True)

    cams = args.cameras or sorted(str(p) for p in (ROOT / "configs" / "test_cameras").glob("*.yaml"))
    names = [simulator_name(c) for c in cams]
    if len(set(names)) != len(names) or BASELINE in names:
        raise SystemExit(f"error: --cameras: names must be unique and not {BASELINE!r}, got {names}")
    for c in cams:
        load_camera(c)  # a bad camera fails here, before any work
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    cdirs = {c: out / "cameras" / simulator_name(c) for c in cams}
    info_path = out / "run_info.json"
    if args.tables_only:
        if not (out / "runs.csv").is_file() or not info_path.is_file():
            raise SystemExit(f"error: --tables-only: {out} has no runs.csv / run_info.json of an earlier run")
        rows = gap_rows(out / "runs.csv", cams, cdirs)
        info = json.loads(info_path.read_text())
    else:
        # the wall time of earlier invocations lives beside the resumable run it belongs to (--work)
        work_info = args.work / "closed_loop_info.json"
        prev = json.loads(work_info.read_text()) if work_info.is_file() else {}
        fitted = {c: record_and_diagnose(c, cdirs[c], frames=args.frames, seed=99, log=log) for c in cams}
        base = yaml.safe_load(args.base_config.read_text())
        if args.train_limit is not None:
            base["training_data"]["limit"] = args.train_limit
        if args.epochs is not None:
            base["train"]["epochs"] = args.epochs
        cfg = loop_config(base, cams, fitted, args.test_limit, args.seeds)
        args.work.mkdir(parents=True, exist_ok=True)
        cfg_path = out / "config.yaml"
        cfg_path.write_text("# written by scripts/closed_loop.py\n" + yaml.safe_dump(cfg, sort_keys=False))
        log(f"training {len(cfg['simulators'])} simulators x {len(cfg['seeds'])} seeds into {args.work / 'run'}")
        subprocess.run([sys.executable, "-m", "training.reproduce", "--config", str(cfg_path), "--out",
                        str(args.work / "run"), "--resume", "--threads", str(args.threads), "--no-progress"],
                       check=True, cwd=ROOT)
        runs_csv = args.work / "run" / "runs.csv"
        (out / "runs.csv").write_bytes(runs_csv.read_bytes())
        rows = gap_rows(runs_csv, cams, cdirs)
        # wall time over every invocation that added cameras or seeds (the run resumes)
        wall = float(prev.get("wall_s", 0.0)) + time.perf_counter() - t0
        info = {"frames": args.frames, "n": rows[0]["n"] if rows else 0, "seeds": cfg["seeds"],
                "train": f"{cfg['training_data'].get('limit') or 60000} digits, {cfg['train'].get('epochs')} "
                         f"epochs, {cfg['model'].get('variant', 'ann')}",
                "wall_s": wall, "invocations": int(prev.get("invocations", 0)) + 1,
                "load": f"1-min load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs at the end"}
        write_json(work_info, info, indent=1)
        write_json(info_path, info, indent=1)
    write_csv(out / "closed_loop.csv", rows)
    if args.csv.resolve() != (out / "closed_loop.csv").resolve():
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        write_csv(args.csv, rows)
    write_markdown(out / "closed_loop.md", rows, info)
    write_plot(out / "closed_loop.png", rows)
    med = median_closed(rows)
    log(f"wrote {out / 'closed_loop.csv'}; median gap closed over significant gaps: "
        + (f"{100 * med:.0f} %" if med is not None else "none significant"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
