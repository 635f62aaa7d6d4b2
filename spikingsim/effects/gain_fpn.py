"""Photo-response non-uniformity (PRNU), at the ``pixel`` stage."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from spikingsim.effects.base import DiagnosisSpec, FixedPattern, PixelEffect, param


@dataclass(frozen=True)
class GainFPN(PixelEffect):
    """Each pixel's photo-response gain is ``1 + sigma * z_p``, z_p ~ N(0, 1) fixed per pixel.

    Formula: scale_p <- scale_p * max(1 + sigma * z_p, 0). The map is a property of the sensor
    (``sensor_seed``), identical for every sample.

    Args:
        sigma: relative standard deviation of the pixel gain, dimensionless, in [0, 1].
    """

    name = "gain_fpn"
    diagnosis = DiagnosisSpec(main="sigma", statistic="residual_pixel",
                              needs_image="a pixel gain map looks like scene texture without a reference image",
                              study_pairs=("threshold_noise",))

    sigma: float = param(0.02, 0.0, 1.0)

    def pixel(self, scale: torch.Tensor, offset: torch.Tensor, pattern: FixedPattern):
        g = (1.0 + self.sigma * pattern.normal("gain_fpn")).clamp_min(0.0)
        return scale * g.to(scale.device), offset

    @classmethod
    def first_guess(cls, fit) -> dict:
        old = fit.camera.effect(cls.name)
        s2 = fit.variance_excess("residual_pixel") + (old.sigma ** 2 if old else 0.0)
        return {"sigma": float(np.clip(math.sqrt(s2), 0.002, 0.8))}

    @classmethod
    def draw(cls, rng) -> dict:
        return {"sigma": rng.uniform(0.015, 0.06)}
