"""A monitor showing the input image (black level, luminance range, display gamma), ``scene`` stage."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from spikingsim.effects.base import DiagnosisSpec, SceneEffect, param


#: a pixel takes part in the display's first guess where a Gaussian blur of this sigma (px) changes
#: its reference luminance by at most FLAT_TOLERANCE (a flat neighbourhood)
FLAT_SIGMA_PX = 1.5
FLAT_TOLERANCE = 0.02
#: the display gamma a first guess assumes where the data do not show it (sRGB / an LCD's ~2.2)
TYPICAL_GAMMA = 2.2


@dataclass(frozen=True)
class Display(SceneEffect):
    """The scene is a display: pixel value v in [0, 1] emits ``black + (white - black) * v ** gamma``.

    Formula: G <- black + (white - black) * G ** gamma (relative to the display's peak white).
    Use it to emulate recording a dataset shown on a monitor (the paper's spike-MNIST): an LCD's
    black is not dark (contrast ~1000:1 nominal, far less at an angle), and its transfer curve is
    ~ v^2.2. Backlight PWM is a separate ``flicker`` effect (it scales the emitted light linearly,
    so unlike ``nonlinearity`` this effect does not bend the flicker factor).

    Args:
        black: black level, fraction of peak white, in [0, 1).
        white: peak white relative to full scale, in (0, 1].
        gamma: display transfer exponent, in [0.2, 5].
    """

    name = "display"
    order = -1  # the image is shown before optics see it
    # display(black = 0) is a nonlinearity, display(gamma = 1) a light-proportional dark current:
    # the general effect leads only when it beats every special case by more than the noise
    diagnosis = DiagnosisSpec(main="gamma", statistic="rate_curve", grid=(0.95, 1.0, 1.05), joint=("black", "gamma"),
                              needs_image="a display's black level and gamma are absorbed into the "
                                          "luminance estimate",
                              special_cases=("nonlinearity", "dark_current"))
    GRID_BLACKS = (0.0, 0.005, 0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.18)
    GRID_GAMMAS = tuple(float(x) for x in np.geomspace(0.5, 3.5, 25))

    black: float = param(0.02, 0.0, 1.0)
    white: float = param(1.0, 0.0, 1.0, lo_open=True)
    gamma: float = param(2.2, 0.2, 5.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.black < self.white:
            raise ValueError(f"display.black: must be below display.white ({self.white}), got {self.black}")

    def scene(self, lum: torch.Tensor) -> torch.Tensor:
        return self.black + (self.white - self.black) * lum.clamp(0.0, 1.0) ** self.gamma

    def mean_luminance(self, lum: torch.Tensor) -> torch.Tensor:
        return self.scene(lum)

    @classmethod
    def first_guess(cls, fit) -> dict:
        """Black level and gamma jointly (neither alone explains an offset *and* a bend): on a
        (black, gamma) grid, the current camera's closed-form rate of the displayed luminance
        ``black + (1 - black) G^gamma``, calibrated to the real mean rate of every fit pixel (a
        blur keeps the mean luminance), against the real rate curve of the fit pixels whose
        neighbourhood is flat (a blur of ``FLAT_SIGMA_PX`` changes their luminance by at most
        ``FLAT_TOLERANCE``, so no optics of up to ~1.5 px change what they see; brightness bins
        over them; chi-square with the bins' standard errors, floored at 1 % of the rate); the
        best grid point is polished by a Nelder-Mead simplex in (sqrt(black), log gamma). Where
        those pixels hold fewer than two levels between black and white (an MNIST mosaic's flat
        pixels are black or full white) the gamma is not identified by the curve: the black level
        is fitted alone at the camera's display gamma, else at an LCD's typical 2.2 (sRGB), and
        the refinement and the joint fit move the gamma from there. Where the
        camera holds a blur, the search runs twice -- the displayed image blurred by it
        (:meth:`~spikingsim.diagnosis.fit.FitContext.through_optics`) and not -- and the lower
        chi-square wins: the first is the camera's own optics, the second what is left where that
        blur is a stand-in the recording does not have."""
        M = fit.mask
        G2 = fit.real.ref.astype(np.float64)
        G = G2.reshape(-1)
        rate = fit.real.feats_fit.rate
        # pixels whose neighbourhood is flat: no blur of up to ~1.5 px changes what they see, so
        # their rate is the displayed curve alone (an MNIST mosaic's margins, lit by the optics,
        # would otherwise read as a black level, and its edges' blur as a gamma); the curve is
        # calibrated on every pixel's mean rate, which a blur keeps
        flat = M & (np.abs(fit.blur(G2, FLAT_SIGMA_PX) - G2).reshape(-1) <= FLAT_TOLERANCE)

        def sample(m):
            i = np.nonzero(m)[0]
            return np.sort(np.random.default_rng(0).choice(i, 4096, replace=False)) if i.size > 4096 else i
        every = sample(M)
        idx = sample(flat) if flat.sum() >= 200 else every
        edges = fit.brightness_bins(G[idx], np.ones(idx.size, dtype=bool))
        nb = edges.size - 1
        b = fit.bin_index(G[idx], edges)
        cnt = np.bincount(b, minlength=nb).astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            rr = np.bincount(b, rate[idx], minlength=nb) / cnt
            var = np.bincount(b, rate[idx] ** 2, minlength=nb) / cnt - rr ** 2
            se = np.sqrt(np.maximum(var, 0.0) / np.maximum(cnt - 1, 1))
        se = np.sqrt(np.nan_to_num(se) ** 2 + (0.01 * np.nan_to_num(rr)) ** 2)
        ok = np.isfinite(rr) & (cnt > 0) & (se > 0)
        target = float(rate[every].mean())
        old = fit.camera.effect(cls.name)
        best = (np.inf, old.black if old else 0.0, old.gamma if old else 1.0)
        if target <= 0 or not ok.any():
            return {"black": best[1], "white": 1.0, "gamma": best[2]}
        # gamma needs lit levels between black and white: without them (an MNIST mosaic's flat
        # pixels are black or full white) the black level is fitted alone at a fixed gamma
        gammas = cls.GRID_GAMMAS
        level = np.bincount(b, G[idx], minlength=nb) / np.maximum(cnt, 1)
        if (ok & (level > 0.05) & (level < 0.9)).sum() < 2:
            gammas = (old.gamma if old else TYPICAL_GAMMA,)

        blur = fit.camera.effect("blur")
        from scipy.optimize import minimize, minimize_scalar

        def chi2(black: float, gamma: float, sigma: float) -> float:
            if not (0.0 <= black < 0.9 and 0.2 <= gamma <= 5.0):
                return np.inf
            c = fit.with_effect(cls(black=float(black), white=1.0, gamma=float(gamma)))
            lum = G
            if sigma > 0:  # the camera's blur sees the displayed image
                c, seen = fit.through_optics(c, fit.real.ref, sigma)
                lum = seen.reshape(-1)
            c = fit.calibrated(c, lum[every], target)
            pred = np.bincount(b, fit.kappa * fit.expected_rate(c, lum[idx]), minlength=nb) / np.maximum(cnt, 1)
            return float(np.sum(((rr[ok] - pred[ok]) / se[ok]) ** 2))

        # with a blur in the camera, the curve through it and the curve without it: a blur the
        # recording does not have (an MNIST mosaic's dark margins lit by a false 1.1 px blur) would
        # bend the first and hide the display (+106 without it, below +7.7 through it)
        for sigma in ([blur.sigma_px, 0.0] if blur is not None and blur.sigma_px > 0 else [0.0]):
            top = (np.inf, best[1], best[2])
            for black in cls.GRID_BLACKS:  # coarse grid, then a simplex from its best point
                for gamma in gammas:
                    err = chi2(black, gamma, sigma)
                    if err < top[0]:
                        top = (err, black, gamma)
            if len(gammas) > 1:
                res = minimize(lambda x: chi2(x[0] ** 2, math.exp(x[1]), sigma), [math.sqrt(top[1]), math.log(top[2])],
                               method="Nelder-Mead", options={"xatol": 1e-3, "fatol": 1e-3, "maxiter": 80})
                if res.fun < top[0]:
                    top = (float(res.fun), float(res.x[0] ** 2), float(math.exp(res.x[1])))
            else:  # the black level alone
                g0 = gammas[0]
                res = minimize_scalar(lambda x: chi2(x * x, g0, sigma), bounds=(0.0, 0.9), method="bounded",
                                      options={"xatol": 1e-3})
                if res.fun < top[0]:
                    top = (float(res.fun), float(res.x ** 2), g0)
            if top[0] < best[0]:
                best = top
        return {"black": float(best[1]), "white": 1.0, "gamma": float(best[2])}

    def as_special_cases(self, camera):
        """A display is a nonlinearity with a dark current: with the drive at full scale
        ``D = exposure_gain * rate_per_lum`` (spikes/frame), the displayed drive
        ``D (black + (white - black) G^gamma)`` is a nonlinearity of the same gamma at the gain
        ``exposure_gain (white - black)`` plus a dark current of ``rate = D black`` spikes/frame.
        Exact where no flicker is modulated (a nonlinearity bends the flicker factor, a display
        does not) and no gain pattern scales the pixels (it scales a display's black level, not a
        dark current); the nonlinearity goes first in the effect list, before the optics' blur as
        the display is. None where the camera already holds either special case or the rate leaves
        the dark current's range."""
        from spikingsim.effects.dark_current import DarkCurrent
        from spikingsim.effects.nonlinearity import Nonlinearity
        if any(camera.effect(n) is not None for n in self.diagnosis.special_cases):
            return None
        rate = float(camera.drive(torch.ones(()))) * self.black
        if not rate <= 1.0:
            return None
        rest = [e for e in camera.effects if e.name != self.name]
        cam = camera.with_effects([Nonlinearity(gamma=self.gamma)] + rest + [DarkCurrent(rate=rate)])
        return cam.replace(exposure_gain=camera.exposure_gain * (self.white - self.black))

    @classmethod
    def from_special_cases(cls, camera):
        """The inverse of :meth:`as_special_cases`: a nonlinearity of gamma g at the gain k with a
        dark current of rate r is a display of gamma g, white 1 and
        ``black = r / (r + k rate_per_lum)`` at the gain ``k / (1 - black)``. The dark current's
        per-pixel spread (DSNU) has no display counterpart and is dropped: that, the blur where
        the nonlinearity was applied after it, and the exceptions of :meth:`as_special_cases`
        are where the two differ. None unless the
        camera holds both special cases and no display."""
        nl, dc = camera.effect("nonlinearity"), camera.effect("dark_current")
        if nl is None or dc is None or camera.effect(cls.name) is not None:
            return None
        full = float(camera.drive(torch.ones(())))
        black = dc.rate / (dc.rate + full) if dc.rate + full > 0 else 0.0
        rest = [e for e in camera.effects if e.name not in cls.diagnosis.special_cases]
        cam = camera.with_effects([cls(black=black, white=1.0, gamma=nl.gamma)] + rest)
        return cam.replace(exposure_gain=camera.exposure_gain / (1.0 - black))

    @classmethod
    def draw(cls, rng) -> dict:  # a monitor showing the dataset: LCD black 1-8 % of white, gamma ~2.2
        return {"black": rng.uniform(0.01, 0.08), "white": 1.0, "gamma": rng.uniform(1.8, 2.6)}
