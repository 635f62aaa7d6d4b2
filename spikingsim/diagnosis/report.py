"""Diagnosis outputs: the JSON file and a Markdown report with plots.

Plots (PNG, next to ``report.md``): rate curve real vs model vs fitted (held-out split), ISI
histograms in three brightness ranges, residual rate maps (real minus model, and its column
profile), spectrum of the frame-wise spike count, and the gap per statistic before / after.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from spikingsim.diagnosis import statistics as st
from spikingsim.formats import atomic



def _save(fig, out_dir, name: str, files: dict) -> None:
    """Write ``fig`` as ``out_dir/name.png``, close it, and record it in ``files``."""
    fig.tight_layout()
    atomic.save_figure(fig, Path(out_dir) / f"{name}.png", dpi=110)
    files[name] = f"{name}.png"

def public(result: dict) -> dict:
    """The JSON-ready part of a :func:`~spikingsim.diagnosis.fit.diagnose` result."""
    return {k: v for k, v in result.items() if not k.startswith("_")}


def write_json(result: dict, path: str | os.PathLike) -> Path:
    """Write the public part of ``result`` as indented JSON, atomically."""
    return atomic.write_json(path, public(result), indent=1, default=_json_default)


def _json_default(o: Any):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _isi_by_range(spikes: np.ndarray, window, mask: np.ndarray, lum: np.ndarray, edges3) -> list[np.ndarray]:
    w = spikes[window[0]:window[1]]
    p, t = st.spike_times(w)
    same = p[1:] == p[:-1]
    isi = (t[1:] - t[:-1])[same]
    ip = p[1:][same]
    L = lum.reshape(-1)
    M = mask.reshape(-1)
    out = []
    for lo, hi in zip(edges3[:-1], edges3[1:]):
        sel = M[ip] & (L[ip] >= lo) & (L[ip] < hi)
        out.append(isi[sel])
    return out


def make_plots(result: dict, out_dir: Path) -> dict[str, str]:
    """Write the PNG plots; returns {plot name: file name}."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    internal = result["_internal"]
    d, base, final = internal["diagnoser"], internal["base"], internal["final"]
    sp = d.p.split
    files = {}
    real_e, base_e, fin_e = d.real.eval, base.obs.eval, final.obs.eval

    # rate curve (not without a reference image: circular there)
    if "rate_curve" in real_e:
        fig, ax = plt.subplots(figsize=(6, 4))
        x = np.arange(len(real_e["rate_curve"].value))
        for lab, s, c in (("real", real_e, "k"), ("model", base_e, "tab:red"), ("fitted", fin_e, "tab:blue")):
            ax.errorbar(x, s["rate_curve"].value, yerr=2 * np.nan_to_num(s["rate_curve"].se), fmt="o-", color=c,
                        label=lab, capsize=2, ms=3)
        ax.set_xticks(x)
        ax.set_xticklabels(real_e["rate_curve"].labels, rotation=45, ha="right", fontsize=7)
        ax.set_ylabel("spikes / frame")
        ax.set_title("Rate vs reference luminance (held-out split, +-2 SE)")
        ax.legend()
        _save(fig, out_dir, "rate_curve", files)

    # ISI histograms in three brightness ranges
    lum = d.real.ref
    v = lum[sp.mask_eval]
    e3 = np.quantile(v, [0, 1 / 3, 2 / 3, 1])
    e3[-1] += 1e-6
    hr = _isi_by_range(d.real.spikes, sp.eval_window, sp.mask_eval, lum, e3)
    hb = _isi_by_range(base.obs.spikes, sp.eval_window, sp.mask_eval, base.obs.ref, e3)
    hf = _isi_by_range(final.obs.spikes, sp.eval_window, sp.mask_eval, final.obs.ref, e3)
    fig, axs = plt.subplots(1, 3, figsize=(11, 3.4))
    for i, ax in enumerate(axs):
        allv = np.concatenate([hr[i], hb[i], hf[i]]) if (hr[i].size + hb[i].size + hf[i].size) else np.array([1])
        hi = int(np.quantile(allv, 0.995)) + 2 if allv.size else 10
        bins = np.arange(0.5, hi + 1.5)
        for lab, h, c in (("real", hr[i], "k"), ("model", hb[i], "tab:red"), ("fitted", hf[i], "tab:blue")):
            if h.size:
                ax.hist(h, bins=bins, histtype="step", density=True, color=c, label=lab)
        ax.set_title(f"G {e3[i]:.2f}-{e3[i + 1]:.2f}", fontsize=9)
        ax.set_xlabel("ISI (frames)")
        ax.set_yscale("log")
    axs[0].legend(fontsize=7)
    fig.suptitle("ISI histograms by brightness (held-out split)", fontsize=10)
    _save(fig, out_dir, "isi_histograms", files)

    # residual maps
    H, W = d.p.H, d.p.W
    rr = d.real.feats_eval.rate.reshape(H, W)
    rb = base.obs.feats_eval.rate.reshape(H, W)
    rf = final.obs.feats_eval.rate.reshape(H, W)
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.6))
    lim = float(np.quantile(np.abs(rr - rb), 0.99)) + 1e-6
    for ax, m, t in ((axs[0], rr - rb, "real - model"), (axs[1], rr - rf, "real - fitted")):
        im = ax.imshow(m, cmap="RdBu_r", vmin=-lim, vmax=lim)
        ax.set_title(f"rate residual, {t} (spikes/frame)", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046)
    axs[2].plot((rr - rb).mean(0), color="tab:red", lw=0.8, label="real - model")
    axs[2].plot((rr - rf).mean(0), color="tab:blue", lw=0.8, label="real - fitted")
    axs[2].set_xlabel("column")
    axs[2].set_title("column part of the residual", fontsize=9)
    axs[2].legend(fontsize=7)
    _save(fig, out_dir, "residual_maps", files)

    # spectrum
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for lab, o, c in (("real", d.real, "k"), ("model", base.obs, "tab:red"), ("fitted", final.obs, "tab:blue")):
        w = o.spikes[sp.eval_window[0]:sp.eval_window[1]]
        series = w.reshape(w.shape[0], -1)[:, sp.mask_eval.reshape(-1)].sum(1)
        pg = st.count_spectrum(series)
        f = np.arange(pg.size) / (w.shape[0] * d.p.frame_period_s)
        ax.semilogy(f[1:], pg[1:], color=c, lw=0.8, label=lab)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("periodogram of relative count")
    ax.set_title("Spectrum of the frame-wise spike count (held-out)")
    ax.legend()
    _save(fig, out_dir, "spectrum", files)

    # gap per statistic
    names = list(st.STATISTICS)
    b = [result["statistics"][k]["before"] or 0.0 for k in names]
    a = [result["statistics"][k]["after"] or 0.0 for k in names]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    x = np.arange(len(names))
    ax.bar(x - 0.2, b, 0.4, color="tab:red", label=f"model (gap {result['gap_before']:.1f})")
    ax.bar(x + 0.2, a, 0.4, color="tab:blue", label=f"fitted (gap {result['gap_after']:.1f})")
    ax.axhline(1.0, color="k", lw=0.6, ls="--")
    ax.set_yscale("log")
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=40, ha="right", fontsize=8)
    ax.set_ylabel("distance / noise floor")
    ax.set_title("Held-out gap per statistic (1 = sampling error)")
    ax.legend(fontsize=8)
    _save(fig, out_dir, "gap_per_statistic", files)
    return files


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def render_markdown(result: dict, plots: dict[str, str] | None = None, title: str | None = None,
                    command: str | None = None) -> str:
    """The Markdown report of a diagnosis result."""
    r = result
    L = [f"# {title or 'Sim-to-real gap diagnosis: model ' + r['model']}", ""]
    if command:
        L += ["Made with:", "", "```", command, "```", ""]
    L += [f"- reference luminance: **{r['reference']}**",
          f"- split: fit window {r['split']['fit_window']}, held-out window {r['split']['heldout_window']}"
          + (f", luminance window {r['split']['reference_window']}" if r['split']['reference_window'] else "")
          + f"; {r['split']['pixel_split']}",
          f"- calibrated exposure gain: {r['calibration']['exposure_gain']:.4g} "
          f"(target mean rate {r['calibration']['target_mean_rate']:.4g} spikes/frame)",
          f"- **held-out gap: {r['gap_before']:.2f} -> {r['gap_after']:.2f}** "
          f"(same-camera simulations: {r['null_gap']['mean']:.2f} +- {r['null_gap']['sd']:.2f}; "
          f"a reduction is significant above {r['significance_threshold']:.2f})",
          f"- gap = {r['gap_definition']}",
          f"- {r['timing']['simulations']} simulations, {r['timing']['seconds']:.0f} s", ""]
    L += ["## Effects (ranked by held-out gap reduction)", "",
          "| rank | effect | action | parameters | held-out gap | reduction | significant |",
          "|---|---|---|---|---|---|---|"]
    for i, e in enumerate(r["effects"], 1):
        ps = ", ".join(f"{k}={_fmt(v)}" for k, v in e["params"].items())
        L.append(f"| {i} | {e['name']} | {e['action']} | {ps} | {e['gap_heldout']:.2f} | "
                 f"{e['gap_reduction']:+.2f} | {'**yes**' if e['significant'] else 'no'} |")
    L += ["", "Forward selection: " + (", ".join(f"{s['action']} {s['name']} (gap {s['gap_heldout']:.2f})"
                                               for s in r["selected"]) or "nothing selected"), ""]
    L += ["## Gap per statistic (held-out, distance / noise floor)", "",
          "| statistic | model | fitted | noise floor (raw distance) |", "|---|---|---|---|"]
    for k, v in r["statistics"].items():
        if not v.get("used", True):
            L.append(f"| {k} | not used: {v['why']} | | |")
            continue
        L.append(f"| {k} | {_fmt(v['before'])} | {_fmt(v['after'])} | {_fmt(v['floor_heldout'])} |")
    L += ["", "## Where the gap lies (model vs real, held-out; |z| in units of the noise floor)", ""]
    for f in r["localization"]:
        z = "" if f["z"] is None else f", z = {f['z']:+.1f}"
        L.append(f"- `{f['statistic']}` at {f['where']}: real {_fmt(f['real'])}, model {_fmt(f['sim'])}{z} "
                 f"({f['direction']})")
    L += ["", "## Identifiability", ""]
    for k, v in r["identifiable"].items():
        L.append(f"- {k}: {'yes' if v['identifiable'] else 'no'} -- {v['why']}")
    L += ["", "## Fitted camera", "", "```yaml", r["camera_yaml"].rstrip(), "```", ""]
    if plots:
        L += ["## Plots", ""]
        for name, fn in plots.items():
            L += [f"![{name}]({fn})", ""]
    return "\n".join(L)


def write_report(result: dict, out_dir: str | os.PathLike, title: str | None = None,
                 command: str | None = None) -> Path:
    """Write ``report.md``, the plots and ``diagnosis.json`` into ``out_dir``; returns report path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plots = make_plots(result, out) if "_internal" in result else None
    md = render_markdown(result, plots, title, command)
    atomic.write_text(out / "report.md", md)
    write_json(result, out / "diagnosis.json")
    return out / "report.md"
