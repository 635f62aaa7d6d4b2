"""The paper's inherent noise N2 (Eq. 8): spurious spikes with Gaussian gaps, at ``readout``."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from spikingsim.simulation import rng
from spikingsim.effects.base import DiagnosisSpec, PixelStreams, ReadoutEffect, param


@dataclass(frozen=True)
class DarkSpikes(ReadoutEffect):
    """Per pixel, a renewal process of dark spikes ORed into the output (Algorithm 1 line 9).

    Formula (Eq. 8): gaps between a pixel's dark spikes are k frames with
    P(k) ~ N(k | mu, sigma), discretised by rounding and truncated to k >= 1 (a gap of 0 would be
    the same readout frame); ~ 1 / mu dark spikes per frame. The first dark spike of each pixel is
    drawn from the renewal process's stationary forward-recurrence law P(first = k) =
    P(gap > k) / E[gap], so the dark rate is flat from frame 0. Both laws are tabulated and sampled
    by inverse CDF with one uniform per dark spike; chunked simulation equals one long run.

    The released script instead walks one chain of N(140, 50) gaps (truncated toward zero by int16)
    along the flattened (H, W, T) array; per pixel-frame that is the same 1/140 rate, but gaps then
    straddle pixels. We keep the per-pixel reading of Eq. 8 (a property of each pixel's circuit).

    Args:
        mu: mean gap, frames (> 1). sigma: standard deviation of the gap, frames (>= 0).
    """

    name = "dark_spikes"
    diagnosis = DiagnosisSpec(main="mu", statistic="short_isi", grid=(0.7, 1.0, 1.4))
    SIGMA_RATIO = 50.0 / 140.0  # the paper's N(140, 50): sigma tied to mu when fitted or drawn

    mu: float = param(140.0, 1.0, lo_open=True, units="frames", search=(1.5, 1e6))
    sigma: float = param(50.0, 0.0, units="frames")

    def _tables(self, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(k, CDF of the gap, CDF of the first-spike offset) as float64 tables.

        Gap pmf: P(k) ~ Phi((k + 1/2 - mu) / sigma) - Phi((k - 1/2 - mu) / sigma) for k >= 1 (the
        rounded Gaussian, truncated to k >= 1 and renormalised); support up to mu + 12 sigma.
        First offset pmf (frames from the start): P(j) = P(gap > j) / E[gap], j >= 0.
        """
        kmax = int(math.ceil(self.mu + 12.0 * self.sigma)) + 2
        k = torch.arange(1, kmax + 1, dtype=torch.float64)
        if self.sigma > 0:
            cdf_hi = torch.special.ndtr((k + 0.5 - self.mu) / self.sigma)
            cdf_lo = torch.special.ndtr((k - 0.5 - self.mu) / self.sigma)
            pmf = (cdf_hi - cdf_lo).clamp_min(0.0)
            if pmf.sum() <= 0:  # mu far below 1 with tiny sigma: all mass truncated to k = 1
                pmf = torch.zeros_like(k)
                pmf[0] = 1.0
        else:
            pmf = torch.zeros_like(k)
            pmf[min(max(int(round(self.mu)), 1), kmax) - 1] = 1.0
        pmf = pmf / pmf.sum()
        gap_cdf = torch.cumsum(pmf, 0)
        mean = float((k * pmf).sum())
        surv = 1.0 - torch.cat([torch.zeros(1, dtype=torch.float64), gap_cdf[:-1]])  # P(gap > j), j = 0..
        first_cdf = torch.cumsum(surv / mean, 0)
        return k.to(torch.int64).to(device), gap_cdf.to(device), first_cdf.to(device)

    @staticmethod
    def _sample(cdf: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Inverse-CDF sampling: index j with cdf[j-1] < u <= cdf[j] (exact for the table)."""
        return torch.searchsorted(cdf, u).clamp_max(cdf.numel() - 1)

    def init_state(self, draw: PixelStreams, n0: int) -> dict[str, torch.Tensor]:
        base = draw.bases.reshape(-1)
        k, gap_cdf, first_cdf = self._tables(base.device)
        u = rng.uniform(base, rng.stream_id("dark_spikes/first"), 0, torch.float64)
        first = n0 + self._sample(first_cdf, u)
        return {"next": first.view(draw.shape), "count": torch.zeros(draw.shape, dtype=torch.int64,
                                                                     device=base.device),
                "k": k, "cdf": gap_cdf}

    def apply(self, out: torch.Tensor, n0: int, state: dict[str, torch.Tensor], draw: PixelStreams) -> None:
        salt = rng.stream_id("dark_spikes")
        nxt, cnt = state["next"], state["count"]
        end = n0 + out.shape[1]
        flat_out = out.view(-1)
        B, T, P = out.shape
        while True:
            hit = (nxt < end).nonzero()
            if hit.numel() == 0:
                return
            b, p = hit[:, 0], hit[:, 1]
            t = nxt[b, p] - n0
            flat_out[(b * T + t) * P + p] = True
            c = cnt[b, p]
            u = rng.uniform(draw.bases[b, p], salt, c, torch.float64)
            nxt[b, p] += state["k"][self._sample(state["cdf"], u)]
            cnt[b, p] = c + 1

    def mean_rate(self, rate: torch.Tensor) -> torch.Tensor:
        # ~ 1 / mu dark spikes per frame, ORed in independently of the light-driven ones
        return 1.0 - (1.0 - rate) * (1.0 - 1.0 / self.mu)

    @classmethod
    def first_guess(cls, fit) -> dict:
        """Per brightness bin, the excess fraction of short ISIs: a dark spike at rate 1 / mu
        splits an interval of 1 / r frames into two with probability ~ 1 / (mu r)."""
        sr, ss = fit.values(fit.real, "short_isi"), fit.values(fit.sim, "short_isi")
        r = fit.bin_rates(fit.sim)
        ex = sr - ss
        ok = np.isfinite(ex) & (ex > 0) & (r > 0.003)
        old = fit.camera.effect(cls.name)
        if not ok.any():
            mu = 1e4
        else:
            mu_b = (1.0 / r[ok]) * (1.0 - ex[ok]) / ex[ok]
            mu = float(np.median(mu_b))
        if old is not None:  # rates of independent dark-spike processes add
            mu = 1.0 / (1.0 / mu + 1.0 / old.mu)
        mu = float(np.clip(mu, 3.0, 1e5))
        return {"mu": mu, "sigma": mu * cls.SIGMA_RATIO}

    @classmethod
    def tie_params(cls, params: dict) -> dict:
        return {**params, "sigma": params["mu"] * cls.SIGMA_RATIO}

    @classmethod
    def draw(cls, gen) -> dict:  # (``rng`` is the counter-based stream module here)
        mu = float(math.exp(gen.uniform(math.log(140), math.log(1000))))
        return {"mu": mu, "sigma": mu * 50.0 / 140.0}  # the ratio, rounded as the reported study drew it
