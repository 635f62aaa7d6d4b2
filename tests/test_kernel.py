"""The compiled kernel (rng version 2): its samplers against their laws and against the
pure-Python reference of the stream, and the invariances of its output.

Tolerances: KS p-values above 1e-4 (fixed seeds; a true law fails with probability 1e-4 per
test); rates within Z = 4.5 standard errors of per-pixel counts, as in test_engine.py.
"""
from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest
import torch
from scipy import special, stats

import rng2_reference as ref
from spikingsim import Simulator, load_camera, simulate
from spikingsim.simulation import kernel, rng
from spikingsim.effects.base import CycleEffect
from spikingsim.simulation.engine import backend_for, rng_version_for
from spikingsim.formats.io import pack_frames

if not kernel.available():  # a failure, not a skip: every install builds the kernel (setup.py)
    raise RuntimeError("spikingsim/simulation/_simkernel*.so is not built: run `pip install -e .` or "
                       "`python setup.py build_ext --inplace` (or SPIKINGSIM_KERNEL=0 is set)")

Z = 4.5
NOISY = {"base": "integrate-and-fire", "reset": "zero", "effects": [
    {"name": "threshold_noise", "sigma": 0.1}, {"name": "shot_noise", "photons_per_spike": 20},
    {"name": "dark_spikes", "mu": 30, "sigma": 10}]}
VIDEO_CAM = {"base": "integrate-and-fire", "reset": "subtract", "effects": [
    {"name": "flicker", "frequency_hz": 300, "depth": 0.4}, {"name": "gain_fpn", "sigma": 0.05},
    {"name": "dark_current", "rate": 0.01}, {"name": "reset_loss", "fraction": 0.3},
    {"name": "threshold_noise", "sigma": 0.05}, {"name": "shot_noise", "photons_per_spike": 500},
    {"name": "dark_spikes", "mu": 60, "sigma": 20}]}

NOISY_SUBTRACT = {"base": "integrate-and-fire", "reset": "subtract", "effects": [
    {"name": "threshold_noise", "sigma": 0.1}, {"name": "shot_noise", "photons_per_spike": 20},
    {"name": "dark_spikes", "mu": 30, "sigma": 10}]}
THRESHOLD_SUBTRACT = {"base": "integrate-and-fire", "reset": "subtract", "effects": [
    {"name": "threshold_noise", "sigma": 0.05}]}
NOISE_FREE_ZERO = {"base": "integrate-and-fire", "reset": "zero", "effects": []}
NOISE_FREE_LOSS = {"base": "integrate-and-fire", "reset": "subtract", "effects": [
    {"name": "reset_loss", "fraction": 0.3}]}


def _ks(x: np.ndarray, cdf) -> tuple[float, float]:
    x = np.sort(x)
    n = x.size
    F = cdf(x)
    D = max((np.arange(1, n + 1) / n - F).max(), (F - np.arange(n) / n).max())
    return D, stats.kstwo.sf(D, n)


def test_splitmix64_and_ziggurat_tables_match_the_reference():
    for x in (0, 1, 2 ** 63, 2 ** 64 - 1, 0x123456789ABCDEF):
        assert kernel.splitmix64(x) == ref.mix(x) == rng.splitmix64_int(x) & ref.M64
    zx, zf = kernel.zig_tables()
    assert zx.tolist() == ref.ZX and zf.tolist() == ref.ZF
    # the layers close: the top one has the common area v (the edge r solves this equation)
    v = zx[0] * zf[0]
    assert abs(zx[127] * (1.0 - zf[127]) - v) < 1e-15


@pytest.mark.parametrize("kw", [dict(photons=187245.0), dict(photons=20.0), dict(photons=1.0),
                                dict(sigma=0.1), dict(sigma=0.45, photons=3.0), dict()])
def test_budget_draws_equal_the_pure_python_stream_definition(kw):
    s = ref.stream_seed(0x5EED, 17, kernel.STREAMS["cycle"])
    got = kernel.budgets(s, 1000, 2000, **kw)
    want = np.array([ref.budget(s, 1000 + k, **kw) for k in range(2000)])
    assert np.array_equal(got, want)


def test_budget_sampler_matches_gamma_n_over_n_on_1e7_draws():
    n_ph = 187245.0
    b = kernel.budgets(0x1234567, 0, 10 ** 7, photons=n_ph)
    D, p = _ks(b * n_ph, lambda x: special.gammainc(n_ph, x))
    assert p > 1e-4, (D, p)
    # skewness of Gamma(N) is 2 / sqrt(N) = 0.00462; its standard error sqrt(6 / n) = 0.00077
    skew = stats.skew(b)
    assert abs(skew - 2 / np.sqrt(n_ph)) < Z * np.sqrt(6 / b.size), skew


@pytest.mark.parametrize("n_ph", [1.0, 20.0])
def test_budget_sampler_matches_the_gamma_law_at_small_shapes(n_ph):
    b = kernel.budgets(0x77, 0, 2 * 10 ** 6, photons=n_ph)
    D, p = _ks(b * n_ph, lambda x: special.gammainc(n_ph, x))
    assert p > 1e-4, (n_ph, D, p)


def test_threshold_budget_is_the_clamped_normal():
    sigma = 0.4  # P(1 + sigma z < 0.05) = Phi(-2.375) = 0.88 %: the clamp is exercised
    b = kernel.budgets(0x99, 0, 2 * 10 ** 6, sigma=sigma)
    low = b == 0.05
    p_low = special.ndtr(-0.95 / sigma)
    assert abs(low.mean() - p_low) < Z * np.sqrt(p_low * (1 - p_low) / b.size)
    D, p = _ks(b[~low], lambda x: (special.ndtr((x - 1) / sigma) - p_low) / (1 - p_low))
    assert p > 1e-4, (D, p)


def test_ziggurat_normal_is_standard_normal_including_tails():
    z = kernel.normals(0xABC, 4 * 10 ** 6)
    D, p = _ks(z, special.ndtr)
    assert p > 1e-4, (D, p)
    for t in (3.0, 3.442619855896652, 4.0):  # the tail beyond the base layer's edge r
        q = 2 * special.ndtr(-t)
        assert abs((np.abs(z) > t).mean() - q) < Z * np.sqrt(q / z.size)


def test_scalar_and_avx2_builds_give_identical_bits(monkeypatch):
    if not kernel.has_avx2():
        pytest.skip("this CPU has no AVX2")
    s = ref.stream_seed(3, 4, kernel.STREAMS["cycle"])
    for kw in (dict(photons=187245.0), dict(sigma=0.2, photons=30.0)):
        assert np.array_equal(kernel.budgets(s, 0, 50_000, isa="scalar", **kw),
                              kernel.budgets(s, 0, 50_000, isa="avx2", **kw))
    img = torch.rand(4, 19, 23, generator=torch.Generator().manual_seed(0))  # 437 px: 4-lane walk + remainder
    img[:, 3:9] = 0.0  # dark runs (the fresh ifm set-up lists the lit pixels) and dark pixels among lit ones
    img[img < 0.2] = 0.0
    video = torch.rand(2, 50, 12, 12, generator=torch.Generator().manual_seed(1))
    outs = {}
    for isa in ("scalar", "avx2"):
        monkeypatch.setenv("SPIKINGSIM_KERNEL_ISA", isa)
        # ifm and noisy subtractive reset: four crossings per step; noise-free reset to zero /
        # partial reset: the four-pixel walk; the others: budget blocks
        sims = [Simulator(m, seed=5) for m in ("spikingsim", "ifm", "released-code", "pss", NOISY, NOISY_SUBTRACT,
                                               THRESHOLD_SUBTRACT, NOISE_FREE_ZERO, NOISE_FREE_LOSS)]
        outs[isa] = [s.run(img, 300) for s in sims] + [Simulator(VIDEO_CAM, seed=2).run(video),
                                                       Simulator("pss", seed=2).run(video, packed=True)]
        assert all(s._kstream.isa_used == (1 if isa == "scalar" else 2) for s in sims)
    assert all(torch.equal(a, b) for a, b in zip(outs["scalar"], outs["avx2"]))


@pytest.mark.parametrize("model", ["ifm", "spikingsim", "pss", "released-code"])
def test_the_kernel_computes_the_eq6_drive_from_luminance_with_torchs_bits(model):
    # a camera without scene or pixel effects gives the kernel the luminance and Eq. 6's gain
    # (what simulate() does): its threads compute clamp(lum * gain, 0, 1), the float32 drive of
    # Camera.drive then clamp_ (saturation included), which the stream keeps for the next call
    cam = load_camera(model)
    lum = torch.rand(3 * 17 * 23, generator=torch.Generator().manual_seed(8))
    lum[::5], lum[::7] = 0.0, 1.0
    assert torch.equal(cam.drive(lum), lum * cam.drive_gain)
    keys = rng.derive_key(4, torch.arange(3))
    for gain in (cam.drive_gain, 3.7):  # 3.7: most pixels saturate
        a, b = (kernel.KernelStream(cam, keys, 17 * 23) for _ in range(2))
        u = (lum * gain).clamp_(0.0, 1.0)
        assert torch.equal(a.run(0, 50, lum=lum, drive_gain=gain), b.run(0, 50, u=u))
        assert torch.equal(a._static_u, u)
        # later calls compute the drive in torch, compare it with the last, and continue the walk
        assert torch.equal(a.run(50, 30, lum=lum.clone(), drive_gain=gain), b.run(50, 30, u=u.clone()))
        assert torch.equal(a.run(80, 30, lum=lum * 0.5, drive_gain=gain), b.run(80, 30, u=(lum * 0.5 * gain).clamp_(0, 1)))
    one = kernel.KernelStream(cam, keys, 17 * 23, one_shot=True)
    with pytest.raises(ValueError, match="lum has 5 values"):
        one.run(0, 10, lum=lum[:5], drive_gain=1.0)
    with pytest.raises(ValueError, match="either u, or lum"):
        one.run(0, 10, lum=lum, u=lum)


def _one_crossing_walk(u: np.ndarray, K: int, n0: int, T: int, S: np.ndarray, q: np.ndarray,
                       c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The noise-free subtractive-reset walk one crossing at a time, as the kernel defines it
    (every budget 1, the anchor S fixed): crossing at substep S + max(1, ceil(q / a)), then q += 1."""
    out = np.zeros((T, u.size), dtype=bool)
    q, c = q.copy(), c.copy()
    end = (n0 + T) * K
    for i in range(u.size):
        a = float(u[i]) / K
        if not a > 0.0:
            continue
        while True:
            kd = max(1.0, np.ceil(q[i] / a))
            if kd > end - S[i]:
                break
            out[(S[i] + int(kd) - 1 - n0 * K) // K, i] = True
            c[i] += 1
            q[i] += 1.0
    return out, q, c


@pytest.mark.parametrize("isa", ["scalar", "avx2"])
@pytest.mark.parametrize("substeps,init", [(125, "uniform-potential"), (1, "uniform-potential"),
                                           (7, "uniform-potential"), (7, "zero")])
def test_noise_free_subtract_walk_equals_the_one_crossing_walk(isa, substeps, init):
    # the ifm walk takes four crossings per step (charges q .. q + 3 moved on by 4): the same
    # spikes, charge and cycle count as one crossing at a time, including charges near whole
    # multiples of the drive (u = 1/2, 1/4, 1) and long runs (q in the thousands). The first call
    # starts from the initial charge q = 1 - U (1 for init zero) of the stream definition: the
    # AVX2 build lists the lit pixels of each 256 and sets four up at a time, so the drive has
    # dark runs longer and shorter than eight, and 740 pixels (three blocks of 256)
    if isa == "avx2" and not kernel.has_avx2():
        pytest.skip("this CPU has no AVX2")
    cam = load_camera({"base": "integrate-and-fire", "reset": "subtract", "init": init,
                       "sensor": {"substeps": substeps}, "effects": []})
    g = np.random.default_rng(substeps)
    u = np.concatenate([g.random(200), [0.0, 1.0, 0.5, 0.25, 1e-4, 0.999999, 0.75, 1 / 3]]).astype(np.float32)
    u = np.concatenate([u, g.random(492).astype(np.float32) * (g.random(492) < 0.3), np.zeros(37, np.float32),
                        [0.5, 0.0, 0.0]]).astype(np.float32)
    u[50:61] = 0.0
    u = torch.from_numpy(u)
    key = 11
    st = kernel.KernelStream(cam, torch.tensor([key]), u.numel(), threads=1, isa=isa)
    lit = u.numpy() > 0
    q0 = np.array([1.0 - ref.unif53(ref.mix(ref.stream_seed(key, i, kernel.STREAMS["init"])))
                   if init == "uniform-potential" else 1.0 for i in range(u.numel())])
    S0 = np.zeros(u.numel(), dtype=np.int64)
    want, q_want, c_want = _one_crossing_walk(u.numpy(), substeps, 0, 37, S0, q0, lit.astype(np.int64))
    assert np.array_equal(st.run(0, 37, u=u)[0].numpy(), want)  # draws the initial charges
    assert np.array_equal(st.q.numpy()[lit], q_want[lit]) and np.array_equal(st.cyc.numpy(), c_want)
    assert np.isnan(st.q.numpy()[~lit]).all() and np.array_equal(st.S.numpy(), S0)
    one_shot = kernel.KernelStream(cam, torch.tensor([key]), u.numel(), threads=1, isa=isa, one_shot=True)
    assert np.array_equal(one_shot.run(0, 37, u=u)[0].numpy(), want)
    for n0, T in ((37, 1), (38, 500), (538, 3000)):
        S, q, c = st.S.numpy().copy(), st.q.numpy().copy(), st.cyc.numpy().copy()
        out = st.run(n0, T, u=u)[0].numpy()
        want, q_want, c_want = _one_crossing_walk(u.numpy(), substeps, n0, T, S, q, c)
        assert np.array_equal(out, want)
        lit = u.numpy() > 0
        assert np.array_equal(st.q.numpy()[lit], q_want[lit]) and np.array_equal(st.cyc.numpy(), c_want)
        assert np.array_equal(st.S.numpy(), S)  # subtractive reset: the anchor stays
    assert st.q.numpy()[u.numpy() == 1.0].min() > 1000


@pytest.mark.parametrize("isa", ["scalar", "avx2"])
@pytest.mark.parametrize("cycle", [dict(sigma=0.05), dict(photons=50.0), dict(sigma=0.3, photons=4.0)],
                         ids=["threshold", "shot", "both"])
def test_noisy_subtract_walk_equals_the_one_crossing_walk(isa, cycle):
    # with subtractive reset and noisy budgets the walk adds up four crossings' charges before
    # their divisions: the same spikes, charge and cycle count as one crossing at a time with the
    # pixel's own budgets (kernel.budgets, checked against the stream definition above), including
    # a first call of one frame, a long one and budgets well below one (sigma 0.3: the 0.05 clamp)
    if isa == "avx2" and not kernel.has_avx2():
        pytest.skip("this CPU has no AVX2")
    effects = ([{"name": "threshold_noise", "sigma": cycle["sigma"]}] if "sigma" in cycle else []) + \
              ([{"name": "shot_noise", "photons_per_spike": cycle["photons"]}] if "photons" in cycle else [])
    K = 7
    cam = load_camera({"base": "integrate-and-fire", "reset": "subtract", "init": "uniform-potential",
                       "sensor": {"substeps": K}, "effects": effects})
    g = np.random.default_rng(5)
    u = torch.from_numpy(np.concatenate([g.random(60), [0.0, 1.0, 0.5, 1e-3]]).astype(np.float32))
    key = 29
    st = kernel.KernelStream(cam, torch.tensor([key]), u.numel(), threads=1, isa=isa)
    st.run(0, 5, u=u)  # draws the initial charges
    for n0, T in ((5, 1), (6, 300)):
        S, q, c = st.S.numpy().copy(), st.q.numpy().copy(), st.cyc.numpy().copy()
        out = st.run(n0, T, u=u)[0].numpy()
        want = np.zeros((T, u.numel()), dtype=bool)
        end = (n0 + T) * K
        for i in range(u.numel()):
            a = float(u[i]) / K
            if not a > 0.0:
                continue
            L = kernel.budgets(ref.stream_seed(key, i, kernel.STREAMS["cycle"]), int(c[i]), 2 * T + 8, **cycle)
            k = 0
            while True:
                kd = max(1.0, np.ceil(q[i] / a))
                if kd > end - S[i]:
                    break
                want[(S[i] + int(kd) - 1 - n0 * K) // K, i] = True
                q[i] += L[k]
                k += 1
            c[i] += k
        assert np.array_equal(out, want)
        lit = u.numpy() > 0
        assert np.array_equal(st.q.numpy()[lit], q[lit]) and np.array_equal(st.cyc.numpy(), c)
        assert want[:, lit].sum() > T * 0.25 * lit.sum()  # (the walks did fire)


@pytest.mark.parametrize("isa", ["scalar", "avx2"])
def test_dark_pixels_carry_their_state_across_drive_changes(isa):
    # a pixel without light in a call fires nothing and keeps its charge: after a drive change
    # the charge counted up to the call's first frame at the old drive, the anchor there; a pixel
    # never lit keeps no charge (NaN: drawn when it first sees light)
    if isa == "avx2" and not kernel.has_avx2():
        pytest.skip("this CPU has no AVX2")
    cam = load_camera("ifm")
    K = cam.sensor.substeps
    g = np.random.default_rng(8)
    u1 = torch.from_numpy(np.where(g.random(300) < 0.5, 0.0, g.random(300)).astype(np.float32))
    u2 = torch.from_numpy(np.where(g.random(300) < 0.5, 0.0, g.random(300)).astype(np.float32))
    st = kernel.KernelStream(cam, torch.tensor([3]), 300, threads=1, isa=isa)
    out1 = st.run(0, 50, u=u1)[0].numpy()
    assert not out1[:, u1.numpy() == 0].any() and out1[:, u1.numpy() > 0].any()
    never = (u1.numpy() == 0)
    assert np.isnan(st.q.numpy()[never]).all() and (st.cyc.numpy()[never] == 0).all()
    assert (st.S.numpy()[never] == 0).all()
    S1, q1, c1 = st.S.numpy().copy(), st.q.numpy().copy(), st.cyc.numpy().copy()
    out2 = st.run(50, 40, u=u2)[0].numpy()
    dark = u2.numpy() == 0
    assert not out2[:, dark].any()
    q_want = q1 - (50 * K - S1) * (u1.numpy().astype(np.float64) / K)
    assert np.array_equal(st.q.numpy()[dark], q_want[dark], equal_nan=True)
    assert (st.S.numpy()[dark] == 50 * K).all() and np.array_equal(st.cyc.numpy()[dark], c1[dark])
    # the same stream in one go equals the same calls in other chunks
    st2 = kernel.KernelStream(cam, torch.tensor([3]), 300, threads=1, isa=isa)
    parts = [st2.run(0, 20, u=u1), st2.run(20, 30, u=u1), st2.run(50, 40, u=u2)]
    assert np.array_equal(torch.cat(parts[:2], 1)[0].numpy(), out1) and np.array_equal(parts[2][0].numpy(), out2)


@pytest.mark.parametrize("reset", ["subtract", "zero"])
def test_dark_spikes_are_ored_into_the_base_models_spikes(reset):
    # the readout stage's own stream: a camera with dark spikes fires the spikes of the same
    # camera without them, OR the dark spikes it fires in the dark (dark pixels included, and
    # across calls: a pixel's charge waits for light)
    base = {"base": "integrate-and-fire", "reset": reset, "init": "uniform-potential", "effects": []}
    dark = dict(base, effects=[{"name": "dark_spikes", "mu": 20, "sigma": 6}])
    img = torch.rand(2, 12, 17, generator=torch.Generator().manual_seed(9))
    img[:, :, ::2] = 0.0
    parts = {}
    for name, cam, x in (("both", dark, img), ("base", base, img), ("dark", dark, torch.zeros_like(img))):
        sim = Simulator(cam, seed=6)
        parts[name] = torch.cat([sim.run(x, 30), sim.run(x.clone(), 50)], 1)
    assert torch.equal(parts["both"], parts["base"] | parts["dark"])
    assert parts["dark"].any() and parts["base"].any()


@pytest.mark.parametrize("model", ["spikingsim", "ifm", "pss", NOISY])
def test_thread_count_does_not_change_the_spikes(model):
    img = torch.rand(4, 64, 64, generator=torch.Generator().manual_seed(2))  # 16 tiles of work
    one = Simulator(model, seed=1, threads=1).run(img, 100)
    two = Simulator(model, seed=1, threads=2).run(img, 100)
    assert torch.equal(one, two)


@pytest.mark.parametrize("model", ["spikingsim", "released-code", "ifm", "pss", NOISY, VIDEO_CAM])
def test_packed_output_is_the_packed_bool_output_and_chunks_concatenate(model):
    img = torch.rand(2, 9, 13, generator=torch.Generator().manual_seed(3))  # 117 pixels: padding bits
    img[:, ::3] = 0.0  # dark pixels too (their state is carried without a walk)
    full = Simulator(model, seed=4).run(img, 120)
    packed = Simulator(model, seed=4).run(img, 120, packed=True)
    assert packed.dtype == torch.uint8 and packed.shape == (2, 120, 15)
    assert torch.equal(packed, pack_frames(full[:, :, 0]))
    sim = Simulator(model, seed=4)
    parts = [sim.run(img, n, packed=True) for n in (1, 7, 64, 48)]
    assert torch.equal(torch.cat(parts, 1), packed)


@pytest.mark.parametrize("model", ["spikingsim", "released-code", "ifm", "pss", NOISY, VIDEO_CAM])
@pytest.mark.parametrize("packed", [False, True])
def test_an_output_buffer_is_reused_only_once_free_and_leaks_nothing_of_its_last_call(model, packed, monkeypatch):
    monkeypatch.setattr(kernel, "_POOL_MIN_BYTES", 0)  # small shapes pool too
    monkeypatch.setattr(kernel, "_POOL", [])
    img = torch.rand(2, 1, 19, 21, generator=torch.Generator().manual_seed(8))
    img[:, :, ::3] = 0.0
    first = simulate(img, 60, model, seed=9, packed=packed)
    want = first.clone()
    ptr = first.data_ptr()
    view = first[1]
    first.fill_(255 if packed else True)  # what a reused buffer holds before the kernel writes
    del first
    other = simulate(img, 60, model, seed=9, packed=packed)  # `view` holds the buffer: not reused
    assert other.data_ptr() != ptr and torch.equal(other, want)
    del view, other
    again = simulate(img, 60, model, seed=9, packed=packed)
    assert again.data_ptr() == ptr and len(kernel._POOL) == 2  # the oldest free buffer: the filled one
    assert torch.equal(again, want)  # every byte rewritten
    assert kernel.release_outputs() == want.nbytes  # the idle one (other's) is freed; again's is in use
    assert kernel._POOL == [] and torch.equal(again, want)  # an output in use outlives the pool


@pytest.mark.parametrize("model", ["spikingsim", "released-code", "ifm", "pss", NOISY, NOISY_SUBTRACT,
                                   NOISE_FREE_ZERO, VIDEO_CAM])
def test_one_shot_simulate_keeps_no_state_and_gives_the_streams_spikes(model):
    # simulate() runs a single call whose kernel stream stores no per-pixel state: the same spikes
    # as a Simulator's first call, which keeps it (dark pixels included: their carry is skipped)
    img = torch.rand(3, 17, 23, generator=torch.Generator().manual_seed(5))
    img[:, ::4] = 0.0
    want = Simulator(model, seed=6, index=torch.arange(3)).run(img, 90)
    assert torch.equal(simulate(img[:, None], 90, model, seed=6), want)
    assert torch.equal(simulate(img[:, None], 90, model, seed=6, packed=True), pack_frames(want[:, :, 0]))
    cam = load_camera(model)
    if kernel.unsupported(cam) is None:
        st = kernel.KernelStream(cam, rng.derive_key(6, torch.arange(3)), 17 * 23, one_shot=True)
        assert st.S is None and st.q is None and st.cyc is None and st.dnext is None
        u = cam.drive(img.reshape(-1)).clamp(0.0, 1.0)
        st.run(0, 10, u=u)
        with pytest.raises(RuntimeError, match="one-shot"):
            st.run(10, 10, u=u)


@pytest.mark.parametrize("frames", [1, 2, 3, 16, 17, 18, 19, 40])
def test_one_shot_dark_spikes_skip_the_search_only_where_no_spike_can_fall(frames):
    # a one-shot call skips a pixel's first-offset search when its uniform lies above the
    # offset CDF at T - 1 (the offset is then >= T; four pixels' uniforms compared at once on
    # AVX2), and after each spike the gap search when the gap's uniform lies above the gap CDF
    # at what is left of the call; the table here has 17 entries (mu 3, sigma 1: up to
    # mu + 12 sigma + 2), so T = 16 ... 19 straddle its end, where the search clamps; 99 pixels
    # (four-lane groups and a remainder); the stateful stream takes neither shortcut
    cam = {"base": "integrate-and-fire", "reset": "zero", "effects": [
        {"name": "dark_spikes", "mu": 3.0, "sigma": 1.0}]}
    assert kernel._dark_tables(load_camera(cam).effects[0])[0].numel() == 17
    img = torch.zeros(4, 9, 11)
    img[:, :3] = 0.4
    want = Simulator(cam, seed=8, index=torch.arange(4)).run(img, frames)
    assert want.any()
    assert torch.equal(simulate(img[:, None], frames, cam, seed=8), want)


def test_the_kernel_refuses_a_dark_gap_table_other_than_one_two_three(monkeypatch):
    # dark_pixel's one-shot shortcut reads a gap off its table index (dark_k[j] = j + 1), so the
    # kernel checks the table it is given instead of trusting it
    cam = {"base": "integrate-and-fire", "reset": "zero", "effects": [
        {"name": "dark_spikes", "mu": 3.0, "sigma": 1.0}]}
    k, *rest = kernel._dark_tables(load_camera(cam).effects[0])
    monkeypatch.setattr(kernel, "_dark_tables", lambda effect: (k + 1, *rest))
    with pytest.raises(RuntimeError, match="invalid parameters"):
        simulate(torch.zeros(1, 1, 8, 8), 10, cam, seed=0)


def test_a_changed_drive_continues_the_charge_and_equal_drives_continue_the_walk():
    g = torch.rand(1, 16, 16, generator=torch.Generator().manual_seed(5))
    one = Simulator("spikingsim", seed=0).run(g, 200)
    sim = Simulator("spikingsim", seed=0)
    again = torch.cat([sim.run(g, 80), sim.run(g.clone(), 120)], 1)  # equal values, new tensor
    assert torch.equal(one, again)
    # static -> video -> static in one stream: rates stay those of the drive (ideal IF: rate = u)
    rate = load_camera("ifm").sensor.rate_per_lum
    lum = torch.full((1, 40, 40), 0.6)
    sim = Simulator("ifm", seed=0)
    parts = [sim.run(lum, 150), sim.run(lum.unsqueeze(1).expand(1, 150, 40, 40).contiguous()), sim.run(lum, 150)]
    counts = torch.cat(parts, 1)[0, :, 0].sum(0).double()
    # deterministic IF from a uniform phase: each pixel's count is floor or ceil of 450 u
    assert counts.min() >= np.floor(450 * rate * 0.6) and counts.max() <= np.ceil(450 * rate * 0.6)


def _rates(s: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    c = s.double().sum(1)  # [levels, pixels] counts
    T = s.shape[1]
    return c.mean(1).numpy() / T, c.std(1).clamp_min(0.5).numpy() / np.sqrt(c.shape[1]) / T


@pytest.mark.parametrize("model", ["spikingsim", "released-code", "pss", NOISY, VIDEO_CAM])
def test_kernel_and_torch_engine_agree_in_distribution(model):
    levels = torch.tensor([0.0, 0.05, 0.3, 0.7, 1.0])
    P, T = 300, 300
    img = levels.view(-1, 1).expand(-1, P).reshape(1, len(levels), P)
    out = {}
    for backend in ("kernel", "torch"):
        s = Simulator(model, seed=7, backend=backend).run(img, T)[0, :, 0]  # [T, L, P]
        out[backend] = s.permute(1, 0, 2)  # [L, T, P]
    (r1, e1), (r2, e2) = _rates(out["kernel"]), _rates(out["torch"])
    assert np.all(np.abs(r1 - r2) <= Z * np.hypot(e1, e2)), (r1, r2, e1, e2)
    for j in range(2, len(levels)):  # ISI laws where there are enough spikes
        isi = []
        for b in ("kernel", "torch"):
            x = out[b][j].numpy()
            isi.append(np.concatenate([np.diff(np.flatnonzero(x[:, p])) for p in range(P)]))
        assert stats.ks_2samp(*isi).pvalue > 1e-4, (model, float(levels[j]))


@dataclasses.dataclass(frozen=True)
class _ExtraCycle(CycleEffect):
    """A cycle effect the kernel does not know (test only): budget x 1.5."""

    name = "extra_cycle_for_test"
    factor: float = 1.5

    def cycle(self, level, draw):
        return level * self.factor


def test_cameras_the_kernel_cannot_run_fall_back_to_the_torch_engine_exactly():
    cam = load_camera("ifm")
    cam = cam.with_effects(list(cam.effects) + [_ExtraCycle()])
    assert backend_for(cam) == "torch" and rng_version_for(cam) == 1
    assert backend_for("spikingsim") == "kernel" and rng_version_for("spikingsim") == 2
    img = torch.full((1, 20, 20), 0.5)
    sim = Simulator(cam, seed=0)
    s = sim.run(img, 200)
    assert sim.backend == "torch" and sim.rng_version == 1
    # ideal IF with every budget 1.5 theta: rate u / 1.5
    u = cam.drive(torch.tensor(0.5)).item()
    assert abs(s.float().mean().item() - u / 1.5) < 1.0 / 200
    assert torch.equal(s, Simulator(cam, seed=0, backend="torch").run(img, 200))
    with pytest.raises(ValueError, match="backend"):
        Simulator(cam, seed=0, backend="kernel").run(img, 10)
    with pytest.raises(ValueError, match="backend"):
        Simulator("ifm", backend="fast")
    with pytest.raises(ValueError, match="threads"):
        Simulator("ifm", threads=0)


def test_rng_version_follows_the_backend(monkeypatch):
    assert Simulator("spikingsim", seed=0).rng_version == 2
    assert Simulator("spikingsim", seed=0, backend="torch").rng_version == 1
    monkeypatch.setenv("SPIKINGSIM_KERNEL", "0")
    assert rng_version_for("spikingsim") == 1
    sim = Simulator("pss", seed=0)
    sim.run(torch.zeros(1, 4, 4), 3)
    assert sim.backend == "torch"


def test_bad_isa_request_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("SPIKINGSIM_KERNEL_ISA", "sse9")
    with pytest.raises(ValueError, match="isa"):
        Simulator("ifm", seed=0).run(torch.zeros(1, 4, 4), 3)


def test_hdf5_writer_takes_kernel_packed_words_and_info_reports_the_rng_version(tmp_path):
    from spikingsim.formats.h5store import SpikeH5Dataset, SpikeH5Writer, h5_info
    from spikingsim.formats.io import file_info, format_info
    img = torch.rand(5, 1, 7, 9, generator=torch.Generator().manual_seed(6))  # 63 pixels: 1 padding bit
    packed = simulate(img, 30, "spikingsim", seed=2, packed=True)
    attrs = {"model": "spikingsim", "config": {}, "seed": 2, "source": "test", "split": "test"}
    for name, extra in (("new.h5", {"rng_version": 2}), ("old.h5", {})):
        with SpikeH5Writer(tmp_path / name, n_rows=5, height=7, width=9, frames=30, attrs=dict(attrs, **extra)) as w:
            w.write(packed, torch.arange(5))
    ds = SpikeH5Dataset(tmp_path / "new.h5", return_packed=True)
    assert all(torch.equal(torch.as_tensor(ds[i][0]), packed[i]) for i in range(5))
    assert h5_info(tmp_path / "new.h5")["rng_version"] == 2
    assert h5_info(tmp_path / "old.h5")["rng_version"] == 1  # written before streams had versions
    assert "rng_version: 2" in format_info(file_info(tmp_path / "new.h5"))


def test_compiled_threads_sets_the_compiled_default_whatever_torchs_count():
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        assert kernel.default_threads() == 1
        with kernel.compiled_threads(2):
            assert kernel.default_threads() == min(2, cpus) and torch.get_num_threads() == 1
            with kernel.compiled_threads(1):
                assert kernel.default_threads() == 1
            assert kernel.default_threads() == min(2, cpus)
            img = torch.rand(2, 40, 50, generator=torch.Generator().manual_seed(3))
            with kernel.profile() as rec:
                Simulator("spikingsim", seed=1).run(img, 60)
            assert rec[0]["threads"] == min(2, cpus)
        assert kernel.default_threads() == 1
    finally:
        torch.set_num_threads(before)
    with pytest.raises(ValueError, match="n: expected a thread count"):
        with kernel.compiled_threads(0):
            pass


def test_profile_records_each_call_without_changing_its_spikes():
    img = torch.rand(3, 20, 30, generator=torch.Generator().manual_seed(8))
    plain = Simulator("spikingsim", seed=2, index=torch.arange(3), threads=2).run(img, 180)
    with kernel.profile() as rec:
        sim = Simulator("spikingsim", seed=2, index=torch.arange(3), threads=2)
        timed = torch.cat([sim.run(img, 100), sim.run(img, 80)], 1)
    assert torch.equal(plain, timed)
    assert len(rec) == 2 and kernel._PROFILE is None  # one record per call; the hook is off again
    for r, T in zip(rec, (100, 80)):  # >= 1e5 pixel-frames each: both calls use 2 threads
        assert r["pixel_frames"] == 3 * 600 * T and r["threads"] == 2
        parts = ("before", "ctypes", "wall", "threads_start", "zero", "walk", "wait", "after")
        assert all(r[k] >= 0 for k in parts[1:] if k != "ctypes") and r["walk"] > 0
        # the C parts of the calling thread lie inside ssk_run's wall time
        assert r["threads_start"] + r["wait"] <= r["wall"]
