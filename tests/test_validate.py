"""Tests for spikingsim.analysis.validate (the paper's Table II experiment) and spikingsim.cli.reconstruct.

Recordings are small synthetic ones (20 x 30 pixels, 400 frames = 10 ms) written in every
supported format; rate curves use a reduced sample where the assertion does not depend on it.
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
import scipy.stats
import torch

from spikingsim.formats import io
from spikingsim.cli import reconstruct as RC
from spikingsim.analysis import validate as V
from spikingsim.cli import validate as VC
from spikingsim.simulation.engine import simulate

H, W, T = 20, 30, 400
FAST = {"curve_frames": 100, "curve_pixels": 64}  # rate curves where precision does not matter


def _parser(add):
    p = argparse.ArgumentParser()
    add(p)
    return p


def run_cli(argv):
    return VC.main(_parser(VC.add_arguments).parse_args([str(a) for a in argv]))


@pytest.fixture(scope="module")
def static_scene():
    """A static 20 x 30 gradient (rates 0.05..0.45 spikes/frame) seen by a noise-free IF."""
    g = torch.linspace(0.1, 0.9, W).expand(H, W).contiguous()
    return simulate(g, T, "ifm", seed=3)[:, 0]


@pytest.fixture(scope="module")
def files(tmp_path_factory, static_scene):
    d = tmp_path_factory.mktemp("rec")
    out = {}
    for ext in ("npz", "dat", "h5"):
        out[ext] = io.write_spikes(d / f"static.{ext}", static_scene)
    return out


def moving_bar() -> torch.Tensor:
    """A bright 4-pixel-wide vertical bar crossing a dim background once in 400 frames."""
    frames = torch.full((T, H, W), 0.2)
    for t in range(T):
        x0 = int(t * (W - 4) / T)
        frames[t, :, x0:x0 + 4] = 0.9
    from spikingsim.simulation.engine import Simulator
    return Simulator("ifm", seed=5).run(frames[None], None)[0, :, 0]


def test_json_has_every_model_protocol_window_row_and_notes_for_windows_that_do_not_fit(files, tmp_path):
    out = tmp_path / "r.json"
    # 12 ms = 480 frames does not fit a 400-frame recording at all; 7.5 ms (300) fits once but not twice.
    rc = run_cli([files["npz"], "--windows", "2.5,5,7.5,12", "--models", "ifm,pss", "--json", out,
                  "--plot", tmp_path / "r.png", "--markdown", tmp_path / "r.md", "--no-progress",
                  "--curve-frames", 100, "--curve-pixels", 64])
    assert rc == 0
    rep = json.loads(out.read_text())
    assert rep["frames"] == T and (rep["height"], rep["width"]) == (H, W)
    got = {(r["model"], r["protocol"], r["window_ms"]) for r in rep["rows"]}
    want = {(m, "same-window", w) for m in ("ifm", "pss") for w in (2.5, 5.0, 7.5)}
    want |= {(m, "holdout", w) for m in ("ifm", "pss", "real") for w in (2.5, 5.0)}
    assert got == want
    for r in rep["rows"]:
        for k in ("M1", "M2", "M2_per_pixel", "isi_w1", "isi_cv", "short_isi_fraction"):
            assert k in r and r[k] is not None, (k, r["model"], r["protocol"])
        assert r["window_frames"] == round(r["window_ms"] * 40)
        if r["protocol"] == "holdout":
            n = r["window_frames"]
            assert r["intensity_frames"] == [0, n] and r["compared_frames"] == [n, 2 * n]
    notes = " ".join(rep["notes"])
    assert "window 12 ms (480 frames) skipped for both protocols" in notes
    assert "window 7.5 ms (300 frames) skipped for holdout" in notes
    assert (tmp_path / "r.png").stat().st_size > 10_000
    md = (tmp_path / "r.md").read_text()
    assert md.splitlines()[5].startswith("spikingsim validate ")  # the regenerating command comes first
    assert "skipped: does not fit" in md and "gallery / lake / flower / street" in md


def test_same_window_noise_free_if_reproduces_the_window_by_construction(static_scene):
    # Why M1 = 1 and M2 = 0 here: the IF input is the luminance whose expected rate is the
    # window's measured rate n/N, and a noise-free subtractive-reset IF with initial potential
    # V0 ~ U[0, 1) fires exactly floor(V0 + N u) times in N frames -- exactly n when N u = n.
    # The only error is the measured curve's: each level averages P pixels whose counts in F
    # frames are floor or ceil of F u, so its rate error has SE <= 0.5 / (F sqrt(P)); a pixel's
    # count then differs from n (by one) with probability |N * error|. Bound with 4 SE:
    F, P = 250, 1024
    rep = V.validate(static_scene, windows_ms=[2.5, 5], models=["ifm"], seed=0, curve_frames=F, curve_pixels=P)
    for w in (2.5, 5.0):
        N = round(w * 40)
        row = next(r for r in rep["rows"] if r["model"] == "ifm" and r["protocol"] == "same-window"
                   and r["window_ms"] == w)
        n = static_scene[:N].sum(0).double()
        assert float(n.min()) >= 1
        p_mismatch = min(1.0, N * 4 * 0.5 / (F * math.sqrt(P)))
        # at most a fraction p_mismatch of pixels are off by one spike; a pixel off by one loses 1/n
        # of M1 and gains at most the KL divergence between n/N and (n +- 1)/N in M2.
        k = n.clamp(max=N - 1)
        p, q_up, q_dn = k / N, (k + 1) / N, (k - 1).clamp(min=0.5) / N
        kl = torch.maximum(_kl(p, q_up), _kl(p, q_dn))
        assert 1 - row["M1"] <= p_mismatch * float((1 / n).max()) + 1e-12
        assert row["M2_per_pixel"] <= p_mismatch * float(kl.max()) + 1e-12
        assert row["M1"] > 0.999 and row["n_regularised"] == 0
        # the same stream under holdout is only as close as the camera is to itself
        hold = next(r for r in rep["rows"] if r["model"] == "ifm" and r["protocol"] == "holdout"
                    and r["window_ms"] == w)
        real = next(r for r in rep["rows"] if r["model"] == "real" and r["window_ms"] == w)
        assert hold["M1"] < row["M1"] and real["M1"] < 1


def _kl(p, q):
    return p * torch.log2(p / q) + (1 - p) * torch.log2((1 - p) / (1 - q))


def test_dat_and_h5_recordings_give_the_same_rows_as_npz(files, tmp_path):
    reps = {}
    for ext, path in files.items():
        extra = ["--height", H, "--width", W] if ext == "dat" else []
        out = tmp_path / f"{ext}.json"
        run_cli([path, *extra, "--windows", "2.5", "--models", "ifm", "--json", out, "--no-progress",
                 "--curve-frames", 100, "--curve-pixels", 64])
        reps[ext] = json.loads(out.read_text())
    strip = lambda rep: [{k: v for k, v in r.items()} for r in rep["rows"]]  # noqa: E731
    assert strip(reps["dat"]) == strip(reps["npz"]) == strip(reps["h5"])


def test_moving_scene_is_flagged_and_static_scenes_are_not(static_scene):
    bar = moving_bar()
    sc = V.scene_stationarity(bar)
    assert not sc["static"] and sc["dispersion"] > sc["dispersion_threshold"]
    # an object that appears in the second half is seen pixel by pixel too
    pop = moving_bar().clone()
    pop[T // 2:, 5:15, 5:15] = True
    sp = V.scene_stationarity(pop)
    assert not sp["static"] and sp["n_changed"] > sp["threshold"]
    rep = V.validate(bar, windows_ms=[2.5], models=["ifm"], **FAST)
    assert any("scene not static" in n for n in rep["notes"])
    assert not rep["scene"]["static"]
    # A static scene is not flagged, neither for regular IF pixels nor for the noisiest (Bernoulli)
    # pixels, for which the binomial null is exact.
    assert V.scene_stationarity(static_scene)["static"]
    g = torch.linspace(0.1, 0.9, W).expand(H, W).contiguous()
    pss = simulate(g, T, "pss", seed=4)[:, 0]
    sp = V.scene_stationarity(pss)
    assert sp["static"]
    # and the static IF recording is far below Poisson dispersion (its counts differ by <= 1)
    assert V.scene_stationarity(static_scene)["dispersion"] < 0.5 < sp["dispersion"]


def test_scene_check_thresholds_are_the_binomial_and_dispersion_bounds():
    s = torch.zeros(10, 100, 100, dtype=torch.bool)
    s[::2] = True  # every pixel: 3 spikes in the first half, 2 in the second -> term 1/5
    sc = V.scene_stationarity(s)
    assert sc["threshold"] == int(scipy.stats.binom.isf(V.STATIC_FAMILY_P, 10_000, V.STATIC_ALPHA))
    z = scipy.stats.norm.isf(V.STATIC_FAMILY_P)
    assert sc["dispersion_threshold"] == pytest.approx(1 + z * math.sqrt(2 / 10_000))
    assert sc["dispersion"] == pytest.approx(0.2)
    assert sc["static"] and sc["n_changed"] == 0


def test_gain_is_raised_only_when_the_recording_outruns_the_model():
    cam, (lv, r), info = V.fit_model("pss", 0.3, frames=100, pixels=64)
    assert not info["gain_raised"] and info["exposure_gain"] == 1.0
    cam, (lv, r), info = V.fit_model("pss", 0.8, frames=100, pixels=64)
    assert info["gain_raised"] and info["reaches_max_rate"] and info["rate_at_G1"] >= 0.8
    # Bernoulli rate = gain * 0.496 G; the gain is set for 2 % headroom
    assert info["exposure_gain"] == pytest.approx(0.8 * 1.02 / float(load_rate_at_1("pss")), rel=1e-6)


def load_rate_at_1(model):
    from spikingsim.simulation.camera import load_camera
    return load_camera(model).expected_rate(1.0)


@pytest.mark.parametrize("argv, needle", [
    (["--windows", "abc"], "--windows"),
    (["--windows", "-1"], "--windows"),
    (["--seed", "-3"], "--seed"),
])
def test_bad_cli_arguments_are_usage_errors_naming_the_option(files, tmp_path, capsys, argv, needle):
    with pytest.raises(SystemExit) as e:
        _parser(VC.add_arguments).parse_args([str(files["npz"]), "--json", str(tmp_path / "x.json"), *argv])
    assert e.value.code == 2 and needle in capsys.readouterr().err


@pytest.mark.parametrize("argv, needle", [
    (["--models", "no-such-model"], "--models"),
    (["--json", "out.txt"], "--json"),
    (["--plot", "out.jpg"], "--plot"),
])
def test_bad_values_raise_value_errors_naming_the_option(files, tmp_path, argv, needle):
    args = ["--json", tmp_path / "x.json", *argv] if argv[0] != "--json" else argv
    with pytest.raises(ValueError, match=needle):
        run_cli([files["npz"], *args, "--no-progress"])


def test_functional_core_rejects_bad_input(static_scene):
    with pytest.raises(ValueError, match="windows_ms"):
        V.validate(static_scene, windows_ms=[0], models=["ifm"])
    with pytest.raises(ValueError, match="windows_ms"):
        V.validate(static_scene, windows_ms=[float("nan")], models=["ifm"])
    with pytest.raises(ValueError, match="windows_ms.*shorter than one readout frame"):
        V.validate(static_scene, windows_ms=[0.01], models=["ifm"])  # 0.4 frames of 25 us
    with pytest.raises(ValueError, match="models"):
        V.validate(static_scene, windows_ms=[2.5], models=[])
    with pytest.raises(ValueError, match="spikes"):
        V.validate(static_scene.float(), windows_ms=[2.5], models=["ifm"])
    with pytest.raises(ValueError, match="spikes"):
        V.validate(static_scene[0], windows_ms=[2.5], models=["ifm"])
    with pytest.raises(ValueError, match="seed"):
        V.validate(static_scene, windows_ms=[2.5], models=["ifm"], seed=-1)
    with pytest.raises(FileNotFoundError):
        run_cli(["/nonexistent/rec.npz", "--json", "/tmp/x.json", "--no-progress"])


def test_real_row_compares_window_a_with_window_b(static_scene):
    rep = V.validate(static_scene, windows_ms=[2.5], models=["pss"], **FAST)
    real = next(r for r in rep["rows"] if r["model"] == "real")
    from spikingsim.analysis import metrics
    A, B = static_scene[:100], static_scene[100:200]
    assert real["M1"] == pytest.approx(metrics.m1(B, A))
    assert real["M2"] == pytest.approx(metrics.m2(B, A)["sum"])
    # PSS is a Bernoulli code: its ISIs are geometric, far less regular than the IF "camera"
    pss = next(r for r in rep["rows"] if r["model"] == "pss" and r["protocol"] == "same-window")
    assert pss["isi_cv"] > 3 * pss["isi_cv_real"] and pss["short_isi_fraction"] > real["short_isi_fraction"]


# -- reconstruct CLI -----------------------------------------------------------------------------

def run_rc(argv):
    return RC.main(_parser(RC.add_arguments).parse_args([str(a) for a in argv]))


def test_reconstruct_cli_writes_png_and_gif(files, tmp_path):
    import cv2
    png = tmp_path / "a.png"
    assert run_rc([files["npz"], "--method", "tfw", "--out", png, "--percentiles", "none"]) == 0
    img = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
    spikes = io.read_spikes(files["npz"])
    want = np.rint(np.clip(spikes.float().mean(0).numpy(), 0, 1) * 255).astype(np.uint8)
    assert img.shape == (H, W) and np.array_equal(img, want)
    gif = tmp_path / "a.gif"
    assert run_rc([files["dat"], "--height", H, "--width", W, "--method", "tfp", "--window-ms", "2.5",
                   "--out", gif]) == 0
    from PIL import Image
    assert Image.open(gif).n_frames > 1


@pytest.mark.parametrize("argv, needle", [
    (["--method", "tfp"], "--window-ms"),
    (["--method", "tfw", "--window-ms", "20"], "--window-ms"),
    (["--method", "tfw", "--start-ms", "11"], "--start-ms"),
    (["--method", "tfi", "--window-ms", "1"], "--window-ms"),
])
def test_reconstruct_cli_errors_name_the_option(files, tmp_path, argv, needle):
    with pytest.raises(ValueError, match=needle):
        run_rc([files["npz"], *argv, "--out", tmp_path / "x.png"])
    with pytest.raises(ValueError, match="--out"):
        run_rc([files["npz"], "--out", tmp_path / "x.jpg"])
