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


def _scene_fraction(split: dict) -> float:
    """Fraction of the image left out as scene change (the stripes split every other pixel)."""
    n = split["scene_change_pixels"]
    return n / max(n + split["fit_pixels"] + split["heldout_pixels"], 1)


def _save(fig, out_dir, name: str, files: dict, tight: bool = True) -> None:
    """Write ``fig`` as ``out_dir/name.png``, close it, and record it in ``files``."""
    if tight:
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


def _isi_by_range(spikes: np.ndarray, window, mask: np.ndarray, lum: np.ndarray, edges3,
                  values: np.ndarray | None = None) -> list[np.ndarray]:
    """ISIs (frames) of the pixels in ``mask`` per luminance range ``edges3[k]..edges3[k+1]``;
    with ``values`` [H, W], that map's value at each ISI's pixel instead of the ISI."""
    import torch

    from spikingsim.analysis.metrics import isi_intervals
    isi_t, ip_t = isi_intervals(torch.from_numpy(np.ascontiguousarray(spikes[window[0]:window[1]])))
    isi, ip = isi_t.numpy(), ip_t.numpy()
    L = lum.reshape(-1)
    M = mask.reshape(-1)
    out = []
    for lo, hi in zip(edges3[:-1], edges3[1:]):
        sel = M[ip] & (L[ip] >= lo) & (L[ip] < hi)
        out.append(isi[sel] if values is None else values.reshape(-1)[ip[sel]])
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
        labels = list(real_e["rate_curve"].labels)
        hit = [labels.index(f["where"]) for f in result["localization"]
               if f["statistic"] == "rate_curve" and f["where"] in labels]
        if hit:
            top = ax.get_ylim()[1]
            ax.plot(hit, [top] * len(hit), "v", color="goldenrod", ms=9, clip_on=False, label="flagged bin")
        ax.set_xticks(x)
        ax.set_xticklabels(labels, rotation=45, ha="right", fontsize=7)
        ax.set_ylabel("spikes / frame")
        ax.set_title("Rate vs reference luminance (held-out split, +-2 SE)")
        ax.legend()
        _save(fig, out_dir, "rate_curve", files)

    flagged = _flagged(result)

    # ISI histograms in three brightness ranges: real on a log scale, then model and fitted as
    # differences from real (the three histograms overlap too closely to compare by eye)
    # ranges: tertiles of the luminance under the real ISIs (not of all pixels: a mostly black
    # scene such as an MNIST mosaic would give empty ranges), merged where they coincide
    lum = d.real.ref
    isi_lum = np.concatenate(_isi_by_range(d.real.spikes, sp.eval_window, sp.mask_eval, lum,
                                           np.array([-np.inf, np.inf]), values=lum))
    src = isi_lum if isi_lum.size else lum[sp.mask_eval]
    e3 = np.unique(np.quantile(src, [0, 1 / 3, 2 / 3, 1]))
    e3 = e3 if e3.size >= 2 else np.array([e3[0], e3[0]])
    e3[-1] += 1e-6
    hr = _isi_by_range(d.real.spikes, sp.eval_window, sp.mask_eval, lum, e3)
    hb = _isi_by_range(base.obs.spikes, sp.eval_window, sp.mask_eval, base.obs.ref, e3)
    hf = _isi_by_range(final.obs.spikes, sp.eval_window, sp.mask_eval, final.obs.ref, e3)
    n_r = len(e3) - 1
    fig, axs = plt.subplots(2, n_r, figsize=(4 * n_r, 6), sharex="col", gridspec_kw={"height_ratios": [1, 1.3]},
                            squeeze=False)
    for i in range(n_r):
        allv = np.concatenate([hr[i], hb[i], hf[i]])
        hi = int(np.quantile(allv, 0.995)) + 2 if allv.size else 10
        bins = np.arange(0.5, hi + 1.5)
        k = np.arange(1, hi + 1)
        frac = {}
        for lab, h in (("real", hr[i]), ("model", hb[i]), ("fitted", hf[i])):
            c = np.histogram(h, bins=bins)[0].astype(float)
            frac[lab] = (c / h.size if h.size else c, h.size)
        top, bot = axs[0, i], axs[1, i]
        top.step(k, np.where(frac["real"][0] > 0, frac["real"][0], np.nan), where="mid", color="k", label="real")
        top.set_yscale("log")
        top.set_title(f"G {e3[i]:.2f}-{e3[i + 1]:.2f}: {hr[i].size} real ISIs", fontsize=9)
        p_r, n_r = frac["real"]
        band = 2 * np.sqrt(p_r * (1 - p_r) / max(n_r, 1))  # binomial 2 SE of the real fractions
        bot.fill_between(k, -band, band, step="mid", color="0.85", label="real +- 2 SE")
        bot.axhline(0, color="k", lw=0.6)
        for lab, c in (("model", "tab:red"), ("fitted", "tab:blue")):
            bot.step(k, frac[lab][0] - p_r, where="mid", color=c, label=f"{lab} - real")
        bot.set_xlabel("ISI (frames)")
    axs[0, 0].set_ylabel("fraction of ISIs (real)")
    axs[1, 0].set_ylabel("fraction minus real's")
    axs[1, 0].legend(fontsize=7)
    isi_f = [f"{f['statistic']} at {f['where']}" for f in result["localization"]
             if f["statistic"] in ("isi_cv", "isi_skew", "short_isi")]
    isi_flags = "; ".join(isi_f[:3]) + (f"; +{len(isi_f) - 3} more (report.md)" if len(isi_f) > 3 else "")
    fig.suptitle("ISI histograms by brightness (held-out split)"
                 + (f"\nflagged: {isi_flags}" if isi_flags else ""), fontsize=10)
    _save(fig, out_dir, "isi_histograms", files)

    # residual maps over the held-out frames, binned so that structure shows through the count
    # noise; model and fitted on one colour scale, and their difference
    H, W = d.p.H, d.p.W
    rr = d.real.feats_eval.rate.reshape(H, W)
    rb = base.obs.feats_eval.rate.reshape(H, W)
    rf = final.obs.feats_eval.rate.reshape(H, W)
    blk = 8 if min(H, W) >= 200 else 4 if min(H, W) >= 48 else 2
    maps = [(_binned(rr - rb, blk), "real - model"), (_binned(rr - rf, blk), "real - fitted"),
            (_binned(rf - rb, blk), "fitted - model")]
    vals = np.concatenate([m[np.isfinite(m)] for m, _ in maps])
    lim = float(np.quantile(np.abs(vals), 0.99)) if vals.size else 1.0
    lim = lim if lim > 0 else 1e-6
    fig = plt.figure(figsize=(14, 7))
    gs = fig.add_gridspec(2, 3, height_ratios=[1.5, 1])
    for j, (m, t) in enumerate(maps):
        ax = fig.add_subplot(gs[0, j])
        im = ax.imshow(m, cmap="RdBu_r", vmin=-lim, vmax=lim, extent=(0, W, H, 0), interpolation="nearest")
        ax.set_title(f"{t}, {blk}x{blk}-pixel means", fontsize=9)
        for (r0, r1, c0, c1) in flagged["tiles"]:
            ax.add_patch(plt.Rectangle((c0, r0), c1 - c0 + 1, r1 - r0 + 1, fill=False, ec="k", lw=1.2, ls="--"))
        for c in flagged["columns"]:
            ax.axvline(c + 0.5, color="k", lw=0.6, ls=":")
        sc = d.p.scene_change
        if sc.any():  # left out of every summary: outlined in green
            ax.contour(np.arange(W) + 0.5, np.arange(H) + 0.5, sc.astype(float), levels=[0.5], colors="tab:green",
                       linewidths=0.8)
            if j == 0:
                # below the map, not on it: the label hid the bottom rows' residuals
                ax.set_xlabel(f"green outline: {int(sc.sum())} px left out (the scene changes)",
                              color="tab:green", fontsize=8)
    fig.colorbar(im, ax=[fig.axes[0], fig.axes[1], fig.axes[2]], fraction=0.02, pad=0.01,
                 label="rate difference, spikes/frame (one scale)")
    ax = fig.add_subplot(gs[1, :])
    ax.plot((rr - rb).mean(0), color="tab:red", lw=0.8, label="real - model")
    ax.plot((rr - rf).mean(0), color="tab:blue", lw=0.8, label="real - fitted")
    ax.axhline(0, color="k", lw=0.6)
    for c in flagged["columns"]:
        ax.axvline(c, color="k", lw=0.6, ls=":")
    if flagged["columns"]:
        ax.text(min(flagged["columns"]), ax.get_ylim()[1], f"flagged columns {sorted(flagged['columns'])} ",
                va="top", ha="right", fontsize=8)
    ax.set_xlim(0, W - 1)
    ax.set_xlabel("column")
    ax.set_ylabel("column mean, spikes/frame")
    ax.set_title("column part of the residual (dashed boxes / dotted lines: where the diagnosis flags the gap)",
                 fontsize=9)
    ax.legend(fontsize=7)
    fig.suptitle("Rate residuals on the held-out frames", fontsize=10)
    _save(fig, out_dir, "residual_maps", files, tight=False)

    # spectrum, flagged bands shaded; below it the time-binned count (frame_counts)
    fig, (ax, axc) = plt.subplots(2, 1, figsize=(7, 6.4))
    n_eval = sp.eval_window[1] - sp.eval_window[0]
    df = 1.0 / (n_eval * d.p.frame_period_s)
    for lab, o, c in (("real", d.real, "k"), ("model", base.obs, "tab:red"), ("fitted", final.obs, "tab:blue")):
        w = o.spikes[sp.eval_window[0]:sp.eval_window[1]]
        series = w.reshape(w.shape[0], -1)[:, sp.mask_eval.reshape(-1)].sum(1)
        pg = st.count_spectrum(series)
        f = np.arange(pg.size) * df
        ax.semilogy(f[1:], np.where(pg[1:] > 0, pg[1:], np.nan), color=c, lw=0.8, label=lab)
    for k, (lo, hi) in enumerate(flagged["bands"]):
        ax.axvspan(lo - df / 2, hi + df / 2, color="gold", alpha=0.4, lw=0,
                   label="flagged band" if k == 0 else None)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("periodogram of relative count")
    ax.set_title("Spectrum of the frame-wise spike count (held-out)"
                 + ("" if flagged["bands"] else "; no band flagged"), fontsize=10)
    ax.legend(fontsize=8)
    for lab, o, c in (("real", d.real, "k"), ("model", base.obs, "tab:red"), ("fitted", final.obs, "tab:blue")):
        fc = o.eval.get("frame_counts")
        if fc is None:
            continue
        t = (np.arange(fc.value.size) + 0.5) * st.count_bins(n_eval)[1] * d.p.frame_period_s * 1e3
        axc.errorbar(t, fc.value, yerr=fc.se, color=c, lw=0.8, marker="o", ms=2.5, capsize=1.5, label=lab)
    axc.axhline(1.0, color="0.6", lw=0.6)
    axc.set_xlabel("time in the held-out window (ms)")
    axc.set_ylabel("count / window mean")
    axc.set_title("Spike count per time bin, +-1 standard error (frame_counts, held-out)", fontsize=10)
    axc.legend(fontsize=8)
    _save(fig, out_dir, "spectrum", files)

    # gap per statistic: log axis with a floor (no value vanishes), value labels, unused slots
    # labelled, flagged statistics marked
    names = list(st.STATISTICS)
    stats = result["statistics"]
    used = [stats[k].get("used", True) and stats[k]["before"] is not None for k in names]
    b = np.array([stats[k]["before"] if u else np.nan for k, u in zip(names, used)], dtype=float)
    a = np.array([stats[k]["after"] if u and stats[k]["after"] is not None else np.nan
                  for k, u in zip(names, used)], dtype=float)
    floor = 0.05
    fig, ax = plt.subplots(figsize=(9, 4.4))
    x = np.arange(len(names))
    for vals, off, c, lab in ((b, -0.2, "tab:red", f"model (gap {result['gap_before']:.1f})"),
                              (a, 0.2, "tab:blue", f"fitted (gap {result['gap_after']:.1f})")):
        ax.bar(x + off, np.maximum(np.nan_to_num(vals, nan=0.0), floor), 0.4, color=c, label=lab, bottom=0)
        for xi, v in zip(x + off, vals):
            if np.isfinite(v):
                ax.text(xi, max(v, floor) * 1.08, _short(v), ha="center", va="bottom", fontsize=7, rotation=90)
    ax.set_yscale("log")
    top = np.nanmax(np.concatenate([b, a, [1.0]]))
    ax.set_ylim(floor, top * 8)
    ax.axhline(1.0, color="k", lw=0.6, ls="--", label="noise floor (1 = sampling error)")
    for xi, u in zip(x, used):
        if not u:
            ax.text(xi, floor * 1.3, "not used", ha="center", va="bottom", rotation=90, fontsize=8, color="0.4")
    ax.set_xticks(x)
    ax.set_xticklabels([n + (" *" if n in flagged["statistics"] else "") for n in names],
                       rotation=40, ha="right", fontsize=8)
    for t, n in zip(ax.get_xticklabels(), names):
        if n in flagged["statistics"]:
            t.set_fontweight("bold")
    ax.set_ylabel(f"distance / noise floor (bars start at {floor:g})")
    ax.set_title("Held-out gap per statistic (* = flagged where the gap lies)", fontsize=10)
    ax.legend(fontsize=7, loc="upper right")
    _save(fig, out_dir, "gap_per_statistic", files)
    return files


def _short(v: float) -> str:
    """A bar's value label: 3 significant digits, 0 shown as 0."""
    return "0" if v == 0 else f"{v:.3g}"


def _binned(m: np.ndarray, blk: int) -> np.ndarray:
    """Means of ``m`` over ``blk`` x ``blk`` blocks (edge blocks partial; NaN pixels left out)."""
    H, W = m.shape
    h, w = -(-H // blk), -(-W // blk)
    pad_m = np.zeros((h * blk, w * blk))
    pad_k = np.zeros((h * blk, w * blk))
    pad_m[:H, :W] = np.nan_to_num(m)
    pad_k[:H, :W] = np.isfinite(m)
    s = pad_m.reshape(h, blk, w, blk).sum((1, 3))
    n = pad_k.reshape(h, blk, w, blk).sum((1, 3))
    out = np.full((h, w), np.nan)
    np.divide(s, n, out=out, where=n > 0)
    return out


def _flagged(result: dict) -> dict:
    """What the localization flagged, in plottable form: statistics, spectrum bands (Hz),
    columns and (row0, row1, col0, col1) tiles."""
    import re
    out = {"statistics": set(), "bands": [], "columns": [], "tiles": []}
    for f in result.get("localization", []):
        out["statistics"].add(f["statistic"])
        where = str(f.get("where", ""))
        if f["statistic"] == "spectrum":
            m = re.match(r"\s*([\d.]+)-([\d.]+) Hz", where)
            if m:
                out["bands"].append((float(m.group(1)), float(m.group(2))))
        elif f["statistic"] == "residual_column":
            out["columns"] += [int(c) for c in re.findall(r"\d+", where.replace("columns", ""))]
        elif f["statistic"] == "rate_map":
            m = re.match(r"rows (\d+)-(\d+), cols (\d+)-(\d+)", where)
            if m:
                out["tiles"].append(tuple(int(g) for g in m.groups()))
    out["statistics"].discard("rate_map")
    return out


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
          + f"; {r['split']['pixel_split']}"
          + (f"; **{r['split']['scene_change_pixels']} pixels ({_fmt(100 * _scene_fraction(r['split']))} %) left out "
             f"where the scene changes** during the "
             f"recording (largest regions, rows/cols: "
             + ", ".join(f"{b['rows'][0]}-{b['rows'][1]}/{b['cols'][0]}-{b['cols'][1]} ({b['pixels']} px, "
                         f"mean rate change {_fmt(100 * b['mean_abs_rate_change'])} %)"
                         for b in r['split']['scene_change_regions'][:3])
             + f"; elsewhere {_fmt(100 * r['split']['elsewhere']['mean_abs_rate_change'])} %)"
             if r['split'].get('scene_change_pixels') else ""),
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
    g = r.get("greedy") or {"selected": r["selected"], "gap_after": r["gap_after"]}
    L += ["", "Forward selection: " + (", ".join(f"{s['action']} {s['name']} (gap {s['gap_heldout']:.2f})"
                                               for s in g["selected"]) or "nothing selected"), ""]
    j = r.get("joint")
    if j:
        L += [f"Joint fit (CMA-ES, fit split) of {', '.join(j['candidates'] + j['model_effects_refitted']) or 'nothing'}"
              + (f": fit-split gap {min(j['fit']['fit_gap_starts']):.2f} -> {j['fit']['fit_gap']:.2f} in "
                 f"{j['fit']['evaluations']} evaluations; held-out gap {j['gap_heldout_after_fit']:.2f}" if "fit" in j else ""),
              "", "Backward elimination (held-out): " + ("; ".join(
                  f"drop {s['name']} (rise {s['gap_rise']:+.2f} <= {s['threshold']:.2f})" for s in j["elimination"])
                  or "nothing dropped"), "",
              "Joint result: " + (", ".join(f"{s['action']} {s['name']}" for s in j["selected"]) or "nothing")
              + f"; held-out gap {j['gap_after']:.2f} -- "
              + ("adopted (lower than forward selection's)" if j["adopted"]
                 else f"not adopted: forward selection's camera explains the held-out data better ({g['gap_after']:.2f})"),
              ""]
        if j["confidence"]:
            L += ["| effect | held-out gap rise if removed | z (gap noise sd) | parameter spread (CMA) |",
                  "|---|---|---|---|"]
            for n, c in j["confidence"].items():
                sp = ", ".join(f"{k} {_fmt(v)}" for k, v in c["param_spread"].items())
                L.append(f"| {n} | {_fmt(c['heldout_gap_rise_if_removed'])} | {_fmt(c['z'])} | {sp} |")
            L.append("")
        if j.get("pruned"):
            L.append("- after the coordinate refits, backward elimination again (within one sd of the gap's noise): "
                     + "; ".join(f"drop {s['name']} (rise {s['gap_rise']:+.2f} <= {s['threshold']:.2f})"
                                 for s in j["pruned"]))
        for p in j["unidentifiable_pairs"]:
            r_ = f" (|r| {p['correlation']:.2f})" if p.get("correlation") is not None else ""
            L.append(f"- not separable: {' / '.join(p['effects'])}{r_}: {p['why']}")
        L.append("")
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
