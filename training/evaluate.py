"""Accuracy of a trained LeNet-5 on a spike test set, with a 95% Wilson score interval.

``python -m training.evaluate --checkpoint C.pt --data TEST.h5 [--json OUT.json]`` needs nothing but
the checkpoint (it carries the model variant, kwargs and weights) and the data: an HDF5 spike file
in the docs/design.md schema or a folder of real recordings (see :class:`training.data.RecordingFolder`).

Why Wilson: with the paper's 100 test digits and accuracies near 90-96 %, the normal ("Wald")
interval p +- 1.96 sqrt(p(1-p)/n) is too narrow and can exceed 1; the Wilson score interval
(Wilson 1927) keeps nominal coverage near the boundary and stays inside [0, 1].
"""
from __future__ import annotations

import argparse
import math
import sys
from typing import Any

import torch
from torch import Tensor, nn

from spikingsim.formats.atomic import write_json
from training.data import iterate_batches, make_dataset
from training.train import load_checkpoint, model_from_checkpoint, resolve_device, run_cli, set_threads

__all__ = ["Z95", "add_arguments", "evaluate_model", "main", "predict", "run", "wilson_interval"]

#: Two-sided 95 % standard-normal quantile, Phi^-1(0.975).
Z95 = 1.959963984540054


def wilson_interval(correct: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion ``correct / n``.

    ``centre = (p + z^2/(2n)) / (1 + z^2/n)``,
    ``half = z / (1 + z^2/n) * sqrt(p (1 - p) / n + z^2 / (4 n^2))``.

    Args:
        correct: successes, 0 <= correct <= n.
        n: trials, >= 1.
        z: normal quantile (default 1.96, a 95 % interval).

    Returns:
        ``(lo, hi)`` with 0 <= lo <= correct/n <= hi <= 1.

    Raises:
        ValueError: ``n`` < 1 or ``correct`` outside [0, n].

    Example:
        >>> [round(v, 4) for v in wilson_interval(96, 100)]
        [0.9016, 0.9843]
    """
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be an int >= 1, got {n!r}")
    if not isinstance(correct, int) or not 0 <= correct <= n:
        raise ValueError(f"correct must be an int in [0, n={n}], got {correct!r}")
    p = correct / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    # at p = 0 or 1 one bound is exactly 0 or 1; set it so rounding error cannot leave it at 1 - 1e-16
    lo = 0.0 if correct == 0 else max(0.0, centre - half)
    hi = 1.0 if correct == n else min(1.0, centre + half)
    return lo, hi


@torch.no_grad()
def predict(model: nn.Module, dataset: torch.utils.data.Dataset, batch_size: int = 256,
            device: str | torch.device | None = None) -> tuple[Tensor, Tensor]:
    """Predicted and true labels of every sample of ``dataset``.

    Args:
        model: maps ``[B, T, 1, 28, 28]`` to ``[B, 10]`` logits.
        dataset: items ``(spikes [T, 1, 28, 28], label)``.
        batch_size: samples per forward pass.
        device: where to run (``None``: the model's device).

    Returns:
        ``(predictions int64 [N], labels int64 [N])`` on the CPU.
    """
    dev = next(model.parameters()).device if device is None else torch.device(device)
    model = model.to(dev).eval()
    preds, labels = [], []
    for spikes, y in iterate_batches(dataset, batch_size):
        preds.append(model(spikes.to(dev)).argmax(1).cpu())
        labels.append(y.cpu())
    return torch.cat(preds), torch.cat(labels)


def evaluate_model(model: nn.Module, dataset: torch.utils.data.Dataset, batch_size: int = 256,
                   device: str | torch.device | None = None) -> dict[str, Any]:
    """Accuracy, n and Wilson 95 % interval of ``model`` on ``dataset``.

    Returns:
        ``{"accuracy": float in [0, 1], "n": int, "correct": int, "ci95": [lo, hi],
        "ci_method": "wilson"}``.

    Raises:
        ValueError: empty dataset.
    """
    if len(dataset) == 0:
        raise ValueError("dataset is empty")
    pred, y = predict(model, dataset, batch_size, device)
    correct, n = int((pred == y).sum()), int(y.numel())
    lo, hi = wilson_interval(correct, n)
    return {"accuracy": correct / n, "n": n, "correct": correct, "ci95": [lo, hi], "ci_method": "wilson"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``python -m training.evaluate`` (also usable as a ``spikingsim`` subcommand)."""
    p.add_argument("--checkpoint", required=True, help="checkpoint .pt written by training.train / reproduce")
    p.add_argument("--data", required=True, help="HDF5 spike dataset or folder of recordings (.npz / .dat)")
    p.add_argument("--json", help="also write {accuracy, n, correct, ci95, ...} to this file")
    p.add_argument("--height", type=int, help="frame height of .dat recordings in pixels (default 250)")
    p.add_argument("--width", type=int, help="frame width of .dat recordings in pixels (default 400)")
    p.add_argument("--header-cols", type=int, default=0, help="extra columns per stored .dat row (0 or 16)")
    p.add_argument("--frames", type=int, help="use the first FRAMES frames of each sample (40 = 1 ms)")
    p.add_argument("--batch-size", type=int, default=256, help="samples per forward pass")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda[:N]")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")


def run(args: argparse.Namespace) -> int:
    """Evaluate as the parsed arguments say; raises ``ValueError`` on user errors."""
    set_threads(args.threads)
    device = resolve_device(args.device)
    state = load_checkpoint(args.checkpoint, map_location="cpu")
    model = model_from_checkpoint(state, device)
    spec = {k: v for k, v in (("height", args.height), ("width", args.width), ("frames", args.frames),
                              ("header_cols", args.header_cols)) if v}
    data = make_dataset(dict(spec, path=args.data))
    res = evaluate_model(model, data, args.batch_size, device)
    res.update({"checkpoint": str(args.checkpoint), "data": str(args.data), "variant": state["variant"]})
    lo, hi = res["ci95"]
    print(f"accuracy {res['accuracy']:.4f} ({res['correct']}/{res['n']}), n = {res['n']}, "
          f"95% CI (Wilson score) [{lo:.4f}, {hi:.4f}]")
    if args.json:
        write_json(args.json, res)
    return 0


def main(argv: list[str] | None = None) -> int:
    """CLI: ``python -m training.evaluate --checkpoint C.pt --data TEST.h5 [--json OUT.json]``."""
    return run_cli("python -m training.evaluate",
                   "Accuracy of a trained LeNet-5 on spike data, with a 95%% Wilson score interval.",
                   add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
