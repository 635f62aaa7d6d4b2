"""Slow, literal transcription of the paper's Algorithm 1 (tests only).

One Python iteration per substep, numpy vectorised only across independent pixels, numpy's own
PCG64 generator: nothing shared with the fast engine except the constants. Line numbers refer to
Algorithm 1 of the paper.

Readings taken (the same as the ``spikingsim`` preset): Tr / delta_t substeps per frame (line 4);
N1 as photon shot noise -- Poisson photo-events per substep with mean ``N * a`` and threshold
``N`` events (Eq. 7) -- or no N1 (``photons_per_spike=None``: line 6 exact); reset to zero at the
substep (line 7) or subtract theta (ideal IF); a frame holds a spike if any substep crossed
(lines 7 and 9, one readout bit); N2 (Eq. 8) as a per-pixel chain of gaps round(N(mu, sigma)),
resampled below 1, started long before frame 0 (burn-in) so it is stationary.
"""
from __future__ import annotations

import numpy as np


def algorithm1(G: np.ndarray, frames: int, *, rate_per_lum: float, substeps: int = 125,
               reset: str = "zero", photons_per_spike: float | None = None,
               dark: tuple[float, float] | None = None, seed: int = 0,
               init: str = "uniform-potential") -> np.ndarray:
    """Simulate pixels with luminance ``G`` [P] for ``frames`` frames; returns bool [frames, P].

    ``rate_per_lum`` is u at G = 1 (spikes per frame, Eq. 6 x Tr); a substep adds a = u / substeps
    in units of theta.
    """
    rs = np.random.default_rng(seed)
    G = np.asarray(G, dtype=np.float64)
    P = G.size
    u = np.minimum(G * rate_per_lum, 1.0)  # Eq. 6 saturation at 1 / Tr
    a = u / substeps
    out = np.zeros((frames, P), dtype=bool)
    # line 1: N2 noise matrix
    n2 = np.zeros((frames, P), dtype=bool)
    if dark is not None:
        mu, sigma = dark
        burn = int(20 * mu)
        for p in range(P):
            t = -burn
            while t < frames:
                if t >= 0:
                    n2[t, p] = True
                g = 0
                while g < 1:
                    g = int(np.round(rs.normal(mu, sigma)))
                t += g
    if photons_per_spike is None:
        V = rs.random(P) if init == "uniform-potential" else np.zeros(P)
    else:
        n_th = float(photons_per_spike)
        # random initial potential as a photo-event count: uniform on [0, N)
        C = np.floor(rs.random(P) * n_th) if init == "uniform-potential" else np.zeros(P)
    for n in range(frames):                       # line 2
        S = np.zeros(P, dtype=bool)
        for _ in range(substeps):                 # line 4 (Tr / delta_t substeps)
            if photons_per_spike is None:
                V += a                            # line 6
                f = V >= 1.0                      # line 7
                if reset == "zero":
                    V[f] = 0.0
                else:
                    V[f] -= 1.0
            else:
                C += rs.poisson(n_th * a)         # lines 3, 5-6: Poisson photo-events (Eq. 7)
                f = C >= n_th
                if reset == "zero":
                    C[f] = 0.0
                else:
                    C[f] -= n_th
            S |= f
        out[n] = S | n2[n]                        # line 9
    return out
