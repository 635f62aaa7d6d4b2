"""Kill a process at a moment chosen by its progress, not by the clock.

A fixed sleep before ``kill -9`` is flaky both ways: on a fast machine the job finishes before the
kill, on a loaded one the kill lands before anything was written. Here the test names a progress
signal (rows committed, files written) and a target on it; the process is killed as soon as the
signal reaches the target, wherever that falls in wall time.
"""
from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Callable


def run_until(cmd: list[str], progress: Callable[[], int], target: int, *, timeout_s: float = 300.0,
              poll_s: float = 0.005, **popen) -> tuple[bool, int]:
    """Start ``cmd``; SIGKILL it once ``progress() >= target``. Returns (killed, progress at the end).

    ``progress`` must be cheap and must not raise while the job writes (return 0 when unsure).
    The job is also killed (and the test fails) if it runs past ``timeout_s``.
    """
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, **popen)
    t0 = time.monotonic()
    killed = False
    try:
        while proc.poll() is None:
            if progress() >= target:
                os.kill(proc.pid, signal.SIGKILL)
                killed = True
                break
            if time.monotonic() - t0 > timeout_s:
                proc.kill()
                raise AssertionError(f"{cmd[:4]}... ran past {timeout_s} s without reaching progress {target}")
            time.sleep(poll_s)
    finally:
        proc.wait()
    return killed, progress()


def files_signature(folder: Path) -> tuple:
    """(relative path, size) of every file under ``folder``: changes whenever the job writes.

    ``os.walk`` skips a folder that vanishes while it is listed (a conversion's ``.partial``
    folder renamed into place: ``Path.rglob`` raised FileNotFoundError there, in one test run)."""
    out = []
    for root, _, files in os.walk(folder):
        for f in files:
            p = Path(root) / f
            try:
                out.append((str(p.relative_to(folder)), p.stat().st_size))
            except OSError:  # renamed or removed while we looked
                continue
    return tuple(sorted(out))


class ChangeCounter:
    """A progress signal for jobs without a row count: how often ``folder``'s files changed."""

    def __init__(self, folder: Path):
        self.folder, self.last, self.count = folder, files_signature(folder), 0

    def __call__(self) -> int:
        sig = files_signature(self.folder)
        if sig != self.last:
            self.last, self.count = sig, self.count + 1
        return self.count
