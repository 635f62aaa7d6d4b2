"""Scale-out on torch.distributed: who this process is under torchrun, agreement between ranks,
and the torchrun conversion ``torchrun ... -m spikingsim convert ARGS --out F.h5``.

The conversion (:func:`convert_main`), step by step, each step agreed by every rank (a rank that
fails makes every rank stop with its message, instead of leaving the others waiting):

1. Every rank plans the conversion (rank 0 first, so a dataset cache is built once) and the
   ranks all-gather a hash of their normalised settings; a difference stops all of them with the
   setting that differs and its value on each side.
2. The ``N`` rows are cut into ``K = min(world size, chunks of the file)`` chunk-aligned shards
   (:func:`spikingsim.formats.h5store.shard_range`); rank ``r < K`` converts shard ``r/K`` with the very
   function behind ``spikingsim convert --shard r/K`` into ``F.h5.parts/part-r-of-K.h5``, on its
   own device (``cuda:LOCAL_RANK`` when GPUs exist, else the CPU). Ranks ``>= K`` have no rows.
3. Before converting, every rank writes ``F.h5.parts/rank-r.json`` (this run's token, its host
   and process id); after a barrier rank 0 checks it sees all of them, else the output folder is
   not shared and every rank stops saying so.
4. When every part is finished rank 0 joins them with
   :func:`spikingsim.formats.h5store.merge_shards` (``as_single_conversion=True``: compressed chunks
   copied as they are, the single-process attributes) into ``F.h5`` and removes ``F.h5.parts/``.

``F.h5`` is byte for byte the file of the single-process command on the same device type: the
parts are shards, chunk ``c`` holds rows ``[cR, (c+1)R)`` whatever the shard, and nothing in the
file records the world size (it is printed, not stored).

Restarts: under a torchrun restart (``TORCHELASTIC_RESTART_COUNT > 0``) or with ``--resume`` every
rank resumes its part from its ``.partial`` (the writer's crash-safe protocol), finished parts
and a finished ``F.h5`` count as done, and the final file is the same. Without either, a
conversion starts afresh, as the single-process command does.
"""
from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import shutil
import socket
import sys
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import torch

__all__ = ["Launch", "Ranks", "DistributedError", "DEFAULT_TIMEOUT_S", "torchrun_env", "rank_device",
           "part_paths", "convert_main", "exit_process"]

#: Seconds a rank waits for the others at an agreement point (the process group's timeout).
DEFAULT_TIMEOUT_S = 1800.0


class DistributedError(RuntimeError):
    """Another rank failed, or the ranks disagree; the message names the rank and the reason."""


@dataclass(frozen=True)
class Launch:
    """This process's place in a torchrun job (torchrun's environment variables).

    Attributes:
        rank: ``RANK``, 0 .. world_size - 1 over all nodes.
        world_size: ``WORLD_SIZE``, processes in the job.
        local_rank: ``LOCAL_RANK``, the process's index on its node (its GPU).
        restart_count: ``TORCHELASTIC_RESTART_COUNT``, how often torchrun restarted the workers.
    """
    rank: int
    world_size: int
    local_rank: int
    restart_count: int = 0


def _env_int(env: Mapping[str, str], key: str, minimum: int) -> int:
    text = env.get(key)
    try:
        v = int(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{key}: expected an int >= {minimum} in the environment, got {text!r}") from None
    if v < minimum:
        raise ValueError(f"{key}: expected an int >= {minimum} in the environment, got {v}")
    return v


def torchrun_env(environ: Mapping[str, str] | None = None) -> Launch | None:
    """The torchrun environment of this process, or None when it was not launched by torchrun.

    torchrun (and any launcher speaking torch.distributed's ``env://`` protocol) sets ``RANK``,
    ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT``; any of the first three
    present means "launched".

    Raises:
        ValueError: an incomplete or malformed environment, naming the variable.

    Example:
        >>> torchrun_env({})
        >>> torchrun_env({"RANK": "1", "WORLD_SIZE": "2", "LOCAL_RANK": "1", "MASTER_ADDR": "127.0.0.1",
        ...               "MASTER_PORT": "29500"})
        Launch(rank=1, world_size=2, local_rank=1, restart_count=0)
    """
    env = os.environ if environ is None else environ
    if not any(k in env for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK")):
        return None
    for key in ("RANK", "WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT"):
        if not env.get(key):
            raise ValueError(f"{key}: not set, but RANK/WORLD_SIZE/LOCAL_RANK are: launch with torchrun, or "
                             f"unset them to run as one process")
    world = _env_int(env, "WORLD_SIZE", 1)
    rank = _env_int(env, "RANK", 0)
    if rank >= world:
        raise ValueError(f"RANK: expected 0 <= RANK < WORLD_SIZE = {world}, got {rank}")
    local = _env_int(env, "LOCAL_RANK", 0) if "LOCAL_RANK" in env else 0
    restarts = _env_int(env, "TORCHELASTIC_RESTART_COUNT", 0) if "TORCHELASTIC_RESTART_COUNT" in env else 0
    return Launch(rank=rank, world_size=world, local_rank=local, restart_count=restarts)


def rank_device(local_rank: int, requested: str | torch.device | None = None) -> torch.device:
    """The device a rank works on: ``cuda:LOCAL_RANK`` when GPUs exist, else the CPU.

    ``requested`` ``None``/``"auto"``: that rule; ``"cuda"``: ``cuda:LOCAL_RANK``; ``"cpu"`` or
    an explicit ``"cuda:K"``: as given.

    Raises:
        ValueError: CUDA asked for but absent, or fewer GPUs than local ranks (names ``--device``).

    Example:
        >>> rank_device(3, "cpu")
        device(type='cpu')
    """
    if requested in (None, "auto"):
        requested = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        dev = torch.device(requested)
    except (RuntimeError, TypeError):
        raise ValueError(f"--device: expected cpu, cuda or cuda:K, got {requested!r}") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"--device: {requested!r} asked for, but CUDA is not available")
        if dev.index is None:
            if local_rank >= torch.cuda.device_count():
                raise ValueError(f"--device: LOCAL_RANK {local_rank} has no GPU of its own "
                                 f"({torch.cuda.device_count()} visible); start at most that many ranks per node")
            dev = torch.device("cuda", local_rank)
    return dev


def _one_line(e: BaseException) -> str:
    msg = str(e).splitlines()[0] if str(e) else ""
    return msg or type(e).__name__


class Ranks:
    """The job's process group (gloo on the CPU, gloo + NCCL on GPUs) and agreement between ranks.

    Every collective here is bounded by ``timeout_s`` (the process group's timeout), so a rank
    that hangs stops the others with an error instead of a silent wait.

    Args:
        launch: from :func:`torchrun_env`.
        device: this rank's device; ``cuda`` adds an NCCL backend for CUDA tensors (DDP's
            gradients); objects always travel through gloo.
        timeout_s: seconds, > 0.

    Use as a context manager; leaving it destroys the group.
    """

    def __init__(self, launch: Launch, device: torch.device, timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        import torch.distributed as dist

        if not (isinstance(timeout_s, (int, float)) and timeout_s > 0):
            raise ValueError(f"--dist-timeout: expected seconds > 0, got {timeout_s!r}")
        self.launch, self.device, self.timeout_s = launch, device, float(timeout_s)
        self.rank, self.world_size = launch.rank, launch.world_size
        self.is_main = launch.rank == 0
        if device.type == "cuda":
            torch.cuda.set_device(device)
        backend = "cpu:gloo,cuda:nccl" if device.type == "cuda" else "gloo"
        timeout = datetime.timedelta(seconds=self.timeout_s)
        # The store, as ``init_method="env://"`` makes it (torchrun's agent hosts it, else rank 0),
        # but with a prefix per torchrun attempt: the agent keeps one store across restarts, and
        # gloo then read the killed rank's address of the previous attempt (seen here: a restarted
        # rank 0 got "Connection refused" from its peer's stale key within a second of restarting).
        addr, port = os.environ.get("MASTER_ADDR", "127.0.0.1"), int(os.environ.get("MASTER_PORT", "29500"))
        agent = os.environ.get("TORCHELASTIC_USE_AGENT_STORE") == "True"
        store = dist.TCPStore(addr, port, launch.world_size, is_master=not agent and launch.rank == 0,
                              timeout=timeout, wait_for_workers=False)
        store = dist.PrefixStore(f"spikingsim/attempt_{launch.restart_count}", store)
        dist.init_process_group(backend, store=store, rank=launch.rank, world_size=launch.world_size,
                                timeout=timeout)

    def __enter__(self) -> "Ranks":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Leave together, then destroy the group (see :func:`exit_process` for the exit itself)."""
        import torch.distributed as dist

        if dist.is_initialized():
            dist.destroy_process_group()

    # -- collectives -------------------------------------------------------------------------

    def gather(self, obj: Any) -> list[Any]:
        """``obj`` of every rank, in rank order (pickled; small objects only)."""
        import torch.distributed as dist

        out: list[Any] = [None] * self.world_size
        dist.all_gather_object(out, obj)
        return out

    def broadcast(self, obj: Any = None) -> Any:
        """Rank 0's ``obj`` on every rank."""
        import torch.distributed as dist

        box = [obj if self.is_main else None]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def barrier(self) -> None:
        self.gather(None)

    def agree(self, fn: Callable[[], Any], main_first: bool = False) -> Any:
        """Run ``fn`` on every rank; if it raised anywhere, raise on every rank.

        A rank whose own ``fn`` raised re-raises its exception; the others raise
        :class:`DistributedError` naming the first failed rank and its message. With
        ``main_first`` rank 0 runs ``fn`` before the others start (e.g. it fills a cache).

        Returns:
            This rank's result.
        """
        def attempt() -> tuple[Any, BaseException | None]:
            try:
                return fn(), None
            except Exception as e:  # reported to every rank below
                return None, e

        value, err = None, None
        if main_first:
            if self.is_main:
                value, err = attempt()
            first = self.broadcast(None if err is None else _one_line(err))
            if first is not None and not self.is_main:
                raise DistributedError(f"rank 0 failed: {first}")
            if err is not None:
                raise err
            if not self.is_main:
                value, err = attempt()
        else:
            value, err = attempt()
        errors = self.gather(None if err is None else _one_line(err))
        if err is not None:
            raise err
        failed = [(r, m) for r, m in enumerate(errors) if m is not None]
        if failed:
            r, m = failed[0]
            more = f" (and {len(failed) - 1} more rank(s))" if len(failed) > 1 else ""
            raise DistributedError(f"rank {r} failed{more}: {m}")
        return value

    def on_main(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn`` on rank 0 only; every rank gets its result, or raises if it failed."""
        value, err = None, None
        if self.is_main:
            try:
                value = fn()
            except Exception as e:
                err = e
        box = self.broadcast((value, None if err is None else _one_line(err)))
        if err is not None:
            raise err
        if box[1] is not None:
            raise DistributedError(f"rank 0 failed: {box[1]}")
        return box[0]

    def check_same(self, settings: dict[str, Any], what: str = "arguments") -> None:
        """Refuse to go on unless every rank has the same ``settings`` (keys name the CLI flags).

        Ranks all-gather a SHA-256 of the JSON of ``settings`` (and the settings, to name the
        difference).

        Raises:
            ValueError: on every rank, naming the first differing setting and both values.
        """
        blob = json.dumps(settings, sort_keys=True, default=str)
        mine = (hashlib.sha256(blob.encode()).hexdigest(), settings)
        allv = self.gather(mine)
        ref_hash, ref = allv[0]
        for r, (h, theirs) in enumerate(allv):
            if h == ref_hash:
                continue
            keys = sorted(set(ref) | set(theirs))
            diff = [k for k in keys if json.dumps(ref.get(k), default=str) != json.dumps(theirs.get(k), default=str)]
            k = diff[0] if diff else "?"
            raise ValueError(f"{k}: mismatched {what} between ranks: {theirs.get(k)!r} on rank {r} but "
                             f"{ref.get(k)!r} on rank 0 (every rank must run the same command"
                             f"{'; also differ: ' + ', '.join(diff[1:]) if len(diff) > 1 else ''})")


def exit_process(code: int) -> None:
    """End a torchrun worker with ``code`` once its command has returned: flush, then ``os._exit``.

    Measured here (torch 2.14, gloo, 2 ranks on 2 busy cores): in 2 of ~30 runs a rank that
    had finished and destroyed its process group still died of SIGABRT ("terminate called
    without an active exception") while the interpreter tore down c10d's C++ threads, which
    torchrun reports as a failed (or restarted) job. Everything is written and flushed by then,
    so the worker skips that teardown. A process not launched by torchrun exits normally.
    """
    if torchrun_env_present():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    raise SystemExit(code)


def torchrun_env_present() -> bool:
    """Whether torchrun's variables are set (without checking them: see :func:`torchrun_env`)."""
    return any(k in os.environ for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"))


# ---------------------------------------------------------------------------------------------
# the torchrun conversion


def part_paths(out: str | os.PathLike, parts: int) -> tuple[Path, list[Path]]:
    """The folder next to ``out`` holding the rank parts, and the part files ``part-r-of-K.h5``.

    Example:
        >>> d, p = part_paths("data/mnist.h5", 2); str(d), [q.name for q in p]
        ('data/mnist.h5.parts', ['part-0-of-2.h5', 'part-1-of-2.h5'])
    """
    folder = Path(str(out) + ".parts")
    return folder, [folder / f"part-{r}-of-{parts}.h5" for r in range(parts)]


def _marker(folder: Path, rank: int) -> Path:
    return folder / f"rank-{rank}.json"


def _write_marker(folder: Path, rank: int, token: str) -> None:
    folder.mkdir(exist_ok=True)
    p = _marker(folder, rank)
    tmp = p.with_name(p.name + f".tmp-{os.getpid()}")
    tmp.write_text(json.dumps({"token": token, "rank": rank, "host": socket.gethostname(), "pid": os.getpid()}))
    os.replace(tmp, p)


def _unseen_ranks(folder: Path, world: int, token: str) -> list[int]:
    """Ranks whose marker of this run rank 0 cannot read in ``folder``."""
    missing = []
    for r in range(world):
        try:
            ok = json.loads(_marker(folder, r).read_text()).get("token") == token
        except (OSError, ValueError):
            ok = False
        if not ok:
            missing.append(r)
    return missing


def convert_main(args: argparse.Namespace, launch: Launch) -> int:
    """``spikingsim convert`` under torchrun (see the module docstring); returns 0.

    Raises:
        ValueError: bad arguments, mismatched arguments between ranks, a world size larger than
            the rows, an output folder not shared by the ranks (one line naming the flag).
        DistributedError: another rank failed (its message).
    """
    from spikingsim.data.convert import convert, plan_conversion, report, shard_count
    from spikingsim.formats.atomic import refuse_overwrite
    from spikingsim.formats.h5store import finished_file_matches, merge_shards

    if args.shard is not None:
        raise ValueError("--shard: not with torchrun, which gives each rank its part itself; --shard I/N is "
                         "for launching the parts by hand (then `spikingsim merge`)")
    out = Path(args.out)
    if out.suffix.lower() not in (".h5", ".hdf5"):
        raise ValueError(f"--out: expected a .h5 file name, got {args.out!r}")
    device = rank_device(launch.local_rank, args.device)
    resume = bool(args.resume) or launch.restart_count > 0
    timeout = DEFAULT_TIMEOUT_S if args.dist_timeout is None else args.dist_timeout
    with Ranks(launch, device, timeout) as ranks:
        plan = ranks.agree(lambda: plan_conversion(args.dataset, args.split, model=args.model, frames=args.frames,
                                                   seed=args.seed, root=args.root, limit=args.limit,
                                                   size=args.size, labels_csv=args.labels, device=device),
                           main_first=True)
        ranks.check_same({
            "--dataset": args.dataset, "--split": args.split, "--root": args.root, "--limit": args.limit,
            "--model": args.model, "--frames": args.frames, "--seed": args.seed, "--out": args.out,
            "--size": args.size, "--labels": args.labels, "--overwrite": args.overwrite,
            "--resume (or torchrun restart)": resume,
            "--model (camera configuration)": hashlib.sha256(plan.attrs["config"].encode()).hexdigest()[:16],
            "--dataset/--root (source as opened)": plan.attrs["source"],
            "--dataset/--limit (rows as opened)": plan.n_total})
        N, R, world = plan.n_total, plan.chunk_rows, launch.world_size
        if world > N:
            raise ValueError(f"WORLD_SIZE: {world} ranks but only {N} rows to convert (--limit/--dataset); "
                             f"start at most {N} ranks")
        K = shard_count(N, R, world)
        folder, parts = part_paths(out, K)
        done = ranks.on_main(lambda: resume and finished_file_matches(
            out, n_rows=N, height=plan.height, width=plan.width, frames=args.frames, attrs=plan.attrs,
            chunk_rows=R))
        if done:
            if ranks.is_main:
                print(f"{out}: already finished ({N} rows); nothing to do")
            return 0
        # a finished result is never replaced silently (the parts below are only temporary files)
        ranks.on_main(lambda: refuse_overwrite(out, args.overwrite, "--out"))
        token = ranks.broadcast(uuid.uuid4().hex)
        ranks.agree(lambda: _write_marker(folder, launch.rank, token))
        unseen = ranks.on_main(lambda: _unseen_ranks(folder, world, token))
        if unseen:
            raise ValueError(f"--out: rank 0 cannot see what rank(s) {unseen} wrote into {str(folder)!r}; the "
                             f"output folder must be one file system shared by all ranks (or convert with "
                             f"--shard I/N on each machine and join the parts with `spikingsim merge`)")
        if ranks.is_main and K < world:
            print(f"{N} rows in chunks of {R}: {K} of {world} ranks have rows to convert")
        progress = not args.no_progress and ranks.is_main

        def my_part() -> dict[str, Any] | None:
            if launch.rank >= K:
                return None
            return convert(args.dataset, args.split, parts[launch.rank], model=args.model, frames=args.frames,
                           seed=args.seed, root=args.root, limit=args.limit, resume=resume,
                           batch_size=args.batch_size, workers=args.workers, shard=(launch.rank, K),
                           device=device, progress=progress, size=args.size, labels_csv=args.labels)

        r = ranks.agree(my_part)  # waits for the slowest rank

        def assemble() -> None:
            merge_shards(parts, out, as_single_conversion=True, overwrite=args.overwrite)
            shutil.rmtree(folder, ignore_errors=True)

        ranks.on_main(assemble)
        if r is not None:
            report(dict(r, path=f"{r['path']} (rank {launch.rank} of {world})"))
        if ranks.is_main:
            print(f"{out}: {N} rows from {K} rank part(s), equal to the single-process conversion")
    return 0
