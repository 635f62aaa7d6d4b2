"""Tests for spikingsim.analysis.metrics: M1 (Eq. 9), M2 (Eq. 10) and ISI statistics.

Hand-computed cases write their arithmetic out; statistical checks use fixed seeds and tolerances
from the sampling error; the real-recording checks print what they measure.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.stats
import torch

from spikingsim.analysis import metrics as M

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "vidar_outdoor_static.npz"
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def train(T: int, *pixels: list[int]) -> torch.Tensor:
    """[T, 1, n] bool; pixel i fires at the frames listed in pixels[i]."""
    s = torch.zeros(T, 1, len(pixels), dtype=torch.bool)
    for i, frames in enumerate(pixels):
        s[list(frames), 0, i] = True
    return s


def with_counts(T: int, counts: list[int]) -> torch.Tensor:
    """[T, 1, n] bool with counts[i] spikes in pixel i (in the first frames)."""
    return train(T, *[range(c) for c in counts])


def random_spikes(shape, p: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(shape, generator=g) < p


def numpy_intervals(s: torch.Tensor) -> list[np.ndarray]:
    """Per-pixel ISIs of [..., T, H, W] spikes by np.diff (pixel order = flattened [..., H, W])."""
    flat = s.movedim(-3, -1).reshape(-1, s.shape[-3]).numpy()
    return [np.diff(np.flatnonzero(tr)) for tr in flat]


# ---------------------------------------------------------------------------- firing rate, M1


def test_firing_rate_is_spike_count_over_frames():
    s = with_counts(10, [5, 2, 0])
    torch.testing.assert_close(M.firing_rate(s), torch.tensor([[0.5, 0.2, 0.0]], dtype=torch.float64))
    assert M.firing_rate(s, dtype=torch.float32).dtype == torch.float32
    # uint8 / int numpy arrays and the [T, 1, H, W] channel layout read the same
    torch.testing.assert_close(M.firing_rate(s.numpy().astype(np.uint8)), M.firing_rate(s))
    torch.testing.assert_close(M.firing_rate(s.unsqueeze(1).to(torch.int32)), M.firing_rate(s))


def test_m1_hand_computed_with_zero_rate_pixel_excluded_or_count_matched():
    # T = 10. real rates .5 .2 .4 0, sim rates .4 .2 .6 .3
    real = with_counts(10, [5, 2, 4, 0])
    sim = with_counts(10, [4, 2, 6, 3])
    # per pixel: 1 - .1/.5 = .8 ; 1 - 0/.2 = 1 ; 1 - .2/.4 = .5 ; undefined (f(S) = 0)
    d = M.m1_details(real, sim)
    assert d["M1"] == pytest.approx((0.8 + 1.0 + 0.5) / 3)  # 0.7667
    assert (d["n_pixels"], d["n_excluded"], d["n_negative"]) == (3, 1, 0)
    assert math.isnan(d["per_pixel"][0, 3])
    # count_match: the dark real pixel is lit in sim -> scores 0: (.8 + 1 + .5 + 0) / 4 = .575
    c = M.m1_details(real, sim, zero_rate="count_match")
    assert c["M1"] == pytest.approx(0.575) and c["n_excluded"] == 0
    # ... and scores 1 when sim is dark too: (.8 + 1 + .5 + 1) / 4 = .825
    assert M.m1(real, with_counts(10, [4, 2, 6, 0]), zero_rate="count_match") == pytest.approx(0.825)


def test_m1_per_pixel_score_can_go_negative_and_is_clipped_only_on_request():
    real = with_counts(10, [1, 5])  # .1, .5
    sim = with_counts(10, [3, 5])  # .3, .5
    # pixel 0: 1 - |.1 - .3| / .1 = -1 ; pixel 1: 1 -> mean 0
    d = M.m1_details(real, sim)
    assert d["M1"] == pytest.approx(0.0) and d["n_negative"] == 1
    assert M.m1(real, sim, clip=True) == pytest.approx(0.5)  # (max(0, -1) + 1) / 2


def test_m1_of_identical_streams_is_one_and_of_all_dark_real_is_nan():
    s = random_spikes((50, 4, 4), 0.3, seed=0)
    assert M.m1(s, s) == 1.0
    dark = torch.zeros(50, 4, 4, dtype=torch.bool)
    assert math.isnan(M.m1(dark, s))
    assert M.m1(dark, dark, zero_rate="count_match") == 1.0


def test_m1_accepts_different_lengths_because_it_compares_rates():
    real = with_counts(10, [5])  # .5
    sim = with_counts(20, [10])  # .5
    assert M.m1(real, sim) == 1.0


# ---------------------------------------------------------------------------- M2


def test_m2_hand_computed_in_bits_summed_and_per_pixel():
    # T = 4. pixel 0: p = 2/4, q = 1/4 ; pixel 1: p = q = 1/4
    real = with_counts(4, [2, 1])
    sim = with_counts(4, [1, 1])
    # pixel 0: .5 log2(.5/.25) + .5 log2(.5/.75) = .5 * 1 + .5 * (1 - log2 3) = 1 - .5 log2 3
    kl0 = 1 - 0.5 * math.log2(3)  # 0.20752
    d = M.m2(real, sim)
    assert d["sum"] == pytest.approx(kl0)
    assert d["per_pixel"] == pytest.approx(kl0 / 2)
    torch.testing.assert_close(d["map"], torch.tensor([[kl0, 0.0]], dtype=torch.float64))
    assert d["n_regularised"] == 0 and d["eps"] == 1 / 8


def test_m2_probabilities_zero_and_one_give_finite_values():
    # T = 10, eps = 1/(2*10) = .05.
    #   px0 p=.3 q=0  -> q := eps : .3 log2(.3/.05) + .7 log2(.7/.95)
    #   px1 p=0  q=0  -> 0 (identical; no term is infinite, nothing replaced)
    #   px2 p=1  q=1  -> 0
    #   px3 p=.6 q=1  -> q := 1-eps : .6 log2(.6/.95) + .4 log2(.4/.05)
    #   px4 p=0  q=.5 -> 1 * log2(1/.5) = 1 (exact; 0 log 0 = 0)
    #   px5 p=1  q=.5 -> 1 * log2(1/.5) = 1
    real = with_counts(10, [3, 0, 10, 6, 0, 10])
    sim = with_counts(10, [0, 0, 10, 10, 5, 5])
    e = 0.05
    expect = [0.3 * math.log2(0.3 / e) + 0.7 * math.log2(0.7 / (1 - e)), 0.0, 0.0,
              0.6 * math.log2(0.6 / (1 - e)) + 0.4 * math.log2(0.4 / e), 1.0, 1.0]
    d = M.m2(real, sim)
    assert torch.isfinite(d["map"]).all()
    np.testing.assert_allclose(d["map"][0].numpy(), expect, rtol=1e-12, atol=1e-15)
    assert d["n_regularised"] == 2
    assert d["sum"] == pytest.approx(sum(expect))
    # an explicit eps replaces only the two impossible probabilities
    assert M.m2(real, sim, eps=0.01)["map"][0, 4].item() == pytest.approx(1.0)


def test_m2_sum_grows_with_resolution_but_per_pixel_does_not():
    real = random_spikes((40, 3, 3), 0.3, seed=1)
    sim = random_spikes((40, 3, 3), 0.2, seed=2)
    small = M.m2(real, sim)
    big = M.m2(real.repeat(1, 2, 2), sim.repeat(1, 2, 2))  # the same 9 pixels, 4 times each
    assert big["sum"] == pytest.approx(4 * small["sum"])
    assert big["per_pixel"] == pytest.approx(small["per_pixel"])
    assert M.m2(real, real)["sum"] == 0.0


def test_m2_from_rates_matches_scipy_entropy():
    g = torch.Generator().manual_seed(3)
    p = torch.rand(5, 7, generator=g, dtype=torch.float64) * 0.9 + 0.05
    q = torch.rand(5, 7, generator=g, dtype=torch.float64) * 0.9 + 0.05
    ref = sum(scipy.stats.entropy([a, 1 - a], [b, 1 - b], base=2)
              for a, b in zip(p.flatten().tolist(), q.flatten().tolist()))
    assert M.m2_from_rates(p, q, eps=0.01)["sum"] == pytest.approx(ref, rel=1e-12)


# ---------------------------------------------------------------------------- batching, devices


@pytest.mark.parametrize("device", DEVICES)
def test_m1_m2_batched_equal_per_item_and_stay_on_device(device):
    real = random_spikes((2, 3, 30, 1, 4, 5), 0.3, seed=4).to(device)
    sim = random_spikes((2, 3, 30, 1, 4, 5), 0.25, seed=5).to(device)
    m1 = M.m1(real, sim)
    m2 = M.m2(real, sim)
    assert m1.shape == (2, 3) and m1.device.type == device
    assert m2["sum"].shape == (2, 3) and m2["map"].shape == (2, 3, 4, 5)
    for i in range(2):
        for j in range(3):
            assert m1[i, j].item() == pytest.approx(M.m1(real[i, j], sim[i, j]), rel=1e-12)
            assert m2["sum"][i, j].item() == pytest.approx(M.m2(real[i, j], sim[i, j])["sum"], rel=1e-12)


@pytest.mark.parametrize("device", DEVICES)
def test_isi_statistics_pool_leading_dims_and_match_cpu(device):
    s = random_spikes((2, 60, 3, 4), 0.2, seed=6)
    iv, pix = M.isi_intervals(s.to(device))
    assert iv.device.type == device
    joined = torch.cat([s[0], s[1]], dim=-1)  # the same 24 pixels as one [T, 3, 8] stream
    assert M.isi_wasserstein(s, joined) == 0.0
    assert M.isi_cv(s.to(device)) == pytest.approx(M.isi_cv(joined))
    assert M.isi_cv(s.to(device), pooled=True) == pytest.approx(M.isi_cv(joined, pooled=True))


Z = torch.zeros(5, 3, 3, dtype=torch.bool)


@pytest.mark.parametrize("call,match", [
    (lambda: M.m1(Z, torch.zeros(5, 3, 4, dtype=torch.bool)), "sim"),
    (lambda: M.m1(torch.rand(5, 3, 3), Z), "real"),
    (lambda: M.m1(Z, torch.full((5, 3, 3), 3)), "sim"),
    (lambda: M.m1(Z, Z, zero_rate="drop"), "zero_rate"),
    (lambda: M.isi_histogram(Z, max_interval=0), "max_interval"),
    (lambda: M.isi_stats_by_brightness(Z, torch.zeros(3, 3), 2, max_interval=1.5), "max_interval"),
    (lambda: M.m2(Z, Z, eps=0.0), "eps"),
    (lambda: M.m2_from_rates(torch.tensor([[float("nan")]]), torch.tensor([[0.5]]), eps=0.1), "rate_real"),
    (lambda: M.m2_from_rates(torch.tensor([[0.5]]), torch.tensor([[1.5]]), eps=0.1), "rate_sim"),
    (lambda: M.isi_cv(Z, min_intervals=1), "min_intervals"),
    (lambda: M.isi_cv(Z, mask=torch.ones(2, 2, dtype=torch.bool)), "mask"),
    (lambda: M.isi_histogram(torch.tensor([1.5])), "intervals"),
    (lambda: M.isi_histogram(torch.tensor([0, 2])), "intervals"),
    (lambda: M.isi_histogram(torch.tensor([2]), edges=[3, 1]), "edges"),
    (lambda: M.isi_stats_by_brightness(Z, torch.zeros(3, 4), 2), "brightness"),
    (lambda: M.isi_stats_by_brightness(Z, torch.full((3, 3), float("nan")), 2), "brightness"),
    (lambda: M.isi_stats_by_brightness(Z, torch.zeros(3, 3), [0.5]), "bins"),
    (lambda: M.short_isi_fraction(Z, fraction=-1), "fraction"),
    (lambda: M.short_isi_fraction(Z, reference=torch.zeros(2, 2)), "reference"),
])
def test_bad_input_raises_value_error_naming_the_argument(call, match):
    with pytest.raises(ValueError, match=match):
        call()


# ---------------------------------------------------------------------------- ISIs


def test_isi_intervals_hand_computed_with_pixel_index_over_leading_dims():
    s = torch.zeros(2, 12, 2, 3, dtype=torch.bool)  # [B, T, H, W]
    s[0, [0, 3, 4], 0, 1] = True  # item 0, pixel (0, 1) -> index 0*6 + 0*3 + 1 = 1: ISIs 3, 1
    s[1, [2, 11], 1, 2] = True  # item 1, pixel (1, 2) -> index 1*6 + 1*3 + 2 = 11: ISI 9
    s[1, [5], 0, 0] = True  # a single spike: no interval
    iv, pix = M.isi_intervals(s)
    assert iv.tolist() == [3, 1, 9] and pix.tolist() == [1, 1, 11]
    assert iv.dtype == pix.dtype == torch.int64


def test_isi_intervals_match_numpy_diff_on_random_spikes():
    s = random_spikes((3, 80, 5, 6), 0.15, seed=7)
    iv, pix = M.isi_intervals(s)
    ref = numpy_intervals(s)
    assert iv.tolist() == np.concatenate(ref).tolist()
    assert pix.tolist() == np.repeat(np.arange(len(ref)), [len(r) for r in ref]).tolist()


def test_isi_histogram_unit_bins_and_explicit_edges():
    iv = torch.tensor([1, 2, 2, 3, 7, 10, 11])
    hist, edges = M.isi_histogram(iv, max_interval=4)  # ISI 1..4; 7, 10, 11 beyond
    assert hist.tolist() == [1, 2, 1, 0]
    assert edges.tolist() == [0.5, 1.5, 2.5, 3.5, 4.5]
    # [1, 3): 1, 2, 2 ; [3, 10] (last bin closed): 3, 7, 10 ; 11 outside
    hist, _ = M.isi_histogram(iv, edges=[1, 3, 10])
    assert hist.tolist() == [3, 3]
    dens, _ = M.isi_histogram(iv, edges=[1, 3, 10], density=True)
    assert dens.tolist() == [0.5, 0.5]
    s = train(20, [0, 2, 4, 7])  # ISIs 2, 2, 3 from spikes directly
    assert M.isi_histogram(s)[0].tolist() == [0, 2, 1]


def test_isi_cv_hand_computed_per_pixel_and_pooled():
    # pixel 0 ISIs 2, 4: mean 3, population std 1 -> CV 1/3
    # pixel 1 ISIs 2, 2: CV 0 ; pixel 2 ISIs 4, 4: CV 0 ; pixel 3 one ISI: too few -> NaN
    s = train(20, [0, 2, 6], [0, 2, 4], [1, 5, 9], [3, 8])
    cv = M.isi_cv_per_pixel(s)
    assert cv[0, :3].tolist() == pytest.approx([1 / 3, 0.0, 0.0]) and math.isnan(cv[0, 3])
    assert M.isi_cv(s) == pytest.approx(1 / 9)  # mean of 1/3, 0, 0
    # pooled over pixels 1 and 2: ISIs 2, 2, 4, 4 -> mean 3, std 1 -> 1/3
    assert M.isi_cv(s, mask=torch.tensor([[False, True, True, False]]), pooled=True) == pytest.approx(1 / 3)
    # pooled over all pixels with >= min_intervals ISIs: 2,4,2,2,4,4 -> 1/3; with pixel 3's
    # single ISI of 5 (min_intervals does not apply to a pooled CV only through this filter):
    assert M.isi_cv(s, pooled=True) == pytest.approx(1 / 3)
    all_iv = np.array([2, 4, 2, 2, 4, 4, 5])
    assert M.isi_stats_by_brightness(s, torch.zeros(1, 4), [0.0, 1.0])[0]["cv_pooled"] == pytest.approx(
        all_iv.std() / all_iv.mean())


def test_isi_cv_per_pixel_matches_numpy_on_random_spikes():
    s = random_spikes((100, 6, 7), 0.1, seed=8)
    ref = np.array([r.std() / r.mean() if len(r) >= 3 else np.nan for r in numpy_intervals(s)])
    np.testing.assert_allclose(M.isi_cv_per_pixel(s, min_intervals=3).flatten().numpy(), ref, rtol=1e-12)


def test_isi_cv_of_bernoulli_spikes_is_that_of_the_window_sampled_geometric():
    # A Bernoulli(p) pixel has geometric ISIs (CV sqrt(1 - p)). Inside a window of T frames an
    # ISI of k frames is seen (T - k) p^2 (1-p)^(k-1) times on average, so the expected pooled
    # CV is that of the geometric law tilted by (T - k); the tolerance is 4 delta-method SEs.
    p, T = 0.2, 600
    s = random_spikes((T, 20, 20), p, seed=9)
    got = M.isi_cv(s, pooled=True)
    k = np.arange(1, T, dtype=np.float64)
    w = (T - k) * (1 - p) ** (k - 1)
    w /= w.sum()
    mu = (w * k).sum()
    var = (w * (k - mu) ** 2).sum()
    expect = math.sqrt(var) / mu
    iv = M.isi_intervals(s)[0].double().numpy()
    m, sd = iv.mean(), iv.std()
    m3, m4 = ((iv - m) ** 3).mean(), ((iv - m) ** 4).mean()
    c = sd / m
    se = c * math.sqrt((sd**2 / m**2 - m3 / (m * sd**2) + (m4 - sd**4) / (4 * sd**4)) / iv.size)
    print(f"Bernoulli p={p}: pooled ISI CV {got:.4f}, expected {expect:.4f} "
          f"(untilted sqrt(1-p) = {math.sqrt(1 - p):.4f}), SE {se:.4f}")
    assert abs(got - expect) < 4 * se


def test_isi_median_per_pixel_matches_numpy_median():
    s = random_spikes((2, 90, 4, 5), 0.12, seed=10)
    s[0, :, 0, 0] = False  # a silent pixel -> NaN
    got = M.isi_median_per_pixel(s).flatten().numpy()
    ref = np.array([np.median(r) if len(r) else np.nan for r in numpy_intervals(s)])
    np.testing.assert_array_equal(got, ref)


def test_isi_wasserstein_equals_scipy_and_accepts_spikes_or_interval_lists():
    g = np.random.default_rng(11)
    a = torch.from_numpy(g.integers(1, 30, 500))
    b = torch.from_numpy(g.geometric(0.1, 700))
    assert M.isi_wasserstein(a, b) == pytest.approx(scipy.stats.wasserstein_distance(a.numpy(), b.numpy()))
    # shifting every ISI by one frame moves the distribution by exactly 1
    assert M.isi_wasserstein(a, a + 1) == pytest.approx(1.0)
    s1, s2 = random_spikes((100, 5, 5), 0.2, seed=12), random_spikes((100, 5, 5), 0.1, seed=13)
    i1, i2 = M.isi_intervals(s1)[0], M.isi_intervals(s2)[0]
    ref = scipy.stats.wasserstein_distance(i1.numpy(), i2.numpy())
    assert M.isi_wasserstein(s1, s2) == pytest.approx(ref)
    assert M.isi_wasserstein(s1, i2) == M.isi_wasserstein(s1, s2)
    assert math.isnan(M.isi_wasserstein(s1, torch.zeros(100, 5, 5, dtype=torch.bool)))


def test_isi_stats_by_brightness_hand_computed():
    #   A: brightness .1 -> bin [0, .2)   ISIs 2, 4, 2
    #   B: brightness .25 -> bin [.2, .5] ISIs 5, 5, 5
    #   C: brightness .5 -> bin [.2, .5] (last bin closed) ISI 3 (too few for a per-pixel CV)
    #   D: brightness .9 -> outside every bin, ignored
    s = train(20, [0, 2, 6, 8], [0, 5, 10, 15], [1, 4], range(20))
    brightness = torch.tensor([[0.1, 0.25, 0.5, 0.9]])
    rows = M.isi_stats_by_brightness(s, brightness, [0.0, 0.2, 0.5], max_interval=4)
    assert len(rows) == 2
    a, bc = rows
    assert (a["lo"], a["hi"], a["n_pixels"], a["n_intervals"]) == (0.0, 0.2, 1, 3)
    assert a["mean"] == pytest.approx(8 / 3)
    # var = (4 + 16 + 4)/3 - (8/3)^2 = 8/9 -> CV = sqrt(8/9) / (8/3) = sqrt(2)/4
    assert a["cv"] == pytest.approx(math.sqrt(2) / 4) and a["cv_pooled"] == pytest.approx(math.sqrt(2) / 4)
    assert a["histogram"] == [0, 2, 0, 1] and a["overflow"] == 0
    assert (bc["n_pixels"], bc["n_intervals"]) == (2, 4)
    assert bc["mean"] == pytest.approx(18 / 4)
    assert bc["cv"] == 0.0  # only B qualifies
    # pooled 5, 5, 5, 3: var = (75 + 9)/4 - 4.5^2 = .75
    assert bc["cv_pooled"] == pytest.approx(math.sqrt(0.75) / 4.5)
    assert bc["histogram"] == [0, 0, 1, 0] and bc["overflow"] == 3
    # an int number of bins spans brightness's range: [.1, .5) and [.5, .9]
    rows2 = M.isi_stats_by_brightness(s, brightness, 2)
    assert [r["n_pixels"] for r in rows2] == [2, 2]


def test_isi_w1_by_brightness_is_count_weighted_mean_of_per_bin_distances():
    # bin 0: real ISIs 4 (x9), sim ISIs 5 (x7) -> W1 = 1
    # bin 1: real ISIs 2 (x19), sim ISIs 4 (x9) -> W1 = 2
    # weighted by real counts: (9 * 1 + 19 * 2) / 28 = 47/28
    real = train(40, range(0, 40, 4), range(0, 40, 2))
    sim = train(40, range(0, 40, 5), range(0, 40, 4))
    d = M.isi_w1_by_brightness(real, sim, torch.tensor([[0.25, 0.5]]), [0.0, 0.4, 1.0])
    assert [b["w1"] for b in d["bins"]] == pytest.approx([1.0, 2.0])
    assert [(b["n_real"], b["n_sim"]) for b in d["bins"]] == [(9, 7), (19, 9)]
    assert d["w1"] == pytest.approx(47 / 28)
    # an empty bin gets NaN and no weight
    d = M.isi_w1_by_brightness(real, sim, torch.tensor([[0.25, 0.5]]), [0.0, 0.4, 1.0, 2.0])
    assert math.isnan(d["bins"][2]["w1"]) and d["w1"] == pytest.approx(47 / 28)


def test_short_isi_excess_uses_the_real_pixels_median_for_both_streams():
    # pixel 0: real every 10 frames (median 10, threshold 5); sim adds spikes at 12 and 33:
    #   sim ISIs 10, 2, 8, 10, 3, 7 -> 2 and 3 are short: 2/6 ; real 0/4
    # pixel 1: one real spike (no median) -> its sim ISIs are not counted
    real = train(41, [0, 10, 20, 30, 40], [5])
    sim = train(41, [0, 10, 12, 20, 30, 33, 40], [1, 2, 3])
    d = M.short_isi_excess(real, sim)
    assert (d["real"], d["n_real"], d["n_sim"]) == (0.0, 4, 6)
    assert d["sim"] == pytest.approx(1 / 3) and d["excess"] == pytest.approx(1 / 3)
    # against its own medians, sim pixel 0 (median 7.5, threshold 3.75) has the same 2 short
    # ISIs and pixel 1 (ISIs 1, 1, median 1) none
    own = M.short_isi_fraction(sim)
    assert (own["n_short"], own["n_intervals"]) == (2, 8)


# ---------------------------------------------------------------------------- real recording


@pytest.fixture(scope="module")
def real():
    if not REAL.exists():
        pytest.skip(f"real recording not found at {REAL}")
    arr = np.load(REAL)["arr_0"]  # uint8 H x W x T = 250 x 400 x 500
    return torch.from_numpy(arr).permute(2, 0, 1)  # [T, H, W]


@pytest.mark.parametrize("frames,issue_value", [(100, 0.975), (200, 0.988)])
def test_real_vs_real_m1_repeatability_matches_the_issue(real, frames, issue_value):
    # Window A = the first `frames` frames, window B = the next `frames` (disjoint, adjacent).
    a, b = real[:frames], real[frames:2 * frames]
    d = M.m1_details(a, b)
    m2 = M.m2(a, b)
    print(f"real vs real, {frames / 40} ms: M1 {d['M1']:.4f} (excluded {d['n_excluded']}), "
          f"M2 sum {m2['sum']:.3f} bits, per pixel {m2['per_pixel']:.2e}")
    # The issue's numbers were measured independently and printed to 3 decimals.
    assert abs(d["M1"] - issue_value) <= 0.0005 + 1e-9
    assert M.m1(a, a) == 1.0


def test_real_recording_isis_are_regular_at_moderate_rates(real):
    # A deterministic IF pixel with period between k and k+1 frames alternates k and k+1, so
    # quantisation alone gives CV <= 0.5/k <= 0.1 for rates 0.1-0.2 (k >= 5); a Bernoulli rate
    # code at those rates has CV sqrt(1 - r) >= 0.89. Bound 0.15 = quantisation ceiling + 50%
    # for real jitter, still 6x below the Bernoulli value.
    rate = M.firing_rate(real)
    mask = (rate >= 0.1) & (rate < 0.2)
    cv = M.isi_cv(real, mask=mask)
    rows = M.isi_stats_by_brightness(real, rate, [0.1, 0.2, 1.0])  # bin 0 = [0.1, 0.2)
    print(f"real recording, 0.1-0.2 spikes/frame: {int(mask.sum())} pixels, per-pixel ISI CV {cv:.4f}, "
          f"pooled {rows[0]['cv_pooled']:.4f}")
    assert cv == pytest.approx(rows[0]["cv"])
    assert cv < 0.15


def test_real_recording_has_almost_no_short_isis(real):
    a, b = real[:250], real[250:]
    d = M.short_isi_excess(a, b)
    print(f"real recording: ISIs < half the pixel's median: A {d['real']:.2e}, B {d['sim']:.2e}")
    assert d["real"] < 1e-3 and d["sim"] < 1e-3


def test_docstring_examples_run():
    import doctest

    result = doctest.testmod(M, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
