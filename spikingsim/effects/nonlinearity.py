"""Response nonlinearity of the light -> photocurrent path, at the ``scene`` stage."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from spikingsim.effects.base import DiagnosisSpec, SceneEffect, param


@dataclass(frozen=True)
class Nonlinearity(SceneEffect):
    """A power-law response: G <- G ** gamma (gamma = 1 is Eq. 6's linear relation).

    Formula: f_s ~ G^gamma below saturation. Applied to the per-frame illumination factor too,
    since (m G)^gamma = m^gamma G^gamma. Use it when the input is gamma-encoded (sRGB, a monitor
    with gamma ~ 2.2) or the pixel response bends, as the rate-vs-luminance curve shows.

    Args:
        gamma: exponent, in [0.2, 5].
    """

    name = "nonlinearity"
    diagnosis = DiagnosisSpec(main="gamma", statistic="rate_curve", grid=(0.93, 1.0, 1.07),
                              needs_image="a response curve is absorbed into the luminance estimate")

    gamma: float = param(1.0, 0.2, 5.0)

    def scene(self, lum: torch.Tensor) -> torch.Tensor:
        return lum.clamp_min(0.0) ** self.gamma

    def modulate(self, factor: torch.Tensor, times_s: torch.Tensor) -> torch.Tensor:
        return factor.clamp_min(0.0) ** self.gamma

    def mean_luminance(self, lum: torch.Tensor) -> torch.Tensor:
        return self.scene(lum)

    @classmethod
    def first_guess(cls, fit) -> dict:
        """The ratio of the real and simulated log-log slopes of the binned rate curve (below
        saturation and above the count floor), times the current gamma."""
        rr, rs = fit.values(fit.real, "rate_curve"), fit.values(fit.sim, "rate_curve")
        lm, _ = fit.rate_curve(fit.real)
        ok = np.isfinite(rr) & np.isfinite(rs) & (lm > 0.02) & (rr > 0.003) & (rs > 0.003) & (rr < 0.45) & (rs < 0.45)
        old = fit.camera.effect(cls.name)
        g_old = old.gamma if old else 1.0
        if ok.sum() < 2:
            return {"gamma": g_old}
        x = np.log(lm[ok])
        sr = np.polyfit(x, np.log(rr[ok]), 1)[0]
        ss = np.polyfit(x, np.log(rs[ok]), 1)[0]
        return {"gamma": float(np.clip(g_old * sr / ss if ss > 0 else g_old, 0.25, 4.0))}

    @classmethod
    def draw(cls, rng) -> dict:
        return {"gamma": rng.uniform(1.12, 1.45) if rng.uniform() < 0.5 else rng.uniform(0.7, 0.88)}
