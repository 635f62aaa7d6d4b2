#!/usr/bin/env python
"""How close to the null gap the compound study's diagnosis could get at all: the held-out gap of
each case's TRUE camera, against the same-camera (null) gap and the gap the diagnosis reached.

For every case of the compound study (`spikingsim diagnose-validate --compound`, same seed, scene
size and frames, so the same pseudo-real recordings) the script sets the diagnosis up as it does
(calibrated base model, noise floors, null gap) and scores two cameras on the held-out split:

* **truth**: the base model plus the withheld effects at their true parameters, drawn with the
  model's own fixed-pattern seed -- the best any fit of the library's effects can do, since a
  fitted camera cannot know the recording's pixel-by-pixel pattern;
* **truth, same pattern**: the same camera with the recording's own fixed-pattern seed (only the
  temporal noise differs from the recording) -- what is left is the null gap's own scatter.

The difference between the two is what a fixed-pattern realisation costs (which gain, column,
row or hot-pixel values fall on which pixels); the per-statistic distances of the truth camera
say where it lies. With the study's results (``compound.json`` in --out, same seed) the table
also shows the diagnosis's own gap after the fit, so cases where the fit falls short of the
truth are told from cases where the truth itself sits far above the null gap, and sorts each
missed effect: at the detection limit (its case's true camera beats the fit by less than the
selection's threshold, fit.MIN_REDUCTION, so even the truth could not have admitted it) or a
search shortfall.

Usage: python scripts/gap_at_truth.py [--seed 20261227] [--size 64x96] [--frames 800] [--workers 2]
           [--out results/diagnosis/compound] [--cases 0,5,12]
Writes gap_at_truth.md, gap_at_truth.json and gap_at_truth.png into --out.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from spikingsim.diagnosis.fit import MIN_REDUCTION  # noqa: E402
from spikingsim.diagnosis.validate import BASE_MODEL, COMPOUND_SEED, case_recording, make_compound_cases  # noqa: E402


def score_case(case: dict, size: tuple[int, int], frames: int) -> dict:
    """The case's recording (as the study makes it), the diagnosis's set-up, and the held-out gap
    of its true camera with the model's and with the recording's fixed-pattern seed."""
    import torch
    torch.set_num_threads(1)
    from spikingsim.diagnosis.fit import Diagnoser, Problem
    from spikingsim.effects import build_effect
    from spikingsim.simulation.camera import load_camera
    t0 = time.time()
    img, spikes = case_recording(case, size, frames)
    d = Diagnoser(Problem(spikes, img, 25e-6), load_camera(BASE_MODEL), seed=case["diagnosis_seed"])
    truth = d.model.with_effects([build_effect(e) for e in case["effects"]])
    ev = d.evaluate(truth)
    same = d.evaluate(truth.replace(sensor_seed=case["sensor_seed"]))
    return {"case": case["case"], "kind": case["kind"], "scene": case["scene"],
            "effects": [e["name"] for e in case["effects"]], "null_gap": d.null_gap_mean,
            "gap_before": d.base.eval_gap, "gap_truth": ev.eval_gap, "gap_truth_same_pattern": same.eval_gap,
            "per_statistic_truth": {k: float(v) for k, v in ev.eval_per.items()},
            "seconds": time.time() - t0}


DEFAULT_OUT = ROOT / "results" / "diagnosis" / "compound"


def _shown(path: Path) -> str:
    """``path`` relative to the repository where it lies inside it (no machine paths in results)."""
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def _at_limit(r: dict) -> bool:
    """A case's misses are at the detection limit: its true camera beats the fit by less than the
    selection's threshold (fit.MIN_REDUCTION), so even at their true strength they could not pass
    the rule that admits an effect; otherwise they are a search shortfall."""
    return r["gap_after"] - r["gap_truth"] < MIN_REDUCTION


def summarize(rows: list[dict]) -> dict:
    r_t = [r["gap_truth"] / r["null_gap"] for r in rows]
    r_s = [r["gap_truth_same_pattern"] / r["null_gap"] for r in rows]
    out = {"cases": len(rows), "median_truth_over_null": float(np.median(r_t)),
           "median_truth_same_pattern_over_null": float(np.median(r_s)),
           "truth_within_2x_null": int(sum(x <= 2 for x in r_t))}
    fit = [r for r in rows if "gap_after" in r]
    if fit:
        out["median_fit_over_null"] = float(np.median([r["gap_after"] / r["null_gap"] for r in fit]))
        out["fit_within_10pct_of_truth"] = int(sum(r["gap_after"] <= 1.1 * r["gap_truth"] for r in fit))
    judged = [r for r in fit if "missed" in r]
    if judged:
        limit = {}
        for r in judged:
            for name in r["missed"]:
                k = "at_limit" if _at_limit(r) else "search_shortfall"
                limit.setdefault(name, {"at_limit": 0, "search_shortfall": 0})[k] += 1
        out["missed"] = int(sum(v["at_limit"] + v["search_shortfall"] for v in limit.values()))
        out["missed_at_detection_limit"] = int(sum(v["at_limit"] for v in limit.values()))
        out["missed_by_effect"] = dict(sorted(limit.items()))
    stats = sorted({k for r in rows for k in r["per_statistic_truth"]})
    out["median_per_statistic_truth"] = {k: float(np.median([r["per_statistic_truth"][k] for r in rows]))
                                         for k in stats}
    return out


def table_md(rows: list[dict], s: dict, settings: dict) -> str:
    fit = "median_fit_over_null" in s
    lines = ["# Gap at the true camera: the compound study's floor", "",
             f"Seed {settings['seed']}, {settings['size'][0]}x{settings['size'][1]} px, {settings['frames']} frames, "
             f"base model `{BASE_MODEL}`. Command: `{settings['command']}` ({settings['seconds']:.0f} s, "
             f"{settings['workers']} worker{'s' if settings['workers'] != 1 else ''}).", "",
             f"- median held-out gap of the true camera / null gap: **{s['median_truth_over_null']:.2f}** "
             f"({s['truth_within_2x_null']} / {s['cases']} cases within 2x)",
             f"- the same camera with the recording's own fixed pattern: **{s['median_truth_same_pattern_over_null']:.2f}**"]
    if fit:
        lines.append(f"- the diagnosis's gap after the fit / null: **{s['median_fit_over_null']:.2f}**; within 10 % "
                     f"of the truth's gap (or below it) in {s['fit_within_10pct_of_truth']} / {s['cases']} cases")
    if "missed" in s:
        lines.append(f"- withheld effects missed: {s['missed']}; at the detection limit (the true camera's gap less "
                     f"than {MIN_REDUCTION:g}, the selection's threshold, below the fit's): "
                     f"**{s['missed_at_detection_limit']}**; the rest a search shortfall. By effect (at the limit / "
                     "shortfall): " + ", ".join(f"{k} {v['at_limit']} / {v['search_shortfall']}"
                                               for k, v in s["missed_by_effect"].items()))
    lines += ["- median per-statistic distance of the true camera (1 = the noise floor): " +
              ", ".join(f"{k} {v:.1f}" for k, v in s["median_per_statistic_truth"].items()), "",
              "| case | kind | effects | null | before / null | truth / null | same pattern / null |"
              + (" fit / null | missed |" if fit else "") + " largest statistics at the truth |",
              "|---|---|---|---|---|---|---|" + ("---|---|" if fit else "") + "---|"]
    for r in rows:
        n = r["null_gap"]
        top = sorted(r["per_statistic_truth"].items(), key=lambda kv: -kv[1])[:3]
        lines.append(f"| {r['case']} | {r['kind']} | {', '.join(r['effects'])} | {n:.1f} | {r['gap_before'] / n:.1f} "
                     f"| {r['gap_truth'] / n:.2f} | {r['gap_truth_same_pattern'] / n:.2f} |"
                     + (f" {r['gap_after'] / n:.2f} | {_missed_cell(r)} |" if fit else "")
                     + " " + ", ".join(f"{k} {v:.1f}" for k, v in top) + " |")
    return "\n".join(lines) + "\n"


def _missed_cell(r: dict) -> str:
    if not r.get("missed"):
        return ""
    at = "at the limit" if _at_limit(r) else "shortfall"
    return f"{', '.join(r['missed'])} ({at})"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    x = np.array([r["gap_truth"] / r["null_gap"] for r in rows])
    if all("gap_after" in r for r in rows):
        y = np.array([r["gap_after"] / r["null_gap"] for r in rows])
        ax.scatter(x, y, s=18, label="diagnosis's fit")
        ax.set_ylabel("held-out gap after the fit / null gap")
    else:
        y = np.array([r["gap_truth_same_pattern"] / r["null_gap"] for r in rows])
        ax.scatter(x, y, s=18, label="same fixed pattern")
        ax.set_ylabel("held-out gap, true camera with the recording's pattern / null")
    lo, hi = 0.5, max(float(x.max()), float(y.max()), 3.0) * 1.2
    ax.plot([lo, hi], [lo, hi], "k--", lw=0.8, label="equal")
    ax.axhline(2.0, color="tab:red", lw=0.8, ls=":", label="target 2x null")
    ax.axvline(2.0, color="tab:red", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_xlabel("held-out gap of the true camera / null gap")
    ax.set_title("Compound study: the fit against the true camera, per case")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=COMPOUND_SEED)
    ap.add_argument("--size", default="64x96", help="HxW of the scenes (the study's --size)")
    ap.add_argument("--frames", type=int, default=800)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--cases", default=None, help="comma-separated case numbers (default: all)")
    args = ap.parse_args()
    try:
        size = tuple(int(v) for v in args.size.lower().split("x"))
        assert len(size) == 2 and min(size) > 0
    except (ValueError, AssertionError):
        sys.exit(f"--size: expected HxW, e.g. 64x96, got {args.size!r}")
    cases = make_compound_cases(args.seed)
    if args.cases:
        want = {int(v) for v in args.cases.split(",")}
        cases = [c for c in cases if c["case"] in want]
    from tqdm import tqdm
    t0 = time.time()
    rows = []
    with ProcessPoolExecutor(max(1, args.workers)) as ex:
        futs = [ex.submit(score_case, c, size, args.frames) for c in cases]
        for f in tqdm(futs, desc="cases", unit="case"):
            rows.append(f.result())
    seconds = time.time() - t0
    study = args.out / "compound.json"
    if study.exists():
        got = json.loads(study.read_text())
        if got["settings"]["seed"] == args.seed and list(got["settings"]["size"]) == list(size) \
                and got["settings"]["frames"] == args.frames:
            by_case = {c["case"]: c for c in got["cases"]}
            for r in rows:
                if r["case"] in by_case:
                    c = by_case[r["case"]]
                    r["gap_after"] = c["gap_after"]
                    r["missed"] = sorted(set(c["truth"]) - set(c["selected"]))  # effect names
    cmd = "python scripts/gap_at_truth.py" + (f" --seed {args.seed}" if args.seed != COMPOUND_SEED else "") \
        + (f" --size {args.size}" if args.size != "64x96" else "") \
        + (f" --frames {args.frames}" if args.frames != 800 else "") + (f" --cases {args.cases}" if args.cases else "") \
        + (f" --out {_shown(args.out)}" if args.out.resolve() != DEFAULT_OUT.resolve() else "")
    settings = {"seed": args.seed, "size": list(size), "frames": args.frames, "command": cmd,
                "seconds": seconds, "workers": args.workers}
    s = summarize(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "gap_at_truth.md").write_text(table_md(rows, s, settings))
    (args.out / "gap_at_truth.json").write_text(json.dumps({"settings": settings, "summary": s, "cases": rows},
                                                           indent=1, default=float))
    plot(rows, args.out / "gap_at_truth.png")
    print(table_md(rows, s, settings).split("\n| case")[0])


if __name__ == "__main__":
    main()
