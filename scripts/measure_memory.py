"""Peak memory of real engine calls against ``spikingsim.simulation.engine.estimate_memory_bytes``.

    python scripts/measure_memory.py

Each shape runs in a fresh subprocess (one torch thread); the peak is VmHWM from /proc minus the
resident set before the call (tracemalloc and getrusage in-process do not see torch's
allocations). Prints the measured peak, the estimate and their ratio, and the bytes per pixel
of working state the run implies (peak minus 1 byte per pixel-frame of output, per pixel); the
estimate (``STATE_BYTES_PER_PIXEL`` of the backend, plus the kernel's per-effect term) must stay
above the largest of these. Every shape runs on both engines (``backend`` torch and kernel).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHILD = """
import json, sys, torch
torch.set_num_threads(1)
from spikingsim import Simulator, load_camera, simulate
from spikingsim.simulation.engine import backend_for, estimate_memory_bytes
def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024
B, T, H, W, model, video, backend = (int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]),
                                     sys.argv[5], sys.argv[6] == "1", sys.argv[7])
cam = load_camera(model)
be = backend_for(cam, "cpu", backend)
effects = len(cam.stage("scene")) + len(cam.stage("pixel"))
g = torch.Generator().manual_seed(0)
img = torch.rand(B, T, H, W, generator=g) if video else torch.rand(B, 1, H, W, generator=g)
simulate(torch.rand(1, 1, 4, 4), 2, model, seed=0, backend=be)
base = max(status("VmHWM"), status("VmRSS"))
if video:
    out = Simulator(model, seed=0, index=torch.arange(B), backend=be).run(img)
else:
    out = simulate(img, T, model, seed=0, backend=be)
print(json.dumps({"peak": status("VmHWM") - base, "backend": be,
                  "estimate": estimate_memory_bytes(B, T, H * W, video=video, backend=be, drive_effects=effects,
                                                  one_shot=not video)}))
"""

SHAPES = [  # (B, T, H, W, model, video)
    (1, 2, 1000, 1000, "spikingsim", 0), (1, 2, 1000, 1000, "released-code", 0), (1, 2, 1000, 1000, "pss", 0),
    (1, 400, 500, 500, "spikingsim", 0), (4, 200, 500, 500, "released-code", 0), (64, 400, 28, 28, "spikingsim", 0),
    (1, 2, 1000, 1000, "emulated_vidar_monitor", 0), (1, 300, 400, 400, "spikingsim", 1),
]


def main() -> None:
    print(f"{'B':>3} {'T':>5} {'H x W':>11} {'model':<22} {'video':<5} {'engine':<6} {'peak MiB':>9} "
          f"{'estimate MiB':>12} {'est/peak':>8} {'state B/px':>10}")
    for B, T, H, W, model, video in SHAPES:
        for backend in ("torch", "kernel"):
            r = subprocess.run([sys.executable, "-c", CHILD, str(B), str(T), str(H), str(W), model, str(video), backend],
                               capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)), check=True)
            m = json.loads(r.stdout)
            per_px = (m["peak"] - B * T * H * W * (9 if video else 1)) / (B * H * W)
            print(f"{B:>3} {T:>5} {f'{H} x {W}':>11} {model:<22} {'yes' if video else 'no':<5} {m['backend']:<6} "
                  f"{m['peak'] / 2**20:>9.1f} {m['estimate'] / 2**20:>12.1f} {m['estimate'] / m['peak']:>8.2f} "
                  f"{per_px:>10.0f}")


if __name__ == "__main__":
    main()
