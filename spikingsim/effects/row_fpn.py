"""Row fixed-pattern noise from the row drivers and row-wise reference lines, at the ``pixel`` stage."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from spikingsim.effects.base import DiagnosisSpec, FixedPattern, PixelEffect, param


@dataclass(frozen=True)
class RowFPN(PixelEffect):
    """Every pixel of row y shares a photo-response gain ``1 + sigma * z_y``, z_y ~ N(0, 1) fixed per row.

    Formula: scale_{y,x} <- scale_{y,x} * max(1 + sigma * z_y, 0), the row analogue of
    ``column_fpn``'s gain. The row normals are those of the sensor's ``row_fpn`` map at column 0,
    so the pattern is a property of the chip (``sensor_seed``), identical for every sample. A real
    Vidar sensor's per-pixel light gains (250x400 calibration maps) have row means that vary by
    2.6 % (DESIGN.md), hence the default.

    Args:
        sigma: relative standard deviation of the row gain, dimensionless, in [0, 1].
    """

    name = "row_fpn"
    # identified by the row part of the two-way residual fit (statistics.residual_parts); the
    # pixel split is by column stripes, so the fit and held-out halves share every row's gain
    diagnosis = DiagnosisSpec(main="sigma", statistic="residual_row",
                              needs_image="a row gain looks like scene texture without a reference image")

    sigma: float = param(0.026, 0.0, 1.0)

    def pixel(self, scale: torch.Tensor, offset: torch.Tensor, pattern: FixedPattern):
        z = pattern.normal("row_fpn")[:, 0]
        g = (1.0 + self.sigma * z).clamp_min(0.0).to(scale.device)
        return scale * g[:, None], offset

    @classmethod
    def first_guess(cls, fit) -> dict:
        """Row gains add their variance to the residual's row part: sigma^2 = real^2 - sim^2."""
        old = fit.camera.effect(cls.name)
        s2 = fit.variance_excess("residual_row") + (old.sigma ** 2 if old else 0.0)
        return {"sigma": float(np.clip(math.sqrt(s2), 0.002, 0.8))}

    @classmethod
    def draw(cls, rng) -> dict:
        return {"sigma": rng.uniform(0.01, 0.04)}  # around the real sensor's 2.6 %
