"""Illumination flicker (mains lighting, monitor backlight PWM), at the ``scene`` stage."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from spikingsim.effects.base import DiagnosisSpec, SceneEffect, param


#: Lowest frequency the first guess searches (Hz): below it a 20 ms recording holds < 1 period.
F_MIN_HZ = 40.0


@dataclass(frozen=True)
class Flicker(SceneEffect):
    """Scene illumination is modulated as ``1 + depth * sin(2 pi f t + phase)``.

    Formula: G(t) = G * (1 + depth * sin(2 pi * frequency_hz * t + phase)), t the frame centre,
    seconds. Mains lighting flickers at twice the mains frequency (100 or 120 Hz); a monitor
    backlight at its PWM frequency. Seen in the frame-wise spike count: bin by bin where the
    recording holds a few periods (``frame_counts``), as a line in its spectrum at higher frequencies.

    Args:
        frequency_hz: modulation frequency, Hz (> 0).
        depth: modulation depth, in [0, 1].
        phase: phase at t = 0, radians.
    """

    name = "flicker"
    # the time-domain least squares of first_guess is the fit: on a 2.4-period window the
    # spectrum statistic's bands barely see the depth, and a grid or joint search by the gap
    # traded it against other effects (100 Hz, depth 0.08 next to gain and threshold noise:
    # first guess 0.0796, grid 0.0995, joint search 0.048)
    # identified by the time-binned count where the recording holds a few periods and by the
    # spectrum at higher frequencies: both are its own statistics
    diagnosis = DiagnosisSpec(main="depth", statistic=("frame_counts", "spectrum"), study_pairs=("dark_current",),
                              also_report=("frequency_hz",), grid=(1.0,), joint=())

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
        """Least squares, in the time domain, of the fit split's frame-wise spike count on a
        sinusoid-modulated rate: frequency, phase and depth jointly.

        x(t) = c_real(t) / mean - c_sim(t) / mean + lam * m_old(t) is the relative count
        modulation the recording shows beyond the current camera's, with the camera's own flicker
        m_old(t) = depth_old sin(2 pi f_old t + phase_old) put back (the fit replaces it). For each
        frequency f, x(t) ~ a cos(2 pi f t) + b sin(2 pi f t) + c (t: frame centres, s); the f
        explaining most of x's sum of squares on a grid from 40 Hz to the Nyquist frequency at
        1/8 of the window's resolution 1 / (T Tr) -- so 100-120 Hz mains flicker, one period or
        less in a 300-400-frame window, is fitted as a sinusoid, not looked up as a periodogram
        bin -- is refined on a 20x finer grid around it. Phase = atan2(a, b); depth = hypot(a, b)
        / lam, lam = d ln(mean rate) / d ln(light) of the camera's closed-form rate curve over the
        reference (a light-independent drive such as dark current dilutes the count modulation).
        """
        cr, cs = fit.count_series(fit.real), fit.count_series(fit.sim)
        tr = fit.frame_period_s
        t = (np.arange(fit.window[0], fit.window[0] + cr.size) + 0.5) * tr
        cam = fit.camera
        lum = fit.real.ref.reshape(-1)[fit.mask].astype(np.float64)
        r0 = float(fit.expected_rate(cam, lum).mean())
        r1 = float(fit.expected_rate(cam.replace(exposure_gain=cam.exposure_gain * 1.01), lum).mean())
        lam = float(np.clip(math.log(r1 / r0) / math.log(1.01), 0.05, 1.0)) if r0 > 0 and r1 > 0 else 1.0
        x = (cr / cr.mean() if cr.mean() > 0 else cr * 0) - (cs / cs.mean() if cs.mean() > 0 else cs * 0)
        old = cam.effect(cls.name)
        if old is not None:
            x = x + lam * old.depth * np.sin(2 * np.pi * old.frequency_hz * t + old.phase)
        span = cr.size * tr
        step = 1.0 / (8 * span)
        f = np.arange(F_MIN_HZ, 0.5 / tr, step)
        ess = cls._explained(x, t, f)[0]
        k = int(np.argmax(ess))
        # the refinement stays on the searched range: in a short window the coarse step exceeds
        # 40 Hz, and a grid reaching below zero returned negative frequencies
        f = np.linspace(max(f[k] - step, F_MIN_HZ), f[k] + step, 41)
        ess, a, b = cls._explained(x, t, f)
        k = int(np.argmax(ess))
        amp = math.hypot(a[k], b[k])
        return {"frequency_hz": float(f[k]), "depth": float(np.clip(amp / lam, 1e-4, 0.95)),
                "phase": float(math.atan2(a[k], b[k]) % (2 * math.pi))}

    @staticmethod
    def _explained(x: np.ndarray, t: np.ndarray, f: np.ndarray):
        """Per frequency ``f`` [K] (Hz): the sum of squares of ``x`` [T] explained by
        a cos + b sin + c at frame centres ``t`` [T] (s) beyond the constant alone, and a, b."""
        w = 2 * np.pi * f[:, None] * t[None, :]
        c, s = np.cos(w), np.sin(w)
        one = np.ones_like(c)
        B = np.stack([c, s, one], 1)                      # [K, 3, T]
        G = np.einsum("kit,kjt->kij", B, B)              # normal equations
        rhs = np.einsum("kit,t->ki", B, x)
        coef = np.linalg.solve(G + 1e-12 * np.eye(3), rhs[..., None])[..., 0]
        ess = np.einsum("ki,ki->k", coef, rhs) - x.sum() ** 2 / x.size
        return ess, coef[:, 0], coef[:, 1]

    @classmethod
    def draw(cls, rng) -> dict:
        # half mains lighting (twice 50 or 60 Hz: 2-2.4 periods in a 20 ms recording), half a
        # display refresh / backlight PWM, log-uniform 50-2000 Hz
        u = rng.uniform
        f = (100.0, 120.0)[int(rng.integers(2))] if u() < 0.5 else math.exp(u(math.log(50.0), math.log(2000.0)))
        return {"frequency_hz": float(f), "depth": u(0.03, 0.2), "phase": u(0, 2 * math.pi)}
