"""The paper's validation experiment (Sec. IV-A, Table II) on any real recording, with two protocols.

The paper reconstructs intensity from a window of real spikes with TFW (n / N per pixel),
simulates the same number of frames from it, and compares simulated with real spikes by M1
(Eq. 9, firing-rate similarity) and M2 (Eq. 10, KL divergence of per-pixel firing probability).
This module runs that experiment for any list of camera models and window lengths and adds what
the paper's protocol cannot show:

``same-window`` (the paper's protocol)
    intensity from window A = frames [0, N), simulated for N frames, compared with A itself.
    M1 and M2 are functions of per-pixel rates only, and the intensity -> model-input mapping
    makes each model's *expected* rate equal A's measured rate, so every model scores close to
    M1 = 1, M2 = 0 up to its own sampling noise; a deterministic IF reproduces the count of a
    pixel exactly (M1 = 1.000, M2 = 0.00 by construction). The protocol cannot rank simulators
    by anything but their noise; the numbers show that honestly.
``holdout``
    intensity from window A, compared with the real spikes of the disjoint window B =
    frames [N, 2N) of the same length. A ``real`` row compares A's real spikes with B's: the
    camera's own repeatability, the ceiling no simulator can honestly beat.

For every row the ISI statistics are reported too (ISI 1-Wasserstein distance within brightness
bins, mean per-pixel ISI CV, and the fraction of ISIs shorter than half the real pixel's median
ISI): they are where models really differ.

Intensity -> model input (documented mapping, used for every model): the model's rate curve is
measured by simulation (:func:`spikingsim.simulation.rate_curve.measure_rate_curve`) and inverted
(:func:`spikingsim.simulation.rate_curve.luminance_for_rate`), so the model's expected rate at each pixel equals
the measured rate. Luminance is capped at G = 1; when the recording's highest measured rate is
above the rate a model reaches at G = 1 (the paper's Eq. 6 gives 0.496 spikes/frame at G = 1;
real Vidar pixels reach ~0.67), the model's ``exposure_gain`` is raised (a global response
calibration, not an effect) until its G = 1 rate covers the recording's maximum; the gain used
is reported per model. Rates a model cannot produce (below its G = 0 rate, e.g. dark spikes, or
above its maximum) are clipped to G = 0 or 1 and counted (``n_clipped_low``/``n_clipped_high``).

Conventions: spikes are bool ``[T, H, W]``; windows are given in milliseconds and converted
with the recording's frame period (Tr = 25 µs: 1 ms = 40 frames); rates are spikes/frame,
ISIs frames. Randomness: rate curves use ``seed``; the simulation for window k uses
``(seed, sample index 1 + k)``, the same for every model. Entry points: :func:`validate`
(functional core, returns a JSON-ready dict), :func:`plot_report`, :func:`markdown_report`, and
the CLI pair :func:`add_arguments` / :func:`main` (``spikingsim validate``).
"""
from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from spikingsim.progress import line_sink
from spikingsim.checks import check_int
from spikingsim.formats.atomic import save_figure, write_text
from spikingsim.analysis import metrics, reconstruct
from spikingsim.simulation.camera import Camera, load_camera

__all__ = [
    "DEFAULT_WINDOWS_MS", "DEFAULT_MODELS", "ISI_BINS", "PROTOCOLS", "PAPER_TABLE2",
    "window_frames", "scene_stationarity", "fit_model", "compare", "validate",
    "plot_report", "markdown_report", "write_text", ]

DEFAULT_WINDOWS_MS = (2.5, 5.0, 7.5, 10.0)
DEFAULT_MODELS = ("pss", "ifm", "spikingsim", "released-code")
# Brightness bins (spikes/frame, binned by the reconstructed rate of window A) for the ISI
# statistics: the bins in which the shared recording's ISI CV was measured (docs/design.md).
ISI_BINS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 1.0)
PROTOCOLS = ("same-window", "holdout")
ISI_MAX_INTERVAL = 64  # histogram bins 1..64 frames (+ overflow): real rates >= 0.04 -> ISI <= 25
SHORT_FRACTION = 0.5   # "short" ISI: below half the real pixel's median ISI
STATIC_ALPHA = 1e-3    # per-pixel test level of the static-scene check
STATIC_FAMILY_P = 1e-6  # chance a static scene is flagged (binomial bound over pixels)
_GAIN_MARGIN = 1.02    # G = 1 must reach 2 % above the recording's highest rate

# Paper Table II (Sec. IV-A), on the recordings gallery / lake / flower / street of the dataset
# of the paper's refs. [17, 24] -- not the recording validated here.
PAPER_SCENES = ("gallery", "lake", "flower", "street")
PAPER_TABLE2 = {
    "M1": {
        "PSS": {2.5: (0.589, 0.611, 0.632, 0.785), 5.0: (0.642, 0.667, 0.701, 0.842),
                7.5: (0.718, 0.736, 0.758, 0.857), 10.0: (0.745, 0.762, 0.786, 0.887)},
        "IFM": {2.5: (0.594, 0.627, 0.653, 0.781), 5.0: (0.654, 0.691, 0.727, 0.825),
                7.5: (0.731, 0.745, 0.763, 0.843), 10.0: (0.763, 0.776, 0.797, 0.883)},
        "Ours": {2.5: (0.991, 0.993, 0.993, 0.994), 5.0: (0.993, 0.995, 0.995, 0.996),
                 7.5: (0.995, 0.995, 0.996, 0.997), 10.0: (0.995, 0.996, 0.996, 0.997)},
    },
    "M2": {
        "PSS": {2.5: (24.583, 23.494, 20.361, 18.896), 5.0: (7.188, 7.134, 7.015, 5.872),
                7.5: (3.357, 3.316, 3.233, 2.578), 10.0: (1.889, 1.828, 1.437, 0.791)},
        "IFM": {2.5: (22.744, 21.381, 19.963, 19.117), 5.0: (7.109, 7.011, 6.897, 6.132),
                7.5: (3.293, 3.276, 3.132, 2.733), 10.0: (1.837, 1.801, 1.343, 0.957)},
        "Ours": {2.5: (0.081, 0.079, 0.057, 0.044), 5.0: (0.073, 0.066, 0.045, 0.031),
                 7.5: (0.070, 0.062, 0.041, 0.026), 10.0: (0.069, 0.057, 0.035, 0.023)},
    },
}
PAPER_ROW = {"pss": "PSS", "ifm": "IFM", "spikingsim": "Ours", "released-code": "Ours"}


# ---------------------------------------------------------------------------------------------
# small pieces


def window_frames(window_ms: float, frame_period_s: float) -> int:
    """Readout frames in a window of ``window_ms`` milliseconds (rounded to the nearest frame).

    Raises:
        ValueError: ``window_ms`` not a finite number > 0, or shorter than one frame.

    Example:
        >>> window_frames(2.5, 25e-6)
        100
    """
    if isinstance(window_ms, bool) or not isinstance(window_ms, (int, float)) or not math.isfinite(window_ms) \
            or window_ms <= 0:
        raise ValueError(f"windows_ms: expected finite numbers > 0 (milliseconds), got {window_ms!r}")
    n = int(round(window_ms * 1e-3 / frame_period_s))
    if n < 1:
        raise ValueError(f"windows_ms: {window_ms} ms is shorter than one readout frame "
                         f"({frame_period_s * 1e3:g} ms)")
    return n


def scene_stationarity(spikes: torch.Tensor, *, alpha: float = STATIC_ALPHA,
                       family_p: float = STATIC_FAMILY_P) -> dict:
    """Is the scene static? Compare each pixel's spike count in the first and second half.

    Null hypothesis (static scene): a pixel's n spikes split between the two halves no more
    unevenly than Binomial(n, 1/2), which is exact for a Poisson pixel and conservative for the
    regular pixels of an integrate-and-fire sensor (their counts differ by at most ~1). A pixel
    is "changed" when the two-sided binomial p-value is below ``alpha``; under the null the
    number of changed pixels is at most Binomial(M, alpha). That test sees strong local change
    (an object appearing); a weaker change spread over many pixels (a bar sweeping slowly) is seen
    by the dispersion sum D = sum_p (n1 - n2)^2 / (n1 + n2) over the M' pixels with spikes: under
    the null each term has mean <= 1 and variance <= 2, so D <= M' + z sqrt(2 M') with
    z = Phi^-1(1 - family_p) (normal approximation over pixels). The scene is called not static
    when either bound is exceeded (false-alarm probability <= 2 family_p).

    Args:
        spikes: bool ``[T, H, W]`` (T >= 2).
        alpha: per-pixel test level; family_p: false-alarm probability of the whole check.

    Returns:
        JSON-ready dict: ``static`` (bool), ``n_changed``, ``n_pixels``, ``threshold`` (largest
        count compatible with a static scene), ``changed_fraction``, ``dispersion`` (D / M':
        1 for Poisson pixels, << 1 for regular ones, >> 1 for a changing scene),
        ``dispersion_threshold`` (the bound on D / M'), ``alpha``, ``family_p``, ``halves_frames``.

    Raises:
        ValueError: bad spikes or fewer than 2 frames.

    Example:
        >>> s = torch.zeros(100, 4, 4, dtype=torch.bool); s[::5] = True
        >>> scene_stationarity(s)["static"]
        True
    """
    import scipy.stats

    x = metrics._check_spikes(spikes, "spikes")
    if x.ndim != 3 or x.shape[0] < 2:
        raise ValueError(f"spikes: expected one recording [T, H, W] with T >= 2, got {tuple(x.shape)}")
    h = x.shape[0] // 2
    n1 = metrics._spike_counts(x[:h]).to(torch.int64).reshape(-1).cpu().numpy()
    n2 = metrics._spike_counts(x[h:2 * h]).to(torch.int64).reshape(-1).cpu().numpy()
    n = n1 + n2
    lo = np.minimum(n1, n2)
    p = np.minimum(1.0, 2.0 * scipy.stats.binom.cdf(lo, n, 0.5))
    p[n == 0] = 1.0
    changed = int((p < alpha).sum())
    M = int(n.size)
    threshold = int(scipy.stats.binom.isf(family_p, M, alpha))
    has = n > 0
    m_has = int(has.sum())
    d_sum = float(((n1 - n2)[has] ** 2 / n[has]).sum())
    d_max = m_has + float(scipy.stats.norm.isf(family_p)) * math.sqrt(2 * m_has)
    disp = d_sum / m_has if m_has else float("nan")
    return {"static": changed <= threshold and d_sum <= d_max, "n_changed": changed, "n_pixels": M,
            "threshold": threshold, "changed_fraction": changed / M, "dispersion": disp,
            "dispersion_threshold": d_max / m_has if m_has else float("nan"), "alpha": alpha,
            "family_p": family_p, "halves_frames": h}


def fit_model(model: Any, max_rate: float, *, seed: int = 0, levels: int = 65, frames: int = 250,
              pixels: int = 1024) -> tuple[Camera, tuple[torch.Tensor, torch.Tensor], dict]:
    """Load a camera and measure its rate curve, raising its exposure gain if it cannot reach ``max_rate``.

    The gain is the preset's unless the measured rate at G = 1 is below ``min(max_rate, 1)``;
    then it is scaled (first from the closed-form ``Camera.expected_rate``, then from the
    measured curve, at most 4 measurements) until G = 1 reaches 2 % above that rate.

    Args:
        model: preset name, YAML path, mapping or Camera.
        max_rate: highest rate (spikes/frame) the curve must cover.
        seed, levels, frames, pixels: rate-curve measurement (see ``measure_rate_curve``; the SE
            of a level's rate is ~sqrt(r / (frames * pixels)), far less for a regular IF pixel).

    Returns:
        ``(camera, (levels, rates), info)``: the camera used, its measured curve (float64 [L]) and
        a JSON-ready dict (``name``, ``source``, ``preset_gain``, ``exposure_gain``,
        ``rate_at_G0``, ``rate_at_G1``, ``gain_raised``, ``curve``).

    Raises:
        ValueError: unknown model; a model whose rate is 0 at G = 1.
    """
    from spikingsim.simulation.rate_curve import measure_rate_curve

    cam0 = load_camera(model)
    target = min(float(max_rate), 1.0)
    cam = cam0
    # Closed-form first guess: saves one curve measurement for the Eq. 6 models.
    try:
        r_exp = float(cam0.expected_rate(1.0))
    except Exception:  # noqa: BLE001 - any camera may lack a closed form; measure instead
        r_exp = float("nan")
    if r_exp == r_exp and 0 < r_exp < target:
        cam = load_camera(cam0, {"exposure_gain": cam0.exposure_gain * target * _GAIN_MARGIN / r_exp})
    lv = torch.linspace(0.0, 1.0, levels)
    for attempt in range(4):
        lv64, rate = measure_rate_curve(cam, lv, frames, pixels, seed)
        r1 = float(torch.cummax(rate, 0).values[-1])
        if r1 >= target or attempt == 3:
            break
        if r1 <= 0:
            raise ValueError(f"models: {cam0.name!r} never fires at G = 1; cannot map rates onto it")
        cam = load_camera(cam, {"exposure_gain": cam.exposure_gain * min(8.0, target * _GAIN_MARGIN / r1)})
    source = str(model) if not isinstance(model, (dict, Camera)) else cam0.name
    info = {"name": cam0.name, "base": cam0.base, "source": source,
            "preset_gain": cam0.exposure_gain, "exposure_gain": cam.exposure_gain,
            "gain_raised": cam.exposure_gain != cam0.exposure_gain,
            "rate_at_G0": float(rate[0]), "rate_at_G1": float(torch.cummax(rate, 0).values[-1]),
            "reaches_max_rate": r1 >= target, "effects": [e.to_dict() for e in cam.effects],
            "curve": {"levels": int(levels), "frames": int(frames), "pixels": int(pixels), "seed": int(seed)}}
    return cam, (lv64, rate), info


def _isi_block(stream: torch.Tensor, brightness: torch.Tensor, *, real: bool = False) -> dict:
    """ISI statistics of one stream, binned by ``brightness`` (JSON-ready).

    With ``real=True`` the stream is a comparator: its per-pixel median ISI (the threshold of
    "short" ISIs for every candidate) and its own short-ISI fraction are added.
    """
    bins = metrics.isi_stats_by_brightness(stream, brightness, list(ISI_BINS), max_interval=ISI_MAX_INTERVAL)
    hist = np.sum([b["histogram"] for b in bins], axis=0).astype(int).tolist()
    out = {"cv": metrics.isi_cv(stream), "bins": bins, "histogram": hist,
           "overflow": int(sum(b["overflow"] for b in bins))}
    if real:
        out["median"] = metrics.isi_median_per_pixel(stream)
        out["short"] = metrics.short_isi_fraction(stream, fraction=SHORT_FRACTION, reference=out["median"])
    return out


def compare(real: torch.Tensor, cand: torch.Tensor, brightness: torch.Tensor, *,
            real_isi: dict | None = None, cand_isi: dict | None = None) -> dict:
    """All row metrics of a candidate stream against a real comparator (JSON-ready).

    Args:
        real: bool ``[N, H, W]``, the real window compared with (S in Eqs. 9-10).
        cand: bool ``[N, H, W]``, simulated spikes or another real window (Ŝ).
        brightness: float ``[H, W]`` rates (spikes/frame) that bin pixels for the ISI statistics.
        real_isi, cand_isi: precomputed ``_isi_block(real, brightness, real=True)`` and
            ``_isi_block(cand, brightness)`` (they save work across models and protocols).

    Returns:
        dict with ``M1`` (Eq. 9, pixels with zero real rate excluded), ``M2`` (Eq. 10 summed over
        pixels, bits), ``M2_per_pixel``, ``isi_w1`` (frames, ISI W1 within brightness bins,
        weighted by real interval counts), ``isi_cv`` / ``isi_cv_real`` (mean per-pixel ISI CV),
        ``short_isi_fraction`` / ``short_isi_fraction_real`` (ISIs below half the real pixel's
        median ISI), ``rate_mean`` / ``rate_mean_real``, bookkeeping counts, the per-bin ISI
        table ``isi_bins`` and the pooled ISI histograms (counts of 1..64 frames).

    Example:
        >>> r = torch.zeros(40, 1, 1, dtype=torch.bool); r[::4] = True
        >>> compare(r, r, torch.full((1, 1), 0.25))["M1"]
        1.0
    """
    d1 = metrics.m1_details(real, cand)
    d2 = metrics.m2(real, cand)
    w = metrics.isi_w1_by_brightness(real, cand, brightness, list(ISI_BINS))
    ri = real_isi if real_isi is not None else _isi_block(real, brightness, real=True)
    ci = cand_isi if cand_isi is not None else _isi_block(cand, brightness)
    sh = metrics.short_isi_fraction(cand, fraction=SHORT_FRACTION, reference=ri["median"])
    bins = []
    for wb, rb, cb in zip(w["bins"], ri["bins"], ci["bins"]):
        bins.append({"lo": wb["lo"], "hi": wb["hi"], "n_pixels": rb["n_pixels"], "n_real": wb["n_real"],
                     "n_sim": wb["n_sim"], "w1": wb["w1"], "cv_real": rb["cv"], "cv": cb["cv"],
                     "mean_isi_real": rb["mean"], "mean_isi": cb["mean"]})
    return {
        "M1": d1["M1"], "M2": d2["sum"], "M2_per_pixel": d2["per_pixel"],
        "isi_w1": w["w1"], "isi_cv": ci["cv"], "isi_cv_real": ri["cv"],
        "short_isi_fraction": sh["fraction_short"], "short_isi_fraction_real": ri["short"]["fraction_short"],
        "rate_mean": float(metrics.firing_rate(cand).mean()),
        "rate_mean_real": float(metrics.firing_rate(real).mean()),
        "n_excluded": d1["n_excluded"], "n_negative": d1["n_negative"], "n_regularised": d2["n_regularised"],
        "isi_bins": bins, "isi_histogram": ci["histogram"], "isi_overflow": ci["overflow"],
        "isi_histogram_real": ri["histogram"], "isi_overflow_real": ri["overflow"],
    }


def _check_models(models: Any) -> list:
    if isinstance(models, (str, os.PathLike, dict, Camera)):
        models = [models]
    try:
        models = list(models)
    except TypeError:
        raise ValueError(f"models: expected a list of preset names or YAML paths, got {models!r}") from None
    if not models:
        raise ValueError("models: expected at least one model, got an empty list")
    return models


def _check_windows(windows_ms: Any) -> list[float]:
    try:
        ws = [w for w in windows_ms]
    except TypeError:
        raise ValueError(f"windows_ms: expected a list of milliseconds, got {windows_ms!r}") from None
    if not ws:
        raise ValueError("windows_ms: expected at least one window, got an empty list")
    for w in ws:
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or w <= 0:
            raise ValueError(f"windows_ms: expected finite numbers > 0 (milliseconds), got {w!r}")
    return [float(w) for w in ws]


# ---------------------------------------------------------------------------------------------
# the experiment


def validate(spikes: Any, *, windows_ms: Sequence[float] = DEFAULT_WINDOWS_MS,
             models: Sequence[Any] = DEFAULT_MODELS, seed: int = 0, frame_period_s: float = 25e-6,
             recording: str | None = None, curve_levels: int = 65, curve_frames: int = 250,
             curve_pixels: int = 1024, progress: Any = None) -> dict:
    """Run both protocols for every model and window on one real recording (JSON-ready result).

    Args:
        spikes: the real recording, bool/0-1 ``[T, H, W]`` (or ``[T, 1, H, W]``), CPU or GPU.
        windows_ms: window lengths in milliseconds (default 2.5, 5, 7.5, 10).
        models: preset names, YAML camera paths, mappings or Cameras.
        seed: int >= 0; curves use ``seed``, window k's simulation uses ``(seed, index 1 + k)``.
        frame_period_s: readout period of the recording, seconds (Vidar: 25e-6).
        recording: name to put in the result (e.g. the file path).
        curve_levels, curve_frames, curve_pixels: rate-curve measurement per model.
        progress: a line per stage on stderr if true, or to this callable (:mod:`spikingsim.progress`).

    Returns:
        dict: ``recording``, ``frames``, ``height``, ``width``, ``frame_period_s``, ``seed``,
        ``windows_ms``, ``models`` (per model: gain, rates at G = 0/1, curve settings), ``scene``
        (:func:`scene_stationarity`), ``rows`` (one per (model, protocol, window) that fits, plus
        ``real`` rows under holdout; fields as :func:`compare` plus ``model``, ``protocol``,
        ``window_ms``, ``window_frames``, ``intensity_frames``, ``compared_frames``,
        ``n_clipped_low``/``n_clipped_high``, ``seed``), ``notes`` (skipped windows, scene,
        definitions) and ``elapsed_s``.

    Raises:
        ValueError: bad spikes, windows, models, seed or period (each names the argument).

    Example:
        >>> s = simulate(torch.full((8, 8), 0.4), 400, "ifm", seed=0)[:, 0]     # doctest: +SKIP
        >>> r = validate(s, windows_ms=[2.5], models=["ifm"])                     # doctest: +SKIP
        >>> [(x["model"], x["protocol"]) for x in r["rows"]]                      # doctest: +SKIP
        [('ifm', 'same-window'), ('real', 'holdout'), ('ifm', 'holdout')]
    """
    from spikingsim.simulation.engine import Simulator
    from spikingsim.simulation.rate_curve import luminance_for_rate

    t_start = time.perf_counter()
    say = line_sink(progress, "spikingsim validate: ")
    x = metrics._check_spikes(spikes, "spikes")
    if x.ndim != 3:
        raise ValueError(f"spikes: expected one recording [T, H, W] or [T, 1, H, W], got shape {tuple(x.shape)}")
    if x.dtype != torch.bool:
        x = x.to(torch.bool)
    seed = check_int(seed, "seed", minimum=0)
    if isinstance(frame_period_s, bool) or not isinstance(frame_period_s, (int, float)) \
            or not math.isfinite(frame_period_s) or frame_period_s <= 0:
        raise ValueError(f"frame_period_s: expected a positive number of seconds, got {frame_period_s!r}")
    windows = _check_windows(windows_ms)
    model_list = _check_models(models)
    T, H, W = x.shape
    notes: list[str] = []
    frames_of = {w: window_frames(w, frame_period_s) for w in windows}
    for w, n in frames_of.items():
        if abs(n * frame_period_s * 1e3 - w) > 1e-9 * max(1.0, w):
            notes.append(f"window {w:g} ms is not a whole number of {frame_period_s * 1e6:g} us frames; "
                         f"used {n} frames ({n * frame_period_s * 1e3:g} ms)")
    fit_same = [w for w in windows if frames_of[w] <= T]
    fit_hold = [w for w in windows if 2 * frames_of[w] <= T]
    for w in windows:
        n = frames_of[w]
        if n > T:
            notes.append(f"window {w:g} ms ({n} frames) skipped for both protocols: the recording has only "
                         f"{T} frames")
        elif 2 * n > T:
            notes.append(f"window {w:g} ms ({n} frames) skipped for holdout: it needs two disjoint windows "
                         f"({2 * n} frames), the recording has {T}")

    say(f"scene check on {T} frames x {H}x{W}")
    scene = scene_stationarity(x)
    if not scene["static"]:
        notes.append(
            f"scene not static: the per-pixel spike counts of the first and second half differ beyond counting "
            f"noise ({scene['n_changed']} of {scene['n_pixels']} pixels changed at p < {scene['alpha']:g}, at most "
            f"{scene['threshold']} expected; count dispersion {scene['dispersion']:.2f}, at most "
            f"{scene['dispersion_threshold']:.2f} expected, 1 = Poisson); both protocols assume a static scene: "
            f"holdout then mixes scene change into the simulator's error, and same-window rates average over "
            f"the motion")

    # TFW intensity (spikes/frame) of window A for every window that fits; it sets each model's gain
    rates = {w: reconstruct.tfw(x[:frames_of[w]]) for w in fit_same}
    max_rate = max((float(r.max()) for r in rates.values()), default=0.0)
    fitted = []
    model_info: dict[str, dict] = {}
    for m in model_list:
        say(f"rate curve of {m}")
        cam, curve, info = fit_model(m, max_rate, seed=seed, levels=curve_levels, frames=curve_frames,
                                     pixels=curve_pixels)
        key = info["name"]
        if key in model_info or key == "real":
            key = f"{key}#{len(fitted)}"
        model_info[key] = info
        fitted.append((key, cam, curve))
        if info["gain_raised"]:
            notes.append(f"{key}: exposure_gain raised from {info['preset_gain']:g} to {info['exposure_gain']:.4g} "
                         f"so that G = 1 reaches the recording's highest rate {max_rate:.3f} spikes/frame "
                         f"(preset maximum lower; G is capped at 1)")
        if not info["reaches_max_rate"]:
            notes.append(f"{key}: cannot reach the recording's highest rate {max_rate:.3f} spikes/frame even "
                         f"with gain {info['exposure_gain']:.4g}; higher rates are clipped to G = 1")

    rows: list[dict] = []
    for k, w in enumerate(windows):
        if w not in rates:
            continue
        n = frames_of[w]
        A = x[:n]
        rate_a = rates[w]
        real_same = _isi_block(A, rate_a, real=True)
        B = x[n:2 * n] if w in fit_hold else None
        real_hold = _isi_block(B, rate_a, real=True) if B is not None else None
        base = {"window_ms": w, "window_frames": n, "intensity_frames": [0, n]}
        if B is not None:
            rows.append({"model": "real", "protocol": "holdout", **base, "compared_frames": [n, 2 * n],
                         "seed": None, "n_clipped_low": 0, "n_clipped_high": 0,
                         **compare(B, A, rate_a, real_isi=real_hold,
                                   cand_isi={q: v for q, v in real_same.items() if q not in ("median", "short")})})
        for key, cam, (lv, rc) in fitted:
            say(f"{w:g} ms: simulating {key} for {n} frames")
            rmono = torch.cummax(rc, 0).values
            lum = luminance_for_rate(cam, rate_a.cpu(), curve=(lv, rc)).to(x.device)  # curves live on the CPU
            clip_lo = int((rate_a < float(rmono[0])).sum())
            clip_hi = int((rate_a > float(rmono[-1])).sum())
            sim = Simulator(cam, seed=seed, index=torch.tensor([1 + k]), device=x.device).run(lum[None], n)[0, :, 0]
            sim_isi = _isi_block(sim, rate_a)
            extra = {"seed": seed, "sample_index": 1 + k, "n_clipped_low": clip_lo, "n_clipped_high": clip_hi}
            rows.append({"model": key, "protocol": "same-window", **base, "compared_frames": [0, n], **extra,
                         **compare(A, sim, rate_a, real_isi=real_same, cand_isi=sim_isi)})
            if B is not None:
                # The same simulated stream serves both protocols: only the real window compared
                # with differs, so the two protocols' numbers differ by the comparison alone.
                rows.append({"model": key, "protocol": "holdout", **base, "compared_frames": [n, 2 * n], **extra,
                             **compare(B, sim, rate_a, real_isi=real_hold, cand_isi=sim_isi)})
    notes.append("M1 (Eq. 9): pixels whose real rate is 0 are excluded (count in n_excluded); per-pixel scores "
                 "are not clipped (n_negative counts those below 0). M2 (Eq. 10): bits; 'M2' is the paper's sum "
                 "over pixels (grows with resolution), 'M2_per_pixel' the mean; a simulated probability of "
                 "exactly 0 or 1 against a real one that is not is replaced by 1/(2N) or 1 - 1/(2N) "
                 "(n_regularised).")
    notes.append("ISI statistics: pixels binned by window A's TFW rate (spikes/frame) at edges "
                 f"{list(ISI_BINS)}; isi_w1 = 1-Wasserstein distance (frames) between real and candidate ISIs "
                 "within each bin, weighted by real interval counts; isi_cv = mean per-pixel ISI CV of the "
                 "candidate (isi_cv_real: the real window's); short_isi_fraction = fraction of ISIs shorter than "
                 f"{SHORT_FRACTION} x the real pixel's median ISI. In 'real' rows the candidate is window A's real "
                 "spikes and the comparator window B's.")
    notes.append("Intensity mapping: TFW rate of window A -> luminance by inverting each model's measured rate "
                 "curve (spikingsim.simulation.rate_curve.luminance_for_rate), so the model's expected rate equals the measured "
                 "rate; one simulated stream per (model, window) is compared with A (same-window) and B (holdout).")
    return {
        "recording": recording, "frames": T, "height": H, "width": W, "frame_period_s": frame_period_s,
        "seed": seed, "windows_ms": windows, "protocols": list(PROTOCOLS), "models": model_info,
        "scene": scene, "rows": rows, "notes": notes, "elapsed_s": round(time.perf_counter() - t_start, 2),
    }


# ---------------------------------------------------------------------------------------------
# outputs


def _json_default(v: Any) -> Any:
    if isinstance(v, torch.Tensor):
        return v.tolist()
    if isinstance(v, (np.integer, np.floating)):
        return v.item()
    raise TypeError(f"not JSON-serialisable: {type(v).__name__}")


def _jsonable(v: Any) -> Any:
    """NaN/inf -> None (strict JSON), recursively."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


def _models_in(report: dict) -> list[str]:
    return list(report["models"])


def plot_report(report: dict, path: Any) -> Path:
    """Bar charts of M1 and M2 per pixel (per window, model and protocol) and ISI histograms (PNG).

    Top rows: one panel per (metric, protocol); bars grouped by window, one bar per model (and
    ``real`` under holdout). Bottom row: the pooled ISI histogram (fraction of intervals, 1..64
    frames) of each model against the real recording, for the longest same-window window.

    Raises:
        ValueError: the folder of ``path`` does not exist.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    models = _models_in(report)
    rows = report["rows"]
    windows = report["windows_ms"]
    names = {"same-window": models, "holdout": ["real"] + models}
    colors = {m: f"C{i}" for i, m in enumerate(models)}
    colors["real"] = "black"
    n_hist = max(1, len(models))
    fig = plt.figure(figsize=(max(13.0, 2.9 * n_hist), 13.5))
    top, bottom = fig.subfigures(2, 1, height_ratios=[2.2, 1.2])
    axes = top.subplots(2, 2)
    # Bars start at 0 = "identical to the real rates": M1 is plotted as 1 - M1 (M1 near 1 on an
    # axis cut at 0.94 exaggerates differences), M2 as it is; every bar carries its value.
    panels = (("M1", lambda v: 1.0 - v, "1 - M1 (Eq. 9): 0 = identical rates"),
              ("M2_per_pixel", lambda v: v, "M2 per pixel (Eq. 10), bits: 0 = identical"))
    for c, proto in enumerate(PROTOCOLS):
        for r, (metric, tf, label) in enumerate(panels):
            ax = axes[r, c]
            ms = names[proto]
            width = 0.8 / max(1, len(ms))
            for j, m in enumerate(ms):
                vals = []
                for w in windows:
                    v = next((x[metric] for x in rows if x["model"] == m and x["protocol"] == proto
                              and x["window_ms"] == w), None)
                    vals.append(np.nan if v is None or not math.isfinite(v) else tf(v))
                pos = np.arange(len(windows)) + (j - (len(ms) - 1) / 2) * width
                bars = ax.bar(pos, vals, width, label=m, color=colors[m])
                ax.bar_label(bars, labels=["" if not np.isfinite(v) else _bar_text(v) for v in vals],
                             rotation=90, fontsize=6, padding=2)
            ax.set_xticks(np.arange(len(windows)), [f"{w:g} ms" for w in windows])
            ax.set_title(f"{proto}: {label}", fontsize=10)
            ax.set_ylim(0, None)
            lo, hi = ax.get_ylim()
            ax.set_ylim(0, hi * 1.18 if hi > 0 else 1.0)  # room for the value labels
            for i, w in enumerate(windows):
                if not any(x["protocol"] == proto and x["window_ms"] == w for x in rows):
                    lo, hi = ax.get_ylim()
                    ax.text(i, lo + 0.05 * (hi - lo), "skipped:\ndoes not fit", ha="center", va="bottom",
                            fontsize=8, color="gray")
    handles, labels = axes[0, 1].get_legend_handles_labels()
    top.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    top.subplots_adjust(bottom=0.1, hspace=0.3, wspace=0.15)
    same = [x for x in rows if x["protocol"] == "same-window"]
    if same:
        wmax = max(x["window_ms"] for x in same)
        k = np.arange(1, ISI_MAX_INTERVAL + 1)
        hax = np.atleast_1d(bottom.subplots(1, n_hist, sharey=True))
        for j, m in enumerate(models):
            ax = hax[j]
            row = next((x for x in same if x["model"] == m and x["window_ms"] == wmax), None)
            if row is None:
                continue
            for hist, over, label, col in ((row["isi_histogram_real"], row["isi_overflow_real"], "real", "black"),
                                           (row["isi_histogram"], row["isi_overflow"], m, colors[m])):
                h = np.asarray(hist, dtype=float)
                tot = h.sum() + over
                ax.step(k, h / tot if tot else h, where="mid", label=label, color=col)
            ax.set_yscale("log")
            ax.set_xlabel("ISI (frames of 25 us)")
            ax.set_title(f"{m} ({wmax:g} ms)\nISI W1 {_fmt(row['isi_w1'], 2)} frames\nCV {_fmt(row['isi_cv'])} "
                         f"(real {_fmt(row['isi_cv_real'])})\nshort {_fmt(row['short_isi_fraction'], 3)} "
                         f"(real {_fmt(row['short_isi_fraction_real'], 3)})", fontsize=8)
            ax.legend(fontsize=7)
        hax[0].set_ylabel("fraction of ISIs")
        bottom.subplots_adjust(bottom=0.2, top=0.7, wspace=0.08)
    title = f"Table II protocols on {Path(str(report.get('recording') or 'recording')).name}"
    if not report["scene"]["static"]:
        title += " (scene NOT static: see notes)"
    fig.suptitle(title)

    return save_figure(fig, path, dpi=90, make_parents=False)


def _bar_text(v: float) -> str:
    """A bar's value label: 0 as "0", 3 decimals from 0.01 up, else 2 significant digits."""
    return "0" if v == 0 else (f"{v:.3f}" if v >= 0.01 else f"{v:.2g}")


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{digits}f}"


def _row(report: dict, model: str, proto: str, w: float) -> dict | None:
    return next((x for x in report["rows"] if x["model"] == model and x["protocol"] == proto
                 and x["window_ms"] == w), None)


def markdown_report(report: dict, command: str | None = None) -> str:
    """The report as Markdown: the regenerating command, our table beside the paper's Table II,
    ISI statistics, notes, and a reading derived from the numbers.

    Args:
        report: a :func:`validate` result.
        command: the exact command line that produced it (shown first).

    Returns:
        Markdown text.
    """
    models = _models_in(report)
    windows = report["windows_ms"]
    rec = report.get("recording") or "(in-memory recording)"
    L: list[str] = []
    L.append(f"# Table II protocols on `{Path(str(rec)).name}`")
    L.append("")
    if command:
        L.append("Regenerate every number below with:")
        L.append("")
        L.append("```")
        L.append(command)
        L.append("```")
        L.append("")
    L.append(f"Recording: `{rec}`, {report['frames']} frames x {report['height']}x{report['width']} pixels, "
             f"frame period {report['frame_period_s'] * 1e6:g} us; seed {report['seed']}; "
             f"run time {report.get('elapsed_s', float('nan')):.0f} s.")
    sc = report["scene"]
    L.append(f"Scene check: {'static' if sc['static'] else '**NOT static**'} ({sc['n_changed']} of "
             f"{sc['n_pixels']} pixels changed rate between halves, at most {sc['threshold']} expected if static; "
             f"count dispersion {sc['dispersion']:.3f}, at most {sc['dispersion_threshold']:.3f} if static, "
             f"1 = Poisson).")
    L.append("")
    L.append("Models (intensity -> luminance by inverting each model's measured rate curve):")
    L.append("")
    L.append("| model | exposure gain (preset) | rate at G=0 | rate at G=1 |")
    L.append("|---|---|---|---|")
    for m, info in report["models"].items():
        L.append(f"| {m} | {info['exposure_gain']:.4g} ({info['preset_gain']:g}) | {info['rate_at_G0']:.4f} | "
                 f"{info['rate_at_G1']:.4f} |")
    L.append("")
    # --- M1 / M2 table with the paper's values
    L.append("## M1 and M2")
    L.append("")
    L.append("Ours: this recording. Paper: Table II, on other recordings (gallery / lake / flower / street of "
             "the dataset of the paper's refs. [17, 24]), protocol `same-window`; the paper's M2 is the sum over "
             "pixels of a resolution it does not state. `real` = window A's real spikes vs window B's.")
    L.append("")
    L.append("| window | model | protocol | M1 | M2 (sum) | M2 per pixel | paper M1 (4 scenes) | paper M2 (4 scenes) |")
    L.append("|---|---|---|---|---|---|---|---|")
    for w in windows:
        for proto in PROTOCOLS:
            for m in (["real"] if proto == "holdout" else []) + models:
                r = _row(report, m, proto, w)
                paper_m1 = paper_m2 = ""
                pr = PAPER_ROW.get(m)
                if pr and proto == "same-window" and w in PAPER_TABLE2["M1"][pr]:
                    paper_m1 = f"{pr}: " + " / ".join(f"{v:.3f}" for v in PAPER_TABLE2["M1"][pr][w])
                    paper_m2 = f"{pr}: " + " / ".join(f"{v:.3f}" for v in PAPER_TABLE2["M2"][pr][w])
                if r is None:
                    if m == ((["real"] if proto == "holdout" else []) + models)[0]:
                        L.append(f"| {w:g} ms | all | {proto} | skipped: does not fit the recording | | | | |")
                    continue
                L.append(f"| {w:g} ms | {m} | {proto} | {_fmt(r['M1'])} | {_fmt(r['M2'], 1)} | "
                         f"{_fmt(r['M2_per_pixel'], 5)} | {paper_m1} | {paper_m2} |")
    L.append("")
    # --- ISI table
    L.append("## ISI statistics")
    L.append("")
    L.append("isi_w1: ISI 1-Wasserstein distance to the compared real window, within brightness bins (frames). "
             "CV: mean per-pixel ISI CV. short: fraction of ISIs below half the real pixel's median ISI.")
    L.append("")
    L.append("| window | model | protocol | isi_w1 (frames) | ISI CV (real) | short ISIs (real) |")
    L.append("|---|---|---|---|---|---|")
    for w in windows:
        for proto in PROTOCOLS:
            for m in (["real"] if proto == "holdout" else []) + models:
                r = _row(report, m, proto, w)
                if r is None:
                    continue
                L.append(f"| {w:g} ms | {m} | {proto} | {_fmt(r['isi_w1'], 2)} | {_fmt(r['isi_cv'])} "
                         f"({_fmt(r['isi_cv_real'])}) | {_fmt(r['short_isi_fraction'], 4)} "
                         f"({_fmt(r['short_isi_fraction_real'], 4)}) |")
    L.append("")
    L.extend(_reading(report))
    L.append("## Notes")
    L.append("")
    for n in report["notes"]:
        L.append(f"- {n}")
    L.append("")
    return "\n".join(L)


def _reading(report: dict) -> list[str]:
    """Sentences computed from the numbers (true for whatever recording was validated)."""
    models = _models_in(report)
    rows = report["rows"]
    windows = report["windows_ms"]
    out = ["## Reading", ""]
    same = [r for r in rows if r["protocol"] == "same-window"]
    hold = [r for r in rows if r["protocol"] == "holdout"]
    if same:
        best = {m: [r["M1"] for r in same if r["model"] == m] for m in models}
        n_win = len({r["window_ms"] for r in same})
        parts = [f"{m} {min(v):.3f}–{max(v):.3f}" if len(v) > 1 else f"{m} {v[0]:.3f}" for m, v in best.items() if v]
        span = "over the windows" if n_win > 1 else f"at {same[0]['window_ms']:g} ms"
        out.append(f"- **same-window (the paper's protocol)**: M1 is {', '.join(parts)} {span}. "
                   "M1 and M2 depend on per-pixel rates only, and each model's input is chosen so that its expected "
                   "rate equals the measured one, so every model is near M1 = 1 up to its own counting noise; a "
                   "noise-free integrate-and-fire pixel reproduces the count of its window exactly (M1 = 1, M2 = 0 "
                   "by construction). The protocol ranks models by how little count noise they add, not by "
                   "realism.")
        ifm_m1 = [r["M1"] for r in same if r["model"] == "ifm" and r["M1"] is not None]
        if ifm_m1 and min(ifm_m1) > 0.99:
            out[-1] += (" The paper's IFM values (0.59–0.88, as low as its PSS values) cannot come from a "
                        "noise-free IF with a rate-matched input under this protocol; its PSS values depend on "
                        "the scenes' rates (Bernoulli count noise falls as 1/sqrt(n)), so lower values on other "
                        "scenes are plausible.")
        out[-1] += (" The paper's M2 is a sum over pixels at an unstated resolution and normalisation, so only "
                    "its ordering and its decrease with window length are comparable with ours.")
        blurred = [m for m in models if any(e.get("name") in ("blur", "display", "flicker")
                                            for e in report["models"][m].get("effects", []))]
        if blurred:
            out.append(f"- {', '.join(blurred)} {'applies' if len(blurred) == 1 else 'apply'} scene effects (blur, display response, flicker) to an intensity "
                       "that was reconstructed from a real recording, which already contains the real camera's "
                       "optics: those effects are counted twice here, which lowers M1 without saying anything about "
                       "the camera's realism on a monitor.")
    real_rows = [r for r in hold if r["model"] == "real"]
    if real_rows:
        ceil = ", ".join(f"{r['M1']:.3f} at {r['window_ms']:g} ms" for r in real_rows)
        out.append(f"- **holdout**: the camera's own repeatability (window A vs B) gives M1 {ceil}: the ceiling. ")
        for m in models:
            mr = [r for r in hold if r["model"] == m]
            if mr:
                d = ", ".join(f"{r['M1']:.3f}" for r in mr)
                out[-1] += f"{m}: {d}. "
        out[-1] += ("A model cannot honestly beat the ceiling: its input is window A's rates, so at best it "
                    "is as close to B as A is (a noise-free IF reaches that); every noise source a model adds "
                    "lowers holdout M1 further, whether or not the real camera has that noise. So neither "
                    "protocol's M1/M2 rewards realism; the ISI statistics below do.")
    cmp_lines = []
    for m in models:
        pr = PAPER_ROW.get(m)
        if pr is None:
            continue
        parts = []
        for w in windows:
            r = _row(report, m, "same-window", w)
            if r is not None and w in PAPER_TABLE2["M1"][pr]:
                pv = PAPER_TABLE2["M1"][pr][w]
                parts.append(f"{w:g} ms {r['M1']:.3f} vs {min(pv):.3f}–{max(pv):.3f}")
        if parts:
            cmp_lines.append(f"{m} (paper row {pr}): " + ", ".join(parts))
    if cmp_lines:
        out.append("- **Against the paper's Table II** (same-window M1, ours vs the paper's range over its four "
                   "scenes): " + "; ".join(cmp_lines) + ".")
        by_w = {w: {r["model"]: r["M1"] for r in same if r["window_ms"] == w and r["M1"] is not None}
                for w in windows}
        by_w = {w: d for w, d in by_w.items() if d}
        if "pss" in models and by_w and all(min(d, key=d.get) == "pss" for d in by_w.values() if "pss" in d):
            out[-1] += (" As in the paper, PSS is furthest from the real spikes"
                        + (" at every window." if len(by_w) > 1 else f" (at {next(iter(by_w)):g} ms)."))
        grow = [m for m in models if len([r for r in same if r["model"] == m]) >= 2
                and [r["M1"] for r in same if r["model"] == m] == sorted(r["M1"] for r in same if r["model"] == m)]
        if grow:
            out[-1] += (f" As in the paper, M1 grows with the window for {', '.join(grow)} (count noise shrinks "
                        "relative to the count).")
        if "ifm" in models and "spikingsim" in models and by_w and all(
                d.get("ifm", 0) > d.get("spikingsim", 1) for d in by_w.values()):
            out[-1] += (" Unlike the paper, the noise-free IFM beats SpikingSIM"
                        + (" at every window" if len(by_w) > 1 else "") + ": with a "
                        "rate-matched input a deterministic IF is exact, and SpikingSIM's shot noise (N1) and "
                        "dark spikes (N2) only add count noise.")
    if same:
        wmax = max(r["window_ms"] for r in same)
        rr = [r for r in same if r["window_ms"] == wmax]
        if rr:
            real_cv, real_short = rr[0]["isi_cv_real"], rr[0]["short_isi_fraction_real"]
            parts = [f"{r['model']} CV {_fmt(r['isi_cv'])}, short {_fmt(r['short_isi_fraction'], 4)}, "
                     f"W1 {_fmt(r['isi_w1'], 2)} frames" for r in rr]
            out.append(f"- **ISIs ({wmax:g} ms)**: the real recording has ISI CV {_fmt(real_cv)} and a fraction "
                       f"{_fmt(real_short, 4)} of ISIs shorter than half the pixel's median ISI. Models: "
                       + "; ".join(parts) + ". A Bernoulli code (PSS) has geometric ISIs (CV ≈ sqrt(1 - r)); "
                       "dark spikes ORed in at Gaussian-spaced times (the paper's inherent noise N2, Eq. 8) split "
                       "regular periods and create the short ISIs the real camera does not show; a noise-free IF "
                       "only has the frame quantisation of its period.")
            plain = [r for r in rr if report["models"][r["model"]].get("base") == "integrate-and-fire"
                     and not report["models"][r["model"]].get("effects")]
            if plain and real_cv is not None and plain[0]["isi_cv"] is not None:
                p0 = plain[0]
                out.append(f"- The noise-free IF ({p0['model']}) has ISI CV {p0['isi_cv']:.3f} against the real "
                           f"{real_cv:.3f}: the real recording's ISI variability is "
                           + ("at the level of frame quantisation alone, so any noise model that adds ISI "
                              "variance (as N1/N2 do) moves away from this camera."
                              if abs(p0["isi_cv"] - real_cv) <= 0.2 * real_cv else
                              "beyond frame quantisation, so some sensor noise is needed to match it."))
    if not report["scene"]["static"]:
        out.append("- **The scene is not static**: both protocols assume one; read holdout numbers as an upper "
                   "bound on the simulator's error.")
    out.append("")
    return out


# ---------------------------------------------------------------------------------------------
# CLI


def _windows_arg(text: str) -> list[float]:
    try:
        ws = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated milliseconds, e.g. 2.5,5,10, got {text!r}") \
            from None
    if not ws or any(not math.isfinite(w) or w <= 0 for w in ws):
        raise argparse.ArgumentTypeError(f"expected comma-separated milliseconds > 0, got {text!r}")
    return ws


def _models_arg(text: str) -> list[str]:
    ms = [v.strip() for v in text.split(",") if v.strip()]
    if not ms:
        raise argparse.ArgumentTypeError(f"expected comma-separated preset names or .yaml paths, got {text!r}")
    return ms


