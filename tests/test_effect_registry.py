"""An effect carries its own knowledge: the registry alone makes it validated, rate-modelled,
fitted by the diagnosis and drawn by the withheld-effect study."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from spikingsim.simulation.camera import load_camera
from spikingsim.diagnosis import validate as V
from spikingsim.diagnosis.fit import applicable, diagnose, simulate_np
from spikingsim.effects import EFFECTS, build_effect
from spikingsim.effects.base import DiagnosisSpec, FixedPattern, PixelEffect, param


def _scene(H=64, W=96):
    y, x = np.mgrid[0:H, 0:W]
    lum = 0.15 + 0.7 * (x / W) * (0.6 + 0.4 * np.sin(y / 5.0) ** 2)
    lum[16:40, 20:44] = 0.9
    return np.clip(lum, 0, 1).astype(np.float32)


def _pseudo_real(effects, seed=4242, frames=400):
    torch.set_num_threads(1)
    cam = load_camera("ifm").with_effects([build_effect(e) for e in effects]).replace(sensor_seed=99)
    return simulate_np(cam, _scene(), frames, seed)


# ---------------------------------------------------------------------------------- bounds

@pytest.mark.parametrize("name", sorted(EFFECTS))
def test_declared_bounds_are_what_construction_checks(name):
    cls = EFFECTS[name]
    bounds = cls.bounds()
    assert set(bounds) | set(cls.path_names()) == set(cls.param_names())
    if not cls.path_names():  # a file parameter has no default (measured_fpn: tests/test_calibrate.py)
        cls()  # the defaults lie inside their own bounds
    for p, b in bounds.items():
        bad = [float("nan"), float("inf")]
        if b.lo is not None:
            bad.append(b.lo if b.lo_open else b.lo - 0.5)
        if b.hi is not None:
            bad.append(b.hi + 0.5)
        for v in bad:
            with pytest.raises(ValueError) as e:
                build_effect({"name": name, p: v})
            # a cross-parameter rule (display: black < white) may speak first; else the bound's text
            assert str(e.value).startswith(f"{name}.")
            if f"{name}.{p}: expected" in str(e.value):
                assert str(e.value) == f"{name}.{p}: expected a finite number in {b.text()}, got {v!r}"
        lo, hi = b.search_range()
        for v in (lo, hi):  # a fit clipped to the search range always builds
            if math.isfinite(v):
                b.check(f"{name}.{p}", v)


# ---------------------------------------------------------------------------------- mean rate

def test_every_effects_own_statistics_are_statistics_the_diagnosis_computes():
    from spikingsim.diagnosis.statistics import STATISTICS
    for name, cls in EFFECTS.items():
        if cls.diagnosis is None:
            continue
        assert cls.diagnosis.statistics, name
        assert set(cls.diagnosis.statistics) <= set(STATISTICS), (name, cls.diagnosis.statistics)
    assert EFFECTS["flicker"].diagnosis.statistics == ("frame_counts", "spectrum")
    assert DiagnosisSpec(main="x", statistic="hot_tail").statistics == ("hot_tail",)


def test_expected_rate_composes_every_effects_mean_hook_along_the_stages():
    cam = load_camera("ifm").with_effects([build_effect(e) for e in (
        {"name": "display", "black": 0.03, "gamma": 2.0},
        {"name": "hot_pixels", "fraction": 0.01, "extra_rate": 0.2},
        {"name": "column_fpn", "sigma": 0.02, "offset_rate": 0.01},
        {"name": "dark_current", "rate": 0.004},
        {"name": "reset_loss", "fraction": 0.4},
        {"name": "dark_spikes", "mu": 200.0, "sigma": 70.0},
    )]).replace(exposure_gain=1.3)
    G = torch.linspace(0.0, 1.0, 101, dtype=torch.float64)
    K, keep = cam.sensor.substeps, 0.6
    u = cam.drive(0.03 + 0.97 * G ** 2.0) + 0.01 * math.sqrt(2 / math.pi) + 0.004

    def base(x):
        x = x.clamp(0, 1)
        rz = torch.where(x > 0, K / torch.ceil(K / x.clamp_min(1e-30)), torch.zeros_like(x))
        return keep * x + (1 - keep) * rz
    r = 0.99 * base(u) + 0.01 * base(u + 0.2)
    want = 1 - (1 - r) * (1 - 1 / 200.0)
    assert torch.allclose(cam.expected_rate(G), want, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------- a throwaway effect

@dataclass(frozen=True)
class AlternateRows(PixelEffect):
    """Even rows have gain 1 + depth, odd rows 1 - depth (a test-only effect).

    Formula: scale_{y,x} <- scale_{y,x} * (1 + depth * (-1)^y).
    """

    name = "alternate_rows"
    diagnosis = DiagnosisSpec(main="depth", statistic="residual_row",
                              needs_image="a row pattern looks like scene texture without a reference image")

    depth: float = param(0.03, 0.0, 0.5)

    def pixel(self, scale, offset, pattern: FixedPattern):
        s = 1.0 - 2.0 * (torch.arange(pattern.height) % 2).to(scale.dtype)
        return scale * (1.0 + self.depth * s.to(scale.device))[:, None], offset

    def mean_drive(self, parts):  # exactly two populations of rows
        return [q for w, u in parts for q in ((w / 2, u * (1 + self.depth)), (w / 2, u * (1 - self.depth)))]

    @classmethod
    def first_guess(cls, fit) -> dict:
        # the row part is +-depth: its std (ddof 1, even row count) is depth * sqrt(H / (H - 1))
        H = fit.real.feats_fit.H
        return {"depth": math.sqrt(fit.variance_excess("residual_row") * (H - 1) / H)}

    @classmethod
    def draw(cls, rng) -> dict:
        return {"depth": rng.uniform(0.02, 0.05)}


@pytest.fixture
def registered(monkeypatch):
    monkeypatch.setitem(EFFECTS, AlternateRows.name, AlternateRows)
    return AlternateRows


def test_a_registered_effect_is_validated_rate_modelled_and_drawn(registered):
    with pytest.raises(ValueError, match=r"^alternate_rows\.depth: expected a finite number in \[0\.0, 0\.5\], got 0\.7$"):
        build_effect({"name": "alternate_rows", "depth": 0.7})
    # its mean-drive hook is what the closed-form rate uses: under reset to zero the rate is not
    # linear in the drive, so the two row populations differ from their mean drive
    base = load_camera("ifm", {"reset": "zero"})
    cam = base.with_effects([build_effect({"name": "alternate_rows", "depth": 0.3})])
    G = torch.linspace(0.05, 1.0, 40, dtype=torch.float64)
    want = 0.5 * (base.replace(exposure_gain=1.3).expected_rate(G) + base.replace(exposure_gain=0.7).expected_rate(G))
    assert torch.allclose(cam.expected_rate(G), want, rtol=0, atol=1e-12)
    assert (cam.expected_rate(G) - base.expected_rate(G)).abs().max() > 1e-4  # far beyond the 1e-12 above
    # the study draws it, with the draws its class declares, and names its main parameter
    assert "alternate_rows" in V.study_effects()
    cases = V.make_cases(["car"], ["alternate_rows"], draws=4, controls=0, pairs=False)
    assert [c["effects"][0]["name"] for c in cases] == ["alternate_rows"] * 4
    assert all(0.02 <= c["effects"][0]["depth"] <= 0.05 for c in cases)
    assert V.main_param("alternate_rows") == "depth"
    ok, why = applicable(load_camera("ifm"), "alternate_rows", has_image=False)
    assert not ok and "a row pattern looks like scene texture" in why


def test_a_registered_effect_is_fitted_by_the_diagnosis(registered):
    spikes = _pseudo_real([{"name": "alternate_rows", "depth": 0.04}])
    r = diagnose(spikes, "ifm", image=_scene(), seed=3, candidates=["alternate_rows", "gain_fpn", "column_fpn"])
    assert r["selected"][0]["name"] == "alternate_rows"
    fit = next(e for e in r["effects"] if e["name"] == "alternate_rows")
    assert fit["significant"]
    # the pattern is deterministic, so the fit's error is the residual_row statistic's own
    # sampling error: 3 of its standard errors (relative to its value), on the real held-out part
    real = r["statistics"]["residual_row"]["real"]
    assert fit["params"]["depth"] == pytest.approx(0.04, rel=3 * real["se"][0] / real["value"][0])


# ---------------------------------------------------------------------------------- row_fpn

def test_row_fpn_is_found_by_the_diagnosis_and_drawn_by_the_study():
    assert "row_fpn" in V.study_effects()
    cases = V.make_cases(["car"], ["row_fpn"], draws=3, controls=0, pairs=False)
    assert all(0.01 <= c["effects"][0]["sigma"] <= 0.04 for c in cases)
    spikes = _pseudo_real([{"name": "row_fpn", "sigma": 0.03}])
    r = diagnose(spikes, "ifm", image=_scene(), seed=3, candidates=["row_fpn", "column_fpn", "gain_fpn", "hot_pixels"])
    assert r["selected"][0]["name"] == "row_fpn"
    fit = next(e for e in r["effects"] if e["name"] == "row_fpn")
    assert fit["significant"]
    # the fit matches the std of the model sensor's 64 row gains to the recording sensor's
    # (sensor seeds 0 and 99): each a sample std of 64 normals with relative SE 1/sqrt(2*64)
    # (the statistic's own se / value), so their ratio has sqrt(2) times that; 3 SE
    real = r["statistics"]["residual_row"]["real"]
    rel_se = real["se"][0] / real["value"][0]
    assert fit["params"]["sigma"] == pytest.approx(0.03, rel=3 * math.sqrt(2) * rel_se)
    assert r["gap_after"] < 0.5 * r["gap_before"]
