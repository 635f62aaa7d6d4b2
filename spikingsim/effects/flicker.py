"""Illumination flicker (mains lighting, monitor backlight PWM), at the ``scene`` stage."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from spikingsim.effects.base import DiagnosisSpec, SceneEffect, param


@dataclass(frozen=True)
class Flicker(SceneEffect):
    """Scene illumination is modulated as ``1 + depth * sin(2 pi f t + phase)``.

    Formula: G(t) = G * (1 + depth * sin(2 pi * frequency_hz * t + phase)), t the frame centre,
    seconds. Mains lighting flickers at twice the mains frequency (100 or 120 Hz); a monitor
    backlight at its PWM frequency. Seen as a line in the spectrum of the frame-wise spike count.

    Args:
        frequency_hz: modulation frequency, Hz (> 0).
        depth: modulation depth, in [0, 1].
        phase: phase at t = 0, radians.
    """

    name = "flicker"
    diagnosis = DiagnosisSpec(main="depth", statistic="spectrum", study_pairs=("dark_current",),
                              also_report=("frequency_hz",))

    frequency_hz: float = param(100.0, 0.0, lo_open=True, units="Hz")
    depth: float = param(0.1, 0.0, 1.0)
    phase: float = param(0.0, units="rad")

    @property
    def temporal(self) -> bool:
        return True

    def modulate(self, factor: torch.Tensor, times_s: torch.Tensor) -> torch.Tensor:
        return factor * (1.0 + self.depth * torch.sin(2.0 * math.pi * self.frequency_hz * times_s + self.phase))

    @classmethod
    def first_guess(cls, fit) -> dict:
        """The periodogram ordinate with the largest real-over-simulated excess, refined by a
        least-squares sinusoid (amplitude = depth, phase) on 161 frequencies around it."""
        cr, cs = fit.count_series(fit.real), fit.count_series(fit.sim)
        T = cr.size
        pr, ps = fit.count_spectrum(cr), fit.count_spectrum(cs)
        ex = pr - ps
        ex[0] = -np.inf
        i = int(np.argmax(ex))
        tr = fit.frame_period_s
        fr = 1.0 / (T * tr)
        x = cr / cr.mean() - 1.0 if cr.mean() > 0 else cr * 0
        t = (np.arange(fit.window[0], fit.window[1]) + 0.5) * tr
        best = (0.0, fr * max(i, 1), 0.0)
        for f in np.linspace(max(i - 1, 0.25) * fr, (i + 1) * fr, 161):
            c, s = np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t)
            A = np.stack([c, s, np.ones_like(t)], 1)
            coef, *_ = np.linalg.lstsq(A, x, rcond=None)
            amp = math.hypot(coef[0], coef[1])
            if amp > best[0]:
                best = (amp, f, math.atan2(coef[0], coef[1]))
        amp, f, ph = best
        old = fit.camera.effect(cls.name)
        depth = amp + (old.depth if old and abs(old.frequency_hz - f) < fr else 0.0)
        return {"frequency_hz": float(f), "depth": float(np.clip(depth, 1e-4, 0.95)), "phase": float(ph)}

    @classmethod
    def draw(cls, rng) -> dict:
        u = rng.uniform
        return {"frequency_hz": u(200, 2000), "depth": u(0.03, 0.2), "phase": u(0, 2 * math.pi)}
