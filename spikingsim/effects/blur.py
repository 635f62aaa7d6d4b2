"""Optical point spread (defocus, lens blur), at the ``scene`` stage."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from spikingsim.effects.base import DiagnosisSpec, SceneEffect, param


def gaussian_blur(lum: torch.Tensor, sigma_px: float) -> torch.Tensor:
    """Separable Gaussian blur of ``lum`` [..., H, W] with std ``sigma_px`` pixels, reflect borders.

    Kernel radius ceil(3 sigma), normalised to sum 1 (so mean luminance is kept).
    """
    if sigma_px <= 0:
        return lum
    r = max(1, math.ceil(3.0 * sigma_px))
    x = torch.arange(-r, r + 1, dtype=torch.float32, device=lum.device)
    k = torch.exp(-0.5 * (x / sigma_px) ** 2)
    k = (k / k.sum()).to(lum.dtype)
    shape = lum.shape
    h, w = shape[-2:]
    y = lum.reshape(-1, 1, h, w)
    mode = "reflect" if (h > r and w > r) else "replicate"
    y = F.conv2d(F.pad(y, (r, r, 0, 0), mode=mode), k.view(1, 1, 1, -1))
    y = F.conv2d(F.pad(y, (0, 0, r, r), mode=mode), k.view(1, 1, -1, 1))
    return y.reshape(shape)


@dataclass(frozen=True)
class Blur(SceneEffect):
    """Gaussian point spread function of standard deviation ``sigma_px`` pixels.

    Formula: G <- G * PSF, PSF(x, y) = exp(-(x^2 + y^2) / (2 sigma^2)) / (2 pi sigma^2).
    Seen as a loss of high spatial frequencies in the rate image relative to the reference.

    Args:
        sigma_px: PSF standard deviation, pixels, in [0, 20].
    """

    name = "blur"
    diagnosis = DiagnosisSpec(main="sigma_px", statistic="spatial",
                              needs_image="the estimated luminance is blurred by the same optics",
                              study_pairs=("hot_pixels",))

    sigma_px: float = param(0.7, 0.0, 20.0, units="px")

    def scene(self, lum: torch.Tensor) -> torch.Tensor:
        return gaussian_blur(lum, self.sigma_px)

    @classmethod
    def first_guess(cls, fit) -> dict:
        """Band energies of the real rate map = a * signal + noise. The signal of a blur sigma is
        predicted by the current camera's closed-form rate of the luminance the optics see,
        blurred (a display's curve before the blur: :meth:`FitContext.through_optics`); the noise
        energy is what the current simulation has beyond its own closed-form signal. The contrast
        scale ``a`` is free (fitted per sigma, in log energy): a blur is the bands' *shape* -- the
        fine band loses most -- while a black level, a dark current or a gamma the camera does not
        yet hold scale every band alike (an MNIST mosaic's lit background takes the strokes' share
        of the mean rate, which at the camera's own contrast read as a 1.4 px blur)."""
        vr, vs = fit.values(fit.real, "spatial"), fit.values(fit.sim, "spatial")
        G = fit.real.ref.astype(np.float64)
        eg = fit.band_energies(G)
        er, es = np.exp(vr) * eg, np.exp(vs) * eg
        cam = fit.camera
        old = cam.effect(cls.name)
        s_cur = fit.band_energies(fit.expected_rate(*fit.through_optics(cam, G, old.sigma_px if old else 0.0)))
        noise = np.maximum(es - s_cur, 0.0)
        ok = np.isfinite(er) & (er > 0)
        if ok.sum() < 2:  # one band alone has no shape
            return {"sigma_px": 0.3}
        best, bs = np.inf, 0.3
        lr = np.log(er[ok])
        for s in np.linspace(0.1, 4.0, 40):
            sig = fit.band_energies(fit.expected_rate(*fit.through_optics(cam, G, s)))[ok]
            a = 1.0
            for _ in range(8):  # the contrast scale a: log er = log(a sig + noise) in the mean
                pred = np.maximum(a * sig + noise[ok], 1e-30)
                a = float(np.clip(a * math.exp(np.mean(lr - np.log(pred))), 0.05, 20.0))
            pred = np.maximum(a * sig + noise[ok], 1e-30)
            err = float(np.sum((lr - np.log(pred)) ** 2))
            if err < best:
                best, bs = err, s
        return {"sigma_px": float(bs)}

    @classmethod
    def draw(cls, rng) -> dict:
        return {"sigma_px": rng.uniform(0.6, 1.5)}
