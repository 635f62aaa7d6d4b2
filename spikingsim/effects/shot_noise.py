"""Photon shot noise -- the paper's diffuse noise N1 (Eq. 7) -- at the ``cycle`` stage."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from spikingsim.effects.base import CycleDraw, CycleEffect, DiagnosisSpec, param


@dataclass(frozen=True)
class ShotNoise(CycleEffect):
    """Poisson photon arrivals: a cycle ends at the ``N``-th photo-event, ``N = photons_per_spike``.

    Formula: photo-events arrive as a Poisson process whose mean count per substep is
    ``N * a`` (a = drive per substep in units of theta, Sec. "sensor"), i.e. Eq. 7's
    ``P(k | T_r, gamma) = (gamma T_r)^k e^{-gamma T_r} / k!`` per frame with gamma T_r = N * u.
    The charge budget of a cycle, in units of theta, is therefore ``Gamma(N * level, 1) / N``
    (the N-th arrival time of a unit-rate Poisson process, time-rescaled), drawn once per cycle.
    The ISI coefficient of variation is ~ 1 / sqrt(N).

    Paper reading: Algorithm 1 adds N1 to G per substep and the released script adds +-0.0005
    at Poisson-spaced substeps (zero mean, negligible). We model N1 as zero-mean photon shot noise
    and set N to the photo-electrons per discharge, theta * C_pd / q_e = 1.87e5 (Table I), which is
    just as negligible (ISI CV 0.2 %); ``photons_per_spike`` is the knob for stronger noise.

    Args:
        photons_per_spike: N >= 1, photo-events per threshold charge (dimensionless).
    """

    name = "shot_noise"
    order = 1  # after threshold_noise: photons needed scale with the cycle's threshold

    diagnosis = DiagnosisSpec(main="photons_per_spike", statistic="isi_cv", grid=(0.56, 1.0, 1.78))

    photons_per_spike: float = param(187245.0, 1.0, units="photo-events", search=(1.0, 1e7))

    def cycle(self, level: torch.Tensor, draw: CycleDraw) -> torch.Tensor:
        n = float(self.photons_per_spike)
        shape = (level * n).clamp_min(1.0)
        return draw.gamma(shape) / n

    @classmethod
    def first_guess(cls, fit) -> dict:
        """ISI CV^2 ~ 1 / N adds to the simulation's: 1 / N = the real minus simulated CV^2."""
        ex = fit.cv2_excess()
        old = fit.camera.effect(cls.name)
        inv = (1.0 / old.photons_per_spike if old else 0.0) + max(ex, 1e-7)
        return {"photons_per_spike": float(np.clip(1.0 / inv, 1.0, 1e7))}

    @classmethod
    def draw(cls, rng) -> dict:
        return {"photons_per_spike": float(math.exp(rng.uniform(math.log(80), math.log(1000))))}
