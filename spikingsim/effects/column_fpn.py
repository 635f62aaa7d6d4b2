"""Column fixed-pattern noise from the column readout circuits, at the ``pixel`` stage."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from spikingsim.effects.base import DiagnosisSpec, FixedPattern, PixelEffect, param


@dataclass(frozen=True)
class ColumnFPN(PixelEffect):
    """Every pixel of column x shares a gain ``1 + sigma * z_x`` and an offset ``offset_rate * |z'_x|``.

    Formula: scale_{y,x} <- scale_{y,x} * max(1 + sigma * z_x, 0);
    offset_{y,x} <- offset_{y,x} + offset_rate * |z'_x|, with z_x, z'_x ~ N(0, 1) fixed per column.

    Args:
        sigma: relative standard deviation of the column gain, in [0, 1].
        offset_rate: scale of the column offset, spikes per frame (>= 0; default 0).
    """

    name = "column_fpn"
    diagnosis = DiagnosisSpec(main="sigma", statistic="residual_column",
                              needs_image="a column gain looks like scene texture without a reference image")

    sigma: float = param(0.02, 0.0, 1.0)
    offset_rate: float = param(0.0, 0.0, 1.0, units="spikes/frame")

    def pixel(self, scale: torch.Tensor, offset: torch.Tensor, pattern: FixedPattern):
        g = (1.0 + self.sigma * pattern.column_normal("column_fpn/gain")).clamp_min(0.0).to(scale.device)
        scale = scale * g
        if self.offset_rate > 0:
            offset = offset + self.offset_rate * pattern.column_normal("column_fpn/offset").abs().to(scale.device)
        return scale, offset

    def mean_drive(self, parts):
        if self.offset_rate > 0:  # E|z| = sqrt(2 / pi)
            return [(w, u + self.offset_rate * math.sqrt(2 / math.pi)) for w, u in parts]
        return parts

    @classmethod
    def first_guess(cls, fit) -> dict:
        old = fit.camera.effect(cls.name)
        s2 = fit.variance_excess("residual_column") + (old.sigma ** 2 if old else 0.0)
        return {"sigma": float(np.clip(math.sqrt(s2), 0.002, 0.8))}

    @classmethod
    def draw(cls, rng) -> dict:
        return {"sigma": rng.uniform(0.01, 0.04)}
