"""Published baselines (pss-lee2020, ifm-zhao2021), the family of emulated test cameras, the
generalization study's seed intervals / per-test-set model lists, and the closed loop's tables."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
import torch

import spikingsim
from spikingsim.simulation import kernel
from spikingsim.simulation.camera import load_camera, preset_names
from spikingsim.simulation.engine import backend_for

ROOT = Path(__file__).resolve().parent.parent
FAMILY = sorted((ROOT / "configs" / "test_cameras").glob("*.yaml"))
LEVELS = (0.0, 0.1, 0.35, 0.7, 1.0)


def _levels_image(side: int = 40) -> torch.Tensor:
    """[len(LEVELS), 1, side, side]: one uniform luminance level per batch element."""
    return torch.tensor(LEVELS).view(-1, 1, 1, 1).expand(-1, 1, side, side).contiguous()


def test_published_baselines_are_presets_beside_the_ablations():
    names = preset_names()
    for n in ("pss-lee2020", "ifm-zhao2021", "pss", "ifm", "spikingsim", "released-code"):
        assert n in names
    for n in ("pss", "ifm"):
        assert "ablation" in load_camera(n).reading.lower()
    assert load_camera("pss-lee2020").base == "bernoulli"
    cam = load_camera("ifm-zhao2021")
    assert cam.base == "integrate-and-fire" and cam.reset == "subtract" and cam.effects == ()


@pytest.mark.parametrize("name", ["pss-lee2020", "ifm-zhao2021"])
def test_published_baselines_map_pixel_value_to_spikes_per_frame(name):
    # closed form of both: rate = G spikes/frame (white = one spike every frame)
    assert load_camera(name).expected_rate(torch.tensor(LEVELS, dtype=torch.float64)).tolist() == pytest.approx(list(LEVELS), abs=1e-12)


@pytest.mark.parametrize("backend", ["kernel", "torch"])
def test_pss_lee2020_spike_probability_equals_the_pixel_value(backend):
    if backend == "kernel" and not kernel.available():
        pytest.skip("compiled kernel not built")
    T = 200
    s = spikingsim.simulate(_levels_image(), T, "pss-lee2020", seed=3, backend=backend)
    for i, g in enumerate(LEVELS):
        x = s[i].float()
        n = x.numel()
        # independent Bernoulli(G) pixel-frames: binomial mean, 4.5 sigma (two-sided p ~ 7e-6)
        tol = 4.5 * math.sqrt(g * (1 - g) / n) + 1e-12
        assert abs(x.mean().item() - g) <= tol, (g, x.mean().item(), tol)
    assert bool(s[-1].all()) and not bool(s[0].any())   # white fires every frame, black never


@pytest.mark.parametrize("backend", ["kernel", "torch"])
def test_ifm_zhao2021_is_a_regular_accumulator_at_the_pixel_value(backend):
    if backend == "kernel" and not kernel.available():
        pytest.skip("compiled kernel not built")
    T = 200
    s = spikingsim.simulate(_levels_image(), T, "ifm-zhao2021", seed=3, backend=backend)
    for i, g in enumerate(LEVELS):
        counts = s[i].sum(dim=(0, 1)).double().flatten()  # spikes per pixel over T frames
        # A = integral of G dt mod theta from a uniform start: floor or ceil of G T, mean G T; a
        # two-point count has variance <= 1/4, so the pixel mean is within 4.5 * 0.5 / sqrt(P)
        assert set(counts.unique().tolist()) <= {math.floor(g * T), math.ceil(g * T)}
        assert abs(counts.mean().item() / T - g) <= 4.5 * 0.5 / math.sqrt(counts.numel()) / T + 1e-12
    assert bool(s[-1].all()) and not bool(s[0].any())


def test_published_baselines_run_fused_in_the_compiled_kernel():
    if not kernel.available():
        pytest.skip("compiled kernel not built")
    for name in ("pss-lee2020", "ifm-zhao2021"):
        assert kernel.unsupported(load_camera(name)) is None
        assert backend_for(name) == "kernel"


# --- the family of emulated test cameras ---------------------------------------------------

def test_family_has_at_least_six_emulated_cameras_covering_the_real_effects():
    assert len(FAMILY) >= 6
    effects: dict[str, list] = {}
    for path in FAMILY:
        text = path.read_text()
        assert text.startswith("# EMULATED"), f"{path.name}: the first comment must say what it emulates"
        cam = load_camera(path)
        assert "EMULATED" in cam.reading
        assert cam.effect("dark_spikes") is None, f"{path.name}: the real recordings show no N2"
        tn = cam.effect("threshold_noise")
        assert tn is not None and tn.sigma <= 0.03, f"{path.name}: weak threshold jitter, as measured"
        for e in cam.effects:
            effects.setdefault(e.name, []).append(e)
    for needed in ("display", "flicker", "blur", "dark_current", "column_fpn", "row_fpn", "hot_pixels",
                   "gain_fpn", "threshold_noise"):
        assert needed in effects, f"no family camera has {needed}"
    freqs = {e.frequency_hz for e in effects["flicker"]}
    assert {100.0, 120.0} <= freqs and max(freqs) >= 240.0      # mains and a backlight PWM
    assert any(e.black > 0 and e.gamma > 1.5 for e in effects["display"])


@pytest.mark.parametrize("path", FAMILY, ids=[p.stem for p in FAMILY])
def test_family_camera_rate_matches_its_closed_form(path):
    cam = load_camera(path)
    if kernel.available():
        assert backend_for(path) == "kernel"
    if cam.effect("flicker") is not None or cam.effect("blur") is not None:
        cam = cam.with_effects([e for e in cam.effects if e.name not in ("flicker", "blur")])
        # flicker is mean-preserving only over whole periods; blur only away from edges
    T, g, side = 400, 0.6, 64
    s = spikingsim.simulate(torch.full((1, side, side), g), T, cam, seed=5)
    rate = s.float().mean().item()
    expect = cam.expected_rate(g).item()
    P = side * side
    # temporal noise: per-pixel counts over T frames vary by at most about their Poisson sd (a
    # regular IF far less), pixels independent. Fixed pattern: the closed form averages over the
    # pattern's law, this chip has one draw of it -- the mean map's sd, from each effect's formula
    # (gain terms relative to the rate, offsets in spikes/frame; slope of the rate in the drive ~1).
    var_fix = 0.0
    for e in cam.effects:
        if e.name == "gain_fpn":
            var_fix += (expect * e.sigma) ** 2 / P
        elif e.name == "column_fpn":
            var_fix += (expect * e.sigma) ** 2 / side + e.offset_rate ** 2 * (1 - 2 / math.pi) / side
        elif e.name == "row_fpn":
            var_fix += (expect * e.sigma) ** 2 / side
        elif e.name == "dark_current":
            var_fix += (e.rate * e.spread) ** 2 / P
        elif e.name == "hot_pixels":  # Bernoulli(fraction) x log-normal(mean extra_rate, spread)
            m2 = e.extra_rate ** 2 * math.exp(e.spread ** 2)
            var_fix += (e.fraction * m2 - (e.fraction * e.extra_rate) ** 2) / P
    tol = 4.5 * math.sqrt(expect * T / T ** 2 / P + var_fix)
    assert abs(rate - expect) <= tol, (path.name, rate, expect, tol)


# --- the generalization study ----------------------------------------------------------------

def test_seed_half_width_is_the_student_t_interval():
    from scipy import stats

    from training.reproduce import seed_half_width
    v = [0.91, 0.93, 0.94]
    lo, hi = stats.t.interval(0.95, 2, loc=sum(v) / 3, scale=stats.sem(v))
    assert seed_half_width(v) == pytest.approx((hi - lo) / 2, rel=1e-12)
    assert seed_half_width([0.9]) == 0.0


def test_reproduce_evaluates_a_test_set_only_on_its_listed_simulators(tmp_path, monkeypatch):
    import training.data as tdata
    from training.reproduce import reproduce
    from test_training import _synthetic_digits

    monkeypatch.setattr(tdata, "_open_mnist", lambda split, root: _synthetic_digits(
        80 if split == "train" else 30, seed=0 if split == "train" else 1))
    cfg = {"name": "tiny", "model": {"variant": "ann", "input_scale": 2.0},
           "train": {"epochs": 1, "batch_size": 16, "lr": 3e-3, "device": "cpu"},
           "seeds": [0, 1], "simulators": ["pss-lee2020", "ifm-zhao2021"],
           "training_data": {"limit": 60, "subset_seed": 0, "frames": 6, "seed": 11},
           "test_sets": [{"name": "all", "camera": "spikingsim", "limit": 20, "frames": 6, "seed": 3},
                         {"name": "one", "camera": str(FAMILY[0]), "limit": 20, "frames": 6, "seed": 3,
                          "simulators": ["ifm-zhao2021"]}],
           "cache_data": False}
    rows = reproduce(cfg, tmp_path / "out", progress=False)
    got = sorted((r["simulator"], r["test_set"]) for r in rows)
    assert got == [("ifm-zhao2021", "all"), ("ifm-zhao2021", "one"), ("pss-lee2020", "all")]
    with open(tmp_path / "out" / "generalization.csv") as fh:
        table = list(csv.DictReader(fh))
    for r in table:
        assert float(r["seed_ci95_lo"]) <= float(r["accuracy_mean"]) <= float(r["seed_ci95_hi"])
    md = (tmp_path / "out" / "generalization.md").read_text()
    assert "| training simulator | all | one |" in md
    bad = dict(cfg, test_sets=[dict(cfg["test_sets"][1], simulators=["nope"])])
    with pytest.raises(ValueError, match=r"test_sets\[0\] simulators"):
        reproduce(bad, tmp_path / "out2", progress=False)


# --- the closed loop -----------------------------------------------------------------------------

def _closed_loop():
    import importlib.util
    spec = importlib.util.spec_from_file_location("closed_loop", ROOT / "scripts" / "closed_loop.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_closed_loop_gap_table_from_per_seed_accuracies(tmp_path):
    cl = _closed_loop()
    cam = str(FAMILY[0])
    name = Path(cam).stem
    cdir = tmp_path / name
    cdir.mkdir()
    fitted = load_camera("spikingsim").to_dict()
    fitted["effects"] = [e for e in fitted["effects"] if e["name"] != "dark_spikes"] + [{"name": "blur", "sigma_px": 0.9}]
    import yaml
    (cdir / f"fitted_{name}.yaml").write_text(yaml.safe_dump(fitted))
    (cdir / "diagnosis.json").write_text(json.dumps({
        "gap_before": 500.0, "gap_after": 100.0,
        "selected": [{"name": "dark_spikes", "action": "remove"}, {"name": "blur", "action": "add"}]}))
    n = 10000
    acc = {"spikingsim": [0.950, 0.952, 0.948], f"fitted_{name}": [0.960, 0.962, 0.958], name: [0.970, 0.972, 0.968]}
    runs = tmp_path / "runs.csv"
    with open(runs, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["simulator", "seed", "test_set", "accuracy", "n"])
        w.writeheader()
        for sim, v in acc.items():
            for s, a in enumerate(v):
                w.writerow({"simulator": sim, "seed": s, "test_set": f"{name} (emulated)", "accuracy": a, "n": n})
    (row,) = cl.gap_rows(runs, [cam], {cam: cdir})
    assert row["baseline_accuracy"] == pytest.approx(0.95)
    assert row["gap"] == pytest.approx(0.02) and row["gap_closed"] == pytest.approx(0.5)
    # half-width: t_{0.975, 4} * sqrt(2 * 0.002^2 / 3) (seeds) with 1.96 * sqrt(sum p(1-p)/n) (digits)
    from scipy import stats
    se_seed = math.sqrt(2 * 0.002 ** 2 / 3)
    se_bin = math.sqrt(0.97 * 0.03 / n + 0.95 * 0.05 / n)
    assert row["gap_ci95_half"] == pytest.approx(math.hypot(stats.t.ppf(0.975, 4) * se_seed,
                                                            stats.norm.ppf(0.975) * se_bin), rel=1e-9)
    assert row["gap_significant"]
    assert row["diagnosed"] == "remove dark_spikes; add blur"
    true = set(row["true_effects"].split())
    assert "blur" not in row["missed_effects"].split() and set(row["missed_effects"].split()) < true
    assert row["extra_effects"] == "shot_noise"
    cl.write_csv(tmp_path / "closed_loop.csv", [row])
    header = (tmp_path / "closed_loop.csv").read_text().splitlines()[0].split(",")
    assert header[:6] == ["camera", "baseline", "baseline_accuracy", "fitted_accuracy", "oracle_accuracy", "gap_closed"]
    assert cl.median_closed([row]) == pytest.approx(0.5)
    assert cl.closed_text(row, " ") == "50 %"
    ns = dict(row, gap_significant=False, fitted_accuracy=0.80)
    assert cl.closed_text(ns, " ") == "no gap (fitted -15.0 pts)"   # a ratio of a noise-level gap says nothing


def test_closed_loop_scene_is_the_digits_under_a_two_row_step_chart():
    cl = _closed_loop()
    g = cl.mosaic()
    digits = cl.mosaic(chart=False)
    assert g.shape == (280, 280) and digits.shape == (224, 280)
    assert torch.equal(g[56:], digits)
    levels = torch.tensor(cl.CHART_LEVELS, dtype=g.dtype)
    for row, want in ((0, levels), (1, levels.flip(0))):
        patch = g[28 * row:28 * (row + 1)].reshape(28, 10, 28).permute(1, 0, 2)   # [patch, 28, 28]
        assert torch.equal(patch, want[:, None, None].expand(10, 28, 28))     # uniform patches


def test_closed_loop_config_trains_baseline_fitted_and_oracle_and_tests_each_on_its_camera(tmp_path):
    import yaml
    cl = _closed_loop()
    base = yaml.safe_load((ROOT / "configs" / "reproduce_generalization.yaml").read_text())
    cams = [str(p) for p in FAMILY[:2]]
    fitted = {c: tmp_path / f"fitted_{Path(c).stem}.yaml" for c in cams}
    cfg = cl.loop_config(base, cams, fitted, 500, [0])
    assert cfg["simulators"][0] == "spikingsim" and len(cfg["simulators"]) == 5 and cfg["seeds"] == [0]
    for t, c in zip(cfg["test_sets"], cams):
        assert t["simulators"] == ["spikingsim", f"fitted_{Path(c).stem}", Path(c).stem]
        assert t["split"] == "test" and t["limit"] == 500
        assert not Path(t["camera"]).is_absolute()   # the written config stays portable
