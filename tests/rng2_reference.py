"""Slow pure-Python transcription of the kernel's random stream, rng version 2 (tests only).

Written from the definition in the docstring of ``spikingsim/simulation/kernel.py``, sharing no code with
the C kernel: the tests compare the two bit for bit (Python floats are IEEE doubles and
``math.log``/``math.exp`` are the C library's).
"""
from __future__ import annotations

import math

M64 = (1 << 64) - 1
GOLDEN = 0x9E3779B97F4A7C15
ZIG_R = 3.442619855896652


def mix(x: int) -> int:
    """splitmix64 output function of state x."""
    x = (x + GOLDEN) & M64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & M64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & M64
    return x ^ (x >> 31)


def unif53(w: int) -> float:
    return ((w >> 11) + 0.5) * 2.0 ** -53


def zig_tables() -> tuple[list[float], list[float]]:
    r = ZIG_R
    fr = math.exp(-0.5 * r * r)
    v = r * fr + math.sqrt(math.pi / 2.0) * math.erfc(r / math.sqrt(2.0))
    x = [0.0] * 129
    x[0], x[1] = v / fr, r
    for i in range(2, 128):
        x[i] = math.sqrt(-2.0 * math.log(v / x[i - 1] + math.exp(-0.5 * x[i - 1] * x[i - 1])))
    f = [math.exp(-0.5 * xi * xi) for xi in x]
    f[0] = fr
    return x, f


ZX, ZF = zig_tables()


class Source:
    """Words of one event: W = mix(stream + k * GOLDEN), then mix(W + j * GOLDEN), j = 1, 2, ..."""

    def __init__(self, stream: int, k: int):
        self.w0 = mix((stream + k * GOLDEN) & M64)
        self.j = 0

    def next(self) -> int:
        j = self.j
        self.j += 1
        return self.w0 if j == 0 else mix((self.w0 + j * GOLDEN) & M64)


def normal(src: Source) -> tuple[float, int]:
    """Ziggurat normal and the word whose layer was accepted."""
    while True:
        w = src.next()
        i, neg = w & 127, (w >> 7) & 1
        x = (((w >> 8) & 0xFFFFFFFF) + 0.5) * 2.0 ** -32 * ZX[i]
        if x < ZX[i + 1]:
            return (-x if neg else x), w
        if i == 0:
            while True:
                a = -math.log(unif53(src.next())) / ZIG_R
                b = -math.log(unif53(src.next()))
                if not b + b < a * a:
                    break
            return (-(ZIG_R + a) if neg else ZIG_R + a), w
        y = ZF[i] + unif53(src.next()) * (ZF[i + 1] - ZF[i])
        if y < math.exp(-0.5 * x * x):
            return (-x if neg else x), w


def gamma(src: Source, alpha: float) -> float:
    """Gamma(alpha, 1), alpha >= 1 (Marsaglia & Tsang with the kernel's squeeze)."""
    d = alpha - 1.0 / 3.0
    c = 1.0 / math.sqrt(9.0 * d)
    while True:
        z, w = normal(src)
        y = c * z
        if y <= -1.0:
            continue
        x = 1.0 + y
        v = x * x * x
        uhi = float(w >> 40)
        if abs(y) <= 0.5:
            y2 = y * y
            if (uhi + 1.0) * 2.0 ** -24 <= 1.0 - d * y2 * y2 * (0.75 + 1.2 * abs(y)):
                return d * v
        u = (uhi + unif53(src.next())) * 2.0 ** -24
        if math.log(u) < 0.5 * z * z + d - d * v + d * math.log(v):
            return d * v


def budget(stream: int, cycle: int, sigma: float = 0.0, photons: float = 0.0) -> float:
    """The charge budget of cycle ``cycle`` of a pixel whose cycle stream seed is ``stream``."""
    if not sigma > 0 and not photons > 0:
        return 1.0
    src = Source(stream, cycle)
    level = 1.0
    if sigma > 0:
        level = max(1.0 + sigma * normal(src)[0], 0.05)
    if photons > 0:
        return gamma(src, max(level * photons, 1.0)) / photons
    return level


def stream_seed(key: int, pixel: int, stream_id: int) -> int:
    """mix(base ^ ID) with base = mix(key ^ mix(pixel))."""
    base = mix((key & M64) ^ mix(pixel))
    return mix(base ^ stream_id)
