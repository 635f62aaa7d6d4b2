"""The counter-based generator: exact integer hashing, uniform/normal/gamma laws."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats

from spikingsim.simulation import rng


def test_splitmix64_tensor_matches_pure_python_including_overflow():
    xs = [0, 1, -1, 2 ** 63 - 1, -(2 ** 63), 123456789123, -987654321]
    t = rng.splitmix64(torch.tensor(xs, dtype=torch.int64))
    assert [int(v) for v in t] == [rng.splitmix64_int(x) for x in xs]


@pytest.mark.parametrize("seed", [0, 5, 2 ** 63 - 1])
def test_derive_key_is_splitmix_of_splitmix_seed_xor_index_on_any_shape(seed):
    # the CPU path hashes with numpy uint64 ops; keys are pure-Python splitmix64 of the definition
    xs = [0, 1, 255, 2 ** 40 + 7, 2 ** 63 - 1, -1, -(2 ** 63)]
    want = [rng.splitmix64_int(rng.splitmix64_int(seed) ^ x) for x in xs]
    assert [int(v) for v in rng.derive_key(seed, torch.tensor(xs))] == want
    assert torch.equal(rng.derive_key(seed, torch.tensor(xs)), rng.splitmix64(torch.tensor(xs) ^ rng.splitmix64_int(seed)))
    k = rng.derive_key(seed, 255)
    assert k.shape == () and k.dtype == torch.int64 and int(k) == want[2]
    grid = torch.tensor(xs[:6]).view(2, 3)
    assert rng.derive_key(seed, grid).shape == (2, 3) and rng.derive_key(seed, grid[:, ::2]).flatten().tolist() == \
        [want[0], want[2], want[3], want[5]]


def test_words_depend_on_key_pixel_stream_and_counter_only():
    b = rng.pixel_bases(rng.derive_key(3, torch.arange(2)), 50)
    w = rng.words(b, 7, 11)
    assert torch.equal(w, rng.words(b.clone(), 7, torch.full_like(b, 11)))  # scalar == tensor counter
    assert not torch.equal(w, rng.words(b, 8, 11)) and not torch.equal(w, rng.words(b, 7, 12))
    assert torch.equal(rng.pixel_bases(rng.derive_key(3, torch.tensor([1])), 50)[0], b[1])
    with pytest.raises(ValueError, match="seed"):
        rng.derive_key(-1, 0)


def _bases(n=200_000, seed=1):
    return rng.pixel_bases(rng.derive_key(seed, torch.arange(1)), n).flatten()


def test_uniforms_are_uniform_and_uncorrelated_across_counters():
    b = _bases()
    u = rng.uniform(b, 5, 0, torch.float64).numpy()
    u2 = rng.uniform(b, 5, 1, torch.float64).numpy()
    assert stats.kstest(u, "uniform").pvalue > 1e-4
    assert abs(np.corrcoef(u, u2)[0, 1]) < 4.5 / np.sqrt(u.size)
    assert 0 < u.min() and u.max() < 1


def test_normals_are_standard_normal():
    z = rng.normal(_bases(), 9, 0, torch.float64).numpy()
    assert stats.kstest(z, "norm").pvalue > 1e-4


@pytest.mark.parametrize("shape", [1.0, 3.0, 40.0, 187245.0])
def test_gamma_sampler_matches_the_gamma_law(shape):
    b = _bases(50_000)
    g = rng.gamma(b, 4, torch.zeros_like(b), torch.full((b.numel(),), shape)).numpy()
    assert stats.kstest(g, "gamma", args=(shape,)).pvalue > 1e-4
