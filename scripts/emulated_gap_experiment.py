#!/usr/bin/env python
"""Does fixing what the diagnosis finds shrink the accuracy gap on spike-MNIST (emulated)?

1. Record an MNIST mosaic (test digits 0..79 in an 8 x 10 grid, 800 frames) with the emulated
   reference camera (emulated_vidar_monitor); the true scene (the digits'
   pixel values) is stored as the recording's `image`.
2. `spikingsim diagnose` it against the `spikingsim` training simulator -> a fitted camera.
3. Train LeNet-5 (configs/reproduce_quick.yaml settings) on `spikingsim`, on that fitted camera, on
   vidar_calibrated and -- the oracle, an upper bound -- on the emulated camera
   itself (other digits, other seed), and test all on the emulated test sets.
4. Accuracy gap of a simulator = oracle accuracy - its accuracy on the 10,000 emulated test
   digits; shrink = (gap of spikingsim - gap of the fitted camera) / gap of spikingsim
   (summary.md, with the Wilson 95 % intervals).

Usage: python scripts/emulated_gap_experiment.py --out results/emulated_gap [--threads 1]
Everything here is EMULATED: no real spike-MNIST recording exists on this machine.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import torch
import yaml

import spikingsim
from spikingsim.formats import io
from spikingsim.data.datasets import get_dataset

ROOT = Path(__file__).resolve().parent.parent


def mosaic(rows: int = 8, cols: int = 10) -> torch.Tensor:
    ds = get_dataset("mnist", "test")
    x, _ = ds.batch(torch.arange(rows * cols))  # [N, 1, 28, 28]
    return x[:, 0].reshape(rows, cols, 28, 28).permute(0, 2, 1, 3).reshape(rows * 28, cols * 28)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "emulated_gap")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    ref = "emulated_vidar_monitor"  # the preset shipped in spikingsim/presets/
    g = mosaic()
    rec = out / "emulated_mnist_mosaic.npz"
    spikes = spikingsim.simulate(g, 800, ref, seed=99)[:, 0]
    io.write_spikes(rec, spikes, image=g, overwrite=True)  # the experiment regenerates its recording
    fitted = out / "fitted_to_emulated.yaml"
    subprocess.run([sys.executable, "-m", "spikingsim", "diagnose", str(rec), "--model", "spikingsim",
                    "--json", str(out / "diagnosis.json"), "--report", str(out / "diagnosis"),
                    "--camera-out", str(fitted), "--no-progress"], check=True)
    cfg = yaml.safe_load((ROOT / "configs" / "reproduce_quick.yaml").read_text())
    cfg["name"] = "emulated_gap"
    rel = lambda q: os.path.relpath(q, ROOT)  # noqa: E731 - paths in the written config stay portable
    cfg["simulators"] = ["spikingsim", rel(fitted), "vidar_calibrated", ref]
    cfg["test_sets"] = [dict(t, camera=ref) for t in cfg["test_sets"]]
    cfg_path = out / "config.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    subprocess.run([sys.executable, "-m", "training.reproduce", "--config", str(cfg_path), "--out",
                    str(out / "run"), "--threads", str(args.threads), "--no-progress"], check=True, cwd=ROOT)
    for name in ("generalization.csv", "generalization.md", "generalization.png"):
        (out / name).write_bytes((out / "run" / name).read_bytes())
    summary = gap_summary(out / "generalization.csv", oracle=ref.stem, base="spikingsim", fitted=fitted.stem)
    (out / "summary.md").write_text(summary)
    print(summary)
    print(f"done in {time.time() - t0:.0f} s; see {out / 'summary.md'}")


def gap_summary(csv_path: Path, *, oracle: str, base: str, fitted: str) -> str:
    """Markdown: per training simulator, accuracy on the 10,000 emulated digits, the gap to the
    oracle and the shrink of the fitted camera's gap against the base simulator's."""
    import csv
    rows = [r for r in csv.DictReader(csv_path.open()) if "10000" in r["test_set"]]
    acc = {r["simulator"]: r for r in rows}
    top = float(acc[oracle]["accuracy_mean"])
    L = ["# Accuracy gap on spike-MNIST (emulated), 10,000 test digits", "",
         f"Gap = accuracy of the oracle (trained on the emulated camera `{oracle}` itself) - accuracy "
         "of the simulator. Wilson 95 % interval: test-sampling error of one model.", "",
         "| training simulator | accuracy | Wilson 95 % CI | gap to oracle |", "|---|---:|---|---:|"]
    for name, r in acc.items():
        a = float(r["accuracy_mean"])
        L.append(f"| {name} | {100 * a:.2f} % | [{100 * float(r['ci95_lo']):.1f}, {100 * float(r['ci95_hi']):.1f}] % "
                 f"| {100 * (top - a):+.2f} points |")
    g0, g1 = top - float(acc[base]["accuracy_mean"]), top - float(acc[fitted]["accuracy_mean"])
    L += ["", f"Shrink of the gap by adding what the diagnosis found ({base} -> {fitted}): "
          + (f"{100 * (g0 - g1) / g0:.0f} %" if g0 > 0 else
             f"undefined: the oracle does not beat {base}, so there is no gap to shrink")
          + f" ({100 * g0:.2f} -> {100 * g1:.2f} points).", ""]
    return "\n".join(L)


if __name__ == "__main__":
    main()
