"""Similarity metrics between spike streams: the paper's M1 and M2, and ISI statistics.

The SpikingSIM paper (Sec. IV-A) calls two streams similar when they have 1) similar per-pixel
firing frequencies and 2) similar distributions of spike intervals. Eq. 9 (M1) and Eq. 10 (M2)
measure only the first: both are functions of the per-pixel firing rate n/N alone. The ISI
functions here measure the second, which is where simulators really differ (a real Vidar pixel
fires very regularly; a Bernoulli rate code or the paper's dark-spike noise does not).

Conventions (all functions):

- Spikes are ``torch.bool`` or an integer dtype holding only 0/1 (numpy arrays are accepted too),
  laid out ``[..., T, H, W]`` or ``[..., T, 1, H, W]`` (time before channel). In an input with
  four or more dims a size-1 axis at position -3 is read as that channel axis, so a
  ``[B, 1, H, W]`` input means one recording of B frames, not B one-frame recordings.
- T counts readout frames (Tr = 25 µs; 1 ms = 40 frames); rates are in spikes per frame, ISIs in
  frames.
- ``real`` and ``sim`` must agree in leading and spatial dims; their T may differ (the metrics are
  functions of rates and interval distributions, both normalised by length).
- M1 and M2 are computed per recording: for ``[T, H, W]`` inputs they return Python numbers, for
  ``[..., T, H, W]`` a float64 tensor of shape ``[...]`` on the input's device.
- ISI statistics pool every pixel of every leading item (a batch of recordings of one camera is
  one population of pixels) and return Python numbers and JSON-ready dicts.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from spikingsim.checks import check_int

__all__ = [
    "firing_rate",
    "m1",
    "m1_details",
    "m1_from_rates",
    "m2",
    "m2_from_rates",
    "isi_intervals",
    "isi_histogram",
    "isi_cv",
    "isi_cv_per_pixel",
    "isi_median_per_pixel",
    "isi_wasserstein",
    "isi_stats_by_brightness",
    "isi_w1_by_brightness",
    "short_isi_fraction",
    "short_isi_excess",
]

_ZERO_RATE_MODES = ("exclude", "count_match")


# --------------------------------------------------------------------------------------------
# input checks (shared with spikingsim.analysis.reconstruct)
# --------------------------------------------------------------------------------------------

def _as_tensor(x, name: str) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x
    if isinstance(x, np.ndarray):
        # from_numpy shares memory; it refuses negative strides and warns on read-only arrays
        # (e.g. np.load with mmap_mode="r"), so those are copied.
        if not x.flags.writeable or any(st < 0 for st in x.strides):
            x = np.array(x)
        return torch.from_numpy(x)
    raise ValueError(f"{name} must be a torch.Tensor or numpy.ndarray, got {type(x).__name__}")


def _check_spikes(x, name: str = "spikes") -> torch.Tensor:
    """Return ``x`` as a bool/uint8 tensor ``[..., T, H, W]`` (channel axis squeezed), checked.

    Raises:
        ValueError: not a tensor/array, fewer than 3 dims, an empty axis, a float dtype, or
            integer values other than 0 and 1.
    """
    x = _as_tensor(x, name)
    if x.ndim >= 4 and x.shape[-3] == 1:
        x = x.squeeze(-3)
    if x.ndim < 3:
        raise ValueError(
            f"{name} must have shape [..., T, H, W] or [..., T, 1, H, W], got shape {tuple(x.shape)}"
        )
    if any(s == 0 for s in x.shape):
        raise ValueError(f"{name} must not have an empty axis, got shape {tuple(x.shape)}")
    if x.dtype == torch.bool:
        return x
    if x.dtype.is_floating_point or x.dtype.is_complex:
        raise ValueError(f"{name} must be torch.bool or an integer dtype holding 0/1, got {x.dtype}")
    d = _dense(x)
    lo, hi = (0, int(d.max())) if x.dtype == torch.uint8 else (int(d.min()), int(d.max()))
    if lo < 0 or hi > 1:
        raise ValueError(f"{name} must hold only 0 and 1, got values in [{lo}, {hi}]")
    return x if x.dtype == torch.uint8 else x.to(torch.uint8)


def _dense(x: torch.Tensor) -> torch.Tensor:
    """``x`` permuted (a view) so its dims run in memory order, for full reductions.

    A full reduction over a permuted view (e.g. an H x W x T recording seen as [T, H, W]) is
    ~10-100x slower in torch than over the same memory walked in order.
    """
    return x.permute(sorted(range(x.ndim), key=lambda d: -x.stride(d)))


def _check_pair(real, sim) -> tuple[torch.Tensor, torch.Tensor]:
    real = _check_spikes(real, "real")
    sim = _check_spikes(sim, "sim")
    if real.shape[:-3] != sim.shape[:-3] or real.shape[-2:] != sim.shape[-2:]:
        raise ValueError(
            "sim must match real in leading and spatial dims ([..., T, H, W], T may differ), "
            f"got real {tuple(real.shape)} and sim {tuple(sim.shape)}"
        )
    if real.device != sim.device:
        raise ValueError(f"sim must be on real's device ({real.device}), got {sim.device}")
    return real, sim


def _spike_counts(x: torch.Tensor) -> torch.Tensor:
    """Spikes per pixel, int32 ``[..., H, W]``; ``x`` checked bool/uint8 ``[..., T, H, W]``."""
    # Summing uint8 into int32 is ~5x faster on CPU than summing bool (which goes through int64).
    u8 = x.view(torch.uint8) if x.dtype == torch.bool else x
    return u8.sum(dim=-3, dtype=torch.int32)


def _float_dtype(device: torch.device) -> torch.dtype:
    # MPS has no float64; everywhere else metrics accumulate in float64.
    return torch.float32 if device.type == "mps" else torch.float64


def _scalar_or_tensor(x: torch.Tensor):
    """A 0-d result becomes a Python number; a batched one stays a tensor on its device."""
    return x.item() if x.ndim == 0 else x


def _check_rates(r, name: str) -> torch.Tensor:
    r = _as_tensor(r, name)
    if not r.dtype.is_floating_point:
        r = r.to(torch.float64)
    if r.ndim < 2:
        raise ValueError(f"{name} must have shape [..., H, W], got shape {tuple(r.shape)}")
    if bool(torch.isnan(r).any()) or bool(((r < 0) | (r > 1)).any()):
        raise ValueError(
            f"{name} must be firing rates in [0, 1] spikes/frame without NaN, got values in "
            f"[{float(r.min())}, {float(r.max())}]"
        )
    return r


# --------------------------------------------------------------------------------------------
# firing rate, M1 (Eq. 9), M2 (Eq. 10)
# --------------------------------------------------------------------------------------------

def firing_rate(spikes, *, dtype: torch.dtype | None = None) -> torch.Tensor:
    """Per-pixel firing rate f_p = n / N in spikes per readout frame (the paper's f_p, TFW).

    Args:
        spikes: bool/uint8 ``[..., T, H, W]`` or ``[..., T, 1, H, W]``.
        dtype: floating dtype of the result (default float64; float32 on MPS).

    Returns:
        ``[..., H, W]`` tensor of rates in [0, 1] spikes/frame, on the input's device.

    Raises:
        ValueError: spikes not bool/0-1 integers, or not at least 3-D.

    Example:
        >>> s = torch.zeros(10, 2, 3, dtype=torch.bool); s[::5, 0, 0] = True
        >>> firing_rate(s)[0, 0].item()
        0.2
    """
    x = _check_spikes(spikes, "spikes")
    return _rate(x, dtype)


def _rate(x: torch.Tensor, dtype: torch.dtype | None = None) -> torch.Tensor:
    return _spike_counts(x).to(dtype or _float_dtype(x.device)) / x.shape[-3]


def m1_from_rates(rate_real, rate_sim, *, zero_rate: str = "exclude", clip: bool = False) -> dict:
    """Eq. 9 from per-pixel rates; see :func:`m1_details` for the definition and the dict.

    Args:
        rate_real, rate_sim: float ``[..., H, W]`` rates in [0, 1] spikes/frame, same shape.
        zero_rate, clip: as in :func:`m1_details`.

    Raises:
        ValueError: shapes differ, rates outside [0, 1] or NaN, unknown ``zero_rate``.

    Example:
        >>> m1_from_rates(torch.tensor([[0.2, 0.4]]), torch.tensor([[0.1, 0.4]]))["M1"]
        0.75
    """
    fr = _check_rates(rate_real, "rate_real")
    fs = _check_rates(rate_sim, "rate_sim")
    if fr.shape != fs.shape:
        raise ValueError(f"rate_sim must have rate_real's shape {tuple(fr.shape)}, got {tuple(fs.shape)}")
    if zero_rate not in _ZERO_RATE_MODES:
        raise ValueError(f"zero_rate must be one of {_ZERO_RATE_MODES}, got {zero_rate!r}")
    if fs.device != fr.device:
        raise ValueError(f"rate_sim must be on rate_real's device ({fr.device}), got {fs.device}")
    dt = _float_dtype(fr.device)
    fr, fs = fr.to(dt), fs.to(dt)
    zero = fr == 0
    # Eq. 9 per pixel; zero-rate pixels are filled below (the paper divides by f_p(S) there).
    score = 1.0 - (fr - fs).abs() / torch.where(zero, torch.ones_like(fr), fr)
    if clip:
        score = score.clamp(min=0.0)
    if zero_rate == "exclude":
        score = torch.where(zero, torch.full_like(score, float("nan")), score)
        used = ~zero
    else:  # count_match: a dark real pixel scores 1 when the simulated one is dark too
        score = torch.where(zero, (fs == 0).to(dt), score)
        used = torch.ones_like(zero)
    n_used = used.flatten(-2).sum(-1)
    total = torch.where(used, score, torch.zeros_like(score)).flatten(-2).sum(-1)
    value = total / n_used.to(dt)  # 0/0 -> NaN when every pixel was excluded
    return {
        "M1": _scalar_or_tensor(value),
        "n_pixels": _scalar_or_tensor(n_used),
        "n_excluded": _scalar_or_tensor(zero.flatten(-2).sum(-1) if zero_rate == "exclude"
                                        else torch.zeros_like(n_used)),
        "n_negative": _scalar_or_tensor(((score < 0) & used).flatten(-2).sum(-1)),
        "per_pixel": score,
    }


def m1_details(real, sim, *, zero_rate: str = "exclude", clip: bool = False) -> dict:
    """Eq. 9 (firing-rate similarity) with the bookkeeping of how each pixel was treated.

    ``M1 = mean over pixels p of 1 - |f_p(S) - f_p(Ŝ)| / f_p(S)`` with ``f_p = n/N`` (S = real,
    Ŝ = simulated). 1 means identical rates.

    The paper is silent on pixels with ``f_p(S) = 0`` (Eq. 9 divides by zero there):

    - ``zero_rate="exclude"`` (default): they are left out of the mean; ``n_excluded`` says how
      many. If every pixel is excluded, M1 is NaN.
    - ``zero_rate="count_match"``: they stay in and score 1 if the simulated pixel is also silent,
      else 0.

    A pixel's score is negative when ``f_p(Ŝ) > 2 f_p(S)`` (e.g. a dark real pixel that the
    simulator lights up). Eq. 9 has no clip, and the paper's "M1 in [0, 1]" holds only for the
    mean in practice, so by default scores are NOT clipped; ``n_negative`` counts them, and
    ``clip=True`` clips each pixel's score at 0 before averaging.

    Args:
        real, sim: spikes bool/uint8 ``[..., T, H, W]`` (or ``[..., T, 1, H, W]``); T may differ.
        zero_rate: ``"exclude"`` or ``"count_match"``.
        clip: clip per-pixel scores to ``>= 0``.

    Returns:
        dict with ``"M1"`` (float, or float64 tensor ``[...]`` for batched input),
        ``"n_pixels"`` (pixels in the mean), ``"n_excluded"``, ``"n_negative"`` (ints or int64
        tensors ``[...]``) and ``"per_pixel"`` (float64 ``[..., H, W]`` scores, NaN where
        excluded).

    Raises:
        ValueError: bad spikes, mismatched shapes/devices, unknown ``zero_rate``.

    Example:
        >>> real = torch.zeros(4, 1, 3, dtype=torch.bool); real[:2, 0, 0] = True; real[0, 0, 1] = True
        >>> sim = torch.zeros(4, 1, 3, dtype=torch.bool); sim[0, 0, 0] = True; sim[:2, 0, 1] = True
        >>> d = m1_details(real, sim)   # pixel 0: 1-|.5-.25|/.5 = .5; pixel 1: 1-|.25-.5|/.25 = 0
        >>> d["M1"], d["n_excluded"]
        (0.25, 1)
    """
    real, sim = _check_pair(real, sim)
    return m1_from_rates(_rate(real), _rate(sim), zero_rate=zero_rate, clip=clip)


def m1(real, sim, *, zero_rate: str = "exclude", clip: bool = False):
    """Eq. 9 firing-rate similarity M1 (1 = identical rates); details in :func:`m1_details`.

    Args:
        real, sim: spikes bool/uint8 ``[..., T, H, W]`` (or ``[..., T, 1, H, W]``); T may differ.
        zero_rate: treatment of pixels whose real rate is 0: ``"exclude"`` (default) or
            ``"count_match"``.
        clip: clip per-pixel scores at 0 (default False: Eq. 9 as written can go negative).

    Returns:
        float for ``[T, H, W]`` inputs; float64 tensor ``[...]`` for batched inputs.

    Raises:
        ValueError: bad spikes, mismatched shapes/devices, unknown ``zero_rate``.

    Example:
        >>> s = torch.zeros(8, 2, 2, dtype=torch.bool); s[::2] = True
        >>> m1(s, s)
        1.0
    """
    return m1_details(real, sim, zero_rate=zero_rate, clip=clip)["M1"]


def m2_from_rates(rate_real, rate_sim, *, eps: float) -> dict:
    """Eq. 10 from per-pixel firing probabilities; see :func:`m2` for the definition.

    Only exact zeros and ones of ``rate_sim`` that would make a term infinite are replaced (by
    ``eps`` and ``1 - eps``); every finite term is the exact KL divergence.

    Args:
        rate_real, rate_sim: float ``[..., H, W]`` probabilities in [0, 1], same shape.
        eps: replacement for an impossible simulated probability, ``0 < eps <= 0.5``.

    Returns:
        dict as :func:`m2`.

    Raises:
        ValueError: shapes differ, values outside [0, 1] or NaN, ``eps`` out of range.

    Example:
        >>> m2_from_rates(torch.tensor([[0.5]]), torch.tensor([[0.5]]), eps=0.01)["sum"]
        0.0
    """
    p = _check_rates(rate_real, "rate_real")
    q = _check_rates(rate_sim, "rate_sim")
    if p.shape != q.shape:
        raise ValueError(f"rate_sim must have rate_real's shape {tuple(p.shape)}, got {tuple(q.shape)}")
    if not (isinstance(eps, (int, float)) and math.isfinite(eps) and 0.0 < eps <= 0.5):
        raise ValueError(f"eps must be a number in (0, 0.5], got {eps!r}")
    if q.device != p.device:
        raise ValueError(f"rate_sim must be on rate_real's device ({p.device}), got {q.device}")
    dt = _float_dtype(p.device)
    p, q = p.to(dt), q.to(dt)
    fix_lo = (q == 0) & (p > 0)  # KL would be +inf: sim says "never", real fired
    fix_hi = (q == 1) & (p < 1)  # KL would be +inf: sim says "always", real was silent sometimes
    q = torch.where(fix_lo, torch.full_like(q, eps), q)
    q = torch.where(fix_hi, torch.full_like(q, 1.0 - eps), q)
    zero = torch.zeros_like(p)
    # 0 * log 0 = 0: a term with zero weight contributes nothing (torch.where also hides the NaN
    # its unselected branch may hold).
    t1 = torch.where(p > 0, p * torch.log2(p / q), zero)
    t0 = torch.where(p < 1, (1 - p) * torch.log2((1 - p) / (1 - q)), zero)
    kl = t1 + t0
    total = kl.flatten(-2).sum(-1)
    n_pix = p.shape[-2] * p.shape[-1]
    return {
        "sum": _scalar_or_tensor(total),
        "per_pixel": _scalar_or_tensor(total / n_pix),
        "n_regularised": _scalar_or_tensor((fix_lo | fix_hi).flatten(-2).sum(-1)),
        "eps": float(eps),
        "map": kl,
    }


def m2(real, sim, *, eps: float | None = None) -> dict:
    """Eq. 10: KL divergence (bits) of per-pixel Bernoulli firing probabilities, real || sim.

    Each pixel is modelled as firing in a frame with probability ``P(S_p = 1) = f_p = n/N``;
    ``M2 = sum_p sum_{i=0,1} P(S_p=i) log2(P(S_p=i) / P(Ŝ_p=i))``. The paper reports the sum
    over pixels, which grows with resolution, so the per-pixel mean (sum / M) is reported too.

    Probabilities 0 and 1 (the paper is silent): terms with ``P(S_p = i) = 0`` contribute 0
    (``0 log 0 = 0``). A simulated probability of exactly 0 where the real pixel fired (or of 1
    where it did not) would make the divergence infinite; such a simulated probability is replaced
    by ``eps`` (or ``1 - eps``). Default ``eps = 1 / (2 N_sim)``, half a spike in the simulated
    window: observing 0 spikes in N frames bounds the probability near 1/N, not at 0, and
    (0 + 1/2) / (N + 1) ≈ 1/(2N) is the Jeffreys (Beta(1/2, 1/2)) estimate of a probability seen
    0 times in N trials. Any observed nonzero rate is ≥ 1/N > eps, so no finite term is altered,
    and a pixel that is silent (or saturated) in both streams scores exactly 0.

    Args:
        real, sim: spikes bool/uint8 ``[..., T, H, W]`` (or ``[..., T, 1, H, W]``); T may differ.
        eps: replacement probability for impossible simulated values, in (0, 0.5];
            default ``1 / (2 * T_sim)``.

    Returns:
        dict: ``"sum"`` (bits, summed over pixels: the paper's number), ``"per_pixel"`` (bits per
        pixel, sum / (H W)), ``"n_regularised"`` (pixels whose sim probability was replaced),
        ``"eps"`` (float) and ``"map"`` (float64 ``[..., H, W]`` per-pixel divergence). Scalars
        are Python numbers for ``[T, H, W]`` inputs, tensors ``[...]`` for batched ones.

    Raises:
        ValueError: bad spikes, mismatched shapes/devices, ``eps`` out of range.

    Example:
        >>> real = torch.zeros(4, 1, 1, dtype=torch.bool); real[:2] = True   # p = 1/2
        >>> sim = torch.zeros(4, 1, 1, dtype=torch.bool); sim[0] = True      # q = 1/4
        >>> round(m2(real, sim)["sum"], 6)  # .5 log2(.5/.25) + .5 log2(.5/.75)
        0.207519
    """
    real, sim = _check_pair(real, sim)
    if eps is None:
        eps = 1.0 / (2 * sim.shape[-3])
    return m2_from_rates(_rate(real), _rate(sim), eps=eps)


# --------------------------------------------------------------------------------------------
# inter-spike intervals
# --------------------------------------------------------------------------------------------

class _Trains(NamedTuple):
    """Every spike of a stream in one flat list, grouped by pixel, time-sorted within a pixel."""

    # times, pixel and gaps are int32 when P * T < 2**31 (~25 % faster on CPU), else int64.
    times: torch.Tensor   # [S]: frame of each spike
    pixel: torch.Tensor   # [S]: index into the flattened [..., H, W] of each spike's pixel
    counts: torch.Tensor  # int64 [P]: spikes per pixel
    first: torch.Tensor   # int64 [P]: index in `times` of each pixel's first spike
    gaps: torch.Tensor    # [S-1]: times[i+1] - times[i] inside a pixel, 0 across pixels
    T: int
    shape: tuple          # pixel shape (..., H, W)

    @property
    def n_intervals(self) -> torch.Tensor:
        return (self.counts - 1).clamp(min=0)


def _trains(x: torch.Tensor) -> _Trains:
    """Flat spike list of checked spikes ``[..., T, H, W]``; no loop, no sort."""
    T = x.shape[-3]
    shape = (*x.shape[:-3], *x.shape[-2:])
    P = math.prod(shape)
    # [..., H, W, T] makes each pixel's train contiguous, so nonzero() returns spikes grouped by
    # pixel and in time order without sorting. For a recording read from an H x W x T array this
    # movedim undoes a view and contiguous() copies nothing.
    flat = torch.nonzero(x.movedim(-3, -1).contiguous().view(-1)).squeeze(1)
    if P * T < 2**31:
        flat = flat.to(torch.int32)
    pixel = torch.div(flat, T, rounding_mode="floor")
    times = flat - pixel * T
    counts = torch.bincount(pixel, minlength=P)
    first = counts.cumsum(0) - counts
    gaps = times[1:] - times[:-1]
    # The entry after a pixel's last spike would pair it with the next pixel's first: not an ISI.
    last = first + counts - 1
    gaps[last[(counts > 0) & (last < gaps.numel())]] = 0
    return _Trains(times, pixel, counts, first, gaps, T, shape)


def _intervals(tr: _Trains) -> tuple[torch.Tensor, torch.Tensor]:
    """(ISIs int64 [K], pixel int64 [K]), grouped by pixel, time order within a pixel."""
    iv = tr.gaps[tr.gaps > 0].to(torch.int64)
    # Pixel p owns counts[p] - 1 consecutive ISIs: cheaper than a second masked select.
    P = tr.counts.numel()
    pix = torch.repeat_interleave(torch.arange(P, device=iv.device), tr.n_intervals,
                                  output_size=iv.numel())
    return iv, pix


def isi_intervals(spikes) -> tuple[torch.Tensor, torch.Tensor]:
    """All complete inter-spike intervals, with the pixel each belongs to.

    An interval is the gap in frames between two consecutive spikes of one pixel (>= 1, since a
    pixel fires at most once per frame). The censored stretches before a pixel's first and after
    its last spike are not intervals and are left out.

    Args:
        spikes: bool/uint8 ``[..., T, H, W]`` or ``[..., T, 1, H, W]``.

    Returns:
        ``(intervals, pixel_index)``: int64 ``[K]`` each, on the input's device. ``pixel_index``
        indexes the flattened ``[..., H, W]`` (``b * H * W + h * W + w`` for ``[B, T, H, W]``);
        entries are grouped by pixel, in time order within a pixel.

    Raises:
        ValueError: bad spikes.

    Example:
        >>> s = torch.zeros(10, 1, 2, dtype=torch.bool); s[[1, 4, 9], 0, 1] = True
        >>> isi_intervals(s)
        (tensor([3, 5]), tensor([1, 1]))
    """
    return _intervals(_trains(_check_spikes(spikes, "spikes")))


def _interval_counts(x, name: str) -> torch.Tensor:
    """Counts of ISIs by length (index = frames, slot 0 empty) from spikes or a 1-D ISI list."""
    t = _as_tensor(x, name)
    if t.ndim == 1:
        if t.dtype.is_floating_point or t.dtype.is_complex or t.dtype == torch.bool:
            raise ValueError(f"{name} as an interval list must be integer frames, got {t.dtype}")
        if t.numel() and int(t.min()) < 1:
            raise ValueError(f"{name} intervals must be >= 1 frame, got minimum {int(t.min())}")
        return torch.bincount(t.to(torch.int64), minlength=1)
    tr = _trains(_check_spikes(t, name))
    c = torch.bincount(tr.gaps, minlength=1)  # [V] int64
    c[0] = 0  # gap 0 marks a pixel boundary, not an interval
    return c


def isi_histogram(intervals, *, max_interval: int | None = None, edges=None,
                  density: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Histogram of ISIs (frames).

    Default bins are one frame wide and centred on the integers 1..max_interval (edges at
    0.5, 1.5, ...), so bin k-1 counts intervals of exactly k frames. With ``edges`` (increasing,
    frames) the bins are ``[edges[i], edges[i+1])``, the last one closed. Intervals outside the
    bins are not counted (``density`` normalises over those inside).

    Args:
        intervals: int ``[K]`` ISIs from :func:`isi_intervals`, or spikes ``[..., T, H, W]``.
        max_interval: largest unit bin (default: the largest interval, at least 1).
        edges: optional 1-D increasing bin edges in frames (overrides ``max_interval``).
        density: return fractions summing to 1 (all zeros if no interval falls in a bin).

    Returns:
        ``(hist, edges)``: int64 counts (float64 fractions with ``density``) ``[n_bins]`` and
        float64 edges ``[n_bins + 1]``, on the input's device.

    Raises:
        ValueError: bad intervals, ``max_interval < 1``, edges not 1-D increasing.

    Example:
        >>> isi_histogram(torch.tensor([2, 2, 3]))
        (tensor([0, 2, 1]), tensor([0.5000, 1.5000, 2.5000, 3.5000], dtype=torch.float64))
    """
    by_len = _interval_counts(intervals, "intervals")  # [V], by_len[k] = #ISIs of k frames
    dev = by_len.device
    if edges is None:
        if max_interval is None:
            nz = torch.nonzero(by_len)
            max_interval = max(int(nz[-1]) if nz.numel() else 1, 1)
        m = check_int(max_interval, "max_interval", 1)
        hist = torch.zeros(m, dtype=torch.int64, device=dev)
        k = min(m, by_len.numel() - 1)
        hist[:k] = by_len[1:k + 1]
        e = torch.arange(m + 1, dtype=torch.float64, device=dev) + 0.5
    else:
        e = torch.as_tensor(edges, dtype=torch.float64, device=dev)
        if (e.ndim != 1 or e.numel() < 2 or bool(torch.isnan(e).any())
                or not bool((e[1:] > e[:-1]).all())):
            raise ValueError(f"edges must be a 1-D strictly increasing sequence of >= 2 numbers, "
                             f"got {edges!r}")
        v = torch.arange(by_len.numel(), dtype=torch.float64, device=dev)
        inside = (v >= e[0]) & (v <= e[-1]) & (by_len > 0)
        b = (torch.bucketize(v[inside], e, right=True) - 1).clamp(max=e.numel() - 2)
        hist = torch.zeros(e.numel() - 1, dtype=torch.int64, device=dev).index_add_(0, b, by_len[inside])
    if density:
        n = int(hist.sum())
        hist = hist.to(torch.float64) / n if n else hist.to(torch.float64)
    return hist, e


def _moments(tr: _Trains) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-pixel ISI count, sum and sum of squares (int64 [P]), by segment sums: no scatter."""
    n = tr.n_intervals
    S = tr.times.numel()
    if S == 0:
        z = torch.zeros_like(n)
        return n, z, z.clone()
    has = tr.counts > 0
    lo = tr.first.clamp(max=S - 1)
    hi = (tr.first + tr.counts - 1).clamp(min=0, max=S - 1)
    zero = torch.zeros_like(n)
    # A pixel's ISIs telescope: their sum is its last spike time minus its first.
    s1 = torch.where(has, (tr.times[hi] - tr.times[lo]).to(torch.int64), zero)
    g = tr.gaps.to(torch.int64)  # squares overflow int32 beyond 46340 frames
    c2 = torch.cat([g.new_zeros(1), (g * g).cumsum(0)])  # [S]
    s2 = torch.where(has, c2[hi] - c2[lo], zero)
    return n, s1, s2


def _cv_from_moments(n, s1, s2, min_intervals: int) -> torch.Tensor:
    dt = _float_dtype(n.device)
    nf = n.to(dt).clamp(min=1)
    mean = s1.to(dt) / nf
    var = (s2.to(dt) / nf - mean * mean).clamp(min=0)  # population variance (ddof = 0)
    cv = var.sqrt() / mean.clamp(min=1)
    return torch.where(n >= min_intervals, cv, torch.full_like(cv, float("nan")))


def _check_min_intervals(min_intervals) -> int:
    return check_int(min_intervals, "min_intervals", 2)


def isi_cv_per_pixel(spikes, *, min_intervals: int = 2) -> torch.Tensor:
    """Coefficient of variation (std / mean, population std) of each pixel's ISIs.

    A perfectly regular pixel has CV 0 (a quantised IF pixel whose period lies between k and k+1
    frames alternates k and k+1: CV <= 0.5 / k); a Bernoulli (geometric-ISI) pixel firing with
    probability p per frame has CV sqrt(1 - p).

    Args:
        spikes: bool/uint8 ``[..., T, H, W]`` or ``[..., T, 1, H, W]``.
        min_intervals: pixels with fewer complete intervals get NaN (>= 2).

    Returns:
        float64 ``[..., H, W]`` on the input's device (NaN where too few intervals).

    Raises:
        ValueError: bad spikes or ``min_intervals``.

    Example:
        >>> s = torch.zeros(20, 1, 1, dtype=torch.bool); s[::4] = True
        >>> isi_cv_per_pixel(s)[0, 0].item()
        0.0
    """
    x = _check_spikes(spikes, "spikes")
    min_intervals = _check_min_intervals(min_intervals)
    tr = _trains(x)
    return _cv_from_moments(*_moments(tr), min_intervals).view(tr.shape)


def _check_mask(mask, shape: tuple, name: str = "mask") -> torch.Tensor:
    m = _as_tensor(mask, name)
    if m.dtype != torch.bool:
        raise ValueError(f"{name} must be a bool tensor, got {m.dtype}")
    try:
        return torch.broadcast_to(m, shape).reshape(-1)
    except RuntimeError:
        raise ValueError(f"{name} must broadcast to {shape}, got shape {tuple(m.shape)}") from None


def isi_cv(spikes, *, mask=None, min_intervals: int = 2, pooled: bool = False) -> float:
    """ISI coefficient of variation of a stream: the mean of per-pixel CVs (default) or pooled.

    The per-pixel mean measures regularity; the pooled CV (std / mean of all intervals together)
    also grows with the spread of rates across pixels, so use it only within a narrow rate bin.

    Args:
        spikes: bool/uint8 ``[..., T, H, W]`` or ``[..., T, 1, H, W]``.
        mask: optional bool ``[H, W]`` (or broadcastable to ``[..., H, W]``) of pixels to use.
        min_intervals: pixels with fewer intervals are left out (>= 2).
        pooled: pool all intervals of the selected pixels instead of averaging per-pixel CVs.

    Returns:
        float (NaN if no selected pixel has ``min_intervals`` intervals).

    Raises:
        ValueError: bad spikes, mask or ``min_intervals``.

    Example:
        >>> s = torch.zeros(20, 1, 1, dtype=torch.bool); s[::4] = True
        >>> isi_cv(s)
        0.0
    """
    x = _check_spikes(spikes, "spikes")
    min_intervals = _check_min_intervals(min_intervals)
    tr = _trains(x)
    n, s1, s2 = _moments(tr)
    sel = n >= min_intervals
    if mask is not None:
        sel &= _check_mask(mask, tr.shape).to(sel.device)
    if not bool(sel.any()):
        return float("nan")
    if not pooled:
        return float(_cv_from_moments(n, s1, s2, min_intervals)[sel].mean())
    dt = _float_dtype(x.device)
    N, S1, S2 = (v[sel].sum().to(dt) for v in (n, s1, s2))
    mean = S1 / N
    return float((S2 / N - mean * mean).clamp(min=0).sqrt() / mean)


def _median(tr: _Trains) -> torch.Tensor:
    """Median ISI per pixel (float [P]; NaN without intervals), by one sort of the gap list."""
    P = math.prod(tr.shape)
    n = tr.n_intervals
    dt = _float_dtype(tr.counts.device)
    K = tr.gaps.numel()
    if int(n.sum()) == 0:
        return torch.full((P,), float("nan"), dtype=dt, device=tr.counts.device)
    # Sort key pixel * T + gap keeps the pixel-major grouping (gaps are < T) and sorts each
    # pixel's ISIs; the pixel-boundary entry (gap 0) gets T - 1 so it sorts after the pixel's
    # ISIs. Pixel p's sorted ISIs then sit at first[p] .. first[p] + n[p] - 1.
    base = tr.pixel[:-1] * tr.T
    key = base + torch.where(tr.gaps > 0, tr.gaps, torch.full_like(tr.gaps, tr.T - 1))
    if key.device.type == "cpu":
        # numpy's sort is ~10x faster than torch.sort on CPU for this nearly sorted input.
        vals = torch.from_numpy(np.sort(key.numpy())) - base
    else:
        vals = torch.sort(key).values - base
    lo = vals[(tr.first + (n - 1).clamp(min=0) // 2).clamp(max=K - 1)]
    hi = vals[(tr.first + n // 2).clamp(max=K - 1)]
    med = (lo.to(dt) + hi.to(dt)) / 2
    return torch.where(n > 0, med, torch.full_like(med, float("nan")))


def isi_median_per_pixel(spikes) -> torch.Tensor:
    """Median ISI (frames) of each pixel; the mean of the two middle values for an even count.

    Args:
        spikes: bool/uint8 ``[..., T, H, W]`` or ``[..., T, 1, H, W]``.

    Returns:
        float64 ``[..., H, W]`` on the input's device; NaN where a pixel has no interval.

    Raises:
        ValueError: bad spikes.

    Example:
        >>> s = torch.zeros(12, 1, 1, dtype=torch.bool); s[[0, 2, 5, 11]] = True  # ISIs 2, 3, 6
        >>> isi_median_per_pixel(s)[0, 0].item()
        3.0
    """
    tr = _trains(_check_spikes(spikes, "spikes"))
    return _median(tr).view(tr.shape)


def _w1_integer(ca: torch.Tensor, cb: torch.Tensor) -> torch.Tensor:
    """Exact 1-Wasserstein distance between integer-valued samples given as counts [..., V].

    For distributions on the integers W1 = sum_k |F_a(k) - F_b(k)| (unit spacing), the same
    number scipy.stats.wasserstein_distance gives for the raw samples. NaN where either is empty.
    """
    dt = _float_dtype(ca.device)
    na, nb = ca.sum(-1, keepdim=True).to(dt), cb.sum(-1, keepdim=True).to(dt)
    Fa = ca.to(dt).cumsum(-1) / na.clamp(min=1)
    Fb = cb.to(dt).cumsum(-1) / nb.clamp(min=1)
    w = (Fa - Fb).abs().sum(-1)
    return torch.where((na[..., 0] > 0) & (nb[..., 0] > 0), w, torch.full_like(w, float("nan")))


def isi_wasserstein(real, sim) -> float:
    """1-Wasserstein (earth mover's) distance between two ISI distributions, in frames.

    The ISIs of every pixel are pooled (use :func:`isi_w1_by_brightness` to compare like with
    like). Exact for integer intervals; equals ``scipy.stats.wasserstein_distance`` on the same
    samples.

    Args:
        real, sim: spikes ``[..., T, H, W]`` / ``[..., T, 1, H, W]``, or 1-D int interval lists
            (e.g. ``isi_intervals(x)[0]``).

    Returns:
        float distance in frames (NaN if either side has no interval).

    Raises:
        ValueError: bad spikes or interval lists, or the two on different devices.

    Example:
        >>> isi_wasserstein(torch.tensor([4, 4]), torch.tensor([4, 6]))
        1.0
    """
    a = _interval_counts(real, "real")
    b = _interval_counts(sim, "sim")
    if a.device != b.device:
        raise ValueError(f"sim must be on real's device ({a.device}), got {b.device}")
    V = max(a.numel(), b.numel())
    a = torch.nn.functional.pad(a, (0, V - a.numel()))
    b = torch.nn.functional.pad(b, (0, V - b.numel()))
    return float(_w1_integer(a, b))


def _brightness_bins(brightness, shape: tuple, device, bins) -> tuple[torch.Tensor, torch.Tensor]:
    """Bin index per flattened pixel (``n_bins`` for pixels outside every bin) and float64 edges."""
    b = _as_tensor(brightness, "brightness").to(device)
    if b.dtype == torch.bool or b.dtype.is_complex:
        raise ValueError(f"brightness must be a real-valued map, got {b.dtype}")
    if b.ndim < 2 or tuple(b.shape[-2:]) != tuple(shape[-2:]):
        raise ValueError(f"brightness must have shape [H, W] = {tuple(shape[-2:])} (or [..., H, W]), "
                         f"got {tuple(b.shape)}")
    try:
        b = torch.broadcast_to(b, shape).reshape(-1).to(torch.float64)
    except RuntimeError:
        raise ValueError(f"brightness must broadcast to {shape}, got shape {tuple(b.shape)}") from None
    if bool(torch.isnan(b).any()):
        raise ValueError("brightness must not contain NaN")
    if isinstance(bins, (int, np.integer)) and not isinstance(bins, bool):
        if bins < 1:
            raise ValueError(f"bins must be >= 1 or a sequence of edges, got {bins!r}")
        lo, hi = float(b.min()), float(b.max())
        e = torch.linspace(lo, hi if hi > lo else lo + 1.0, int(bins) + 1, dtype=torch.float64, device=device)
    else:
        try:
            e = torch.as_tensor(bins, dtype=torch.float64, device=device)
        except (TypeError, ValueError, RuntimeError):
            raise ValueError(f"bins must be an int or a sequence of edges, got {bins!r}") from None
        if e.ndim != 1 or e.numel() < 2 or bool(torch.isnan(e).any()) or not bool((e[1:] > e[:-1]).all()):
            raise ValueError(f"bins must be >= 2 strictly increasing edges, got {bins!r}")
    nb = e.numel() - 1
    idx = torch.bucketize(b, e, right=True) - 1
    idx = torch.where(b == e[-1], torch.full_like(idx, nb - 1), idx)  # the last bin is closed
    idx = torch.where((idx < 0) | (idx >= nb), torch.full_like(idx, nb), idx)
    return idx, e


def isi_stats_by_brightness(spikes, brightness, bins, *, max_interval: int | None = None,
                            min_intervals: int = 2) -> list[dict]:
    """ISI statistics of the pixels in each brightness bin (JSON-ready).

    Brightness is whatever per-pixel map the caller bins by, typically the real recording's
    firing rate (``firing_rate(real)``, spikes/frame). A pixel belongs to bin i when
    ``edges[i] <= brightness < edges[i+1]`` (the last bin is closed); pixels outside are ignored.

    Args:
        spikes: bool/uint8 ``[..., T, H, W]`` or ``[..., T, 1, H, W]``.
        brightness: float ``[H, W]`` (or broadcastable to ``[..., H, W]``), no NaN.
        bins: increasing edges (sequence, in brightness units) or an int number of equal-width
            bins over brightness's range.
        max_interval: histograms cover ISIs 1..max_interval frames (default: the largest ISI);
            longer ones are counted in ``"overflow"``. Pass the same value for streams you
            want to plot together.
        min_intervals: per-pixel CVs use pixels with at least this many intervals (>= 2).

    Returns:
        one dict per bin: ``lo``, ``hi`` (edges), ``n_pixels``, ``n_intervals``, ``mean`` (mean ISI
        in frames, pooled; NaN if none), ``cv`` (mean per-pixel CV; NaN if no pixel qualifies),
        ``cv_pooled``, ``histogram`` (list of int counts of ISIs 1..max_interval) and
        ``overflow`` (int count of longer ISIs).

    Raises:
        ValueError: bad spikes, brightness, bins, ``max_interval`` or ``min_intervals``.

    Example:
        >>> s = torch.zeros(20, 1, 2, dtype=torch.bool); s[::4, 0, 0] = True; s[::2, 0, 1] = True
        >>> rows = isi_stats_by_brightness(s, firing_rate(s), [0.0, 0.3, 1.0])
        >>> [(r["n_intervals"], r["mean"]) for r in rows]
        [(4, 4.0), (9, 2.0)]
    """
    x = _check_spikes(spikes, "spikes")
    min_intervals = _check_min_intervals(min_intervals)
    tr = _trains(x)
    pb, e = _brightness_bins(brightness, tr.shape, x.device, bins)
    nb = e.numel() - 1
    if max_interval is None:
        max_interval = max(int(tr.gaps.max()) if tr.gaps.numel() else 1, 1)
    m = check_int(max_interval, "max_interval", 1)
    n, s1, s2 = _moments(tr)
    cv = _cv_from_moments(n, s1, s2, min_intervals)
    ok = ~torch.isnan(cv)
    dt = cv.dtype
    # Per-bin totals by one scatter over pixels each (slot nb collects pixels outside every bin).
    z = torch.zeros(nb + 1, dtype=dt, device=x.device)
    n_pixels = torch.bincount(pb, minlength=nb + 1)
    N, S1, S2 = (z.index_add(0, pb, v.to(dt)) for v in (n, s1, s2))
    cv_sum = z.index_add(0, pb, torch.where(ok, cv, torch.zeros_like(cv)))
    cv_n = z.index_add(0, pb, ok.to(dt))
    # Histogram of every ISI by (bin, length): slot 0 of a row takes the pixel-boundary gaps,
    # slot m + 1 the ISIs longer than m frames.
    key = pb[tr.pixel[:-1]] * (m + 2) + tr.gaps.clamp(max=m + 1)
    hist = torch.bincount(key, minlength=(nb + 1) * (m + 2)).view(nb + 1, m + 2).cpu()
    N, S1, S2, cv_sum, cv_n, n_pixels, e = (t.cpu() for t in (N, S1, S2, cv_sum, cv_n, n_pixels, e))
    rows = []
    for i in range(nb):  # a loop over bins (a handful), building JSON-ready dicts
        cnt = int(N[i])
        mean = float(S1[i] / N[i]) if cnt else float("nan")
        cvp = float((S2[i] / N[i] - mean * mean).clamp(min=0).sqrt() / mean) if cnt else float("nan")
        rows.append({
            "lo": float(e[i]), "hi": float(e[i + 1]),
            "n_pixels": int(n_pixels[i]), "n_intervals": cnt,
            "mean": mean,
            "cv": float(cv_sum[i] / cv_n[i]) if int(cv_n[i]) else float("nan"),
            "cv_pooled": cvp,
            "histogram": hist[i, 1:m + 1].tolist(),
            "overflow": int(hist[i, m + 1]),
        })
    return rows


def isi_w1_by_brightness(real, sim, brightness, bins) -> dict:
    """ISI 1-Wasserstein distance (frames) between real and sim within each brightness bin.

    Pooling all pixels mixes fast and slow pixels; comparing within brightness bins compares the
    shape of the ISI distribution at a given rate. Binning as in :func:`isi_stats_by_brightness`
    (the same pixels for both streams). The aggregate is the mean over bins weighted by the real
    stream's interval count in each bin; bins where either stream has no interval get NaN and
    weight 0.

    Args:
        real, sim: spikes ``[..., T, H, W]`` / ``[..., T, 1, H, W]``, same leading and spatial
            dims (T may differ).
        brightness: float ``[H, W]`` (or broadcastable to ``[..., H, W]``), e.g. ``firing_rate(real)``.
        bins: increasing edges or an int number of equal-width bins.

    Returns:
        ``{"w1": float (NaN if no bin counts), "bins": [{"lo", "hi", "n_real", "n_sim", "w1"}, ...]}``.

    Raises:
        ValueError: bad spikes, mismatched shapes, bad brightness or bins.

    Example:
        >>> r = torch.zeros(40, 1, 1, dtype=torch.bool); r[::4] = True
        >>> s = torch.zeros(40, 1, 1, dtype=torch.bool); s[::5] = True
        >>> isi_w1_by_brightness(r, s, torch.full((1, 1), 0.25), [0.0, 1.0])["w1"]
        1.0
    """
    real, sim = _check_pair(real, sim)
    shape = (*real.shape[:-3], *real.shape[-2:])
    pb, e = _brightness_bins(brightness, shape, real.device, bins)
    nb = e.numel() - 1
    V = max(real.shape[-3], sim.shape[-3])  # every gap is < V
    counts = []
    for x in (real, sim):
        tr = _trains(x)
        c = torch.bincount(pb[tr.pixel[:-1]] * V + tr.gaps, minlength=(nb + 1) * V).view(nb + 1, V)
        c[:, 0] = 0  # pixel-boundary gaps
        counts.append(c[:nb])
    w = _w1_integer(counts[0], counts[1]).cpu()
    n_real, n_sim = counts[0].sum(-1).cpu(), counts[1].sum(-1).cpu()
    good = ~torch.isnan(w)
    weight = torch.where(good, n_real.to(w.dtype), torch.zeros_like(w))
    total = float(weight.sum())
    agg = (float((torch.where(good, w, torch.zeros_like(w)) * weight).sum() / total)
           if total > 0 else float("nan"))
    e = e.cpu()
    return {
        "w1": agg,
        "bins": [{"lo": float(e[i]), "hi": float(e[i + 1]), "n_real": int(n_real[i]),
                  "n_sim": int(n_sim[i]), "w1": float(w[i])} for i in range(nb)],
    }


def _check_fraction(fraction) -> float:
    if (isinstance(fraction, bool) or not isinstance(fraction, (int, float))
            or not math.isfinite(fraction) or fraction <= 0):
        raise ValueError(f"fraction must be a finite number > 0, got {fraction!r}")
    return float(fraction)


def _short_counts(tr: _Trains, ref: torch.Tensor, fraction: float) -> tuple[int, int]:
    thr = fraction * ref[tr.pixel[:-1]]
    counted = (tr.gaps > 0) & ~torch.isnan(thr)
    return int((counted & (tr.gaps.to(thr.dtype) < thr)).sum()), int(counted.sum())


def short_isi_fraction(spikes, *, fraction: float = 0.5, reference=None) -> dict:
    """Fraction of a stream's ISIs shorter than ``fraction`` x the pixel's median ISI.

    A regular pixel has none; extra spikes inserted between regular ones (the paper's
    inherent-noise N2 dark spikes, Eq. 8) split periods and make many.

    Args:
        spikes: bool/uint8 ``[..., T, H, W]`` or ``[..., T, 1, H, W]``.
        fraction: threshold as a fraction of the reference median (> 0).
        reference: optional float ``[..., H, W]`` per-pixel reference ISI in frames (e.g. the
            real recording's :func:`isi_median_per_pixel`); default this stream's own medians.
            Intervals of pixels whose reference is NaN are not counted.

    Returns:
        ``{"fraction_short": float (NaN if no interval counts), "n_short": int, "n_intervals": int}``.

    Raises:
        ValueError: bad spikes, fraction or reference shape.

    Example:
        >>> s = torch.zeros(30, 1, 1, dtype=torch.bool); s[[0, 10, 11, 20]] = True  # ISIs 10, 1, 9
        >>> short_isi_fraction(s)["n_short"]
        1
    """
    x = _check_spikes(spikes, "spikes")
    fraction = _check_fraction(fraction)
    tr = _trains(x)
    if reference is None:
        ref = _median(tr)
    else:
        r = _as_tensor(reference, "reference")
        if tuple(r.shape) != tr.shape:
            raise ValueError(f"reference must have shape {tr.shape}, got {tuple(r.shape)}")
        ref = r.to(device=x.device, dtype=_float_dtype(x.device)).reshape(-1)
    n_short, n_iv = _short_counts(tr, ref, fraction)
    return {"fraction_short": n_short / n_iv if n_iv else float("nan"), "n_short": n_short,
            "n_intervals": n_iv}


def short_isi_excess(real, sim, *, fraction: float = 0.5) -> dict:
    """Excess of short ISIs in ``sim`` over ``real``, both judged against the real pixel's median.

    For every pixel the threshold is ``fraction`` x the real recording's median ISI at that pixel
    (the same threshold for both streams, so the comparison is like with like); pixels with no
    real interval are left out of both counts. The shared real recording shows almost no such
    intervals; a model that ORs in random dark spikes (paper Eq. 8) shows many.

    Args:
        real, sim: spikes ``[..., T, H, W]`` / ``[..., T, 1, H, W]``, same leading and spatial
            dims (T may differ).
        fraction: threshold as a fraction of the real median ISI (> 0; default 0.5).

    Returns:
        ``{"real": float, "sim": float, "excess": sim - real, "n_real": int, "n_sim": int}``
        (fractions of counted intervals; NaN where nothing is counted; ``n_*`` = intervals counted).

    Raises:
        ValueError: bad spikes, mismatched shapes, bad fraction.

    Example:
        >>> r = torch.zeros(30, 1, 1, dtype=torch.bool); r[::10] = True
        >>> s = r.clone(); s[12] = True   # sim ISIs 10, 2, 8: one of three below 0.5 * 10
        >>> round(short_isi_excess(r, s)["excess"], 4)
        0.3333
    """
    real, sim = _check_pair(real, sim)
    fraction = _check_fraction(fraction)
    tr_real = _trains(real)
    ref = _median(tr_real)
    ns_r, n_r = _short_counts(tr_real, ref, fraction)
    ns_s, n_s = _short_counts(_trains(sim), ref, fraction)
    fr = ns_r / n_r if n_r else float("nan")
    fs = ns_s / n_s if n_s else float("nan")
    return {"real": fr, "sim": fs, "excess": fs - fr, "n_real": n_r, "n_sim": n_s}
