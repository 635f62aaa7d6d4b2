"""Seeded, resumable training of LeNet-5 on spike datasets.

``python -m training.train --config CONFIG.yaml --out DIR [--resume]`` builds the training set the
config describes, trains, and writes ``DIR/checkpoint.pt`` (after every epoch, atomically) and
``DIR/train_log.csv``.

Config (YAML)::

    model: {variant: ann, input_scale: 2.0}          # training.models.build_model kwargs
    data:
      train: {camera: spikingsim, split: train, limit: 10000, subset_seed: 0, frames: 40, seed: 0}
      # or   {path: converted_train.h5}
    train: {epochs: 2, batch_size: 64, lr: 0.001, weight_decay: 0.0, seed: 0,
            schedule: cosine, warmup_steps: 0, device: auto, amp: true, log_every: 50}

Reproducibility: the weights are initialised from ``train.seed`` (``build_model(seed=...)``), the
shuffling order comes from a ``torch.Generator`` seeded with ``train.seed`` whose state is saved in
every checkpoint, and the learning rate is a pure function of the step. A run resumed from the
checkpoint of epoch k therefore takes exactly the steps the uninterrupted run takes (bit-identical
on the same device and thread count).
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import csv
import hashlib
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
import torch.nn.functional as F

from spikingsim.formats.atomic import atomic_write, torch_save
from training.data import fetch_batch, iterate_batches, make_dataset
from training.models import build_model, resolve_input_scale

__all__ = [
    "CHECKPOINT_FORMAT",
    "DEFAULT_TRAIN",
    "load_checkpoint",
    "load_config",
    "lr_at",
    "add_arguments",
    "main",
    "model_from_checkpoint",
    "run",
    "run_cli",
    "set_threads",
    "resolve_device",
    "save_checkpoint",
    "train_model",
    "train_step",
]

#: Written into every checkpoint; readers refuse anything else.
CHECKPOINT_FORMAT = "spikingsim-training-lenet5/1"

#: Defaults of the ``train`` section.
DEFAULT_TRAIN: dict[str, Any] = {
    "epochs": 2,
    "batch_size": 64,
    "lr": 1e-3,
    "weight_decay": 0.0,
    "seed": 0,
    "schedule": "cosine",   # "cosine" (to 0 at the last step) or "constant"
    "warmup_steps": 0,
    "device": "auto",       # "auto" = cuda if available, else cpu
    "amp": True,            # mixed precision, used on CUDA only
    "log_every": 50,        # steps per CSV row
}

LOG_COLUMNS = ("epoch", "step", "loss", "train_acc", "lr", "seconds")


def load_config(path: str | os.PathLike) -> dict[str, Any]:
    """Read a YAML config into a dict.

    Raises:
        ValueError: missing file, YAML syntax error, or not a mapping (message names ``path``).
    """

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"config {str(p)!r} is not a file")
    from spikingsim.formats.yamlfile import read_yaml
    cfg = read_yaml(p, "config")
    if not isinstance(cfg, dict):
        raise ValueError(f"config {str(p)!r} must be a YAML mapping, got {type(cfg).__name__}")
    return cfg


def _train_section(cfg: dict[str, Any]) -> dict[str, Any]:
    tr = dict(DEFAULT_TRAIN)
    given = cfg.get("train") or {}
    unknown = sorted(set(given) - set(DEFAULT_TRAIN))
    if unknown:
        raise ValueError(f"config train section has unknown keys {unknown} (allowed: {sorted(DEFAULT_TRAIN)})")
    tr.update(given)
    for key in ("epochs", "batch_size"):
        if not isinstance(tr[key], int) or isinstance(tr[key], bool) or tr[key] < 1:
            raise ValueError(f"config train.{key} must be an int >= 1, got {tr[key]!r}")
    if not (isinstance(tr["lr"], (int, float)) and math.isfinite(tr["lr"]) and tr["lr"] > 0):
        raise ValueError(f"config train.lr must be a finite number > 0, got {tr['lr']!r}")
    if tr["schedule"] not in ("cosine", "constant"):
        raise ValueError(f"config train.schedule must be 'cosine' or 'constant', got {tr['schedule']!r}")
    return tr


def resolve_device(device: str | torch.device | None) -> torch.device:
    """``"auto"``/``None`` -> CUDA if available else CPU; otherwise ``torch.device(device)``.

    Raises:
        ValueError: CUDA requested but not available, or an unknown device string.
    """
    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {device!r}") from exc
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} requested but CUDA is not available")
    return dev


def lr_at(step: int, total_steps: int, lr: float, schedule: str = "cosine", warmup_steps: int = 0) -> float:
    """Learning rate before optimizer step ``step`` (0-based): linear warm-up, then cosine or constant.

    Example:
        >>> lr_at(0, 10, 1.0), round(lr_at(5, 10, 1.0), 3), lr_at(3, 10, 1.0, "constant")
        (1.0, 0.5, 1.0)
    """
    if warmup_steps and step < warmup_steps:
        return lr * (step + 1) / warmup_steps
    if schedule == "constant":
        return lr
    span = max(1, total_steps - warmup_steps)
    return 0.5 * lr * (1.0 + math.cos(math.pi * min(step - warmup_steps, span) / span))


def _autocast(device: torch.device, enabled: bool):
    if device.type == "cuda" and enabled:
        dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        return torch.autocast("cuda", dtype=dtype)
    return torch.autocast(device.type, enabled=False)


def train_step(model: nn.Module, optimizer: torch.optim.Optimizer, spikes: Tensor, labels: Tensor,
               *, amp: bool = False, scaler: Any = None, weight: float = 1.0) -> tuple[float, int]:
    """One optimizer step of cross-entropy training.

    Args:
        model: a LeNet-5 from :func:`training.models.build_model` (in train mode).
        optimizer: its optimizer.
        spikes: ``[B, T, 1, 28, 28]`` bool/float on the model's device.
        labels: int64 ``[B]`` on the model's device.
        amp: autocast (CUDA only; ignored on the CPU).
        scaler: a ``torch.amp.GradScaler`` for float16 autocast, or ``None``.
        weight: factor on the loss before ``backward`` (DDP: :func:`training.ddp.loss_weight`).
            An empty batch (a DDP rank without rows on the last step) contributes zero gradients.

    Returns:
        ``(mean loss before the step, unweighted, number of correct predictions in the batch)``.
    """
    device = spikes.device
    optimizer.zero_grad(set_to_none=True)
    with _autocast(device, amp):
        logits = model(spikes)
        # an empty batch still runs backward, so DDP's gradient all-reduce sees every rank
        loss = F.cross_entropy(logits.float(), labels) if labels.numel() else logits.float().sum() * 0.0
    objective = loss if weight == 1.0 else loss * weight
    if scaler is not None:
        scaler.scale(objective).backward()
        scaler.step(optimizer)
        scaler.update()
    else:
        objective.backward()
        optimizer.step()
    return float(loss.detach()), int((logits.argmax(1) == labels).sum())


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> Path:
    """Write a checkpoint atomically (:func:`spikingsim.formats.atomic.torch_save`)."""
    return torch_save(state, path)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by :func:`train_model`.

    Raises:
        ValueError: missing / unreadable file or not a training checkpoint (names ``checkpoint``).
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"checkpoint {str(p)!r} is not a file")
    try:
        state = torch.load(p, map_location=map_location, weights_only=False)
    except Exception as exc:  # torch raises several types for truncated / foreign files
        raise ValueError(f"checkpoint {str(p)!r} could not be read ({type(exc).__name__}: {exc})") from exc
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint {str(p)!r} is not a {CHECKPOINT_FORMAT} checkpoint")
    return state


def model_from_checkpoint(state: dict[str, Any], device: str | torch.device = "cpu") -> nn.Module:
    """Rebuild the model stored in a checkpoint dict (variant, kwargs, weights), in eval mode."""
    model = build_model(state["variant"], seed=None, **state["model_kwargs"])
    model.load_state_dict(state["model"])
    return model.to(device).eval()


def _write_log(path: Path, rows: list[dict[str, Any]]) -> None:
    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=LOG_COLUMNS)
            w.writeheader()
            w.writerows(rows)
    atomic_write(path, write, fsync=False)


def training_camera(dataset: torch.utils.data.Dataset) -> Any:
    """The camera that made ``dataset`` (for ``input_scale: auto``), from its ``meta``, or ``None``.

    A set converted by :func:`training.data.make_dataset` names it (``simulator``; its HDF5 cache
    ``model``); a ``spikingsim convert`` file stores the camera config (attribute ``config``).
    """
    meta = getattr(dataset, "meta", None) or {}
    cfg = meta.get("config")
    if isinstance(cfg, (str, bytes)):
        try:
            cfg = json.loads(cfg)
        except ValueError:
            cfg = None
    if isinstance(cfg, dict) and "base" in cfg:
        return cfg
    return meta.get("simulator") or meta.get("model") or None


def train_model(dataset: torch.utils.data.Dataset, config: dict[str, Any], checkpoint: str | os.PathLike,
                *, log_csv: str | os.PathLike | None = None, resume: bool = False,
                progress: bool = True, extra: dict[str, Any] | None = None,
                ranks: Any = None) -> tuple[nn.Module, dict[str, Any]]:
    """Train LeNet-5 on ``dataset`` and checkpoint after every epoch.

    Args:
        dataset: items ``(spikes [T, 1, 28, 28], label)``; ``get_batch`` is used when present.
        config: mapping with ``model`` (:func:`build_model` kwargs incl. ``variant``) and ``train``
            (see :data:`DEFAULT_TRAIN`); stored whole in the checkpoint.
        checkpoint: checkpoint path, rewritten after every epoch.
        log_csv: CSV log path (columns ``epoch, step, loss, train_acc, lr, seconds``).
        resume: continue from ``checkpoint`` if it exists (a finished one is returned as is).
        progress: tqdm bar per epoch.
        extra: more entries stored in the checkpoint (e.g. the training-data description).
        ranks: a :class:`spikingsim.data.distributed.Ranks` under torchrun: DistributedDataParallel
            over the ranks, ``batch_size`` per rank, rank 0 checkpoints and logs
            (:mod:`training.ddp` says how the order is split). ``None``: one process.

    Returns:
        ``(model in eval mode, final checkpoint dict)``.

    Raises:
        ValueError: bad config, empty dataset, or a checkpoint from a different config on resume.
    """
    if len(dataset) == 0:
        raise ValueError("dataset is empty")
    mcfg = resolve_input_scale(dict(config.get("model") or {}), training_camera(dataset))
    variant = mcfg.pop("variant", "ann")
    tr = _train_section(config)
    device = resolve_device(tr["device"]) if ranks is None else ranks.device
    world, main = (1, True) if ranks is None else (ranks.world_size, ranks.is_main)
    ckpt_path = Path(checkpoint)
    log_path = Path(log_csv) if log_csv is not None else None

    core = build_model(variant, seed=int(tr["seed"]), **mcfg).to(device)
    model = core
    if ranks is not None:
        from torch.nn.parallel import DistributedDataParallel
        model = DistributedDataParallel(core, device_ids=[device.index] if device.type == "cuda" else None)
    optimizer = torch.optim.Adam(model.parameters(), lr=tr["lr"], weight_decay=tr["weight_decay"])
    use_amp = bool(tr["amp"]) and device.type == "cuda"
    scaler = None
    if use_amp and not torch.cuda.is_bf16_supported():
        scaler = torch.amp.GradScaler("cuda")
    gen = torch.Generator().manual_seed(int(tr["seed"]))
    steps_per_epoch = math.ceil(len(dataset) / (tr["batch_size"] * world))
    total_steps = steps_per_epoch * tr["epochs"]
    start_epoch, step, elapsed, rows, history = 0, 0, 0.0, [], []

    def previous() -> dict[str, Any] | None:
        if resume and ckpt_path.is_file():
            return load_checkpoint(ckpt_path, map_location=device if ranks is None else "cpu")
        if ckpt_path.exists() and not resume:
            raise ValueError(f"checkpoint {str(ckpt_path)!r} already exists; pass resume=True "
                             f"(--resume) or choose another output")
        return None

    state = previous() if ranks is None else ranks.on_main(previous)  # rank 0 reads, the others receive
    if state is not None:
        if state["config"].get("model") != config.get("model") or _train_section(state["config"]) != tr:
            raise ValueError(f"checkpoint {str(ckpt_path)!r} was written for a different model/train "
                             f"config; refusing to resume (use a new --out)")
        if state.get("finished"):
            return model_from_checkpoint(state, device), state
        if state.get("n_samples") != len(dataset):
            raise ValueError(f"checkpoint {str(ckpt_path)!r} was trained on {state.get('n_samples')} samples, "
                             f"the dataset has {len(dataset)}; refusing to resume (use a new --out)")
        if state.get("world_size", 1) != world:
            raise ValueError(f"checkpoint {str(ckpt_path)!r} was trained by {state.get('world_size', 1)} "
                             f"process(es), this run has {world}: the global batch would change; refusing to "
                             f"resume (use the same number of ranks, or a new --out)")
        core.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        if scaler is not None and state.get("scaler") is not None:
            scaler.load_state_dict(state["scaler"])
        gen.set_state(state["rng"]["shuffle"])
        start_epoch, step, elapsed = state["epoch"], state["step"], state["seconds"]
        history = list(state.get("history", []))
        rows = [r for r in state.get("log", [])]

    t0 = time.perf_counter() - elapsed
    for epoch in range(start_epoch, tr["epochs"]):
        model.train()
        order = torch.randperm(len(dataset), generator=gen)
        if ranks is None:
            batches = ((x, y, 1.0) for x, y in iterate_batches(dataset, tr["batch_size"], order))
        else:
            from training.ddp import loss_weight, rank_batches, sum_over_ranks
            batches = ((*fetch_batch(dataset, idx), loss_weight(len(idx), g, world))
                       for idx, g in rank_batches(order, tr["batch_size"], world, ranks.rank))
        if progress and main:
            from tqdm import tqdm
            batches = tqdm(batches, total=steps_per_epoch, desc=f"epoch {epoch + 1}/{tr['epochs']}",
                           unit="batch", leave=False, file=sys.stderr)
        sum_loss, n_correct, n_seen = 0.0, 0, 0
        win_loss, win_correct, win_seen = 0.0, 0, 0
        for i, (spikes, labels, weight) in enumerate(batches):
            lr = lr_at(step, total_steps, tr["lr"], tr["schedule"], tr["warmup_steps"])
            for g in optimizer.param_groups:
                g["lr"] = lr
            spikes = spikes.to(device, non_blocking=True)
            labels = labels.to(device, non_blocking=True)
            loss, correct = train_step(model, optimizer, spikes, labels, amp=use_amp, scaler=scaler, weight=weight)
            b = int(labels.shape[0])
            step += 1
            sum_loss += loss * b; n_correct += correct; n_seen += b
            win_loss += loss * b; win_correct += correct; win_seen += b
            if step % tr["log_every"] == 0 or i == steps_per_epoch - 1:
                if ranks is not None:  # the window over every rank's rows
                    win_loss, win_correct, win_seen = sum_over_ranks(ranks, [win_loss, win_correct, win_seen])
                rows.append({"epoch": epoch + 1, "step": step, "loss": round(win_loss / win_seen, 6),
                             "train_acc": round(win_correct / win_seen, 6), "lr": lr,
                             "seconds": round(time.perf_counter() - t0, 3)})
                win_loss, win_correct, win_seen = 0.0, 0, 0
                if progress and hasattr(batches, "set_postfix"):
                    batches.set_postfix(loss=f"{rows[-1]['loss']:.4f}", acc=f"{rows[-1]['train_acc']:.3f}")
        if ranks is not None:
            sum_loss, n_correct, n_seen = sum_over_ranks(ranks, [sum_loss, n_correct, n_seen])
        history.append({"epoch": epoch + 1, "loss": sum_loss / n_seen, "train_acc": n_correct / n_seen,
                        "seconds": time.perf_counter() - t0})
        finished = epoch + 1 == tr["epochs"]
        state = {
            "format": CHECKPOINT_FORMAT,
            "variant": variant,
            "model_kwargs": core.hparams(),
            "model": {k: v.detach().cpu() for k, v in core.state_dict().items()},
            "optimizer": optimizer.state_dict(),
            "scaler": scaler.state_dict() if scaler is not None else None,
            "rng": {"shuffle": gen.get_state()},
            "config": copy.deepcopy(config),
            "epoch": epoch + 1,
            "step": step,
            "n_samples": len(dataset),
            "seconds": time.perf_counter() - t0,
            "history": history,
            "log": rows,
            "finished": finished,
            "device": str(device),
            "world_size": world,
            "torch_version": torch.__version__,
        }
        state.update(copy.deepcopy(extra or {}))
        if main:
            save_checkpoint(ckpt_path, state)
            if log_path is not None:
                _write_log(log_path, rows)
        if progress and main:
            h = history[-1]
            print(f"epoch {epoch + 1}/{tr['epochs']}: loss {h['loss']:.4f}, train acc {h['train_acc']:.4f}, "
                  f"{h['seconds']:.1f} s", file=sys.stderr)
    return core.eval(), state


def set_threads(threads: int | None) -> None:
    """``torch.set_num_threads(threads)`` if given (CLI ``--threads``).

    Raises:
        ValueError: ``threads`` < 1.
    """
    if threads is not None:
        if threads < 1:
            raise ValueError(f"--threads must be >= 1, got {threads}")
        torch.set_num_threads(threads)


def run_cli(prog: str, description: str, add_args, run, argv: list[str] | None = None) -> int:
    """Parse ``argv`` with ``add_args`` and call ``run(args)``, the CLI convention of spikingsim.

    User errors (``ValueError``, ``FileNotFoundError``) print one line ``PROG: error: ...`` on
    stderr and return 1 (``--debug`` shows the traceback instead); usage errors exit 2 (argparse).
    """
    ap = argparse.ArgumentParser(prog=prog, description=description)
    add_args(ap)
    ap.add_argument("--debug", action="store_true", help="show tracebacks")
    args = ap.parse_args(argv)
    try:
        return int(run(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        if args.debug:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 1


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``python -m training.train`` (also usable as a ``spikingsim`` subcommand)."""
    p.add_argument("--config", required=True, help="YAML config (model, data.train, train sections)")
    p.add_argument("--out", required=True, help="output folder: checkpoint.pt, train_log.csv")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")


def run(args: argparse.Namespace) -> int:
    """Train as the parsed arguments say; raises ``ValueError`` on user errors.

    Under torchrun (``torchrun ... -m training.train``) this is DDP training (:mod:`training.ddp`);
    a torchrun restart resumes as ``--resume`` does.
    """
    set_threads(args.threads)
    cfg = load_config(args.config)
    spec = (cfg.get("data") or {}).get("train")
    if spec is None:
        raise ValueError(f"config {args.config!r} has no data.train section")
    from spikingsim.formats.yamlfile import with_location
    tr = with_location(args.config, "config", lambda: _train_section(cfg))  # file, line and key
    out = Path(args.out)
    with ddp_ranks(tr["device"], args.config, args.out) as (ranks, restarted):
        main = ranks is None or ranks.is_main
        device = resolve_device(tr["device"]) if ranks is None else ranks.device
        ds = make_dataset(spec, cache_dir=None, device=device, progress=not args.no_progress and main, ranks=ranks)
        _, state = train_model(ds, cfg, out / "checkpoint.pt", log_csv=out / "train_log.csv",
                               resume=args.resume or restarted, progress=not args.no_progress,
                               extra={"train_data": dict(getattr(ds, "meta", {}), n=len(ds))}, ranks=ranks)
    if main:
        print(f"trained {state['variant']} for {state['epoch']} epochs -> {out / 'checkpoint.pt'}"
              + (f" ({ranks.world_size} ranks)" if ranks is not None else ""))
    return 0


@contextlib.contextmanager
def ddp_ranks(device: str, config: str, out: str):
    """``(Ranks, restarted)`` under torchrun, ``(None, False)`` for one process.

    Checks that every rank runs the same config file (its bytes) and ``--out``.
    """
    from spikingsim.data.distributed import Ranks, rank_device, torchrun_env

    launch = torchrun_env()
    if launch is None:
        yield None, False
        return
    dev = rank_device(launch.local_rank, device)
    with Ranks(launch, dev) as ranks:
        ranks.check_same({"--config": hashlib.sha256(Path(config).read_bytes()).hexdigest()[:16], "--out": out})
        yield ranks, launch.restart_count > 0


def main(argv: list[str] | None = None) -> int:
    """CLI: ``python -m training.train --config C.yaml --out DIR [--resume] [--debug]``."""
    return run_cli("python -m training.train", "Train LeNet-5 on spikes described by a YAML config.",
                   add_arguments, run, argv)


if __name__ == "__main__":
    from spikingsim.data.distributed import exit_process  # torchrun workers skip a racy C++ teardown
    exit_process(main())
