#!/usr/bin/env python
"""Scale-out benchmark: ``torchrun`` conversion with 2 ranks x 1 thread vs 1 process x 1 thread.

Converts the same MNIST digits (``--limit`` test digits, T = ``--frames``, spikingsim model) with
``python -m spikingsim convert`` (one process, OMP_NUM_THREADS=1) and with
``torchrun --nproc-per-node 2 -m spikingsim convert`` (two ranks, one thread each, rendezvous on
127.0.0.1), after one warm-up of each, ``--repeats`` times each, alternating. Prints the medians
of the whole command's wall time (process start-up, torch import, rendezvous, conversion, the
join of the parts) and of the conversion time each command prints (the slowest rank's), the
ratios single / torchrun (the speed-up; 2.0 would be perfect on two idle cores), and checks that
the two files are byte for byte equal.

Usage: python scripts/bench_distributed.py [--limit 10000] [--frames 40] [--repeats 3]
"""
from __future__ import annotations

import argparse
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """(wall time of the whole command, its conversion time: the slowest rank's, as printed)."""
    t = time.perf_counter()
    r = subprocess.run(cmd, check=True, env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                       timeout=3600, text=True)
    wall = time.perf_counter() - t
    conv = [float(m) for m in re.findall(r"already done\) in ([0-9.]+) s", r.stdout)]
    return wall, max(conv)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--limit", type=int, default=10000, help="MNIST test digits to convert")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(k, None)
    with tempfile.TemporaryDirectory() as tmp:
        def convert_args(out: Path) -> list[str]:
            return ["convert", "--dataset", "mnist", "--split", "test", "--limit", str(args.limit), "--model",
                    "spikingsim", "--frames", str(args.frames), "--seed", "0", "--out", str(out), "--no-progress"]

        single_out, dist_out = Path(tmp) / "single.h5", Path(tmp) / "dist.h5"
        single = [sys.executable, "-m", "spikingsim", *convert_args(single_out)]

        def dist() -> list[str]:
            return [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2",
                    "--master-addr", "127.0.0.1", "--master-port", str(_free_port()), "--local-addr", "127.0.0.1",
                    "--monitor-interval", "0.2", "-m", "spikingsim", *convert_args(dist_out)]

        _run(single, env)  # warm-up: page cache, dataset files
        _run(dist(), env)
        r1, r2 = [], []
        for _ in range(args.repeats):
            r1.append(_run(single, env))
            r2.append(_run(dist(), env))
        same = single_out.read_bytes() == dist_out.read_bytes()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{args.limit} digits x {args.frames} frames, median of {args.repeats}:")
    for what, k in (("whole command", 0), ("conversion (slowest rank)", 1)):
        m1, m2 = statistics.median(r[k] for r in r1), statistics.median(r[k] for r in r2)
        print(f"  {what}: 1 process x 1 thread {m1:6.1f} s ({args.limit / m1:5.0f} samples/s), 2 ranks x 1 thread "
              f"{m2:6.1f} s ({args.limit / m2:5.0f} samples/s); speed-up = {m1 / m2:.2f}")
    print(f"  (2.00 = perfect on 2 idle cores); files byte-identical: {same}; {os.cpu_count()} CPUs, "
          f"1-min load average {load:.2f} at the end")


if __name__ == "__main__":
    main()
