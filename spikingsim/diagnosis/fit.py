"""Diagnosis: calibrate, measure the gap, fit each missing effect, rank, select, remove.

Procedure (``diagnose``):

1. **Split.** With a reference image: fit window = first half of the frames, held-out window =
   second half. Without one: the first third estimates luminance (per-pixel interval rate
   inverted through the camera's closed-form rate curve), the second third fits, the last third
   is held out. Pixels are split into alternating 8-column stripes: A (fit) / B (held out). Every
   gap that is reported is measured on held-out window x stripes B.
2. **Calibrate** the exposure gain (global response, not an effect) so that the simulated mean
   rate on the fit window matches the real one: bisection on the closed-form expected rate,
   corrected by the simulated/closed-form ratio of one pilot simulation. Without an image the
   luminance estimate absorbs the gain; it is only raised until the brightest reference pixel lies
   below G = 1 (``range_gain``), and regions where the scene changes are left out
   (``scene_change_pixels``).
3. **Noise floor.** Three simulations of the calibrated model with independent seeds give each
   statistic's floor (mean pairwise distance) and the gap's own noise (spread of pairwise gaps).
4. **Candidates.** For each library effect not in the model (and identifiable from the data) a
   closed-form moment estimate on the fit split (ISI CV -> threshold sigma or photon count,
   periodogram line -> flicker frequency/phase/depth, residual stds -> FPN sigmas, rate-curve
   offset/slope -> dark current / gamma, short-ISI excess -> dark-spike mean gap, band energy
   ratios -> blur sigma, outlier pixels -> hot pixels) is refined on a 3-point grid by the fit-split
   gap (parabolic vertex in log-parameter). The held-out gap of the fitted camera ranks it.
   Effects in the model are tested by removal.
5. **Significance.** A reduction is significant when it exceeds ``max(5, 3 sd_null, 3 sd_real)``:
   sd_null = the spread of same-camera pairwise gaps, sd_real = the spread of the real-vs-model gap
   over the three floor seeds (a candidate and the model share the seed, so their difference
   is much less noisy than either gap).
6. **Forward selection.** Significant removals, then greedy additions: each step takes the
   candidate that most reduces the current camera's held-out gap, kept only if that reduction is
   significant against a threshold whose real-data part is scaled down with the current gap
   (``Diagnoser.threshold_at``); after every accepted step the remaining candidates are refitted
   on top of the new camera (first guesses; the two leaders also on the grid).
"""
from __future__ import annotations

import functools
import math
import os
import time
import weakref
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import torch

from spikingsim.checks import check_int
from spikingsim.simulation.camera import Camera, load_camera
from spikingsim.diagnosis import statistics as st
from spikingsim.effects import EFFECTS, build_effect
from spikingsim.simulation.engine import Simulator
from spikingsim.progress import line_sink
from spikingsim.simulation.rate_curve import invert_curve

CIRCULAR_WITHOUT_IMAGE = ("rate_curve", "spatial")
# A reduction must exceed this many units of gap (and 3 sd of the gap's own noise) to count.
# Tuned on study seed 20261213 (controls' largest spurious reduction 4.7; smallest true
# detection 7.1); the reported study uses fresh seeds.
MIN_REDUCTION = 5.0


# -------------------------------------------------------------------------------------------
# small helpers
# -------------------------------------------------------------------------------------------

def simulate_np(cam: Camera, lum: np.ndarray, frames: int, seed: int) -> np.ndarray:
    """bool [T, H, W] numpy spikes of ``cam`` looking at static ``lum`` [H, W]."""
    L = torch.from_numpy(np.ascontiguousarray(lum, dtype=np.float32)).clamp_(0.0, 1.0).unsqueeze(0)
    out = Simulator(cam, seed=seed).run(L, frames)
    return out[0, :, 0].numpy()


def spike_fraction(spikes: np.ndarray) -> float:
    """Mean of a bool spike array (spikes per pixel-frame): the same double as ``spikes.mean()``
    (an exact count over the size, correctly rounded), without a float64 copy of the array."""
    return float(np.count_nonzero(spikes)) / spikes.size if spikes.size else math.nan


def expected_rate(cam: Camera, lum: np.ndarray) -> np.ndarray:
    """:meth:`Camera.expected_rate` on a numpy array (float64, shape of ``lum``)."""
    return cam.expected_rate(np.asarray(lum, dtype=np.float64)).numpy()


def calibration_sample(lum: np.ndarray, n: int = 8192) -> np.ndarray:
    """A fixed subsample (seed 0) of the luminances: the closed-form mean rate on it is what the
    calibration matches, so every use must take the same one."""
    L = np.asarray(lum, dtype=np.float64).reshape(-1)
    if L.size > n:
        L = L[np.random.default_rng(0).choice(L.size, n, replace=False)]
    return L


def calibrate_gain(cam: Camera, lum: np.ndarray, target: float, kappa: float = 1.0) -> float:
    """Exposure gain g with kappa * mean(expected_rate(cam at g, lum)) = target.

    The mean rate rises monotonically with g: Brent's method on log g in [1e-4, hi] (hi doubled
    from 1 until it brackets the target; a target out of reach returns the end it is nearest),
    to a relative precision of 1e-10 in ~10 closed-form evaluations (a log-bisection to the same
    precision took ~37; the diagnosis calls this ~900 times).

    Raises:
        ValueError: if ``target`` is not a positive finite rate.
    """
    if not (target > 0 and math.isfinite(target)):
        raise ValueError(f"target: expected a positive mean rate, got {target!r}")
    from scipy.optimize import brentq
    L = cam.mean_luminance(calibration_sample(lum))  # Camera.expected_rate's gain-independent part, once

    def f(g):  # the rest of expected_rate at exposure gain g
        return kappa * float(cam.rate_of_drive(cam.drive(L, exposure_gain=g)).numpy().mean())

    lo, hi = 1e-4, 1.0
    f_hi = f(hi)
    while f_hi < target and hi < 1e4:
        lo, hi = hi, hi * 2.0
        f_hi = f(hi)
    if f_hi <= target:
        return float(hi)
    if f(lo) >= target:
        return float(lo)
    x = brentq(lambda x: f(math.exp(x)) - target, math.log(lo), math.log(hi), xtol=1e-10, rtol=1e-12)
    return float(math.exp(x))


#: without a reference image, the exposure gain may rise by at most this factor so that the brightest
#: reference pixel lies below G = 1 (each doubling costs the luminance inversion one bit of its grid)
RANGE_GAIN_MAX = 4.0
#: ... with this headroom above the brightest reference rate
RANGE_GAIN_HEADROOM = 1.02


def range_gain(cam: Camera, rate_max: float) -> float:
    """Exposure gain at which ``cam`` fires at ``RANGE_GAIN_HEADROOM * rate_max`` at G = 1.

    Without a reference image the luminance of every recording is read through the camera's own
    rate curve, which absorbs any global gain -- except where the curve ends: a pixel firing
    faster than the camera does at G = 1 (a bright spot of the scene) clips to G = 1 and is
    simulated too slow, a residual no effect explains. The gain is therefore raised just enough
    for the brightest reference pixel to lie below G = 1: the smallest g >= the camera's own gain
    (bisection on log g to 1e-10, keeping the end that reaches the rate: a reset-to-zero curve is
    a staircase in g, where a root finder may stop on the step's low side) and at most
    ``RANGE_GAIN_MAX`` times it (a rate beyond even that -- a pixel firing in almost every frame
    -- clips as before).
    """
    g0 = float(cam.exposure_gain)
    target = RANGE_GAIN_HEADROOM * float(rate_max)
    one = np.array([1.0])

    def f(g):
        return float(expected_rate(cam.replace(exposure_gain=g), one)[0]) - target

    if not (target > 0 and math.isfinite(target)) or f(g0) >= 0:
        return g0
    hi = RANGE_GAIN_MAX * g0
    if f(hi) < 0:
        return hi
    lo_x, hi_x = math.log(g0), math.log(hi)  # f(e^lo_x) < 0 <= f(e^hi_x)
    while hi_x - lo_x > 1e-10:
        mid = 0.5 * (lo_x + hi_x)
        if f(math.exp(mid)) >= 0:
            hi_x = mid
        else:
            lo_x = mid
    return float(math.exp(hi_x))


def invert_rate(cam: Camera, rate: np.ndarray) -> np.ndarray:
    """Luminance per pixel whose closed-form expected rate under ``cam`` is ``rate`` (float32)."""
    lv = np.linspace(0.0, 1.0, 4097)
    return invert_curve(lv, expected_rate(cam, lv), rate).astype(np.float32)


def add_or_replace(cam: Camera, eff) -> Camera:
    effs = [e for e in cam.effects if e.name != eff.name] + [eff]
    return cam.with_effects(effs)


def without(cam: Camera, name: str) -> Camera:
    return cam.with_effects([e for e in cam.effects if e.name != name])


# -------------------------------------------------------------------------------------------
# the problem: data, split, reference
# -------------------------------------------------------------------------------------------

@dataclass
class Split:
    T: int
    has_image: bool
    ref_window: tuple[int, int] | None
    fit_window: tuple[int, int]
    eval_window: tuple[int, int]
    mask_fit: np.ndarray
    mask_eval: np.ndarray

    def to_dict(self) -> dict:
        return {"frames": self.T, "reference_window": self.ref_window, "fit_window": self.fit_window,
                "heldout_window": self.eval_window, "pixel_split": "alternating 8-column stripes: "
                "even stripes fit, odd stripes held out",
                "fit_pixels": int(self.mask_fit.sum()), "heldout_pixels": int(self.mask_eval.sum())}


def make_split(T: int, H: int, W: int, has_image: bool) -> Split:
    """Time windows (see module docstring) and the stripe pixel split.

    Raises:
        ValueError: too few frames (< 60 without an image, < 40 with one) or too few columns.
    """
    if W < 16:
        raise ValueError(f"spikes: need >= 16 columns for the pixel split, got width {W}")
    if has_image:
        if T < 40:
            raise ValueError(f"spikes: need >= 40 frames to diagnose, got {T}")
        h = T // 2
        ref, fit, ev = None, (0, h), (h, T)
    else:
        if T < 60:
            raise ValueError(f"spikes: need >= 60 frames to diagnose without an image, got {T}")
        a = T // 3
        ref, fit, ev = (0, a), (a, 2 * a), (2 * a, T)
    ma, mb = st.stripe_masks(H, W)
    return Split(T, has_image, ref, fit, ev, ma, mb)


# a scene change (recording without reference image, see scene_change_pixels): neighbourhoods
# whose mean interval-rate change between the reference and held-out windows exceeds this many
# sd (and this fraction), in regions holding at least this many such pixels
SCENE_CHANGE_Z = 6.0
SCENE_CHANGE_MIN = 0.01
SCENE_CHANGE_CLUSTER = 3
SCENE_CHANGE_WEAK_Z = 3.0  # a region grows over neighbours beyond this many sd (and half the fraction)
SCENE_CHANGE_PATCH = 5     # the neighbourhood averaged, pixels (square)
# moving texture (foliage in wind): square blocks of this many pixels whose changes are spatially
# correlated over SCENE_CHANGE_PATCH-sized patches, at this false-alarm rate per recording
SCENE_MOTION_BLOCK = 25
SCENE_MOTION_ALPHA = 1e-3


def interval_rate_change(spikes: np.ndarray, split: Split) -> tuple[np.ndarray, np.ndarray]:
    """(rel, r_ref), float [H, W]: each pixel's interval rate ``rate_hat`` in the reference window
    (spikes/frame) and its relative change ``r_heldout / r_ref - 1`` in the held-out window (NaN
    where either window has fewer than 10 spikes)."""
    T, H, W = spikes.shape
    (a, b), (c, e) = split.ref_window, split.eval_window
    f0, f2 = st.pixel_features(spikes[a:b]), st.pixel_features(spikes[c:e])
    ok = (f0.n >= 10) & (f2.n >= 10)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.where(ok, f2.rate_hat / f0.rate_hat - 1.0, np.nan)
    return rel.reshape(H, W), f0.rate_hat.reshape(H, W)


def scene_change_pixels(spikes: np.ndarray, split: Split) -> np.ndarray:
    """bool [H, W]: where a recording without reference image does not show a static scene.

    Without an image the luminance is read from the recording's own reference window, so a part
    of the scene that brightens or darkens during the recording (a cloud, a moving shadow) leaves a
    gap that no camera effect explains. Per pixel, the interval rate ``rate_hat`` changes from the
    reference to the held-out window by ``rel = r_eval / r_ref - 1``, less the rate-level median
    (the median of ``rel`` in 16 quantile bins of ``r_ref``: it absorbs any change that depends on
    the light alone, such as flicker seen through an offset); pixels with fewer than 10 spikes in
    either window are left out. Clipped at the larger of 8 robust sd (1.4826 MAD) and its 99th
    percentile (a scene change can be more than 1 % of the pixels), the change is averaged over each
    pixel's ``SCENE_CHANGE_PATCH`` x ``SCENE_CHANGE_PATCH`` neighbourhood (at least half of it
    counted): ``m``; ``z`` sums the clipped change in units of its standard deviation at the
    pixel's rate level (the 16 bins) over ``sqrt(n)``, n the pixels summed. A scene moves whole
    neighbourhoods; temporal noise, hot pixels and dark spikes are independent per pixel and
    average out. A pixel is strong where ``|z| >
    SCENE_CHANGE_Z`` and ``|m| > SCENE_CHANGE_MIN``; a region is an 8-connected set beyond
    ``SCENE_CHANGE_WEAK_Z`` and half that fraction holding at least ``SCENE_CHANGE_CLUSTER`` strong
    pixels (hysteresis, as in edge detection), grown by half a patch (the average blurs its edge).
    Texture that moves without a region brightening on average (foliage in wind) is found by
    :func:`scene_motion_blocks` on the other pixels and added.
    The flags depend on the real recording alone, so every camera is scored on the same pixels.
    """
    from scipy.ndimage import binary_dilation, label, uniform_filter
    T, H, W = spikes.shape
    rel_map, r0_map = interval_rate_change(spikes, split)
    ok = np.isfinite(rel_map).reshape(-1)
    out = np.zeros((H, W), bool)
    if ok.sum() < 64:
        return out
    r0 = r0_map.reshape(-1)[ok]
    rel = rel_map.reshape(-1)[ok]
    edges = np.unique(np.quantile(r0, np.linspace(0, 1, 17)))
    bins = np.clip(np.searchsorted(edges, r0, side="right") - 1, 0, max(edges.size - 2, 0))
    med = np.zeros_like(rel)
    for k in np.unique(bins):
        med[bins == k] = np.median(rel[bins == k])
    # a scene moves whole neighbourhoods; camera noise is independent per pixel. The change,
    # clipped (a dark spike at a window's edge moves one pixel's interval rate by tens of percent),
    # is averaged over each pixel's SCENE_CHANGE_PATCH^2 neighbourhood; z sums it in units of the
    # clipped change's sd at the pixel's rate level (a dim pixel's interval rate is the noisier,
    # several times so under the paper's dark spikes: with one sd for all, a dim neighbourhood's
    # noise passed for a change) over sqrt(pixels summed)
    dev = rel - med
    c = max(8.0 * 1.4826 * float(np.median(np.abs(dev))), float(np.quantile(np.abs(dev), 0.99)))
    dev = np.clip(dev, -c, c)
    sd_at = np.ones_like(dev)
    for b in np.unique(bins):
        sd_at[bins == b] = max(float(np.std(dev[bins == b])), 1e-12)
    at = np.nonzero(ok)[0]
    dev_map, level = np.full(H * W, np.nan), np.full(H * W, -1)
    dev_map[at], level[at] = dev, bins
    d_map, u_map, ok_map = np.nan_to_num(dev_map), np.zeros(H * W), ok.astype(np.float64)
    u_map[at] = dev / sd_at
    k = SCENE_CHANGE_PATCH
    cnt = uniform_filter(ok_map.reshape(H, W), size=k, mode="constant") * k * k
    with np.errstate(invalid="ignore", divide="ignore"):
        enough = cnt >= 0.5 * k * k
        lm = np.where(enough, uniform_filter(d_map.reshape(H, W), size=k, mode="constant") * k * k / cnt, 0.0)
        z = np.where(enough, uniform_filter(u_map.reshape(H, W), size=k, mode="constant") * k * k
                     / np.sqrt(np.maximum(cnt, 1.0)), 0.0)
    strong = (np.abs(z) > SCENE_CHANGE_Z) & (np.abs(lm) > SCENE_CHANGE_MIN)
    weak = (np.abs(z) > SCENE_CHANGE_WEAK_Z) & (np.abs(lm) > SCENE_CHANGE_MIN / 2)
    # hysteresis: a region is the weakly flagged pixels connected to enough strong ones
    lab, n = label(weak, structure=np.ones((3, 3), bool))
    if n:
        n_strong = np.bincount(lab.ravel(), weights=strong.ravel().astype(np.float64), minlength=n + 1)
        big = np.nonzero(n_strong >= SCENE_CHANGE_CLUSTER)[0]
        big = big[big > 0]
        if big.size:
            # the neighbourhood average blurs a region's edge by half a patch: grow it by that much
            out = binary_dilation(np.isin(lab, big), structure=np.ones((3, 3), bool),
                                  iterations=SCENE_CHANGE_PATCH // 2)
    # texture that moves without a region brightening on average
    return out | scene_motion_blocks(dev_map.reshape(H, W), level.reshape(H, W), exclude=out)


def scene_motion_blocks(dev: np.ndarray, level: np.ndarray, exclude: np.ndarray | None = None) -> np.ndarray:
    """bool [H, W]: the ``SCENE_MOTION_BLOCK``-square blocks where the per-pixel changes ``dev``
    ([H, W], NaN where unmeasured) are spatially correlated -- texture of the scene moving.

    A swaying branch brightens some pixels and darkens their neighbours: no region moves on
    average, so :func:`scene_change_pixels`' neighbourhood means miss it, but neighbouring changes
    share a sign. Camera noise is independent per pixel (temporal noise, dark spikes, hot pixels;
    fixed patterns and flicker do not change between windows beyond the rate-level median). Per
    block, each ``SCENE_CHANGE_PATCH``-square patch holding at least half its pixels gives the
    self-normalised sum ``z = sum(u) / sqrt(sum(u^2))`` of ``u = dev`` less its mean at the pixel's
    rate ``level`` ([H, W] int, bins of the reference rate) -- N(0, 1) for
    independent zero-mean changes whatever their spread per pixel -- and ``Q = sum z^2`` over the
    block's ``m`` patches is chi^2(m). A block is flagged where ``P(chi^2_m > Q) <
    SCENE_MOTION_ALPHA / blocks tested`` (Bonferroni: at most that chance of one false block per
    static recording); blocks with fewer than 5 patches are not tested. ``exclude``: pixels
    already left out (their changes count neither in a patch nor in the level means: a region
    that brightens would otherwise shift its levels' means and, where a level is a part of the
    image, fake a correlated change around it). A flagged block takes in its 8-connected
    neighbours with ``P < SCENE_MOTION_ALPHA`` each (hysteresis, as for regions).
    """
    from scipy.ndimage import label
    from scipy.stats import chi2
    H, W = dev.shape
    u = np.where(np.isfinite(dev), dev, np.nan)
    if exclude is not None:
        u = np.where(exclude, np.nan, u)
    out = np.zeros((H, W), bool)
    if np.isfinite(u).sum() < 64:
        return out
    for lv in np.unique(level[np.isfinite(u)]):
        at = (level == lv) & np.isfinite(u)
        u[at] -= u[at].mean()
    k, B = SCENE_CHANGE_PATCH, SCENE_MOTION_BLOCK
    Hp, Wp = -(-H // k) * k, -(-W // k) * k
    pad = np.full((Hp, Wp), np.nan)
    pad[:H, :W] = u
    patches = pad.reshape(Hp // k, k, Wp // k, k)
    n = np.isfinite(patches).sum((1, 3))
    s1 = np.nansum(patches, (1, 3))
    s2 = np.nansum(patches ** 2, (1, 3))
    ok = (n >= (k * k + 1) // 2) & (s2 > 0)
    z2 = np.where(ok, s1 ** 2 / np.where(ok, s2, 1.0), 0.0)
    per = B // k                                    # patches per block side
    nbh, nbw = -(-z2.shape[0] // per), -(-z2.shape[1] // per)
    Z = np.zeros((nbh * per, nbw * per))
    O = np.zeros((nbh * per, nbw * per))
    Z[:z2.shape[0], :z2.shape[1]], O[:ok.shape[0], :ok.shape[1]] = z2, ok
    Q = Z.reshape(nbh, per, nbw, per).sum((1, 3))
    m = O.reshape(nbh, per, nbw, per).sum((1, 3))
    tested = m >= 5
    if not tested.any():
        return out
    pv = np.where(tested, chi2.sf(Q, np.maximum(m, 1)), 1.0)
    strong = pv < SCENE_MOTION_ALPHA / tested.sum()
    # hysteresis: a flagged block takes in its neighbours significant on their own
    lab, n = label(pv < SCENE_MOTION_ALPHA, structure=np.ones((3, 3), bool))
    seeds = np.unique(lab[strong])
    flag = np.isin(lab, seeds[seeds > 0])
    return np.kron(flag, np.ones((B, B), bool))[:H, :W]


def scene_change_report(flags: np.ndarray, spikes: np.ndarray, split: Split) -> dict:
    """The JSON fields of :func:`scene_change_pixels`' flags: count and the largest regions (bounding
    box, pixels, mean rate in spikes/frame over the reference and the held-out window, mean
    |:func:`interval_rate_change`| of the pixels with >= 10 spikes in both), and the same for the
    pixels elsewhere."""
    from scipy.ndimage import find_objects, label
    lab, n = label(flags, structure=np.ones((3, 3), bool))
    (a, b), (c, e) = split.ref_window or (0, 0), split.eval_window

    r_ref = spikes[a:b].mean(0) if b > a else np.zeros(flags.shape)
    r_ev = spikes[c:e].mean(0)
    # the interval rates' change, as scene_change_pixels compares them
    change = np.abs(interval_rate_change(spikes, split)[0]) if flags.any() else np.full(flags.shape, np.nan)

    def rate(r, m):
        return float(r[m].mean()) if m.any() else None

    def abs_change(m):
        v = change[m & np.isfinite(change)]
        return float(v.mean()) if v.size else None
    boxes = []
    for i, sl in enumerate(find_objects(lab)):
        m = lab == i + 1
        boxes.append({"rows": [sl[0].start, sl[0].stop - 1], "cols": [sl[1].start, sl[1].stop - 1],
                      "pixels": int(m.sum()), "rate_reference": rate(r_ref, m), "rate_heldout": rate(r_ev, m),
                      "mean_abs_rate_change": abs_change(m)})
    boxes.sort(key=lambda b: -b["pixels"])
    rest = ~flags
    return {"scene_change_pixels": int(flags.sum()), "scene_change_regions": boxes[:10],
            "elsewhere": {"rate_reference": rate(r_ref, rest), "rate_heldout": rate(r_ev, rest),
                          "mean_abs_rate_change": abs_change(rest)} if flags.any() else None,
            "scene_change_rule": "recordings without a reference image: 8-connected regions of pixels whose "
            f"interval rate, averaged over {SCENE_CHANGE_PATCH}x{SCENE_CHANGE_PATCH}-pixel neighbourhoods, moves between the reference and held-out windows by > {SCENE_CHANGE_WEAK_Z:g} "
            f"sd and > {SCENE_CHANGE_MIN / 2:.0%} of the rate-level median, holding >= {SCENE_CHANGE_CLUSTER} "
            f"pixels beyond {SCENE_CHANGE_Z:g} sd and {SCENE_CHANGE_MIN:.0%}, grown by {SCENE_CHANGE_PATCH // 2} pixels; and "
            f"{SCENE_MOTION_BLOCK}x{SCENE_MOTION_BLOCK}-pixel blocks whose changes are spatially correlated over "
            f"{SCENE_CHANGE_PATCH}x{SCENE_CHANGE_PATCH} patches (moving texture; chi-square test, false-alarm rate "
            f"{SCENE_MOTION_ALPHA:g} per recording, with their neighbours at p < {SCENE_MOTION_ALPHA:g}); left out "
            "of every summary (a scene change is not a camera effect; the rules assume, as every library effect "
            "does, that a camera's temporal noise is independent between pixels)"}


@dataclass
class Observed:
    """One recording (real or simulated) seen through the split: reference, features, summaries."""

    spikes: np.ndarray
    ref: np.ndarray
    feats_fit: st.PixelFeatures
    feats_eval: st.PixelFeatures
    fit: dict
    eval: dict
    mean_rate_fit: float


class Problem:
    """The real data, the split, and how every recording is turned into summaries."""

    def __init__(self, spikes: np.ndarray, image: np.ndarray | None, frame_period_s: float = 25e-6,
                 scene_change: bool = True):
        if spikes.ndim != 3:
            raise ValueError(f"spikes: expected [T, H, W], got shape {spikes.shape}")
        self.spikes = np.ascontiguousarray(spikes.astype(bool, copy=False))
        self.T, self.H, self.W = self.spikes.shape
        if image is not None:
            image = np.asarray(image, dtype=np.float32)
            if image.shape != (self.H, self.W):
                raise ValueError(f"image: expected shape {(self.H, self.W)} (the recording's H, W), got {image.shape}")
            if not np.isfinite(image).all() or image.min() < 0 or image.max() > 1:
                raise ValueError("image: expected finite luminance in [0, 1]")
        self.image = image
        self.frame_period_s = frame_period_s
        self.split = make_split(self.T, self.H, self.W, image is not None)
        # without an image, pixels where the scene itself changes are left out of every summary
        self.scene_change = (np.zeros((self.H, self.W), bool) if image is not None or not scene_change
                             else scene_change_pixels(self.spikes, self.split))
        if self.scene_change.any():
            self.split.mask_fit = self.split.mask_fit & ~self.scene_change
            self.split.mask_eval = self.split.mask_eval & ~self.scene_change
        self._edges: dict[str, np.ndarray] = {}
        self.real: Observed | None = None
        # without an image the reference is the recording's own rate estimate: comparing rate or
        # spatial content against it is circular (and sensitive to how a quantised rate curve is
        # inverted), so these two statistics are left out of the gap
        self.circular = () if image is not None else CIRCULAR_WITHOUT_IMAGE

    def window_rate_hat(self, spikes: np.ndarray) -> np.ndarray:
        a, b = self.split.ref_window
        return st.pixel_features(spikes[a:b]).rate_hat.reshape(self.H, self.W)

    @functools.cached_property
    def real_reference_rate(self) -> np.ndarray:
        """:meth:`window_rate_hat` of the real recording, once (every simulation's luminance
        without an image is read from it)."""
        return self.window_rate_hat(self.spikes)

    def reference(self, spikes: np.ndarray, cam: Camera) -> np.ndarray:
        """Luminance reference of a recording: the image, or the camera's inverse rate curve
        applied to the recording's own reference-window rates (real and simulated alike)."""
        if self.image is not None:
            return self.image
        return invert_rate(cam, self.window_rate_hat(spikes))

    def observe(self, spikes: np.ndarray, cam: Camera) -> Observed:
        sp = self.split
        ref = self.reference(spikes, cam)
        wf = spikes[sp.fit_window[0]:sp.fit_window[1]]
        we = spikes[sp.eval_window[0]:sp.eval_window[1]]
        ff, fe = st.pixel_features(wf), st.pixel_features(we)
        if not self._edges:
            self._edges["fit"] = st.brightness_bins(ref, sp.mask_fit)
            self._edges["eval"] = st.brightness_bins(ref, sp.mask_eval)
        kw = {"frame_period_s": self.frame_period_s}
        sf = st.summarize(wf, ref, sp.mask_fit, feats=ff, edges=self._edges["fit"], **kw)
        se = st.summarize(we, ref, sp.mask_eval, feats=fe, edges=self._edges["eval"], **kw)
        for k in self.circular:
            sf.pop(k, None)
            se.pop(k, None)
        return Observed(spikes, ref, ff, fe, sf, se, float(ff.n.sum() / (ff.T * ff.n.size)))

    def observe_fit(self, spikes: np.ndarray, cam: Camera) -> Observed:
        """:meth:`observe` on the fit split only (``eval`` empty, ``feats_eval`` None): what the
        joint search scores, from a simulation that may end with the fit window."""
        sp = self.split
        ref = self.reference(spikes, cam)
        wf = spikes[sp.fit_window[0]:sp.fit_window[1]]
        ff = st.pixel_features(wf)
        sf = st.summarize(wf, ref, sp.mask_fit, feats=ff, edges=self._edges["fit"],
                          frame_period_s=self.frame_period_s)
        for k in self.circular:
            sf.pop(k, None)
        return Observed(spikes, ref, ff, None, sf, {}, float(ff.n.sum() / (ff.T * ff.n.size)))

    def sim_luminance(self, cam: Camera) -> np.ndarray:
        """What the simulator looks at: the image, or the real reference under ``cam``."""
        if self.image is not None:
            return self.image
        return invert_rate(cam, self.real_reference_rate)


# -------------------------------------------------------------------------------------------
# evaluation of cameras
# -------------------------------------------------------------------------------------------

@dataclass
class Evaluated:
    camera: Camera
    obs: Observed
    fit_gap: float
    eval_gap: float
    eval_per: dict
    twin: dict = field(default_factory=dict)  # statistic -> twin_discrepancy (cache)


class Diagnoser:
    """Holds the real data, the calibrated model and the noise floors; evaluates cameras."""

    def __init__(self, problem: Problem, model: Camera, seed: int = 0, n_floor: int = 3,
                 log: Callable[[str], None] | None = None):
        self.p = problem
        self.seed = seed
        self.n_sims = 0
        # evaluate()'s results by camera, while anything still holds them: an evaluation is a
        # deterministic function of the camera (common random numbers), and the search asks again
        # for cameras it already scored (a refit's grid includes the first guess it ranked with;
        # elimination and the swap test return to cameras forward selection held) -- 28 of 115
        # evaluations in scripts/bench_diagnosis.py. Weak values: the cache keeps nothing alive
        # (an evaluation holds its whole simulation).
        self._evaluated: weakref.WeakValueDictionary = weakref.WeakValueDictionary()
        # fit_effect()'s results (params, and the camera its evaluation scored) by (camera fitted
        # on, effect, refine): the swap test and the coordinate refits fit again what forward
        # selection fitted; a hit costs one evaluation (often none) instead of the grid's 3-4
        self._fits: dict[tuple, tuple[dict, Camera]] = {}
        self.log = log or (lambda s: None)
        self.t0 = time.time()
        self.r_max, given_gain = None, model.exposure_gain
        if problem.image is None:
            # the real reference is read through the camera at the gain every simulation will use
            self.r_max = float(problem.real_reference_rate.max())
            model = model.replace(exposure_gain=range_gain(model, self.r_max))
        self.real = problem.observe(problem.spikes, model)
        problem.real = self.real
        self.spare_real: list[dict] | None = None  # the real data's spare_summaries (tie-breaks)
        self.kappa = 1.0
        # Without an image every recording's luminance is estimated through the camera's own
        # rate curve (real and simulated alike), which absorbs any global gain: no calibration.
        self.recalibrate = problem.image is not None
        if self.recalibrate:
            # calibration: pilot at the closed-form gain, then correct by the measured ratio
            lum = problem.sim_luminance(model)
            g0 = calibrate_gain(model, lum, self.real.mean_rate_fit)
            pilot = self._sim(model.replace(exposure_gain=g0), seed)
            fw = problem.split.fit_window
            m_pilot = spike_fraction(pilot[fw[0]:fw[1]])
            m_cf = float(expected_rate(model.replace(exposure_gain=g0), calibration_sample(lum)).mean())
            self.kappa = m_pilot / m_cf if m_cf > 0 and m_pilot > 0 else 1.0
            self.model = model.replace(exposure_gain=self.calibrated_gain(model))
            method = ("mean rate on the fit window matched by bisection on the closed-form rate curve, "
                      "corrected by one pilot simulation (and per candidate camera when its simulated mean "
                      "still misses by > 0.1 %)")
        else:
            g0 = model.exposure_gain
            self.model = model
            method = ("none needed: without a reference image the luminance of every recording is estimated "
                      "from its own reference window through the camera's closed-form rate curve, which "
                      "absorbs the global gain; the gain is only raised (at most "
                      f"{RANGE_GAIN_MAX:g}x, see range_gain) until the brightest reference pixel "
                      f"({self.r_max:.4g} spikes/frame) lies below G = 1, where the curve would clip it")
        self.calibration = {"exposure_gain": self.model.exposure_gain, "model_exposure_gain": given_gain,
                            "pilot_gain": g0, "kappa_sim_over_closed_form": self.kappa,
                            "brightest_reference_rate": self.r_max,
                            "target_mean_rate": self.real.mean_rate_fit, "method": method}
        self.base_obs = [self.observe_camera(self.model, seed + 1000 * i) for i in range(n_floor)]
        self.calibration["simulated_mean_rate"] = self.base_obs[0].mean_rate_fit
        self.floor_fit = st.noise_floor([o.fit for o in self.base_obs])
        self.floor_eval = st.noise_floor([o.eval for o in self.base_obs])
        pg = st.pair_gaps([o.eval for o in self.base_obs], self.floor_eval)
        self.null_gap_mean = float(np.mean(pg))
        self.null_gap_sd = float(np.std(pg, ddof=1)) if len(pg) > 1 else 1.0
        # the gap's own noise grows with the gap: measure it at the real data's level too
        rg = [st.gap(self.real.eval, o.eval, self.floor_eval)[0] for o in self.base_obs]
        self.real_gap_sd = float(np.std(rg, ddof=1)) if len(rg) > 1 else 0.0
        self.threshold = max(MIN_REDUCTION, 3.0 * self.null_gap_sd, 3.0 * self.real_gap_sd)
        self.base = self.evaluate(self.model, obs=self.base_obs[0])

    def threshold_at(self, gap: float) -> float:
        """Significance threshold for a reduction from a camera whose held-out gap is ``gap``.

        The gap's noise grows with the gap (a large difference fluctuates in proportion), so the
        real-data part of the threshold, measured at the model's gap, is scaled to ``gap``.
        """
        scale = min(1.0, gap / self.base.eval_gap) if self.base.eval_gap > 0 else 1.0
        return max(MIN_REDUCTION, 3.0 * self.null_gap_sd, 3.0 * self.real_gap_sd * scale)

    # --
    def _sim(self, cam: Camera, seed: int, frames: int | None = None) -> np.ndarray:
        self.n_sims += 1
        return simulate_np(cam, self.p.sim_luminance(cam), self.p.T if frames is None else frames, seed)

    def calibrated_gain(self, cam: Camera) -> float:
        return calibrate_gain(cam, self.p.sim_luminance(cam), self.real.mean_rate_fit, self.kappa)

    def observe_camera(self, cam: Camera, seed: int) -> Observed:
        return self.p.observe(self._sim(cam, seed), cam)

    def _calibrated_sim(self, cam: Camera, recalibrate: bool, frames: int | None = None
                        ) -> tuple[Camera, np.ndarray]:
        """``cam`` at its calibrated gain and its simulation (seed shared with the model's first
        floor simulation: common random numbers).

        The closed-form calibration uses the model's sim/closed-form ratio; when the simulated
        mean rate still misses the target by more than 0.1 % (an effect the closed form does not
        know, e.g. threshold noise under reset-to-zero), the ratio is re-measured for this camera
        and the simulation repeated once.
        """
        recalibrate = recalibrate and self.recalibrate
        lum = self.p.sim_luminance(cam)
        target = self.real.mean_rate_fit
        if recalibrate:
            cam = cam.replace(exposure_gain=self.calibrated_gain(cam))
        spikes = self._sim(cam, self.seed, frames)
        if recalibrate:
            fw = self.p.split.fit_window
            m = spike_fraction(spikes[fw[0]:fw[1]])
            if m > 0 and abs(m / target - 1.0) > 0.001:
                cf = float(expected_rate(cam, calibration_sample(lum)).mean())
                if cf > 0:
                    cam = cam.replace(exposure_gain=calibrate_gain(cam, lum, target, m / cf))
                    spikes = self._sim(cam, self.seed, frames)
        return cam, spikes

    def evaluate(self, cam: Camera, recalibrate: bool = True, obs: Observed | None = None) -> Evaluated:
        """Simulate ``cam`` at its calibrated gain (:meth:`_calibrated_sim`) and score it on both splits
        (the same object again for a camera asked for before, while that is still held)."""
        key = None
        if obs is None:
            key = (cam.to_json(), bool(recalibrate))
            hit = self._evaluated.get(key)
            if hit is not None:
                return hit
            cam, spikes = self._calibrated_sim(cam, recalibrate)
            obs = self.p.observe(spikes, cam)
        fg, _ = st.gap(self.real.fit, obs.fit, self.floor_fit)
        eg, per = st.gap(self.real.eval, obs.eval, self.floor_eval)
        ev = Evaluated(cam, obs, fg, eg, per)
        if key is not None:
            self._evaluated[key] = ev
        return ev

    def evaluate_fit(self, cam: Camera) -> Evaluated:
        """:meth:`evaluate` on the fit split alone (``eval_gap`` NaN): the simulation stops at the
        end of the fit window and only the fit split is summarised -- about half the cost, and
        nothing of the held-out split reaches the search that uses it (the joint fit)."""
        cam, spikes = self._calibrated_sim(cam, True, self.p.split.fit_window[1])
        obs = self.p.observe_fit(spikes, cam)
        fg, _ = st.gap(self.real.fit, obs.fit, self.floor_fit)
        return Evaluated(cam, obs, fg, float("nan"), {})


# -------------------------------------------------------------------------------------------
# what an effect's first guess sees
# -------------------------------------------------------------------------------------------

class FitContext:
    """The fit split as an effect's ``first_guess`` sees it: the real recording (``real``) and the
    current camera's simulation (``sim``), both :class:`Observed`; the current camera
    (``camera``); the fit stripes (``mask``, bool [H*W]), the fit window (``window``, frames
    [first, end)), the brightness bin edges (``edges``), the frame period and the calibration's
    sim/closed-form ratio (``kappa``); and the statistics' helpers below.
    """

    def __init__(self, d: "Diagnoser", cur: "Evaluated"):
        sp = d.p.split
        self.real, self.sim, self.camera = d.real, cur.obs, cur.camera
        self.mask = sp.mask_fit.reshape(-1)
        self.window = sp.fit_window
        self.edges = d.p._edges["fit"]
        self.frame_period_s = d.p.frame_period_s
        self.kappa = d.kappa
        self._target = d.real.mean_rate_fit

    @staticmethod
    def values(obs: Observed, name: str) -> np.ndarray:
        """Statistic ``name`` of ``obs`` on the fit split (float64)."""
        return np.asarray(obs.fit[name].value, dtype=np.float64)

    def variance_excess(self, name: str) -> float:
        """``max(real^2 - sim^2, 1e-6)`` of a one-element standard-deviation statistic: the
        variance an independent pattern must add to the simulation's (variances add)."""
        vr, vs = float(self.values(self.real, name)[0]), float(self.values(self.sim, name)[0])
        return max(vr ** 2 - vs ** 2, 1e-6)

    def rate_curve(self, obs: Observed) -> tuple[np.ndarray, np.ndarray]:
        """(bin-mean luminance, bin-mean rate) of ``obs`` over the fit split (the rate_curve
        statistic's bins, also when that statistic is left out of the gap)."""
        return st.rate_curve_of(obs.ref.reshape(-1).astype(np.float64), obs.feats_fit.rate, self.mask, self.edges)

    def bin_rates(self, obs: Observed) -> np.ndarray:
        return self.rate_curve(obs)[1]

    def cv2_excess(self) -> float:
        """Median over brightness bins (rate 0.005-0.45 where any) of real minus simulated ISI CV^2."""
        cr, cs = self.values(self.real, "isi_cv"), self.values(self.sim, "isi_cv")
        r = self.bin_rates(self.sim)
        ok = np.isfinite(cr) & np.isfinite(cs) & (r > 0.005) & (r < 0.45)
        if not ok.any():
            ok = np.isfinite(cr) & np.isfinite(cs)
        if not ok.any():
            return 0.0
        return float(np.median(cr[ok] ** 2 - cs[ok] ** 2))

    def count_series(self, obs: Observed) -> np.ndarray:
        """Frame-wise spike count of the fit window over the fit stripes (float64 [T])."""
        w = obs.spikes[self.window[0]:self.window[1]]
        return st.masked_counts(w, self.mask)

    count_spectrum = staticmethod(st.count_spectrum)
    blur = staticmethod(st._blur)
    brightness_bins = staticmethod(st.brightness_bins)
    bin_index = staticmethod(st.bin_index)

    def band_energies(self, x: np.ndarray) -> np.ndarray:
        """Mean squared difference-of-Gaussians band energies of map ``x`` [H, W] over the fit stripes."""
        b = [st._blur(x, q) for q in st.DOG_SIGMAS]
        return np.array([((b[k] - b[k + 1]) ** 2).reshape(-1)[self.mask].mean() for k in range(len(b) - 1)])

    def residual_parts(self, obs: Observed):
        """:func:`statistics.residual_parts` of ``obs``'s interval rates over the fit split."""
        f = obs.feats_fit
        return st.residual_parts(obs.ref.reshape(-1).astype(np.float64), f.rate_hat, self.mask, f.T, f.H, f.W)

    expected_rate = staticmethod(expected_rate)

    @staticmethod
    def through_optics(cam: Camera, lum: np.ndarray, sigma_px: float) -> tuple[Camera, np.ndarray]:
        """``(rest, lum_seen)``: the reference image ``lum`` [H, W] as a blur of ``sigma_px`` sees it
        -- the scene effects ordered before the blur (a display: the optics see the displayed image)
        applied to it, then the blur (the statistics' Gaussian) -- and ``cam`` without those effects,
        whose :func:`expected_rate` of ``lum_seen`` is then the closed-form rate of each pixel. A
        pointwise curve applied after the blur instead (``expected_rate(cam, blur(lum))``) turns the
        blurred edge of a dark pixel beside a bright one into a black level."""
        from spikingsim.effects.blur import Blur
        pre = [e for e in cam.stage("scene") if e.order < Blur.order and not e.temporal]
        g = np.asarray(lum, dtype=np.float64)
        if pre:
            t = torch.from_numpy(g)
            for e in pre:
                t = e.mean_luminance(t)
            g = t.numpy()
            cam = cam.with_effects([e for e in cam.effects if e not in pre])
        return cam, st._blur(g, sigma_px)

    def with_effect(self, eff) -> Camera:
        """The current camera with ``eff`` added (or replacing its namesake)."""
        return add_or_replace(self.camera, eff)

    def calibrated(self, cam: Camera, lum: np.ndarray, target: float | None = None) -> Camera:
        """``cam`` with the exposure gain at which its closed-form mean rate over ``lum``, times
        ``kappa``, is ``target`` (default: the real fit-window mean rate)."""
        t = self._target if target is None else target
        return cam.replace(exposure_gain=calibrate_gain(cam, lum, t, self.kappa))


def applicable(cam: Camera, name: str, has_image: bool) -> tuple[bool, str]:
    """Whether effect ``name`` can be tested against ``cam`` on this data, and why not."""
    cls = EFFECTS[name]
    if not has_image and cls.diagnosis.needs_image:
        return False, "not identifiable without a reference image: " + cls.diagnosis.needs_image
    if cam.base == "bernoulli" and cls.stage in ("cycle", "reset"):
        return False, "needs an integrate-and-fire base (the model is a Bernoulli rate code)"
    why = cls.identifiable(cam)
    return (False, why) if why else (True, "")


def own_statistic_drop(ref: Evaluated, ev: Evaluated | None, name: str) -> float:
    """The fall of effect ``name``'s own statistics' terms (``DiagnosisSpec.statistics``, summed, in
    noise-floor units like the total gap) from camera ``ref`` to ``ev``; -inf where not defined."""
    spec = EFFECTS[name].diagnosis
    stats = spec.statistics if spec is not None else ()
    if ev is None or not stats or any(k not in ref.eval_per or k not in ev.eval_per for k in stats):
        return -math.inf
    return float(sum(ref.eval_per[k] - ev.eval_per[k] for k in stats))


def _make(name: str, params: dict):
    return build_effect({"name": name, **EFFECTS[name].tie_params(dict(params))})


def first_guess(d: Diagnoser, cur: Evaluated, name: str) -> dict[str, float]:
    """Effect ``name``'s first guess on top of camera ``cur`` (fit split); a parameter the data
    leaves undefined (e.g. no column with enough lit pixels) takes the effect's documented
    default instead of failing the whole diagnosis."""
    cls = EFFECTS[name]
    p0 = cls.first_guess(FitContext(d, cur))
    if not all(math.isfinite(v) for v in p0.values()):
        dflt = cls()
        p0 = {k: (v if math.isfinite(v) else float(getattr(dflt, k))) for k, v in p0.items()}
    return p0


def fit_effect(d: Diagnoser, cur: Evaluated, name: str, refine: bool = True) -> tuple[dict, Evaluated]:
    """Fit effect ``name`` on top of camera ``cur`` (fit split), return (params, held-out eval).

    ``refine`` False: the closed-form first guess alone (one simulation instead of 3-4; forward
    selection ranks later steps with it and refines the winner).
    """
    memo = (cur.camera.to_json(), cur.fit_gap, cur.eval_gap, name, bool(refine))
    if memo in d._fits:
        params, cam = d._fits[memo]
        return dict(params), d.evaluate(cam)
    cls = EFFECTS[name]
    spec = cls.diagnosis
    key, factors, logscale = spec.refined, spec.grid, spec.log_scale
    if not refine:
        factors = (1.0,)
    p0 = first_guess(d, cur, name)
    lo, hi = cls.bounds()[key].search_range()
    tried: list[tuple[float, Evaluated]] = []

    def at(v: float) -> Camera:  # the current camera with the effect's main parameter at v
        return add_or_replace(cur.camera, _make(name, {**p0, key: v}))
    for fac in factors:
        v = float(np.clip(p0[key] * fac, lo, hi))
        if any(abs(v - x) <= 1e-9 * max(1.0, abs(x)) for x, _ in tried):
            continue
        ev = d.evaluate(at(v))
        tried.append((v, ev))
    tried.sort(key=lambda t: t[0])
    xs = np.array([t[0] for t in tried])
    ys = np.array([t[1].fit_gap for t in tried])
    j = int(np.argmin(ys))
    best_v, best_ev = tried[j]
    if 0 < j < len(tried) - 1:
        tx = np.log(np.maximum(xs[j - 1:j + 2], 1e-12)) if logscale else xs[j - 1:j + 2]
        ty = ys[j - 1:j + 2]
        den = (tx[0] - tx[1]) * (tx[0] - tx[2]) * (tx[1] - tx[2])
        if abs(den) > 0:
            A = (tx[2] * (ty[1] - ty[0]) + tx[1] * (ty[0] - ty[2]) + tx[0] * (ty[2] - ty[1])) / den
            B = (tx[2] ** 2 * (ty[0] - ty[1]) + tx[1] ** 2 * (ty[2] - ty[0]) + tx[0] ** 2 * (ty[1] - ty[2])) / den
            if A > 0:
                xv = float(np.clip(-B / (2 * A), tx[0], tx[2]))
                v = math.exp(xv) if logscale else xv
                v = float(np.clip(v, lo, hi))
                if abs(v - best_v) > 0.03 * abs(best_v):
                    ev = d.evaluate(at(v))
                    if ev.fit_gap <= best_ev.fit_gap:
                        best_v, best_ev = v, ev
    params = {k: float(v) for k, v in _make(name, {**p0, key: best_v}).to_dict().items() if k != "name"}
    d._fits[memo] = (dict(params), at(best_v))
    return params, best_ev


# -------------------------------------------------------------------------------------------
# localisation
# -------------------------------------------------------------------------------------------

def twins() -> dict[tuple[str, str], str]:
    """Pairs of effects that act on the same statistics to second order -> the statistic that
    tells them apart, as the effects declare them (``DiagnosisSpec.twin``)."""
    out: dict[tuple[str, str], str] = {}
    for n, c in EFFECTS.items():
        if c.diagnosis is not None and c.diagnosis.twin is not None:
            other, stat = c.diagnosis.twin
            if (other, n) not in out:
                out[(n, other)] = stat
    return out


def special_cases(name: str) -> tuple[str, ...]:
    """The effects that are special cases of effect ``name`` (``DiagnosisSpec.special_cases``)."""
    cls = EFFECTS.get(name)
    return cls.diagnosis.special_cases if cls is not None and cls.diagnosis is not None else ()


TWIN_SEEDS = 3  # simulations per twin candidate in the tie-break (the diagnosis seed and 2 more)


def spare_summaries(p: Problem, obs: Observed) -> list[dict]:
    """Summaries of the three parts of a recording that no fit sees: fit window x held-out
    stripes, held-out window x fit stripes, and the held-out split itself (``obs.eval``)."""
    sp = p.split
    wf = obs.spikes[sp.fit_window[0]:sp.fit_window[1]]
    we = obs.spikes[sp.eval_window[0]:sp.eval_window[1]]
    kw = {"frame_period_s": p.frame_period_s}
    a = st.summarize(wf, obs.ref, sp.mask_eval, feats=obs.feats_fit, edges=p._edges["eval"], **kw)
    b = st.summarize(we, obs.ref, sp.mask_fit, feats=obs.feats_eval, edges=p._edges["fit"], **kw)
    c = dict(obs.eval)
    # the tie-break-only statistic (not in the gap); the held-out window's moments serve both masks
    a["interval_skew"] = st.interval_skew(wf, obs.ref, sp.mask_eval, p._edges["eval"], feats=obs.feats_fit)
    mom = st.interval_moments(we, sp.mask_fit | sp.mask_eval, feats=obs.feats_eval)
    b["interval_skew"] = st.interval_skew(we, obs.ref, sp.mask_fit, p._edges["fit"], moments=mom)
    c["interval_skew"] = st.interval_skew(we, obs.ref, sp.mask_eval, p._edges["eval"], moments=mom)
    return [a, b, c]


def twin_discrepancy(d: Diagnoser, ev: Evaluated, stat: str) -> float:
    """Mean squared standardised difference of statistic ``stat`` between the real recording and
    camera ``ev.camera`` over every part of the data that no fit used (:func:`spare_summaries`),
    the camera's value averaged over ``TWIN_SEEDS`` simulations:

        z_i = (real_i - mean_k sim_k,i) / sqrt(se_real,i^2 + mean_k se_k,i^2 / K),   score = mean_i z_i^2.

    Three times the real data and K times the simulated data of the held-out split alone: the
    statistic that tells twins apart is weak (shot vs threshold noise: the skewness of m-cycle
    intervals, 2 CV / sqrt(m) vs 0 at CV ~ 0.05, :func:`~spikingsim.diagnosis.statistics.interval_skew`,
    which only the spare summaries carry).
    Cached on ``ev``.
    """
    if stat in ev.twin:
        return ev.twin[stat]
    if d.spare_real is None:
        d.spare_real = spare_summaries(d.p, d.real)
    sims = [spare_summaries(d.p, ev.obs)]
    for k in range(1, TWIN_SEEDS):
        sims.append(spare_summaries(d.p, d.p.observe(d._sim(ev.camera, d.seed + k), ev.camera)))
    zs = []
    for r, real in enumerate(d.spare_real):
        if stat not in real:
            continue
        R = real[stat]
        vals = np.stack([s[r][stat].value for s in sims])
        ses = np.stack([s[r][stat].se for s in sims])
        with np.errstate(invalid="ignore"):
            m = vals.mean(0)
            se = np.sqrt(R.se ** 2 + (ses ** 2).mean(0) / len(sims))
            z = (R.value - m) / se
        zs.append(z[np.isfinite(z)])
    z = np.concatenate(zs) if zs else np.zeros(0)
    ev.twin[stat] = float(np.mean(z * z)) if z.size else 0.0
    return ev.twin[stat]


def _tiebreak(d: Diagnoser, ranked: list[dict], threshold: float) -> None:
    """In place: a special case of the leading candidate (:func:`special_cases`) that reduces the gap within
    the noise of it (``Diagnoser.threshold_at`` the larger of their held-out gaps) moves ahead of
    it; then, wherever two twins (:func:`twins`) are ranked with held-out reductions that differ by
    less than ``threshold``, they are ordered by the distinguishing statistic alone, measured on
    all the data no fit used (:func:`twin_discrepancy`)."""
    if len(ranked) < 2:
        return
    top = ranked[0]
    # the noise of the difference between two candidates is that of the larger of their gaps
    simpler = [r for r in ranked[1:] if r["name"] in special_cases(top["name"])
               and top["gap_reduction"] - r["gap_reduction"]
               < d.threshold_at(max(top["_ev"].eval_gap, r["_ev"].eval_gap))]
    if simpler:
        s = simpler[0]
        s["tiebreak"] = top["tiebreak"] = (f"{s['name']} is a special case of {top['name']} and reduces the gap "
                                           f"within the noise of it ({s['gap_reduction']:.1f} vs "
                                           f"{top['gap_reduction']:.1f}): the simpler effect is preferred")
        ranked.remove(s)
        ranked.insert(0, s)
    names = [r["name"] for r in ranked]
    for pair, stat in twins().items():
        if not all(n in names for n in pair):
            continue
        i, j = sorted(names.index(n) for n in pair)
        a, b = ranked[i], ranked[j]
        if abs(a["gap_reduction"] - b["gap_reduction"]) < threshold:
            da, db = twin_discrepancy(d, a["_ev"], stat), twin_discrepancy(d, b["_ev"], stat)
            note = (f"tie within the noise; decided by {stat} on the data no fit used (3 parts, "
                    f"{TWIN_SEEDS} seeds; mean z^2 {a['name']} {da:.2f}, {b['name']} {db:.2f})")
            a["tiebreak"] = b["tiebreak"] = note
            if db < da:
                ranked[i], ranked[j] = b, a
                names[i], names[j] = names[j], names[i]


def related(a: str, b: str) -> str:
    """Why effects ``a`` and ``b`` are expected to stand in for each other ("" = not expected)."""
    stat = twins().get((a, b)) or twins().get((b, a))
    if stat:
        return f"twins (told apart by {stat})"
    if a in special_cases(b) or b in special_cases(a):
        return "one is a special case of the other"
    return ""


#: forward selection looks one step ahead among the leaders whose reductions lie within this
#: fraction of the best one's (and beyond the threshold; :func:`_lookahead`; 5 % before case 3 of
#: compound seed 20261283: an MNIST camera whose dark current of 0.017 spikes/frame, +753 of a
#: 1056 gap, lost to a false blur at +941 that then hid it, 100.3 at the end; the dark current
#: first ends at 13.3, and nothing else changed on seeds 20261281 and 20261283) ...
LOOKAHEAD_REL = 0.25
#: ... and explain the same statistics in the same proportions: cosine of the per-statistic
#: reductions at least this (blur, display and dark current lighting an MNIST mosaic's margins
#: 0.999; threshold noise and a gain pattern, both real, in scripts/bench_diagnosis.py 0.933)
LOOKAHEAD_COS = 0.98
LOOKAHEAD_MAX = 3  # leaders compared so, the best one included


def _reduction_cosine(cur: Evaluated, a: Evaluated, b: Evaluated) -> float:
    """Cosine between the per-statistic held-out reductions (positive parts) of ``a`` and ``b``
    from ``cur``: 1 where two effects explain the same part of the gap."""
    ks = sorted(cur.eval_per)
    u = np.array([max(cur.eval_per[k] - a.eval_per.get(k, cur.eval_per[k]), 0.0) for k in ks])
    v = np.array([max(cur.eval_per[k] - b.eval_per.get(k, cur.eval_per[k]), 0.0) for k in ks])
    den = float(np.linalg.norm(u) * np.linalg.norm(v))
    return float(u @ v) / den if den > 0 else 0.0


def _lookahead(d: Diagnoser, cur: Evaluated, ranked: list[dict], remaining: list[str], log) -> None:
    """In place: where the runners-up reduce the held-out gap within ``LOOKAHEAD_REL`` of the
    leader, in the same statistics (:func:`_reduction_cosine` >= ``LOOKAHEAD_COS``: they stand in
    for each other) and are neither its twin nor nested with it (:func:`_tiebreak` decides those),
    each of them is scored by the best gap one further step can reach -- every other remaining
    candidate's first guess on top of it -- and the one whose next step ends lowest moves to the
    front (the leader's own lead is small, so the second step decides: a dark current and a
    nonlinearity of a car recording, +92.9 and +95.3 of a 179 gap, reach 12.6 and 16.4) if it ends
    lower than the leader's by more than one standard deviation of a gap's noise
    (``threshold_at`` / 3; 15.7 against 15.8 is no evidence, and the leader stays).
    Leaders that explain different statistics are both added whichever goes first, so they are
    not compared (one step ahead costs a round of first guesses per runner-up: 8 s of the
    160 x 240 benchmark's 30). ``SPIKINGSIM_LOOKAHEAD=0`` turns it off.

    Effects that explain the same bulk of a gap in different ways tie in their first step and part
    in the next: on an MNIST mosaic a dark current lights the black margins as a 0.75 px blur does
    (1249 vs 1283 of a 1405 gap); the blur, taken first, then hides the dark current and the gain
    pattern under its own edge residuals (dark current +3.8 on top of it), while after the dark
    current the gain pattern still shows. The winner's next round costs nothing more: its first
    guesses are the ones computed here (:func:`fit_effect` remembers them).
    """
    if len(ranked) < 2 or len(remaining) < 2:
        return
    top = ranked[0]
    thr = d.threshold_at(cur.eval_gap)
    close = [r for r in ranked[1:LOOKAHEAD_MAX]
             if r["gap_reduction"] > thr and r["gap_reduction"] >= (1.0 - LOOKAHEAD_REL) * top["gap_reduction"]
             and not related(r["name"], top["name"]) and _reduction_cosine(cur, top["_ev"], r["_ev"]) >= LOOKAHEAD_COS]
    if not close:
        return
    ahead = {}
    for r in [top] + close:
        gaps = [fit_effect(d, r["_ev"], n, refine=False)[1].eval_gap for n in remaining if n != r["name"]]
        ahead[r["name"]] = min(gaps, default=r["_ev"].eval_gap)
    best = min(close, key=lambda r: ahead[r["name"]])
    # a runner-up goes first only if its next step ends lower by more than one standard deviation
    # of a gap's noise there (the threshold is three): within it the leader's first step decides
    margin = d.threshold_at(ahead[top["name"]]) / 3.0
    won = ahead[best["name"]] < ahead[top["name"]] - margin
    note = ("one step ahead: " + ", ".join(f"{n} {g:.1f}" for n, g in ahead.items())
            + (f" -> {best['name']} first" if won else f" -> {top['name']} stays first")
            + f" (margin {margin:.1f})")
    log(f"  {note}")
    for r in [top] + close:
        r["lookahead"] = note
    if won:
        ranked.remove(best)
        ranked.insert(0, best)


def localize(d: Diagnoser, ev: Evaluated, z_min: float = 3.0, limit: int = 4) -> list[dict]:
    """Where real and simulated differ beyond the noise floor (held-out split).

    Elementwise standardised differences divided by the statistic's floor; elements with
    |z| >= ``z_min`` are reported with their label (brightness range, frequency band, spatial
    band), plus the most deviant columns and the image region with the largest rate residual.
    """
    out = []
    for k in st.STATISTICS:
        a, b = d.real.eval.get(k), ev.obs.eval.get(k)
        if a is None or b is None:
            continue
        z = st.zscores(a, b) / d.floor_eval[k]
        idx = [i for i in np.argsort(-np.nan_to_num(np.abs(z))) if np.isfinite(z[i]) and abs(z[i]) >= z_min]
        for i in idx[:limit]:
            where = a.labels[i] if i < len(a.labels) else "whole image"
            out.append({"statistic": k, "where": where, "real": float(a.value[i]), "sim": float(b.value[i]),
                        "z": float(z[i]),
                        "direction": "real higher" if z[i] > 0 else "real lower"})
    # columns and region of the residual rate map (real minus simulated rate, held-out window)
    sp = d.p.split
    rr = d.real.feats_eval.rate.reshape(d.p.H, d.p.W)
    rs = ev.obs.feats_eval.rate.reshape(d.p.H, d.p.W)
    diff = rr - rs
    col = diff.mean(0)
    csd = 1.4826 * np.median(np.abs(col - np.median(col))) + 1e-12
    cz = (col - np.median(col)) / csd
    top = [int(c) for c in np.argsort(-np.abs(cz))[:5] if abs(cz[c]) >= 5]
    if top:
        out.append({"statistic": "residual_column", "where": f"columns {top}", "real": float(rr[:, top].mean()),
                    "sim": float(rs[:, top].mean()), "z": float(np.max(np.abs(cz[top]))),
                    "direction": "column rate residual beyond 5 robust sd"})
    # outlier pixels (the hot_tail statistic's pixels), by position
    fe = d.real.feats_eval
    M = sp.mask_eval.reshape(-1)
    *_, rhat, line = st.residual_parts(d.real.ref.reshape(-1).astype(np.float64), fe.rate_hat, M, fe.T,
                                       d.p.H, d.p.W)
    hot = np.nonzero(M & (fe.rate_hat > line))[0]
    if hot.size:
        pos = [(int(i // d.p.W), int(i % d.p.W)) for i in hot[:10]]
        out.append({"statistic": "hot_tail", "where": f"{hot.size} pixels (row, col), first: {pos}",
                    "real": float(fe.rate_hat[hot].mean()), "sim": float(rhat[hot].mean()), "z": None,
                    "direction": "held-out rate above the outlier line of the curve (simulated value: the curve)"})
    th, tw = max(d.p.H // 4, 1), max(d.p.W // 4, 1)
    tiles = diff[: th * 4, : tw * 4].reshape(4, th, 4, tw).mean((1, 3))
    i, j = np.unravel_index(int(np.argmax(np.abs(tiles))), tiles.shape)
    out.append({"statistic": "rate_map", "where": f"rows {i * th}-{(i + 1) * th - 1}, cols {j * tw}-{(j + 1) * tw - 1}",
                "real": float(rr[i * th:(i + 1) * th, j * tw:(j + 1) * tw].mean()),
                "sim": float(rs[i * th:(i + 1) * th, j * tw:(j + 1) * tw].mean()), "z": None,
                "direction": "region (4x4 grid) with the largest mean rate residual"})
    return out


# -------------------------------------------------------------------------------------------
# the whole diagnosis
# -------------------------------------------------------------------------------------------

def diagnose(spikes: Any, model: Any = "spikingsim", *, image: Any = None, seed: int = 0,
             frame_period_s: float = 25e-6, candidates: list[str] | None = None,
             progress: bool | Callable[[str], None] = False, threads: int | None = None,
             method: str = "joint", scene_change: bool = True) -> dict:
    """Diagnose a recording against a model: where the gap lies, which effect, how far it shrinks.

    Args:
        spikes: bool/uint8 ``[T, H, W]`` (torch or numpy), T readout frames of ``frame_period_s``.
        model: preset name, YAML path, mapping or :class:`~spikingsim.simulation.camera.Camera`.
        image: optional float ``[H, W]`` true scene luminance G in [0, 1] (gamma removed).
        seed: simulation seed (floors use seed, seed + 1000, seed + 2000).
        candidates: restrict the tested additions (default: every library effect).
        method: ``"joint"`` (default): greedy forward selection, then every plausible effect
            fitted together and backward elimination on held-out data
            (:mod:`spikingsim.diagnosis.joint`), adopted where its held-out gap is lower than
            greedy's (``joint.adopted``); ``"greedy"``: forward selection alone (half
            the time; the baseline the compound study compares against).
        progress: one line per step on stderr if true, or to this callable (:mod:`spikingsim.progress`).
        scene_change: without an image, leave out the pixels where the scene itself changes during
            the recording (:func:`scene_change_pixels`; ``split.scene_change_pixels`` in the result).
            False: score every pixel.
        threads: threads of the compiled simulation kernel and feature library (None: every CPU
            torch may use, :func:`spikingsim.simulation.kernel.default_threads`); the result does
            not depend on it. Torch's own ops run on one thread meanwhile (restored afterwards):
            they are small (closed-form rate curves of 8192 luminances, the torch engine's
            per-event tensors), and OpenMP's wake-ups and spin-waits cost more than they share --
            on 2 cores one ``torch.ceil`` of 8192 doubles took 0.55 ms on 2 threads, 6 s of a
            38 s diagnosis, and the spinning workers slowed the kernel beside them by a third; with
            the torch engine on a busy machine 2 threads were 10-25x slower than 1.
    Returns:
        JSON-ready dict: ``gap_before``, ``gap_after``, ``calibration``, ``statistics``,
        ``localization``, ``effects`` (ranked), ``removals``, ``selected``, ``identifiable``,
        ``camera_yaml``, ``split``, ``noise``, ``timing``, ``method``, ``greedy`` (forward
        selection's own result), ``joint`` (candidates, fit, elimination, ``confidence`` per
        effect, ``unidentifiable_pairs``; method joint only); plus ``_internal`` (numpy arrays for
        the report; dropped by the JSON writer).
    Raises:
        ValueError: bad spikes (shape, values), image shape/range, unknown model or effect name.
    """
    if method not in ("joint", "greedy"):
        raise ValueError(f"method: expected 'joint' or 'greedy', got {method!r}")
    if threads is not None:
        threads = check_int(threads, "threads")
    from spikingsim.simulation.engine import torch_on_one_thread
    from spikingsim.simulation.kernel import compiled_threads, default_threads
    with compiled_threads(threads or default_threads()), torch_on_one_thread(True):
        return _diagnose(spikes, model, image=image, seed=seed, frame_period_s=frame_period_s,
                         candidates=candidates, log=line_sink(progress), method=method, scene_change=scene_change)


def _diagnose(spikes, model, *, image, seed, frame_period_s, candidates, log, method, scene_change=True) -> dict:
    t0 = time.time()
    log = log or (lambda s: None)
    x = spikes.numpy() if isinstance(spikes, torch.Tensor) else np.asarray(spikes)
    if x.ndim == 4 and x.shape[1] == 1:
        x = x[:, 0]
    if x.ndim != 3:
        raise ValueError(f"spikes: expected [T, H, W], got shape {x.shape}")
    if x.dtype != bool:
        if not np.isin(np.unique(x[:: max(1, x.shape[0] // 16)]), [0, 1]).all():
            raise ValueError("spikes: values must be 0/1")
        x = x.astype(bool)
    img = None
    if image is not None:
        img = image.numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
    cam = load_camera(model)
    if candidates is not None:
        bad = [c for c in candidates if c not in EFFECTS]
        if bad:
            raise ValueError(f"candidates: unknown effect(s) {bad}; known: {sorted(EFFECTS)}")
    problem = Problem(x, img, frame_period_s, scene_change=scene_change)
    d = Diagnoser(problem, cam, seed=seed, log=log)
    base = d.base
    log(f"calibrated gain {d.model.exposure_gain:.4g}; held-out gap {base.eval_gap:.2f} "
        f"(null {d.null_gap_mean:.2f} +- {d.null_gap_sd:.2f}) [{time.time() - t0:.1f}s]")
    has_image = img is not None
    in_model = [e.name for e in d.model.effects]
    identifiable, results = {}, []
    for name in EFFECTS:
        if EFFECTS[name].diagnosis is None:
            identifiable[name] = {"identifiable": False, "why": "outside the diagnosis library (no fitter)"}
            continue
        ok, why = applicable(d.model, name, has_image)
        identifiable[name] = {"identifiable": ok, "why": why or "testable on this data"}
        if name in in_model or not ok or (candidates is not None and name not in candidates):
            continue
        params, ev = fit_effect(d, base, name)
        results.append({"name": name, "action": "add", "params": params,
                        "gap_reduction": base.eval_gap - ev.eval_gap, "gap_heldout": ev.eval_gap,
                        "gap_fit": ev.fit_gap, "exposure_gain": ev.camera.exposure_gain, "_ev": ev})
        log(f"  {name:16s} {params} reduction {base.eval_gap - ev.eval_gap:+.2f} [{time.time() - t0:.1f}s]")
    removals = []
    for name in in_model:
        ev = d.evaluate(without(d.model, name))
        removals.append({"name": name, "action": "remove", "params": {},
                         "gap_reduction": base.eval_gap - ev.eval_gap, "gap_heldout": ev.eval_gap,
                         "gap_fit": ev.fit_gap, "exposure_gain": ev.camera.exposure_gain, "_ev": ev})
        log(f"  remove {name:9s} reduction {base.eval_gap - ev.eval_gap:+.2f} [{time.time() - t0:.1f}s]")
    for r in results + removals:
        r["significant"] = bool(r["gap_reduction"] > d.threshold)
    results.sort(key=lambda r: -r["gap_reduction"])
    removals.sort(key=lambda r: -r["gap_reduction"])
    _tiebreak(d, results, d.threshold)

    # forward selection
    cur, selected = base, []
    for r in [r for r in removals if r["significant"]]:
        ev = d.evaluate(without(cur.camera, r["name"]))
        if cur.eval_gap - ev.eval_gap > d.threshold_at(cur.eval_gap):
            cur = ev
            selected.append({"name": r["name"], "action": "remove", "gap_heldout": ev.eval_gap})
    # additions, greedy: each step takes the candidate that most reduces the held-out gap of the
    # current camera, if beyond the threshold at that gap; after every accepted step (and after a
    # removal) every remaining candidate is refitted on top of the new camera -- an effect hidden
    # under a large one (a flicker line under a contrast loss) only shows once that one is fixed,
    # and one that raised the gap on every camera so far can still be the largest step on the
    # next (on an MNIST mosaic an unmodelled blur lights the black margins, and dark current's
    # rate-curve offset comes out ten times too large: -160 alone, a clear gain on top of the
    # blur; a blur behind a display's gamma: +0.00 alone and on top of a gain pattern, +18.5 once
    # the display is in).
    # ``seen``: per candidate, the largest reduction it reached on any camera forward selection
    # held, its parameters there, and the largest fall of its own statistics' terms -- the joint
    # stage's candidates and starts (an effect the first picks absorbed qualifies by the round
    # where it was largest, not only by round 1 or the last round).
    seen: dict[str, dict] = {}

    def note(rows: list[dict], ref: Evaluated) -> None:
        for r in rows:
            b = seen.setdefault(r["name"], {"gap_reduction": -math.inf, "params": None, "own": -math.inf})
            if r["gap_reduction"] > b["gap_reduction"]:
                b.update(gap_reduction=float(r["gap_reduction"]), params=dict(r["params"]))
            b["own"] = max(b["own"], own_statistic_drop(ref, r.get("_ev"), r["name"]))
    note(results, base)
    remaining = list(results)
    ranked_now = [r for r in results if r["gap_reduction"] > 0] if not selected else None
    while remaining:
        if ranked_now is None:
            # rank by the first guesses, then refine the leader (and a twin tied with it)
            ranked_now = []
            for r in remaining:
                params, ev = fit_effect(d, cur, r["name"], refine=False)
                ranked_now.append(dict(r, _ev=ev, params=params, gap_reduction=cur.eval_gap - ev.eval_gap))
            ranked_now.sort(key=lambda r: -r["gap_reduction"])
            for r in ranked_now[:2]:
                params, ev = fit_effect(d, cur, r["name"])
                if ev.eval_gap < r["_ev"].eval_gap:
                    r.update(_ev=ev, params=params, gap_reduction=cur.eval_gap - ev.eval_gap)
                log(f"  on top of {[x['name'] for x in selected]}: {r['name']:16s} reduction "
                    f"{r['gap_reduction']:+.2f}")
            ranked_now.sort(key=lambda r: -r["gap_reduction"])
            _tiebreak(d, ranked_now, d.threshold_at(cur.eval_gap))
            note(ranked_now, cur)
        if ranked_now and os.environ.get("SPIKINGSIM_LOOKAHEAD", "1") != "0":
            _lookahead(d, cur, ranked_now, [r["name"] for r in remaining], log)
        best = ranked_now[0] if ranked_now else None
        if best is None or best["gap_reduction"] <= d.threshold_at(cur.eval_gap):
            break
        cur = best["_ev"]
        selected.append({"name": best["name"], "action": "add", "params": best["params"], "gap_heldout": cur.eval_gap})
        log(f"  selected {best['name']} -> held-out gap {cur.eval_gap:.2f}")
        remaining = [r for r in remaining if r["name"] != best["name"]]
        ranked_now = None
    greedy = {"selected": selected, "gap_after": cur.eval_gap, "simulations": d.n_sims,
              "seconds": time.time() - t0}
    joint = None
    if method == "joint":
        from spikingsim.diagnosis.joint import run_joint
        joint = run_joint(d, cur, results, selected, seen, log)
        jev, jsel = joint.pop("camera_ev"), joint.pop("selected")
        joint["selected"], joint["gap_after"] = jsel, jev.eval_gap
        # the joint camera replaces greedy's only where it explains the held-out data better:
        # its search can trade a true effect for a more flexible curve of others on the fit split
        # (study seed 20261219, first 18 cases: lower held-out gap in 2, higher in 5)
        joint["adopted"] = bool(jev.eval_gap < cur.eval_gap)
        if joint["adopted"]:
            cur, selected = jev, jsel
        log(f"  joint: {[s['action'] + ' ' + s['name'] for s in jsel]} -> held-out gap {jev.eval_gap:.2f} "
            f"({'adopted' if joint['adopted'] else 'greedy kept: ' + format(cur.eval_gap, '.2f')})")
        from spikingsim.diagnosis.joint import merge_twins, polish, simplify_nested
        own = [e.name for e in d.model.effects]
        kept = [e.name for e in cur.camera.effects if EFFECTS.get(e.name) is not None
                and EFFECTS[e.name].diagnosis is not None]
        # the coordinate refits first: a nested pair or twins compared at parameters one fitted
        # before the other entered are compared at a misfit (a display behind a blur fitted at 1.0
        # of a true 1.4 px lost to a nonlinearity, 25.1 vs 30.6; after the refits it holds, 5.0 vs 26.0);
        # again after a replacement there
        polishing = os.environ.get("SPIKINGSIM_POLISH", "1") != "0"
        joint["polished"], joint["pruned"] = [], []
        if polishing:
            cur, kept, joint["polished"], joint["pruned"] = polish(d, cur, kept, log, protected=own)
        cur, kept, joint["simplified"] = simplify_nested(d, cur, kept, log, protected=own)
        cur, kept, merged = merge_twins(d, cur, kept, log, protected=own)
        joint["simplified"] += merged
        if polishing and joint["simplified"]:
            cur, kept, more, pruned = polish(d, cur, kept, log, protected=own)
            joint["polished"] += more
            joint["pruned"] += pruned
        from spikingsim.diagnosis.joint import equivalent_curves
        joint["unidentifiable_pairs"] += equivalent_curves(d, cur, kept, log, protected=own)
        if joint["simplified"] or joint["polished"]:  # (effects are pruned only after refits)
            gone = {n for x in joint["simplified"] for n in x["remove"]}
            selected = [dict(s) for s in selected if not (s["action"] == "add" and s["name"] in gone)]
            for x in joint["simplified"]:
                selected.append({"name": x["add"], "action": "add", "gap_heldout": cur.eval_gap})
            # the pruned are gone from the camera (also one a simplification put in)
            selected = [s for s in selected if s["action"] != "add" or cur.camera.effect(s["name"]) is not None]
            for s in selected:  # the others' first guesses may have been redone on top
                e = cur.camera.effect(s["name"]) if s["action"] == "add" else None
                if e is not None:
                    s["params"] = {k: float(v) for k, v in e.to_dict().items() if k != "name"}
    final = cur.camera.replace(name=f"{cam.name}-calibrated")

    stats = {}
    for k in st.STATISTICS:
        if k not in d.real.eval:
            stats[k] = {"used": False, "why": "circular without a reference image (compared against the "
                        "recording's own luminance estimate)", "before": None, "after": None,
                        "floor_heldout": None, "floor_fit": None}
            continue
        stats[k] = {"used": True,"floor_heldout": d.floor_eval[k], "floor_fit": d.floor_fit[k],
                    "before": base.eval_per.get(k), "after": cur.eval_per.get(k),
                    "real": d.real.eval[k].to_dict(), "sim_before": base.obs.eval[k].to_dict(),
                    "sim_after": cur.obs.eval[k].to_dict()}
    ranked = sorted(results + removals, key=lambda r: -r["gap_reduction"])
    _tiebreak(d, ranked, d.threshold)
    for r in ranked:
        r["selected"] = any(x["name"] == r["name"] for x in selected)
    clean = lambda rs: [{k: v for k, v in r.items() if not k.startswith("_")} for r in rs]  # noqa: E731
    return {
        "model": cam.name,
        "gap_before": base.eval_gap,
        "gap_after": cur.eval_gap,
        "gap_definition": "sum over statistics of d_s / floor_s on the held-out split; d_s = RMS over the "
                          "statistic's elements of (real - sim) / sqrt(se_real^2 + se_sim^2); floor_s = mean "
                          "d_s between simulations of the calibrated model with independent seeds (so a "
                          f"perfect model scores ~{len(st.STATISTICS)})",
        "null_gap": {"mean": d.null_gap_mean, "sd": d.null_gap_sd,
                     "sd_at_real_gap": d.real_gap_sd},
        "significance_threshold": d.threshold,
        "calibration": d.calibration,
        "statistics": stats,
        "localization": localize(d, base),
        "effects": clean(ranked),
        "selected": selected,
        "method": method,
        "greedy": greedy,
        "joint": joint,
        "identifiable": identifiable,
        "reference": "image" if has_image else "estimated from the reference window",
        "camera_yaml": final.to_yaml(),
        "split": {**problem.split.to_dict(),
                  **scene_change_report(problem.scene_change, problem.spikes, problem.split)},
        "seed": seed,
        "timing": {"seconds": time.time() - t0, "simulations": d.n_sims},
        "_internal": {"diagnoser": d, "base": base, "final": cur},
    }
