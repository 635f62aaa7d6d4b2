"""Counter-based random numbers: every draw is a pure function of (key, pixel, stream, counter).

Why not ``torch.Generator``: a dataset transform must give sample ``i`` the same spikes whether it
is simulated alone, in a batch of 256 on a GPU, or in worker 3 of a DataLoader. A stateful
generator shared by a batch cannot do that, and CPU and CUDA generators produce different streams.
Here each random number is ``splitmix64`` (Steele, Lea & Flood 2014, the finaliser of
``java.util.SplittableRandom``) applied to a 64-bit word built from

* the sample key (derived from ``(seed, sample index)``),
* the flat pixel index (``h * W + w``),
* a stream id (one per consumer: initial potential, each effect, ...),
* a per-pixel counter that the consumer advances once per draw (per spike, per dark spike, ...).

Integer ops are exact on every device, so the uniforms are bit-identical on CPU and CUDA and
independent of batching. Draws happen only where something random happens (per integration cycle,
per dark spike), which is what makes the engine fast: see README "Performance".

int64 tensors wrap on overflow in two's complement (relied on, and checked against a pure-Python
reference in ``tests/test_rng.py``); right shifts are made logical with a mask.
"""
from __future__ import annotations

import hashlib

import numpy as np
import torch

_MASK64 = (1 << 64) - 1


def _signed(x: int) -> int:
    x &= _MASK64
    return x - (1 << 64) if x >= (1 << 63) else x


_GOLDEN = _signed(0x9E3779B97F4A7C15)
_C1 = _signed(0xBF58476D1CE4E5B9)
_C2 = _signed(0x94D049BB133111EB)
_NORMAL_SALT = 0x5EED_0000_0000_0001
_GAMMA_SALT = 0x5EED_0000_0000_0002


def splitmix64(x: torch.Tensor) -> torch.Tensor:
    """SplitMix64 finaliser on an int64 tensor (bijective 64-bit mix).

    Args:
        x: int64 tensor, any shape and device.
    Returns:
        int64 tensor of the same shape: the mixed words (bit pattern of the unsigned result).
    """
    x = x + _GOLDEN
    x = (x ^ ((x >> 30) & ((1 << 34) - 1))) * _C1
    x = (x ^ ((x >> 27) & ((1 << 37) - 1))) * _C2
    return x ^ ((x >> 31) & ((1 << 33) - 1))


def splitmix64_int(x: int) -> int:
    """Pure-Python twin of :func:`splitmix64` (returns the signed 64-bit value)."""
    x = (x + 0x9E3779B97F4A7C15) & _MASK64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK64
    return _signed(x ^ (x >> 31))


def stream_id(name: str) -> int:
    """A stable 62-bit id for a named random stream (e.g. an effect's name and list position)."""
    return int.from_bytes(hashlib.blake2b(name.encode(), digest_size=8).digest(), "little") >> 2


def derive_key(seed: int, index: int | torch.Tensor) -> torch.Tensor:
    """Key of sample ``index`` under ``seed``: ``splitmix64(splitmix64(seed) ^ index)``.

    Args:
        seed: non-negative int (< 2**63).
        index: int or int64 tensor of sample indices (any shape).
    Returns:
        int64 tensor of keys, shape of ``index``.
    """
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0 or seed >= 1 << 63:
        raise ValueError(f"seed: expected an int in [0, 2**63), got {seed!r}")
    idx = torch.as_tensor(index, dtype=torch.int64)
    if idx.device.type == "cpu":  # numpy's uint64 ops: ~10 us for a batch instead of ~100 us of torch ops
        x = np.atleast_1d(idx.contiguous().numpy()).view(np.uint64) ^ np.uint64(splitmix64_int(seed) & _MASK64)
        return torch.from_numpy(_splitmix64_np(x).view(np.int64).reshape(idx.shape))
    return splitmix64(idx ^ splitmix64_int(seed))


def _splitmix64_np(x: np.ndarray) -> np.ndarray:
    """:func:`splitmix64` on a numpy uint64 array of >= 1 dimension (its ops wrap mod 2^64)."""
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def pixel_bases(keys: torch.Tensor, n_pixels: int, device: torch.device | None = None) -> torch.Tensor:
    """Per-pixel base words ``splitmix64(key ^ splitmix64(pixel))``.

    Args:
        keys: int64 [B] sample keys.
        n_pixels: H * W.
    Returns:
        int64 [B, n_pixels].
    """
    keys = keys.to(device=device, dtype=torch.int64).reshape(-1, 1)
    pix = splitmix64(torch.arange(n_pixels, device=keys.device, dtype=torch.int64))
    return splitmix64(keys ^ pix.unsqueeze(0))


def words(base: torch.Tensor, stream: int, counter: torch.Tensor | int) -> torch.Tensor:
    """Random 64-bit words for draw number ``counter`` of ``stream`` at pixels with ``base``.

    Args:
        base: int64 tensor of per-pixel base words (any shape).
        stream: stream id (int).
        counter: int or int64 tensor broadcastable to ``base``: the draw number.
    Returns:
        int64 tensor, shape of the broadcast.
    """
    if isinstance(counter, int):
        c = splitmix64_int(_signed(counter * 0x632BE59BD9B4E019 + stream))
        return splitmix64(base ^ c)
    return splitmix64(base ^ splitmix64(counter * _signed(0x632BE59BD9B4E019) + stream))


def to_uniform(w: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Map random words to uniforms in the open interval (0, 1).

    float32 uses the top 24 bits, float64 the top 53 (so 0 and 1 never occur).
    """
    if dtype == torch.float64:
        return (((w >> 11) & ((1 << 53) - 1)).to(torch.float64) + 0.5) * 2.0 ** -53
    return (((w >> 40) & ((1 << 24) - 1)).to(torch.float32) + 0.5) * 2.0 ** -24


def uniform(base: torch.Tensor, stream: int, counter: torch.Tensor | int,
            dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Uniform(0, 1) draws; see :func:`words`."""
    return to_uniform(words(base, stream, counter), dtype)


def normal(base: torch.Tensor, stream: int, counter: torch.Tensor | int,
           dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Standard normal draws by Box-Muller from two uniforms (sub-counters 2c and 2c+1 of a stream
    derived from ``stream``, so ``normal`` and ``uniform`` of one stream never share words)."""
    c2 = counter * 2
    s = stream ^ _NORMAL_SALT
    u1 = uniform(base, s, c2, torch.float64)
    u2 = uniform(base, s, c2 + 1, torch.float64)
    z = torch.sqrt(-2.0 * torch.log(u1)) * torch.cos(2.0 * torch.pi * u2)
    return z.to(dtype)


def normal_from_word(w: torch.Tensor) -> torch.Tensor:
    """One standard normal (float64) per 64-bit word: Box-Muller on its two 32-bit halves.

    32-bit uniforms reach |z| <= 6.66; the cosine branch alone is an exact N(0, 1) transform.
    """
    u1 = (((w >> 32) & 0xFFFFFFFF).to(torch.float64) + 0.5) * 2.0 ** -32
    u2 = ((w & 0xFFFFFFFF).to(torch.float64) + 0.5) * 2.0 ** -32
    return torch.sqrt(-2.0 * torch.log(u1)) * torch.cos(2.0 * torch.pi * u2)


def gamma(base: torch.Tensor, stream: int, counter: torch.Tensor, shape: torch.Tensor,
          max_rounds: int = 64) -> torch.Tensor:
    """Gamma(shape, 1) draws (float64) by Marsaglia & Tsang (2000), exact, for shape >= 1.

    Attempt ``j`` of draw ``counter`` uses the words ``counter * 64 + j`` of two streams derived
    from ``stream`` (one word -> the normal, one -> the acceptance uniform), with the squeeze
    ``u < 1 - 0.0331 z^4`` before the log test. Acceptance is above 95 % per attempt for
    shape >= 1, so ``max_rounds`` = 64 attempts fail with probability < 1e-80.

    Args:
        base: int64 [n] per-pixel base words of the pixels that draw.
        stream: stream id.
        counter: int64 [n] draw numbers.
        shape: float64 [n] (or scalar) gamma shape parameters, >= 1.
    Returns:
        float64 [n].
    """
    shape = torch.as_tensor(shape, dtype=torch.float64, device=base.device).expand(base.shape)
    d = shape - 1.0 / 3.0
    c = 1.0 / torch.sqrt(9.0 * d)
    out = torch.empty(base.shape, dtype=torch.float64, device=base.device)
    todo = None  # None: all
    for attempt in range(max_rounds):
        b = base if todo is None else base[todo]
        if b.numel() == 0:
            return out
        cnt = (counter if todo is None else counter[todo]) * 64 + attempt
        z = normal_from_word(words(b, stream ^ _GAMMA_SALT, cnt))
        u = uniform(b, stream ^ _NORMAL_SALT ^ _GAMMA_SALT, cnt, torch.float64)
        dd = d if todo is None else d[todo]
        cc = c if todo is None else c[todo]
        x = 1.0 + cc * z
        v = x * x * x
        z2 = z * z
        ok = (v > 0) & (u < 1.0 - 0.0331 * z2 * z2)  # squeeze: ~90 % decided without logs
        slow = ((v > 0) & ~ok).nonzero().squeeze(1)
        if slow.numel():
            ds, vs, us = dd[slow], v[slow], u[slow]
            ok[slow] = torch.log(us) < 0.5 * z2[slow] + ds - ds * vs + ds * torch.log(vs)
        if todo is None:
            out.copy_(dd * v)
            todo = (~ok).nonzero().squeeze(1)
        else:
            out[todo[ok]] = (dd * v)[ok]
            todo = todo[~ok]
    raise RuntimeError("gamma: rejection sampler did not converge (shape < 1?)")
