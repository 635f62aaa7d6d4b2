"""Statistics that localise a sim-to-real gap, each with its own sampling error.

A *summary* of one recording window (spikes ``[T, H, W]``, a reference luminance ``[H, W]`` and a
pixel mask) is a dict ``{statistic: Stat(value, se, labels)}``: a short vector per statistic plus
the standard error of each element. Two summaries are compared element by element,

    z_i = (a_i - b_i) / sqrt(se_a,i^2 + se_b,i^2),      d = sqrt(mean_i z_i^2),

so ``d`` is ~1 when the two recordings differ only by sampling error. The *noise floor* of a
statistic is the mean ``d`` between simulations of one camera with independent seeds (measured,
not assumed: it also absorbs whatever the standard errors miss), and the gap is

    gap = sum_s d_s(real, sim) / floor_s            (~ number of statistics for a perfect model).

Standard errors come from G = 8 groups of 8x8-pixel tiles (std over groups / sqrt(G)) unless a
closed form exists (periodogram bands: the log of a mean of n exponential ordinates has standard
deviation sqrt(trigamma(n)); a standard deviation of n values: std / sqrt(2 n); a fraction:
binomial).

Statistics (names used in JSON):

* ``rate_curve``      -- mean rate (spikes/frame) in brightness bins of the reference.
* ``residual_pixel``  -- robust std of the pixel part of the relative rate residual
  ``e = rate_hat / r_hat(G) - 1`` (rate_hat: the pixel's interval rate, see
  :class:`PixelFeatures`; r_hat: the recording's own binned rate_hat curve, interpolated and
  extrapolated linearly), after removing row and column means.
* ``residual_column`` -- std of the column part of ``e``;  ``residual_row`` -- of the row part.
* ``hot_tail``        -- fraction of pixels whose rate_hat lies beyond 5 robust sd (and 2 %, and
  ``HOT_MIN_COUNT`` spikes in the window) above the curve times their row and column parts
  (``1.5 r_hat + 0.02`` for pixels expecting < 3 spikes), the ``line`` of :func:`residual_parts`.
* ``isi_cv``          -- mean per-pixel ISI coefficient of variation by brightness bin.
* ``isi_skew``        -- skewness of ISI / (pixel's mean ISI), pooled by bin: a Gamma-distributed
  budget (shot noise, skewness 2 CV) against a Gaussian one (threshold noise), as far as the frame
  grid lets single ISIs show it; the twin tie-break uses :func:`interval_skew` instead (not in
  the gap).
* ``short_isi``       -- fraction of ISIs shorter than half the pixel's mean ISI, by bin.
* ``spectrum``        -- log power of the frame-wise spike count (relative) in frequency bands.
* ``frame_counts``    -- the frame-wise spike count itself, relative to the window's mean, summed
  in :data:`COUNT_BINS` time bins: a time-locked modulation (mains flicker at 100-120 Hz, about one
  period in a 10 ms window) differs from the model's flat count by its full depth in every bin,
  where a periodogram band, whose log ordinate has sd 1.28, sees it only as a bounded log ratio.
  Its standard error is pooled over the bins from the tile groups (see :func:`frame_count_stat`).
* ``spatial``         -- log of band-pass (difference of Gaussians, 0-1, 1-2, 2-4 px) energy of the
  rate image over that of the reference luminance image.
* ``latency``         -- mean first-spike latency in units of the pixel's mean ISI, by bin.
"""
from __future__ import annotations

import ctypes
import glob
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.special import polygamma

STATISTICS = ("rate_curve", "residual_pixel", "residual_column", "residual_row", "hot_tail",
              "isi_cv", "isi_skew", "short_isi", "spectrum", "frame_counts", "spatial", "latency")
#: time bins of ``frame_counts`` per window (each T // COUNT_BINS frames; 0.5 ms for 400 frames
#: at 40 kHz, so modulations up to ~1 kHz are resolved; the spectrum covers the rest)
COUNT_BINS = 20
N_GROUPS = 8
TILE = 8
# relative rate residuals within this of the median are never outliers (a noise-free recording
# has a near-zero robust sd)
OUTLIER_MIN = 0.02
# relative rate residuals this far from the median are left out before the outlier test itself:
# one such pixel shifts its column's and row's means by e / n (a hot pixel, e ~ +1 to +10, or a
# dead one, e = -1), which would put the line's other pixels beyond the test instead
GROSS_OUTLIER = 0.5
# a pixel is above the outlier line (hot) only with at least this many spikes in the window
# beyond its curve: a pixel expecting ~5 spikes sits 3-10 % off the binned curve at a steep dark
# end, so with OUTLIER_MIN alone 1.4 % of a 64 x 96 car recording's held-out pixels counted as
# hot without a single hot pixel (a library hot pixel has >= 0.08 spikes/frame, 32 in 400 frames)
HOT_MIN_COUNT = 3.0
DOG_SIGMAS = (0.0, 1.0, 2.0, 4.0)  # band k is blur(sigma_k) - blur(sigma_k+1), pixels


@dataclass
class Stat:
    """One statistic of one window: float64 ``value`` [n], ``se`` [n] (NaN = undefined), labels."""

    value: np.ndarray
    se: np.ndarray
    labels: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"value": _clean(self.value), "se": _clean(self.se), "labels": self.labels}


def _clean(x) -> list:
    return [None if not np.isfinite(v) else float(v) for v in np.asarray(x, dtype=np.float64).reshape(-1)]


# -------------------------------------------------------------------------------------------
# per-pixel features of one window
# -------------------------------------------------------------------------------------------

@dataclass
class PixelFeatures:
    """Per-pixel quantities of one window, flat over H*W (float64 unless said).

    n: spike count; k: number of ISIs; s1, s2: sums of ISIs and squared ISIs (frames);
    cv: ISI CV (NaN for k < 2); short: ISIs < 0.5 * the pixel's mean ISI; q1, q2, q3: sums of
    (ISI / mean ISI)^1,2,3 (pooled skewness of relative ISIs); first: frame of the
    first spike (-1 if none); rate_hat: (n - 1) / (t_last - t_first) for n >= 3, else n / T (the
    interval estimate is ~ T / ISI times more precise than n / T for a regular train);
    binned: uint8 [B, H*W] spike counts in the :func:`count_bins` time bins (``frame_counts``).
    """

    T: int
    H: int
    W: int
    n: np.ndarray
    k: np.ndarray
    s1: np.ndarray
    s2: np.ndarray
    cv: np.ndarray
    short: np.ndarray
    q1: np.ndarray
    q2: np.ndarray
    q3: np.ndarray
    first: np.ndarray
    rate_hat: np.ndarray
    binned: np.ndarray

    @property
    def rate(self) -> np.ndarray:
        return self.n / self.T


def spike_times(win: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pixel, frame) int64 of all spikes of ``win`` bool [T, H, W], sorted by pixel then frame."""
    T = win.shape[0]
    x = np.ascontiguousarray(win.reshape(T, -1).T)
    p, t = np.nonzero(x)
    return p.astype(np.int64), t.astype(np.int64)


def _load_features_lib() -> ctypes.CDLL | None:
    for path in sorted(glob.glob(str(Path(__file__).resolve().parent / "_features*.so"))):
        lib = ctypes.CDLL(path)
        lib.ssf_pixel_features.argtypes = [ctypes.c_void_p] + [ctypes.c_int64] * 3 + [ctypes.c_void_p] * 10 + [ctypes.c_int]
        lib.ssf_pixel_features.restype = ctypes.c_int
        lib.ssf_masked_counts.argtypes = [ctypes.c_void_p] + [ctypes.c_int64] * 3 + [ctypes.c_void_p] * 2
        lib.ssf_masked_counts.restype = None
        lib.ssf_interval_moments.argtypes = ([ctypes.c_void_p] + [ctypes.c_int64] * 3 + [ctypes.c_void_p]
                                             + [ctypes.c_int64] + [ctypes.c_void_p])
        lib.ssf_interval_moments.restype = ctypes.c_int
        return lib
    return None


_FEATURES_LIB = _load_features_lib()


def compiled_features() -> bool:
    """True when :func:`pixel_features` runs the compiled library (built by pip with the
    simulation kernel, see setup.py; ``SPIKINGSIM_KERNEL=0`` turns both off). Same bits either way."""
    return _FEATURES_LIB is not None and os.environ.get("SPIKINGSIM_KERNEL", "1") != "0"


def _sums_numpy(win: np.ndarray) -> tuple[np.ndarray, ...]:
    """The reference of ``ssf_pixel_features`` (csrc/features.c): n, k, s1, s2, short, q1, q2,
    q3 (float64 [P]) and first, last (int64 [P], -1 if no spike), from all spikes' (pixel, frame)."""
    P = int(np.prod(win.shape[1:]))
    p, t = spike_times(win.astype(bool, copy=False))
    n = np.bincount(p, minlength=P).astype(np.float64)
    same = p[1:] == p[:-1]
    isi = (t[1:] - t[:-1])[same].astype(np.float64)
    ip = p[1:][same]
    k = np.bincount(ip, minlength=P).astype(np.float64)

    def total(w):  # per-pixel sum of w over the ISIs, in time order (float64 even when empty)
        return np.bincount(ip, w, minlength=P).astype(np.float64, copy=False)
    s1 = total(isi)
    s2 = total(isi * isi)
    s3 = total(isi * isi * isi)  # whole frames: every sum is exact
    with np.errstate(invalid="ignore", divide="ignore"):
        m = s1 / k
        short = total((isi < 0.5 * m[ip]).astype(np.float64))
        im = 1.0 / m  # q_j = sum of (ISI / m)^j = s_j (1 / m)^j
        q1 = s1 * im
        q2 = s2 * (im * im)
        q3 = s3 * (im * im * im)
    first = np.full(P, -1, dtype=np.int64)
    last = np.full(P, -1, dtype=np.int64)
    if p.size:
        starts = np.concatenate([[True], p[1:] != p[:-1]])
        first[p[starts]] = t[starts]
        ends = np.concatenate([p[1:] != p[:-1], [True]])
        last[p[ends]] = t[ends]
    return n, k, s1, s2, short, q1, q2, q3, first, last


def _byte_frames(win: np.ndarray) -> np.ndarray:
    """``win`` [T, ...] as [T, P] bytes (bool or uint8; nonzero = spike) with consecutive pixels
    adjacent, as the compiled library reads them (a view where it can be)."""
    T = win.shape[0]
    x = win if win.dtype in (np.bool_, np.uint8) else win.astype(bool)
    x = x.reshape(T, int(np.prod(win.shape[1:])))
    return np.ascontiguousarray(x) if x.size and x.strides[1] != 1 else x


def _sums_compiled(win: np.ndarray, threads: int = 1) -> tuple[np.ndarray, ...]:
    """:func:`_sums_numpy` by the compiled library: one frame-by-frame walk, no spike list,
    ``threads`` workers over pixel blocks (same bits for any count)."""
    x = _byte_frames(win)
    T, P = x.shape
    out = np.empty((8, P), dtype=np.float64)
    fl = np.empty((2, P), dtype=np.int64)
    if T and P:
        ptrs = [out[i].ctypes.data for i in range(8)] + [fl[0].ctypes.data, fl[1].ctypes.data]
        if _FEATURES_LIB.ssf_pixel_features(x.ctypes.data, T, P, x.strides[0], *ptrs, int(threads)) != 0:
            raise MemoryError("pixel_features: the compiled library could not allocate its scratch memory")
    else:
        out[:] = 0.0
        fl[:] = -1
    return (*out, fl[0], fl[1])


def masked_counts(win: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Frame-wise spike count of ``win`` (bool/uint8 [T, H, W]) over the pixels ``mask``
    (bool [H, W] or [H*W]), float64 [T]."""
    x = _byte_frames(win)
    T, P = x.shape
    m = np.ascontiguousarray(mask.reshape(-1), dtype=bool)
    if m.size != P:
        raise ValueError(f"mask: expected {P} pixels (the window's H*W), got {m.size}")
    if not compiled_features():
        return x[:, m].astype(bool, copy=False).sum(1).astype(np.float64)
    out = np.zeros(T, dtype=np.int64)
    if T and P:
        _FEATURES_LIB.ssf_masked_counts(x.ctypes.data, T, P, x.strides[0], m.ctypes.data, out.ctypes.data)
    return out.astype(np.float64)


def pixel_features(win: np.ndarray, threads: int | None = None) -> PixelFeatures:
    """Per-pixel ISI and rate features of a window ``win`` (bool/uint8 [T, H, W]).

    ``threads``: workers of the compiled library (default: the simulation kernel's default,
    ``min(torch.get_num_threads(), usable CPUs)``); the result does not depend on it.

    Raises:
        ValueError: if ``win`` is not 3-D.
    """
    if win.ndim != 3:
        raise ValueError(f"win: expected spikes [T, H, W], got shape {win.shape}")
    T, H, W = win.shape
    if compiled_features():
        if threads is None:
            from spikingsim.simulation.kernel import default_threads
            threads = default_threads()
        sums = _sums_compiled(win, threads)
    else:
        sums = _sums_numpy(win)
    n, k, s1, s2, short, q1, q2, q3, first, last = sums
    with np.errstate(invalid="ignore", divide="ignore"):
        m = s1 / k
        var = np.maximum(s2 / k - m * m, 0.0) * k / np.maximum(k - 1, 1)
        cv = np.where(k >= 2, np.sqrt(var) / m, np.nan)
        span = (last - first).astype(np.float64)
        rate_hat = np.where((n >= 3) & (span > 0), (n - 1) / span, n / T)
    B, fpb = count_bins(T)
    x = _byte_frames(win)[:B * fpb]
    x = x.view(np.uint8) if x.dtype == np.bool_ else (x != 0).view(np.uint8)
    binned = np.add.reduce(x.reshape(B, fpb, H * W), axis=1, dtype=np.uint8)
    return PixelFeatures(T, H, W, n, k, s1, s2, cv, short, q1, q2, q3, first, rate_hat, binned)


def count_bins(T: int) -> tuple[int, int]:
    """(bins, frames per bin) of ``frame_counts`` for a T-frame window: COUNT_BINS bins of
    T // COUNT_BINS frames (1-frame bins below COUNT_BINS frames); the last T mod bins frames are
    left out."""
    fpb = max(1, T // COUNT_BINS)
    return T // fpb, fpb


# -------------------------------------------------------------------------------------------
# geometry: bins, groups, splits
# -------------------------------------------------------------------------------------------

def tile_groups(H: int, W: int, groups: int = N_GROUPS, tile: int = TILE, seed: int = 12345) -> np.ndarray:
    """int64 [H*W] group id of each pixel: 8x8 tiles assigned to ``groups`` groups at random
    (fixed seed, so real and simulated recordings share the assignment)."""
    th, tw = -(-H // tile), -(-W // tile)
    g = np.random.default_rng(seed).integers(0, groups, th * tw)
    rows = np.arange(H) // tile
    cols = np.arange(W) // tile
    return g[(rows[:, None] * tw + cols[None, :]).reshape(-1)]


def brightness_bins(lum: np.ndarray, mask: np.ndarray, n_bins: int = 8) -> np.ndarray:
    """Bin edges over the reference luminance of the masked pixels.

    Few distinct values (<= ``n_bins``): one bin per value (edges at midpoints). Otherwise
    quantile edges, de-duplicated; a tie at the minimum (the black background of an MNIST mosaic)
    gets a bin of its own.
    """
    v = lum.reshape(-1)[mask.reshape(-1)].astype(np.float64)
    if v.size == 0:
        raise ValueError("mask: selects no pixels")
    lo, hi = float(v.min()), float(v.max())
    u = np.unique(np.round(v, 7))
    if u.size <= n_bins:
        mids = 0.5 * (u[1:] + u[:-1])
        return np.concatenate([[lo - 1e-9], mids, [hi + 1e-9]])
    q = np.quantile(v, np.linspace(0, 1, n_bins + 1))[1:-1]
    q = np.where(q <= lo, lo + 1e-7, q)
    q = q[q < hi]
    return np.unique(np.concatenate([[lo - 1e-9], q, [hi + 1e-9]]))


def stripe_masks(H: int, W: int, stripe: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Pixel split: vertical stripes of ``stripe`` columns, alternating (A = even, B = odd).

    Column-disjoint, so a column fixed pattern fitted on A says nothing about B's columns, and
    both halves sample the whole height and width of the scene.
    """
    c = (np.arange(W) // stripe) % 2 == 0
    a = np.broadcast_to(c[None, :], (H, W)).copy()
    return a, ~a


# -------------------------------------------------------------------------------------------
# summaries
# -------------------------------------------------------------------------------------------

def _group_se(per: np.ndarray) -> np.ndarray:
    """std over groups / sqrt(G) of per-group values ``per`` [G, n] (NaN-aware; NaN below 3 groups)."""
    with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ok = np.isfinite(per).sum(0)
        mu = np.nanmean(np.where(np.isfinite(per), per, np.nan), 0) if per.size else per
        sd = np.sqrt(np.nansum((per - mu) ** 2, 0) / np.maximum(ok - 1, 1))
        return np.where(ok >= 3, sd / np.sqrt(ok), np.nan)


class _BinSums:
    """Per-bin sums over the selected pixels, in total and per tile group, one ``bincount`` each
    (the same sums, in the same order, as a ``bincount`` per group: identical bits)."""

    def __init__(self, b: np.ndarray, groups: np.ndarray, sel: np.ndarray, nb: int, n_groups: int = N_GROUPS):
        self.sel, self.nb, self.G = sel, nb, n_groups
        self.b = b[sel]
        self.bg = groups[sel] * nb + self.b

    def __call__(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(sums [nb], per-group sums [G, nb]) of the weights ``w`` [P]."""
        ws = w[self.sel]
        return (np.bincount(self.b, ws, minlength=self.nb),
                np.bincount(self.bg, ws, minlength=self.G * self.nb).reshape(self.G, self.nb))


def frame_count_stat(f: PixelFeatures, sel: np.ndarray, groups: np.ndarray, frame_period_s: float,
                     n_groups: int = N_GROUPS) -> Stat:
    """``frame_counts`` of one window over the pixels ``sel`` (bool [H*W]).

    value_b = S_b / mean_b S_b, S_b the spike count of time bin b (:func:`count_bins`) over
    ``sel``. Standard error, the same for every bin: with S_bg the count of tile group g,
    v_bg = S_bg / mean_b S_bg and w_g = sum_b S_bg / sum_b S_b, a group's relative count has
    variance c / w_g if its pixels are independent, so var(value_b) = sum_g w_g^2 c / w_g = c and
    E[sum_g w_g (v_bg - value_b)^2] = (G - 1) c; c is that sum pooled over the bins, / (B (G - 1)).
    It measures the pixels' own variability (sub-Poisson for regular integrate-and-fire trains);
    a modulation common to all pixels is the signal, not noise. NaN below 3 groups with spikes.
    """
    B, fpb = count_bins(f.T)
    lab = [f"{b * fpb * frame_period_s * 1e3:.2f}-{(b + 1) * fpb * frame_period_s * 1e3:.2f} ms" for b in range(B)]
    nan = Stat(np.full(B, np.nan), np.full(B, np.nan), lab)
    idx = np.nonzero(sel.reshape(-1))[0]
    if B < 2 or idx.size == 0:
        return nan
    onehot = np.zeros((idx.size, n_groups))
    onehot[np.arange(idx.size), groups[idx]] = 1.0
    per = f.binned[:, idx].astype(np.float64) @ onehot          # [B, G] exact integer counts
    S = per.sum(1)
    tot = per.sum(0)
    ok = tot > 0
    if S.sum() <= 0 or ok.sum() < 3:
        return nan
    value = S / S.mean()
    w = tot[ok] / tot[ok].sum()
    v = per[:, ok] / (tot[ok] / B)
    c = float((w * (v - value[:, None]) ** 2).sum() / (B * (ok.sum() - 1)))
    return Stat(value, np.full(B, math.sqrt(c)), lab)


def rate_curve_of(lum: np.ndarray, rate: np.ndarray, sel: np.ndarray, edges: np.ndarray):
    """(bin-mean luminance, bin-mean rate) over pixels ``sel`` (NaN for empty bins)."""
    return _bin_means(bin_index(lum, edges), edges.size - 1, lum, rate, sel)


def bin_index(lum: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Bin of each luminance value (values beyond the edges go to the first / last bin)."""
    return np.clip(np.searchsorted(edges, lum, side="right") - 1, 0, edges.size - 2)


def _bin_means(b: np.ndarray, nb: int, lum: np.ndarray, rate: np.ndarray, sel: np.ndarray):
    # weights zeroed outside sel: adding +0.0 leaves each bin's sum, in pixel order, unchanged
    w = sel.astype(np.float64)
    cnt = np.bincount(b, w, minlength=nb)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.bincount(b, lum * w, minlength=nb) / cnt, np.bincount(b, rate * w, minlength=nb) / cnt


def curve_bins(lum: np.ndarray, sel: np.ndarray, n_bins: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """(edges, bin index per pixel) of :func:`expected_map`'s rate curve: the part that depends on
    the reference and the pixel selection only, shared by the maps of several rates."""
    edges = brightness_bins(lum, sel, n_bins)
    return edges, bin_index(lum, edges)


def expected_map(lum: np.ndarray, rate: np.ndarray, sel: np.ndarray, n_bins: int = 24,
                 frames: int | None = None, bins: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """r_hat(G) per pixel: the recording's own binned rate curve (``n_bins`` quantile bins of the
    selected pixels; bin-mean luminance and bin-mean rate), linearly interpolated at each pixel's
    luminance and linearly extrapolated beyond the first and last bin means (clamping there would
    bias the darkest and brightest pixels by up to 10 % and, through the scene, put a fake column
    pattern into the residual map). Clipped at 0. ``bins``: :func:`curve_bins` of ``(lum, sel,
    n_bins)`` when already at hand.

    Outliers do not drag the curve: the bin means are taken twice, the second time without the
    pixels whose relative residual ``rate / r_hat - 1`` lies beyond 5 robust sd (and beyond
    ``OUTLIER_MIN``) of the residuals of the pixels expecting >= 3 spikes in ``frames`` (hot
    pixels; a Gaussian gain spread loses ~ 1e-6 of its pixels; pixels expecting fewer spikes, e.g.
    the dark background of an MNIST mosaic, have count-quantised residuals and are never
    outliers). ``frames`` None: every selected pixel takes part. Means, not medians or
    trimmed means: for a linear curve the mean of (G, rate) lies on it whatever the spread of
    gains in the bin, where a rate-trimmed mean is biased by the G-gain correlation it selects.
    """
    edges, b = bins if bins is not None else curve_bins(lum, sel, n_bins)
    nb = edges.size - 1
    rh = _interp_curve(lum, *_bin_means(b, nb, lum, rate, sel))
    enough = rh > 0 if frames is None else rh * frames >= 3.0
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.where(sel & enough, rate / np.where(rh > 0, rh, 1.0) - 1.0, np.nan)
    ev = e[np.isfinite(e)]
    med = np.median(ev) if ev.size >= 5 else np.nan
    # (a median residual near -1 -- most pixels fire nothing where the curve expects >= 3 spikes,
    # as in an MNIST mosaic's black bin seen through a blur -- leaves no robust sd to reject by:
    # every other pixel would be an "outlier" and the curve would fall to 0)
    if ev.size >= 5 and med > -0.5:
        sd = 1.4826 * np.median(np.abs(ev - med))
        keep = sel & ~(np.isfinite(e) & (np.abs(e - med) > max(5.0 * sd, OUTLIER_MIN)))
        if keep.sum() < sel.sum() and keep.any():
            rh = _interp_curve(lum, *_bin_means(b, nb, lum, rate, keep))
    return rh


def _interp_curve(lum: np.ndarray, lm: np.ndarray, rm: np.ndarray) -> np.ndarray:
    ok = np.isfinite(lm) & np.isfinite(rm)
    if ok.sum() == 0:
        return np.zeros_like(lum, dtype=np.float64)
    if ok.sum() == 1:
        return np.full(lum.shape, float(rm[ok][0]))
    x, y = lm[ok], rm[ok]
    out = np.interp(lum, x, y)
    lo, hi = lum < x[0], lum > x[-1]
    if x[1] > x[0]:
        out = np.where(lo, y[0] + (lum - x[0]) * (y[1] - y[0]) / (x[1] - x[0]), out)
    if x[-1] > x[-2]:
        out = np.where(hi, y[-1] + (lum - x[-1]) * (y[-1] - y[-2]) / (x[-1] - x[-2]), out)
    return np.maximum(out, 0.0)


def two_way_means(e: np.ndarray, valid: np.ndarray, min_count: int = 4, iters: int = 20):
    """Additive column and row parts of a map with missing pixels: least squares of
    ``e[i, j] ~ row[i] + col[j]`` over the ``valid`` pixels, by alternating means.

    A plain column mean leaks the row part into the columns (and back) whenever the valid pixels
    of a row do not sample every column alike -- an MNIST mosaic, whose black background is
    invalid, would show a column pattern as row and pixel structure. Columns / rows with fewer
    than ``min_count`` valid pixels are NaN.

    Returns:
        (col [W], row [H]) float64.
    """
    vm = valid.astype(bool)
    e0 = np.where(vm, e, 0.0)
    cnt_c, cnt_r = vm.sum(0), vm.sum(1)
    nc, nr = np.maximum(cnt_c, 1), np.maximum(cnt_r, 1)
    # sum_i (e0 - row * vm)[i, j] = sum_i e0[i, j] - (vm^T row)[j]: two matrix-vector products a step
    vf = vm.astype(np.float64)
    s_c, s_r = e0.sum(0), e0.sum(1)
    row = np.zeros(e.shape[0])
    col = np.zeros(e.shape[1])
    for _ in range(iters):
        col = (s_c - row @ vf) / nc
        row = (s_r - vf @ col) / nr
    # the split of a constant between the two is arbitrary: give it to the rows
    m = float(np.average(col, weights=cnt_c)) if cnt_c.sum() else 0.0
    col, row = col - m, row + m
    return np.where(cnt_c >= min_count, col, np.nan), np.where(cnt_r >= min_count, row, np.nan)


def pixel_part(e: np.ndarray, col: np.ndarray, row: np.ndarray) -> np.ndarray:
    """``e`` [H, W] less its column and row parts (NaN parts count as 0)."""
    return e - np.nan_to_num(col)[None, :] - np.nan_to_num(row)[:, None]


def residual_parts(L: np.ndarray, rate: np.ndarray, M: np.ndarray, T: int, H: int, W: int,
                   bins: tuple[np.ndarray, np.ndarray] | None = None):
    """Decompose the relative rate residual ``e = rate / r_hat(G) - 1`` of the pixels ``M``
    (flat) whose expected count ``r_hat * T`` is >= 3 into column, row and pixel parts.

    The additive column and row parts come from :func:`two_way_means`, refitted without the
    pixels beyond 5 robust sd (and beyond ``OUTLIER_MIN``) of the pixel part (a hot pixel,
    e ~ +1, would shift its column mean by as much as a 1 % column gain). Pixels beyond
    ``GROSS_OUTLIER`` are left out before that test: one hot pixel of e = +5.5 among a column's
    64 put the column's mean part at 0.084, its 63 other pixels 0.08 below it and out of the
    test, and the column part came from the few left (0.079; NaN on a 64 x 96 test map).

    Returns:
        (col [W], row [H], pix [n valid] centred on its median, r_hat [H*W], line [H*W]): ``line``
        is the rate above which a pixel is an outlier on the high side (a hot pixel): the larger
        of r_hat times (1 + row + column part + median + max(5 robust sd, ``OUTLIER_MIN``)) and
        r_hat + ``HOT_MIN_COUNT`` / T where the pixel expects >= 3 spikes, else
        ``1.5 r_hat + 0.02`` (count-quantised dark pixels).
    """
    rhat = expected_map(L, rate, M, frames=T, bins=bins)
    valid = M & (rhat * T >= 3.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.where(valid, rate / np.where(rhat > 0, rhat, 1.0) - 1.0, np.nan).reshape(H, W)
    vm = valid.reshape(H, W)
    col, row = two_way_means(e, vm)
    pix_map = pixel_part(e, col, row)
    if vm.sum() >= 5:
        base = vm
        rest = vm & ~(np.abs(pix_map - np.median(pix_map[vm])) > GROSS_OUTLIER)
        if 5 <= rest.sum() < vm.sum():
            base = rest
            col, row = two_way_means(e, base)
            pix_map = pixel_part(e, col, row)
        px = pix_map[base]
        med = np.median(px)
        sd = 1.4826 * np.median(np.abs(px - med))
        inlier = base & (np.abs(pix_map - med) <= max(5.0 * sd, OUTLIER_MIN))
        if inlier.sum() >= 5 and inlier.sum() < vm.sum():
            col, row = two_way_means(e, inlier)
            pix_map = pixel_part(e, col, row)
    pix = pix_map[vm]
    line = 1.5 * rhat + 0.02
    if pix.size:
        med = float(np.median(pix))
        sd = 1.4826 * float(np.median(np.abs(pix - med)))
        rel = (np.nan_to_num(col)[None, :] + np.nan_to_num(row)[:, None]).reshape(-1) + med \
            + max(5.0 * sd, OUTLIER_MIN)
        line = np.where(valid, np.maximum(rhat * (1.0 + rel), rhat + HOT_MIN_COUNT / T), line)
        pix = pix - med
    return col, row, pix, rhat, line


def _band_energies(x: np.ndarray) -> list[np.ndarray]:
    """Squared difference-of-Gaussians bands of an image [H, W], flat: (blur(s_k) - blur(s_k+1))^2
    for consecutive :data:`DOG_SIGMAS`."""
    b = [_blur(x, s_) for s_ in DOG_SIGMAS]
    return [((b[i] - b[i + 1]) ** 2).reshape(-1) for i in range(len(DOG_SIGMAS) - 1)]


_REFERENCE_ENERGIES: list = []  # [(reference image, its band energies)]: the last one computed


def _reference_band_energies(ref: np.ndarray) -> list[np.ndarray]:
    """:func:`_band_energies` of a reference image, remembered for the next call with an equal
    image (a diagnosis summarises hundreds of recordings against one reference)."""
    last = _REFERENCE_ENERGIES[0] if _REFERENCE_ENERGIES else None
    if last is not None and last[0].shape == ref.shape and np.array_equal(last[0], ref):
        return last[1]
    e = _band_energies(ref)
    _REFERENCE_ENERGIES[:] = [(ref.copy(), e)]
    return e


def _blur(x: np.ndarray, sigma: float) -> np.ndarray:
    if sigma <= 0:
        return x
    from scipy.ndimage import gaussian_filter
    return gaussian_filter(x, sigma, mode="reflect", truncate=3.0)


def spectrum_bands(T: int) -> list[tuple[int, int]]:
    """Frequency bands [lo, hi) of rfft ordinates for a T-frame window: single ordinates 1..8,
    then log-spaced bands up to Nyquist (DC excluded)."""
    nf = T // 2 + 1
    singles = [(i, i + 1) for i in range(1, min(9, nf))]
    if nf <= 9:
        return singles
    e = np.unique(np.round(np.geomspace(9, nf, 14)).astype(int))
    return singles + [(int(a), int(b)) for a, b in zip(e[:-1], e[1:]) if b > a]


def count_spectrum(series: np.ndarray) -> np.ndarray:
    """Periodogram |rfft(c / mean(c) - 1)|^2 / T of a frame-wise spike count series [T]."""
    c = np.asarray(series, dtype=np.float64)
    m = c.mean()
    x = c / m - 1.0 if m > 0 else c - m
    return np.abs(np.fft.rfft(x)) ** 2 / c.size


def summarize(win: np.ndarray, lum: np.ndarray, mask: np.ndarray, *, feats: PixelFeatures | None = None,
              edges: np.ndarray | None = None, frame_period_s: float = 25e-6) -> dict[str, Stat]:
    """All statistics of one window.

    Args:
        win: bool [T, H, W] spikes of the window (T readout frames).
        lum: float [H, W] reference luminance G (true image, or one estimated from another window).
        mask: bool [H, W] pixels that count (a pixel split).
        feats: precomputed :func:`pixel_features` of ``win`` (saves time when several masks share it).
        edges: brightness bin edges (default: :func:`brightness_bins` of ``lum`` over ``mask``).
        frame_period_s: readout period, s (labels of the spectrum bands in Hz).
    Returns:
        dict statistic name -> :class:`Stat` (see the module docstring).
    Raises:
        ValueError: shapes that disagree.
    """
    if win.ndim != 3 or lum.shape != win.shape[1:] or mask.shape != win.shape[1:]:
        raise ValueError(f"win/lum/mask: expected [T, H, W], [H, W], [H, W]; got {win.shape}, "
                         f"{lum.shape}, {mask.shape}")
    T, H, W = win.shape
    f = feats if feats is not None else pixel_features(win)
    L = lum.reshape(-1).astype(np.float64)
    M = mask.reshape(-1)
    grp = tile_groups(H, W)
    if edges is None:
        edges = brightness_bins(lum, mask)
    nb = edges.size - 1
    b = bin_index(L, edges)
    rate = f.rate
    labels_bins = [f"G {edges[i]:.3g}-{edges[i + 1]:.3g}" for i in range(nb)]
    out: dict[str, Stat] = {}

    sums = _BinSums(b, grp, M, nb)

    def per_bin(weights_num, weights_den, min_den=1.0):
        """(value, se) of the per-bin ratio sum(num) / sum(den) (NaN where sum(den) < min_den)."""
        (num, num_g), (den, den_g) = sums(weights_num), sums(weights_den)
        with np.errstate(invalid="ignore", divide="ignore"):
            return (np.where(den >= min_den, num / den, np.nan),
                    _group_se(np.where(den_g >= min_den, num_g / den_g, np.nan)))

    ones = np.ones_like(rate)
    v, s = per_bin(rate, ones)
    out["rate_curve"] = Stat(v, s, labels_bins)

    cvok = np.isfinite(f.cv) & (f.k >= 3)
    cvv = np.where(cvok, f.cv, 0.0)
    v, s = per_bin(cvv, cvok.astype(np.float64), 3)
    out["isi_cv"] = Stat(v, s, labels_bins)

    okq = f.k >= 3
    kq = np.where(okq, f.k, 0.0)
    Q = [np.where(okq, q, 0.0) for q in (f.q1, f.q2, f.q3)]

    def skew(n, m1, m2, m3):  # pooled skewness of relative ISIs from the sums of k, q1, q2, q3
        with np.errstate(invalid="ignore", divide="ignore"):
            m1, m2, m3 = m1 / n, m2 / n, m3 / n
            var = m2 - m1 * m1
            c3 = m3 - 3 * m1 * m2 + 2 * m1 ** 3
            return np.where((n >= 30) & (var > 1e-10), c3 / np.maximum(var, 1e-10) ** 1.5, np.nan)
    qs = [sums(x) for x in [kq] + Q]
    out["isi_skew"] = Stat(skew(*(x[0] for x in qs)), _group_se(skew(*(x[1] for x in qs))), labels_bins)

    v, s = per_bin(f.short, f.k, 10)
    out["short_isi"] = Stat(v, s, labels_bins)

    with np.errstate(invalid="ignore", divide="ignore"):
        mean_isi = f.s1 / f.k
        lat = np.where((f.k >= 2) & (f.first >= 0), f.first / mean_isi, np.nan)
    latok = np.isfinite(lat)
    v, s = per_bin(np.where(latok, lat, 0.0), latok.astype(np.float64), 3)
    out["latency"] = Stat(v, s, labels_bins)

    # residual map and its decomposition. The column part on the interval rate (for a regular
    # train ~ T / ISI times more precise than n / T, which would bury a 1 % column gain of a
    # sparse MNIST mosaic in count noise); the row and pixel parts on n / T, whose error is the
    # random count phase of each pixel -- the interval rate's error depends on the period (its
    # floor-quantised span), so a column gain pattern would reshape it and fake row and pixel
    # structure at the 0.1 % level, many standard errors of such a precise estimate.
    cb = curve_bins(L, M)
    col, _, _, _, line = residual_parts(L, f.rate_hat, M, T, H, W, cb)
    _, row, pix, _, _ = residual_parts(L, rate, M, T, H, W, cb)
    colv, rowv = col[np.isfinite(col)], row[np.isfinite(row)]

    def std_stat(x, robust=False):
        if x.size < 5:
            return Stat(np.array([np.nan]), np.array([np.nan]))
        if robust:
            sd = 1.4826 * np.median(np.abs(x - np.median(x)))
            return Stat(np.array([sd]), np.array([1.67 * sd / math.sqrt(2 * x.size)]))
        sd = float(np.std(x, ddof=1))
        return Stat(np.array([sd]), np.array([sd / math.sqrt(2 * x.size)]))

    out["residual_pixel"] = std_stat(pix, robust=True)
    out["residual_column"] = std_stat(colv)
    out["residual_row"] = std_stat(rowv)
    hot = M & (f.rate_hat > line)
    nM = max(int(M.sum()), 1)
    ph = hot.sum() / nM
    out["hot_tail"] = Stat(np.array([ph]), np.array([math.sqrt(max(ph, 1.0 / nM) * (1 - ph) / nM)]))

    # temporal spectrum of the frame-wise count
    series = masked_counts(win, M)
    pg = count_spectrum(series)
    bands = spectrum_bands(T)
    fr = 1.0 / (T * frame_period_s)
    val, se, lab = [], [], []
    for lo, hi in bands:
        val.append(math.log(max(pg[lo:hi].mean(), 1e-30)))
        se.append(math.sqrt(float(polygamma(1, hi - lo))))
        lab.append(f"{lo * fr:.0f}-{(hi - 1) * fr:.0f} Hz")
    out["spectrum"] = Stat(np.array(val), np.array(se), lab)

    out["frame_counts"] = frame_count_stat(f, M, grp, frame_period_s)

    # spatial frequency content against the reference rate image
    R = rate.reshape(H, W)
    # against the luminance itself (not r_hat): r_hat's bin means would absorb part of a blur
    er = _band_energies(R)
    ef = _reference_band_energies(L.reshape(H, W))
    gM = grp[M]
    # per tile group and in total: sums of each band's energy over the selected pixels
    sum_r = np.stack([np.bincount(gM, x[M], minlength=N_GROUPS) for x in er])
    sum_f = np.stack([np.bincount(gM, x[M], minlength=N_GROUPS) for x in ef])

    def spat(a, c):  # log of the mean rate-image energy over the mean reference energy
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where((a > 0) & (c > 1e-12), np.log(a / c), np.nan)
    # (no selected pixel: zero sums, NaN everywhere); a group's mean ratio is its sum ratio
    v, s = spat(sum_r.sum(1), sum_f.sum(1)), _group_se(spat(sum_r, sum_f).T)
    out["spatial"] = Stat(v, s, [f"DoG {DOG_SIGMAS[i]:g}-{DOG_SIGMAS[i + 1]:g} px" for i in range(len(er))])
    return out


# -------------------------------------------------------------------------------------------
# the ISI shape under frame quantisation (twin tie-breaks only)
# -------------------------------------------------------------------------------------------

#: frames an interval of :func:`interval_skew` spans at least (the lag m is round(span / mean ISI))
INTERVAL_SPAN = 16.0
INTERVAL_MAX_LAG = 16


def interval_moments(win: np.ndarray, mask: np.ndarray, span: float = INTERVAL_SPAN,
                     feats: PixelFeatures | None = None) -> tuple[np.ndarray, ...]:
    """Per-pixel (float64 [H*W] each) c, S1, S2, S3 of :func:`interval_skew`: the number of the
    pixel's m-cycle intervals and the sums of D, D^2, D^3 (frames), m = clip(round(span / mean
    ISI), 1, 16); zero outside ``mask`` and for pixels with < 2 spikes. A pixel's values do not
    depend on the mask, so one call serves several masks of a window."""
    if win.ndim != 3 or mask.shape != win.shape[1:]:
        raise ValueError(f"win/mask: expected [T, H, W], [H, W]; got {win.shape}, {mask.shape}")
    if not span > 0:
        raise ValueError(f"span: expected > 0 frames, got {span}")
    f = feats if feats is not None else pixel_features(win)
    ok = mask.reshape(-1) & (f.n >= 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        mu = np.where(ok, f.s1 / np.maximum(f.k, 1), np.inf)  # s1 = last - first spike, k = n - 1
    lag = np.where(ok, np.clip(np.rint(span / mu), 1, INTERVAL_MAX_LAG), 0).astype(np.int64)
    return (_interval_moments_compiled if compiled_features() else _interval_moments_numpy)(win, lag)


def interval_skew(win: np.ndarray, lum: np.ndarray, mask: np.ndarray, edges: np.ndarray,
                  span: float = INTERVAL_SPAN, feats: PixelFeatures | None = None,
                  moments: tuple[np.ndarray, ...] | None = None) -> Stat:
    """Pooled skewness of m-cycle intervals, by brightness bin: the ISI shape that tells a Gamma
    charge budget (shot noise, skewness 2 CV) from a Gaussian one (threshold noise, 0).

    Formula: a pixel with mean ISI mu (frames) gets the lag m = clip(round(span / mu), 1, 16); its
    m-cycle intervals D_k = t_{k+m} - t_k (frames, overlapping) relative to their mean,
    r = D / mean(D) - 1, are pooled over the bin's pixels (>= 5 intervals each) and

        skew = mean(r^3) / mean(r^2)^1.5          (~ 2 CV / sqrt(m) for a Gamma budget, 0 Gaussian).

    Why intervals of several cycles: a spike frame is floor(U + X) of a continuous crossing time,
    so a single ISI of a few frames is a two-valued variable whose skewness is set by the fractional
    part of mu (+-0.3 to 0.7 in the bright bins of a scene, and 17 standard errors apart for a 1 %
    change of gain), not by the budget's law. Over m cycles the spread is sqrt(m) times the
    single-cycle one while the quantisation error stays that of the two end points, so at
    m mu ~ 16 frames the fractional-part pattern is mostly gone: for a threshold camera of CV 0.05
    on a 400-frame window of the held-out stripes, chi^2 of the bins with >= 3 frames per ISI
    is 2-31 on 6 bins where the single-ISI ``isi_skew`` gives 308-398
    (``tests/test_diagnosis.py -k interval_skew_sees``); the brightest bin (~2 frames per ISI)
    keeps a pattern of about -0.24. Measured on the 64 x 96 car scene, 400 frames, half the
    pixels, CV 0.043 with a 3 % gain pattern: shot vs threshold noise 2.5 standard errors apart
    (``isi_skew`` 1.6), a 0.3 % gain change 0.8 (1.1). A span of 32 frames removes more of the
    pattern at CV 0.03 but separates CV 0.05 less (3.9 vs 6.2 standard errors over 800 frames).

    Computed from each pixel's whole-frame (exact) sums c, S1, S2, S3 of its intervals' count, D,
    D^2 and D^3 (compiled: ``ssf_interval_moments`` in csrc/features.c, one walk over the window;
    the numpy reference gives the same bits): with a = c / S1, sum r^2 = a^2 S2 - c and
    sum r^3 = a^3 S3 - 3 a^2 S2 + 2 c (40 ms for a 400-frame 160 x 240 window; numpy 270 ms).

    Standard error: over the :func:`tile_groups` (as the other pooled statistics). Not part of
    :func:`summarize` (or the gap): a diagnosis computes it on the data no fit used, for twin
    tie-breaks (:func:`spikingsim.diagnosis.fit.twin_discrepancy`).

    Args:
        win: bool [T, H, W] spikes.  lum: [H, W] reference luminance.  mask: bool [H, W] pixels.
        edges: brightness bin edges (:func:`brightness_bins`).  span: frames per interval (> 0).
        feats: :func:`pixel_features` of ``win`` if already computed (each pixel's mean ISI
            s1 / k gives its lag).  moments: :func:`interval_moments` of ``win`` over a mask that
            includes ``mask`` (with the same span), if already computed.
    Returns:
        :class:`Stat` [n_bins] (NaN where a bin has < 30 intervals).
    """
    if win.ndim != 3 or lum.shape != win.shape[1:] or mask.shape != win.shape[1:]:
        raise ValueError(f"win/lum/mask: expected [T, H, W], [H, W], [H, W]; got {win.shape}, "
                         f"{lum.shape}, {mask.shape}")
    T, H, W = win.shape
    nb = edges.size - 1
    G = N_GROUPS
    if moments is None:  # (interval_moments checks the span)
        moments = interval_moments(win, mask, span, feats)
    cell = tile_groups(H, W) * nb + bin_index(lum.reshape(-1).astype(np.float64), edges)
    c, s1, s2, s3 = moments
    use = (c >= 5) & mask.reshape(-1)
    c, s1, s2, s3, g = c[use], s1[use], s2[use], s3[use], cell[use]
    # with a = c / S1 (r = a D - 1, a S1 = c): sum r^2 = a^2 S2 - c, sum r^3 = a^3 S3 - 3 a^2 S2 + 2 c
    a = c / s1
    a2 = a * a
    sums = np.stack([np.bincount(g, w, minlength=G * nb)
                     for w in (c, a2 * s2 - c, (a2 * a) * s3 - 3.0 * (a2 * s2) + 2.0 * c)])
    per = sums.reshape(3, G, nb)

    def skew(c, s2, s3):
        with np.errstate(invalid="ignore", divide="ignore"):
            v = s2 / c
            return np.where((c >= 30) & (v > 1e-12), (s3 / c) / np.maximum(v, 1e-12) ** 1.5, np.nan)
    tot = per.sum(1)
    labels = [f"G {edges[i]:.3g}-{edges[i + 1]:.3g}" for i in range(nb)]
    return Stat(skew(*tot), _group_se(skew(*per)), labels)


def _interval_moments_numpy(win: np.ndarray, lag: np.ndarray) -> tuple[np.ndarray, ...]:
    """The reference of ``ssf_interval_moments`` (csrc/features.c): per pixel (float64 [P] each)
    c, S1, S2, S3 -- the number of its ``lag``-cycle intervals D (overlapping, frames) and the sums
    of D, D^2, D^3 (whole frames: exact, so the same bits in any order); 0 where ``lag`` is 0."""
    P = lag.size
    p, t = spike_times(win)
    keep = lag[p] > 0
    p, t = p[keep], t[keep]
    out = [np.zeros(P) for _ in range(4)]
    lag_of = lag[p]
    for m in np.unique(lag_of):
        i = np.nonzero(lag_of[:-m] == m)[0] if m < p.size else np.zeros(0, np.int64)
        i = i[p[i + m] == p[i]]
        d = (t[i + m] - t[i]).astype(np.float64)
        for j, w in enumerate((None, d, d * d, d * d * d)):
            out[j] += np.bincount(p[i], w, minlength=P)
    return tuple(out)


def _interval_moments_compiled(win: np.ndarray, lag: np.ndarray) -> tuple[np.ndarray, ...]:
    """:func:`_interval_moments_numpy` by the compiled library (same bits)."""
    x = _byte_frames(win)
    T, P = x.shape
    out = np.zeros((4, P), dtype=np.float64)
    lag = np.ascontiguousarray(lag, dtype=np.int64)
    if T and P and _FEATURES_LIB.ssf_interval_moments(x.ctypes.data, T, P, x.strides[0], lag.ctypes.data,
                                                      INTERVAL_MAX_LAG, out.ctypes.data) != 0:
        raise MemoryError("interval_skew: the compiled library could not allocate its scratch memory")
    return tuple(out)


# -------------------------------------------------------------------------------------------
# distances, floors, gap
# -------------------------------------------------------------------------------------------

def zscores(a: Stat, b: Stat) -> np.ndarray:
    """Standardised differences (a - b) / sqrt(se_a^2 + se_b^2); NaN where either is undefined."""
    se = np.sqrt(a.se ** 2 + b.se ** 2)
    se = np.maximum(se, 1e-4 * np.maximum(np.abs(a.value), np.abs(b.value)) + 1e-12)
    with np.errstate(invalid="ignore"):
        return (a.value - b.value) / se


def distance(a: Stat, b: Stat) -> float:
    """RMS standardised difference over the elements defined in both (0 if none is)."""
    z = zscores(a, b)
    z = z[np.isfinite(z)]
    return float(np.sqrt(np.mean(z * z))) if z.size else 0.0


def distances(sa: dict[str, Stat], sb: dict[str, Stat]) -> dict[str, float]:
    return {k: distance(sa[k], sb[k]) for k in STATISTICS if k in sa and k in sb}


def noise_floor(sims: list[dict[str, Stat]], minimum: float = 0.5) -> dict[str, float]:
    """Per-statistic mean distance over all pairs of independent-seed simulation summaries.

    Args:
        sims: >= 2 summaries of one camera with different seeds.
        minimum: lower clip (a lucky small floor must not blow the gap up).
    Raises:
        ValueError: fewer than 2 summaries.
    """
    if len(sims) < 2:
        raise ValueError(f"sims: need >= 2 independent simulations for a noise floor, got {len(sims)}")
    pairs = [(i, j) for i in range(len(sims)) for j in range(i + 1, len(sims))]
    fl = {}
    for k in STATISTICS:
        ds = [distance(sims[i][k], sims[j][k]) for i, j in pairs if k in sims[i] and k in sims[j]]
        fl[k] = max(float(np.mean(ds)) if ds else 1.0, minimum)
    return fl


def gap(real: dict[str, Stat], sim: dict[str, Stat], floor: dict[str, float]) -> tuple[float, dict[str, float]]:
    """(gap, per-statistic normalised distances): sum_s d_s(real, sim) / floor_s."""
    d = distances(real, sim)
    per = {k: d[k] / floor[k] for k in d}
    return float(sum(per.values())), per


def pair_gaps(sims: list[dict[str, Stat]], floor: dict[str, float]) -> list[float]:
    """The gap between each pair of same-camera simulations (its spread is the gap's noise)."""
    return [gap(sims[i], sims[j], floor)[0] for i in range(len(sims)) for j in range(i + 1, len(sims))]
