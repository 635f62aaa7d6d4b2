"""The fast engine against the literal Algorithm 1 reference, and its API contract.

The statistical tests run on both backends: the compiled kernel (rng version 2, the CPU default)
and the torch engine (rng version 1, the fallback for other devices).

Statistical tolerances: rates are compared with a z-bound on the difference of two means, whose
standard errors come from the spread of per-pixel spike counts (pixels are independent); ISI laws
with a two-sample KS test (conservative for discrete data). Seeds are fixed; Z = 4.5 gives a
false-failure probability below 1e-5 per comparison.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from scipy import stats

import spikingsim
from spikingsim import Simulator, load_camera, simulate
from reference import algorithm1

Z = 4.5
RATE = load_camera("spikingsim").sensor.rate_per_lum  # 0.4964 spikes/frame at G = 1


def _rate_and_se(spikes: np.ndarray) -> tuple[float, float]:
    """spikes bool [T, P] -> (mean rate, its standard error from per-pixel counts)."""
    counts = spikes.sum(0).astype(np.float64)
    T, P = spikes.shape
    return counts.mean() / T, max(counts.std(ddof=1), 0.5) / np.sqrt(P) / T


def _isis(spikes: np.ndarray) -> np.ndarray:
    """All inter-spike intervals (frames) of bool [T, P], pooled over pixels."""
    out = []
    for p in range(spikes.shape[1]):
        t = np.flatnonzero(spikes[:, p])
        if t.size > 1:
            out.append(np.diff(t))
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


BACKENDS = ["kernel", "torch"]


def _engine(levels, frames, cam, seed=0, per_level=400, backend="auto"):
    img = torch.tensor(levels, dtype=torch.float32).view(-1, 1).expand(-1, per_level).reshape(1, -1)
    s = Simulator(cam, seed=seed, backend=backend).run(img.view(1, 1, -1), frames)  # [1, T, 1, 1, P]
    return s[0, :, 0, 0].numpy().reshape(frames, len(levels), per_level)


def _reference(levels, frames, seed=1, per_level=400, **kw):
    g = np.repeat(np.asarray(levels, dtype=np.float64), per_level)
    return algorithm1(g, frames, **kw, seed=seed).reshape(frames, len(levels), per_level)


# G grid including black (0) and, with exposure gain 2.5, saturation (u >= 1 for G >= 0.81)
LEVELS = [0.0, 0.05, 0.2, 0.5, 0.8, 0.9, 1.0]

CASES = {
    # name: (camera mapping, reference kwargs)
    "paper-noise-free": ({"base": "integrate-and-fire", "reset": "zero", "effects": []},
                         dict(reset="zero")),
    "paper-shot-dark": ({"base": "integrate-and-fire", "reset": "zero", "effects": [
        {"name": "shot_noise", "photons_per_spike": 20}, {"name": "dark_spikes", "mu": 140, "sigma": 50}]},
        dict(reset="zero", photons_per_spike=20, dark=(140, 50))),
    "ifm": ({"base": "integrate-and-fire", "reset": "subtract", "effects": []}, dict(reset="subtract")),
    "saturating": ({"base": "integrate-and-fire", "reset": "zero", "exposure_gain": 2.5, "effects": [
        {"name": "shot_noise", "photons_per_spike": 50}]}, dict(reset="zero", photons_per_spike=50)),
}


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("case", sorted(CASES))
def test_rates_match_algorithm1_on_luminance_grid(case, backend):
    cam_d, ref_kw = CASES[case]
    cam = load_camera(cam_d)
    frames = 240
    fast = _engine(LEVELS, frames, cam, backend=backend)
    ref = _reference(LEVELS, frames, rate_per_lum=cam.sensor.rate_per_lum * cam.exposure_gain, **ref_kw)
    for j, g in enumerate(LEVELS):
        r1, se1 = _rate_and_se(fast[:, j])
        r2, se2 = _rate_and_se(ref[:, j])
        assert abs(r1 - r2) <= Z * np.hypot(se1, se2), (case, g, r1, r2, se1, se2)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("g", [0.15, 0.5, 0.9])
def test_isi_law_matches_algorithm1(g, backend):
    cam_d, ref_kw = CASES["paper-shot-dark"]
    cam = load_camera(cam_d)
    fast = _engine([g], 300, cam, per_level=600, backend=backend)[:, 0]
    ref = _reference([g], 300, per_level=600, rate_per_lum=cam.sensor.rate_per_lum, **ref_kw)[:, 0]
    i1, i2 = _isis(fast), _isis(ref)
    assert i1.size > 1000 and i2.size > 1000
    p = stats.ks_2samp(i1, i2).pvalue
    assert p > 1e-4, (g, p, np.bincount(i1)[:12], np.bincount(i2)[:12])


@pytest.mark.parametrize("backend", BACKENDS)
def test_dark_rate_and_isi_moments_match_inherent_noise(backend):
    cam = load_camera("spikingsim")
    frames = 3000
    s = simulate(torch.zeros(40, 100), frames, cam, seed=3, backend=backend)[:, 0].reshape(frames, -1).numpy()
    ds = cam.effect("dark_spikes")
    k, cdf, _ = ds._tables(torch.device("cpu"))
    pmf = torch.diff(cdf, prepend=torch.zeros(1, dtype=cdf.dtype)).numpy()
    kk = k.numpy().astype(np.float64)
    mean_gap = float((kk * pmf).sum())
    sd_gap = float(np.sqrt(((kk - mean_gap) ** 2 * pmf).sum()))
    r, se = _rate_and_se(s)
    assert abs(r - 1.0 / mean_gap) <= Z * se, (r, 1 / mean_gap, se)
    isi = _isis(s)
    # complete ISIs seen in a window of T frames: a gap of L frames fits at T - L positions, so the
    # observed law is p(L) (T - L) / norm (stationary renewal process)
    w = pmf * np.clip(frames - kk, 0, None)
    w /= w.sum()
    obs_mean = float((kk * w).sum())
    obs_sd = float(np.sqrt(((kk - obs_mean) ** 2 * w).sum()))
    # ISIs of one pixel are independent (renewal); pixels are independent
    assert abs(isi.mean() - obs_mean) <= Z * obs_sd / np.sqrt(isi.size), (isi.mean(), obs_mean)
    # sd of the sample sd ~ sd / sqrt(2n) for near-normal data (kurtosis of the truncated normal ~ 3)
    assert abs(isi.std() - obs_sd) <= Z * obs_sd / np.sqrt(2 * isi.size), (isi.std(), obs_sd)
    # the table is Eq. 8's N(140, 50), rounded and truncated to gaps >= 1: closed-form moments of a
    # normal truncated at 0.5 (continuity correction), plus 1/12 frame^2 of rounding variance
    alpha = (0.5 - 140.0) / 50.0
    lam = stats.norm.pdf(alpha) / stats.norm.sf(alpha)
    assert abs(mean_gap - (140.0 + 50.0 * lam)) < 0.02
    assert abs(sd_gap - np.sqrt(50.0 ** 2 * (1 + alpha * lam - lam ** 2) + 1 / 12)) < 0.02


@pytest.mark.parametrize("backend", BACKENDS)
def test_dark_rate_is_stationary_from_frame_zero(backend):
    cam = load_camera("spikingsim")
    s = simulate(torch.zeros(100, 100), 30, cam, seed=4, backend=backend)[:, 0].reshape(30, -1).numpy()
    r, se = _rate_and_se(s)
    k, cdf, _ = cam.effect("dark_spikes")._tables(torch.device("cpu"))
    pmf = torch.diff(cdf, prepend=torch.zeros(1, dtype=cdf.dtype))
    stationary = 1.0 / float((k.double() * pmf).sum())
    assert abs(r - stationary) <= Z * se, (r, stationary, se)


@pytest.mark.parametrize("backend", BACKENDS)
def test_ifm_rate_is_linear_in_luminance_and_zero_at_black(backend):
    levels = np.linspace(0.0, 1.0, 11)
    s = _engine(levels, 400, load_camera("ifm"), per_level=300, backend=backend)
    for j, g in enumerate(levels):
        r, se = _rate_and_se(s[:, j])
        if g == 0:
            assert r == 0.0
        # deterministic IF: each pixel fires floor or ceil of u*T + phase -> the mean over uniform
        # phases is u exactly; per-pixel spread gives the standard error
        assert abs(r - RATE * g) <= Z * se + 1e-12, (g, r, RATE * g)


def test_released_code_preset_doubles_the_rate_of_the_paper_preset():
    img = torch.ones(1, 50, 50)
    paper = simulate(img, 400, "paper", seed=0).float().mean().item()
    released = simulate(img, 400, "released-code", seed=0).float().mean().item()
    assert abs(paper - 0.496) < 0.01  # 125 / 252 substeps, plus 1/140 dark spikes ORed in
    assert abs(released - 0.99) < 0.01  # 250 / 252


@pytest.mark.parametrize("backend", BACKENDS)
def test_pss_is_an_independent_bernoulli_rate_code(backend):
    s = simulate(torch.full((60, 60), 0.6), 500, "pss", seed=0, backend=backend)[:, 0].reshape(500, -1).numpy()
    p = RATE * 0.6
    r = s.mean()
    assert abs(r - p) <= Z * np.sqrt(p * (1 - p) / s.size)
    x = s.astype(np.float64) - r
    lag1 = (x[1:] * x[:-1]).mean() / x.var()
    assert abs(lag1) <= Z / np.sqrt(x[1:].size)


def test_at_most_one_spike_per_frame_and_saturation():
    # far above saturation every frame holds exactly one spike (the 1-bit readout latch)
    s = simulate(torch.ones(1, 8, 8), 100, "ifm", seed=0, config={"exposure_gain": 5.0})
    assert bool(s.all())


def test_same_seed_same_spikes_different_seed_different():
    img = torch.rand(2, 1, 16, 16, generator=torch.Generator().manual_seed(0))
    a = simulate(img, 50, seed=7)
    b = simulate(img, 50, seed=7)
    c = simulate(img, 50, seed=8)
    assert torch.equal(a, b) and not torch.equal(a, c)
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    assert torch.equal(simulate(img, 20, generator=g1), simulate(img, 20, generator=g2))


@pytest.mark.parametrize("model", ["spikingsim", "released-code", "ifm", "pss",
                                   {"base": "integrate-and-fire", "effects": [
                                       {"name": "flicker", "frequency_hz": 100, "depth": 0.3},
                                       {"name": "threshold_noise", "sigma": 0.1},
                                       {"name": "dark_spikes"}]}])
@pytest.mark.parametrize("backend", BACKENDS)
def test_chunked_stream_equals_one_call(model, backend):
    img = torch.rand(3, 12, 12, generator=torch.Generator().manual_seed(1))
    idx = torch.arange(3)  # a batch of 3 luminance images, declared (else refused as RGB-looking)
    one = Simulator(model, seed=11, index=idx, backend=backend).run(img, 90)
    sim = Simulator(model, seed=11, index=idx, backend=backend)
    parts = [sim.run(img, n) for n in (1, 29, 40, 20)]
    assert torch.equal(torch.cat(parts, 1), one)


@pytest.mark.parametrize("backend", BACKENDS)
def test_video_stream_equals_one_call(backend):
    g = torch.Generator().manual_seed(2)
    video = torch.rand(2, 60, 10, 10, generator=g)
    one = Simulator("spikingsim", seed=3, backend=backend).run(video)
    sim = Simulator("spikingsim", seed=3, backend=backend)
    assert torch.equal(torch.cat([sim.run(video[:, :25]), sim.run(video[:, 25:])], 1), one)


@pytest.mark.parametrize("backend", BACKENDS)
def test_sample_stream_depends_only_on_seed_and_index(backend):
    img = torch.rand(6, 1, 10, 10, generator=torch.Generator().manual_seed(3))
    idx = torch.tensor([10, 3, 7, 0, 42, 5])
    full = simulate(img, 40, seed=9, index=idx, backend=backend)
    for j in range(6):
        alone = simulate(img[j], 40, seed=9, index=idx[j:j + 1], backend=backend)
        assert torch.equal(full[j], alone)
    perm = torch.tensor([5, 0, 2, 1, 4, 3])
    assert torch.equal(simulate(img[perm], 40, seed=9, index=idx[perm], backend=backend), full[perm])


def test_rgb_input_uses_bt601_luma_and_input_types_agree():
    g = torch.Generator().manual_seed(4)
    rgb8 = torch.randint(0, 256, (3, 9, 11), dtype=torch.uint8, generator=g)
    y = (0.299 * rgb8[0] + 0.587 * rgb8[1] + 0.114 * rgb8[2]).float() / 255
    assert torch.equal(simulate(rgb8, 30, seed=1), simulate(y.clamp(0, 1), 30, seed=1))
    from PIL import Image
    pil = Image.fromarray(rgb8.permute(1, 2, 0).numpy())
    assert torch.equal(simulate(pil, 30, seed=1), simulate(rgb8.numpy(), 30, seed=1))
    assert simulate(pil, 30, seed=1).shape == (30, 1, 9, 11)


@pytest.mark.parametrize("bad, arg", [
    (torch.tensor([[0.5, float("nan")]]), "images"),
    (torch.tensor([[0.5, float("inf")]]), "images"),
    (torch.tensor([[0.5, -0.1]]), "images"),
    (torch.tensor([[0.5, 1.5]]), "images"),
    (torch.zeros(2, 5, 5), "images"),          # 2 channels
    (torch.zeros(5), "images"),                # 1-D
    (torch.zeros(4, 4, dtype=torch.bool), "images"),
    (torch.zeros(4, 4, dtype=torch.int32), "images"),
    ("not an image", "images"),
])
def test_bad_images_raise_value_error_naming_the_argument(bad, arg):
    with pytest.raises(ValueError, match=arg):
        simulate(bad, 10, seed=0)


@pytest.mark.parametrize("frames", [0, -3, 2.5, True])
def test_bad_frames_raise(frames):
    with pytest.raises(ValueError, match="frames"):
        simulate(torch.zeros(4, 4), frames, seed=0)


def test_unknown_model_and_bad_parameters_raise():
    with pytest.raises(ValueError, match="model"):
        simulate(torch.zeros(4, 4), 5, "nonsense", seed=0)
    with pytest.raises(ValueError, match="dark_spikes.mu"):
        load_camera({"base": "integrate-and-fire", "effects": [{"name": "dark_spikes", "mu": -1}]})
    with pytest.raises(ValueError, match="unknown effect"):
        load_camera({"base": "integrate-and-fire", "effects": [{"name": "telepathy"}]})
    with pytest.raises(ValueError, match="seed"):
        simulate(torch.zeros(4, 4), 5, seed=-1)


def test_request_beyond_memory_is_refused_with_an_estimate():
    with pytest.raises(ValueError, match=r"frames: .*GiB"):
        simulate(torch.zeros(250, 400), 10 ** 10, seed=0)


def test_output_stays_on_the_input_device():
    s = simulate(torch.zeros(4, 4), 3, seed=0)
    assert s.device.type == "cpu" and s.dtype == torch.bool
    if torch.cuda.is_available():  # pragma: no cover - exercised on the GPU machine
        x = torch.rand(2, 1, 8, 8, device="cuda")
        assert simulate(x, 5, seed=0).device.type == "cuda"
        # the torch engine on both devices (the CPU default is the kernel, another stream):
        # integer hashes are exact on both devices; float ulps may move a rare crossing by a frame
        diff = (simulate(x, 50, seed=0).cpu() != simulate(x.cpu(), 50, seed=0, backend="torch")).float().mean().item()
        assert diff < 1e-3


def test_public_api_resolves_lazily_without_importing_torch_first():
    code = ("import sys, spikingsim; assert 'torch' not in sys.modules, 'import spikingsim imported torch'; "
            "names = spikingsim.__all__; [getattr(spikingsim, n) for n in names]; "
            "from spikingsim.simulation.engine import simulate; assert spikingsim.simulate is simulate; "
            "import spikingsim.data.transforms as t, spikingsim.data.datasets as d, spikingsim.formats.h5store as h; "
            "assert t.SpikeDataset.__module__ == 'spikingsim.data.transforms'; "
            "assert d.get_dataset.__module__ == 'spikingsim.data.datasets'; "
            "assert h.SpikeH5Dataset.__module__ == 'spikingsim.formats.h5store'; print(len(names))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert int(r.stdout) >= 9
    assert {"spikingsim", "released-code", "ifm", "pss"} <= set(spikingsim.preset_names())
