"""Dark current: light-independent photocurrent, at the ``pixel`` stage."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from spikingsim.effects.base import DiagnosisSpec, FixedPattern, PixelEffect, param


@dataclass(frozen=True)
class DarkCurrent(PixelEffect):
    """An additive drive of ``rate`` spikes/frame at G = 0, with optional per-pixel spread (DSNU).

    Formula: offset_p <- offset_p + rate * max(1 + spread * z_p, 0), z_p ~ N(0, 1) fixed per pixel.
    Unlike the paper's N2 this charge integrates with the light, so it gives regular dark ISIs
    (~ 1 / rate frames) and shifts the whole rate curve up by ``rate``.

    Args:
        rate: dark drive, spikes per frame (in [0, 1]).
        spread: relative per-pixel standard deviation (DSNU), in [0, 2].
    """

    name = "dark_current"
    # both add light-independent spikes (the same rate-curve offset); only ORed-in dark spikes
    # split a lit pixel's regular intervals into short ones
    diagnosis = DiagnosisSpec(main="rate", statistic="rate_curve", grid=(0.7, 1.0, 1.4),
                              needs_image="a constant extra drive is absorbed into the estimated luminance",
                              twin=("dark_spikes", "short_isi"))

    rate: float = param(0.002, 0.0, 1.0, units="spikes/frame")
    spread: float = param(0.0, 0.0, 2.0)

    def pixel(self, scale: torch.Tensor, offset: torch.Tensor, pattern: FixedPattern):
        d = torch.full(offset.shape[-2:], self.rate, dtype=offset.dtype, device=offset.device)
        if self.spread > 0:
            d = d * (1.0 + self.spread * pattern.normal("dark_current").to(offset.device)).clamp_min(0.0)
        return scale, offset + d

    def mean_drive(self, parts):
        return [(w, u + self.rate) for w, u in parts]

    @classmethod
    def first_guess(cls, fit) -> dict:
        """The offset of a linear fit of the real binned rate curve against the simulated one."""
        rr, rs = fit.values(fit.real, "rate_curve"), fit.values(fit.sim, "rate_curve")
        ok = np.isfinite(rr) & np.isfinite(rs) & (rs < 0.45)
        dd = 1e-3
        if ok.sum() >= 2:
            A = np.stack([rs[ok], np.ones(ok.sum())], 1)
            (alpha, off), *_ = np.linalg.lstsq(A, rr[ok], rcond=None)
            dd = off
        old = fit.camera.effect(cls.name)
        dd = dd + (old.rate if old else 0.0)
        return {"rate": float(np.clip(dd, 2e-4, 0.3))}

    @classmethod
    def draw(cls, rng) -> dict:
        return {"rate": float(math.exp(rng.uniform(math.log(0.003), math.log(0.02))))}
