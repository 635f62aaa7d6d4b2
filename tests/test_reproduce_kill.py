"""`python -m training.reproduce` survives kill -9: resuming gives the results of an uninterrupted run."""
from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml
from killing import ChangeCounter, run_until

ROOT = Path(__file__).resolve().parent.parent

CFG = {"name": "kill", "model": {"variant": "ann", "input_scale": 2.0},
       "train": {"epochs": 3, "batch_size": 32, "lr": 2e-3, "device": "cpu"},
       "seeds": [0, 1], "simulators": ["ifm", "pss"],
       "training_data": {"split": "train", "limit": 400, "subset_seed": 0, "frames": 8, "seed": 5},
       "test_sets": [{"name": "MNIST test by released-code (emulated)", "camera": "released-code",
                      "split": "test", "limit": 60, "frames": 8, "seed": 3}],
       "cache_data": True}


def _cmd(cfg, out, resume):
    return [sys.executable, "-m", "training.reproduce", "--config", str(cfg), "--out", str(out),
            "--threads", "1", "--no-progress", *(["--resume"] if resume else [])]


def _accuracies(out):
    with open(out / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    return sorted((r["simulator"], r["seed"], r["test_set"], r["accuracy"]) for r in rows)


def test_reproduce_killed_at_random_moments_then_resumed_matches_an_uninterrupted_run(tmp_path):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump(CFG))
    env = dict(os.environ, SPIKINGSIM_DATA=str(tmp_path / "data"), SPIKINGSIM_OFFLINE="1")
    ref = tmp_path / "ref"
    subprocess.run(_cmd(cfg, ref, False), check=True, capture_output=True, cwd=ROOT, env=env)
    out = tmp_path / "killed"
    rng = np.random.default_rng(1)
    kills = 0
    for attempt in range(8):
        # kill after the run has written something new 1-4 times (checkpoints, caches, logs)
        killed, _ = run_until(_cmd(cfg, out, attempt > 0), ChangeCounter(out), int(rng.integers(1, 5)),
                              poll_s=0.02, cwd=ROOT, env=env)
        kills += killed
        if not killed:
            break
    r = subprocess.run(_cmd(cfg, out, True), capture_output=True, text=True, cwd=ROOT, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert kills >= 1
    assert _accuracies(out) == _accuracies(ref)
