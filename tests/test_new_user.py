"""What a new user's first session hits (issue 16): each test is one step of such a session and
asserts the behaviour, not only the absence of a crash."""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

import spikingsim
from spikingsim.cli import main as cli
from spikingsim.transforms import SpikeDataset, ToSpikes, content_index, to_spikes

REPO = Path(__file__).resolve().parents[1]


def run_cli(capsys, *argv):
    rc = cli([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


# -- 1. transforms that cannot silently share noise -------------------------------------------

def test_compose_transform_gives_distinct_images_distinct_noise():
    # Compose([ToTensor(), ToSpikes(...)]) calls the transform without an index
    t = ToSpikes(frames=400, model="spikingsim", seed=0)
    black = torch.zeros(1, 16, 16)
    almost_black = black.clone()
    almost_black[0, 0, 0] = 1 / 255
    a, b = t(black), t(almost_black)
    # every pixel but one sees the same (zero) light, so the dark spikes differ only by noise
    assert not torch.equal(a[:, :, 1:], b[:, :, 1:])
    assert torch.equal(t(black), a)  # same image, same seed -> same spikes (reproducible epochs)


def test_compose_transform_is_independent_of_call_order_and_copies():
    import copy
    imgs = [torch.rand(1, 12, 12, generator=torch.Generator().manual_seed(k)) for k in range(4)]
    t = ToSpikes(frames=50, model="spikingsim", seed=3)
    forward = [t(x) for x in imgs]
    worker_copy = copy.deepcopy(t)  # what a DataLoader worker gets
    backward = [worker_copy(x) for x in reversed(imgs)][::-1]
    assert all(torch.equal(f, b) for f, b in zip(forward, backward))


def test_transform_with_index_equals_spike_dataset_item():
    ds = [(torch.rand(1, 10, 10, generator=torch.Generator().manual_seed(k)), k) for k in range(3)]
    sd = SpikeDataset(ds, 30, "spikingsim", seed=5)
    t = ToSpikes(frames=30, model="spikingsim", seed=5)
    for i in range(3):
        assert torch.equal(t(ds[i][0], index=i), sd[i][0])
        assert torch.equal(to_spikes(ds[i][0], 30, "spikingsim", seed=5, index=i), sd[i][0])
    # the content key never equals a dataset index
    assert content_index(ds[0][0]) >= 1 << 62


def test_to_spikes_keys_uint8_and_float_of_the_same_picture_alike():
    u8 = torch.randint(0, 256, (1, 9, 9), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    a = to_spikes(u8, 40, "pss", seed=1)
    b = to_spikes(u8.float() / 255.0, 40, "pss", seed=1)
    assert torch.equal(a, b)


def test_to_spikes_transform_is_frozen():
    t = ToSpikes(frames=10, model="ifm", seed=0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        t.seed = 1
    before = dict(t.__dict__)
    t(torch.rand(1, 4, 4))
    assert t.__dict__.keys() == before.keys() and all(t.__dict__[k] is before[k] for k in before)


# -- Simulator.run validates like simulate -----------------------------------------------------

@pytest.mark.parametrize("bad, needle", [
    (float("nan"), "NaN"), (float("inf"), "NaN or inf"), (-1.0, "[0, 1]"), (7.0, "[0, 1]")])
def test_simulator_run_refuses_what_simulate_refuses(bad, needle):
    lum = torch.full((1, 4, 4), 0.5)
    lum[0, 1, 1] = bad
    with pytest.raises(ValueError, match="images") as e_sim:
        spikingsim.simulate(lum[:, None], 10, seed=0)
    with pytest.raises(ValueError) as e_run:
        spikingsim.Simulator("spikingsim", seed=0).run(lum, 10)
    assert str(e_run.value).startswith("luminance:") and needle in str(e_run.value)
    assert needle in str(e_sim.value)


def test_simulator_run_refuses_uint8_and_rgb_looking_input():
    with pytest.raises(ValueError, match="luminance: expected a float tensor.*to_luminance"):
        spikingsim.Simulator(seed=0).run(torch.zeros(1, 4, 4, dtype=torch.uint8), 5)
    rgb = torch.rand(3, 64, 64)
    with pytest.raises(ValueError, match=r"looks like one RGB image.*to_luminance\(image\)\[None\].*index=torch.arange\(3\)"):
        spikingsim.Simulator(seed=0).run(rgb, 5)
    # what the message says to pass works, and an explicit batch of three is accepted
    from spikingsim.luminance import to_luminance
    assert spikingsim.Simulator(seed=0).run(to_luminance(rgb)[None], 5).shape == (1, 5, 1, 64, 64)
    assert spikingsim.Simulator(seed=0, index=torch.arange(3)).run(rgb, 5).shape == (3, 5, 1, 64, 64)
    # simulate's batches of three stay batches of three
    assert spikingsim.simulate(torch.rand(3, 1, 8, 8), 5, seed=0).shape == (3, 5, 1, 8, 8)


# -- 4. a memory guard that counts the working tensors ----------------------------------------

_PEAK_SCRIPT = textwrap.dedent("""
    import json, sys, torch
    torch.set_num_threads(1)
    from spikingsim import simulate
    from spikingsim.engine import estimate_memory_bytes
    def status(key):
        for line in open("/proc/self/status"):
            if line.startswith(key):
                return int(line.split()[1]) * 1024
    B, T, H, W, model = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
    img = torch.rand(B, 1, H, W, generator=torch.Generator().manual_seed(0))
    simulate(torch.rand(1, 1, 4, 4), 2, model, seed=0)          # imports and lazy set-up
    base = max(status("VmHWM"), status("VmRSS"))
    out = simulate(img, T, model, seed=0)
    print(json.dumps({"peak": status("VmHWM") - base, "estimate": estimate_memory_bytes(B, T, H * W)}))
""")


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("shape", [(1, 4, 600, 600, "released-code"), (2, 300, 300, 300, "spikingsim")])
def test_memory_estimate_covers_measured_peak(shape):
    # VmHWM (peak resident set) sees torch's allocations; tracemalloc / getrusage in-process do not
    r = subprocess.run([sys.executable, "-c", _PEAK_SCRIPT, *map(str, shape)], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(REPO)), timeout=300)
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    assert m["peak"] <= m["estimate"], m          # the guard never lets through what it cannot hold
    assert m["estimate"] <= 3 * m["peak"], m      # ... and does not refuse what fits easily


def test_memory_guard_refuses_big_request_and_advises_what_works(monkeypatch):
    from spikingsim import engine
    monkeypatch.setattr(engine, "available_memory_bytes", lambda: int(18.2 / 0.8 * 2 ** 30))
    # the example: a 4000 x 4000 image for 1000 frames (15 GiB of spikes alone)
    with pytest.raises(ValueError) as e:
        engine.check_memory(1, 1000, 4000 * 4000)
    msg = str(e.value)
    assert msg.startswith("frames:") and "working state" in msg and "spikingsim simulate --out" not in msg
    n = int(msg.split("at most ")[1].split()[0])
    assert engine.estimate_memory_bytes(1, n, 4000 * 4000) <= int(18.2 * 2 ** 30)  # the advice fits
    assert engine.estimate_memory_bytes(1, n + 1, 4000 * 4000) > int(18.2 * 2 ** 30)
    assert "Simulator(model, seed=...).run(luminance, n)" in msg
    with pytest.raises(ValueError, match=r"batch_size: .*use batch_size=\d+ or smaller"):
        engine.check_memory(100000, 1000, 784, what="batch_size")
    # Simulator.run is guarded too, before allocating anything
    monkeypatch.setattr(engine, "available_memory_bytes", lambda: 1 << 20)
    with pytest.raises(ValueError, match="frames: 1 x 100 frames x 4096 pixels"):
        spikingsim.Simulator(seed=0).run(torch.zeros(1, 64, 64), 100)
