"""Temporal noise of the comparator threshold / reset level, at the ``cycle`` stage."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from spikingsim.effects.base import CycleDraw, CycleEffect, DiagnosisSpec, param


@dataclass(frozen=True)
class ThresholdNoise(CycleEffect):
    """Each integration cycle needs ``theta * (1 + sigma * z)`` of charge, z ~ N(0, 1) per cycle.

    Formula: budget = level * max(1 + sigma * z, 0.05). With a constant drive the ISI in frames is
    ~ budget / u, so ISI CV ~ sigma (the knob that reproduces the real camera's ISI jitter,
    CV ~ 0.07, without the paper's short dark-spike ISIs). Truncation at 5 % of theta keeps the
    budget positive; it is never reached for sigma < 0.25 (z < -3.8).

    Args:
        sigma: relative standard deviation of the threshold, dimensionless, in [0, 0.5].
    """

    name = "threshold_noise"
    order = 0
    # a Gamma photon budget (shot noise) and a Gaussian threshold give the same ISI CV, but the
    # Gamma budget skews the ISI distribution (skewness 2 CV vs 0), seen through the frame
    # quantisation over intervals of several cycles (statistics.interval_skew)
    diagnosis = DiagnosisSpec(main="sigma", statistic="isi_cv", grid=(0.75, 1.0, 1.33),
                              twin=("shot_noise", "interval_skew"))

    sigma: float = param(0.05, 0.0, 0.5)

    def cycle(self, level: torch.Tensor, draw: CycleDraw) -> torch.Tensor:
        return level * (1.0 + self.sigma * draw.normal()).clamp_min(0.05)

    @classmethod
    def first_guess(cls, fit) -> dict:
        """ISI CV^2 adds: sigma^2 = the real minus the simulated CV^2 (plus the current sigma^2)."""
        ex = fit.cv2_excess()
        old = fit.camera.effect(cls.name)
        s2 = (old.sigma ** 2 if old else 0.0) + max(ex, 1e-6)
        return {"sigma": float(np.clip(math.sqrt(s2), 0.003, 0.45))}

    @classmethod
    def draw(cls, rng) -> dict:
        return {"sigma": rng.uniform(0.03, 0.12)}
