"""One run on many workers: torch.distributed set up from the launcher's environment.

``torchrun --nproc_per_node N -m vln run ...`` (or a submitit job with ``tasks_per_node=N``) starts
N copies of the same run. They agree on these conventions, so a trainer written for one process
needs three changes at most and the rest of the platform needs none:

* **Data**: ``ctx.benchmark`` handed to a trainer is already this rank's shard (episodes
  ``rank::world`` of every split, cut to the same length on every rank), so each rank plays its own
  episodes with whatever ``make_env(split, rank=i, world=num_envs)`` calls the trainer makes.
* **Gradients**: the trainer trains through ``model = distributed.wrap(policy)`` (and each aux
  task's ``wrap(task)``): DistributedDataParallel averages gradients during ``backward``; with one
  process ``wrap`` returns the module itself. Each rank must run the same number of updates.
* **Files**: rank 0 writes checkpoints, results, episodes and logs. ``ctx.checkpoints.save`` and
  ``ctx.logger`` are silent on the other ranks (they still *read* checkpoints, to resume).
* **Evaluation** is sharded: rank r plays episodes ``r::world`` of the split and rank 0 merges the
  records in split order and recomputes the means, so the figures equal a one-process evaluation
  of the same weights and take 1/world of the time.
* **Output dir**: every process must write to the same Hydra run dir although each would stamp its
  own time; :func:`output_dir_overrides` pins rank 0's resolved ``hydra.run.dir`` /
  ``hydra.sweep.dir`` on all ranks before Hydra starts.

Backends: ``distributed.backend: auto`` is nccl when the run's device is CUDA, gloo otherwise.
Nothing here imports torch until a function needs it, so ``vln --help`` stays fast.
"""

from __future__ import annotations

import atexit
import datetime
import functools
import inspect
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from vln.errors import UserError

log = logging.getLogger("vln")
BACKENDS = ("auto", "gloo", "nccl")
_state: dict[str, Any] = {"initialized": False, "backend": None}


# --------------------------------------------------------------------------- process group

def _group_ready() -> bool:
    if not _state["initialized"]:
        return False
    import torch.distributed as dist

    return dist.is_initialized()


def rank() -> int:
    """This process's global rank (0 without a launcher)."""
    if _group_ready():
        import torch.distributed as dist

        return dist.get_rank()
    return int(os.environ.get("RANK", "0"))


def world() -> int:
    """Number of processes in the run (1 without a launcher)."""
    if _group_ready():
        import torch.distributed as dist

        return dist.get_world_size()
    return int(os.environ.get("WORLD_SIZE", "1"))


def local_rank() -> int:
    return int(os.environ.get("LOCAL_RANK", "0"))


def is_main() -> bool:
    """Rank 0: the process that writes files."""
    return rank() == 0


def _adopt_submitit_tasks() -> None:
    """A submitit job with several tasks: export RANK/WORLD_SIZE/MASTER_* as torchrun would.

    submitit starts one process per task with its own variables; torch's ``env://`` init reads the
    torchrun ones, which ``TorchDistributedEnvironment`` derives (master = first host of the job).
    """
    if "WORLD_SIZE" in os.environ or "SUBMITIT_FOLDER" not in os.environ:
        return
    import submitit

    try:
        job = submitit.JobEnvironment()
    except RuntimeError:
        return
    if job.num_tasks > 1:
        submitit.helpers.TorchDistributedEnvironment().export(set_cuda_visible_devices=False)


def _setting(cfg: Any, key: str, default: Any) -> Any:
    node = cfg.get("distributed") if cfg is not None else None
    return default if node is None or node.get(key) is None else node.get(key)


def init(cfg: Any = None) -> None:
    """Join the process group when launched as several processes; a no-op for one process.

    Idempotent: the CLI calls it before Hydra starts (to share the output dir) and
    ``experiment.run`` again (Hydra launcher workers and submitit tasks come in there).
    """
    _adopt_submitit_tasks()
    if _state["initialized"] or int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return
    import torch
    import torch.distributed as dist

    backend = str(_setting(cfg, "backend", "auto"))
    if backend not in BACKENDS:
        raise UserError(f"distributed.backend must be one of {', '.join(BACKENDS)}, got '{backend}'")
    device = str(cfg.get("device", "cpu")) if cfg is not None else "cpu"
    if backend == "auto":
        backend = "nccl" if device.startswith("cuda") and torch.cuda.is_available() else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(local_rank())  # "cuda" then means this rank's GPU everywhere
    timeout = datetime.timedelta(minutes=float(_setting(cfg, "timeout_min", 30)))
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, init_method="env://", timeout=timeout)
        atexit.register(shutdown)
    _state.update(initialized=True, backend=backend)
    log.info("distributed: rank %d of %d (%s)", dist.get_rank(), dist.get_world_size(), backend)


def shutdown() -> None:
    if _group_ready():
        import torch.distributed as dist

        dist.destroy_process_group()
    _state.update(initialized=False, backend=None)


def _collective_device() -> Any:
    import torch

    if _state["backend"] == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def barrier() -> None:
    if world() > 1 and _group_ready():
        import torch.distributed as dist

        dist.barrier()


def all_reduce_mean(values: dict[str, float]) -> dict[str, float]:
    """The mean over ranks of each value (what a rank-0 logger should record). Collective: every
    rank must call it with the same keys."""
    if world() == 1 or not _group_ready():
        return {k: float(v) for k, v in values.items()}
    import torch
    import torch.distributed as dist

    keys = sorted(values)
    t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64, device=_collective_device())
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    t /= world()
    return dict(zip(keys, t.tolist(), strict=True))


def any_rank(flag: bool) -> bool:
    """True on every rank if it is true on one: lets all ranks take the same branch (preemption)."""
    if world() == 1 or not _group_ready():
        return bool(flag)
    import torch
    import torch.distributed as dist

    t = torch.tensor([int(bool(flag))], dtype=torch.int32, device=_collective_device())
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item())


def broadcast_object(obj: Any, src: int = 0) -> Any:
    """Rank ``src``'s object on every rank (picklable objects only)."""
    if world() == 1 or not _group_ready():
        return obj
    import torch.distributed as dist

    box = [obj]
    dist.broadcast_object_list(box, src=src)
    return box[0]


def gather_objects(obj: Any) -> list[Any]:
    """Every rank's object, in rank order, on every rank."""
    if world() == 1 or not _group_ready():
        return [obj]
    import torch.distributed as dist

    out: list[Any] = [None] * world()
    dist.all_gather_object(out, obj)
    return out


# --------------------------------------------------------------------------- DDP

def wrap(module: Any, *, find_unused_parameters: bool = True) -> Any:
    """The module for training: DistributedDataParallel over several processes, itself over one.

    Policies are driven through methods (``step``, ``sequence``, ``encode_instruction``, an aux
    task's ``loss``), not ``forward``, and DDP only synchronises gradients of what goes through its
    ``forward``. The returned object therefore routes every method of the module's own class
    through DDP's forward; ``nn.Module`` methods (``parameters``, ``state_dict``, ``train``, ...)
    and attributes go to the module itself, so checkpoints keep plain keys.

    Buffers are not broadcast on each forward: rollouts make ranks call ``step`` a different number
    of times, and a collective inside ``forward`` would then hang. ``find_unused_parameters`` lets a
    parameter go without a gradient in an update (a head whose loss is switched off) instead of
    failing the next one.
    """
    if world() == 1:
        return module
    import torch
    from torch.nn.parallel import DistributedDataParallel

    if not _group_ready():
        raise UserError("distributed.wrap: WORLD_SIZE > 1 but the process group is not initialised "
                        "(call vln.distributed.init(cfg) first)")
    device = next((p.device for p in module.parameters()), torch.device("cpu"))
    # torch >= 2.13 renamed the switch; both keep the one broadcast of rank 0's buffers at start
    no_buffer_sync = ({"forward_sync_buffers": False}
                      if "forward_sync_buffers" in inspect.signature(DistributedDataParallel).parameters
                      else {"broadcast_buffers": False})
    ddp = DistributedDataParallel(
        _dispatcher(module), device_ids=[device.index] if device.type == "cuda" else None,
        find_unused_parameters=find_unused_parameters, **no_buffer_sync)
    return Replica(module, ddp)


def _dispatch_module_class() -> type:
    from torch import nn

    class Dispatch(nn.Module):
        """``forward(name, *args)`` calls ``module.name(*args)``: DDP's hooks see every method."""

        def __init__(self, module: nn.Module) -> None:
            super().__init__()
            self.module = module

        def forward(self, method: str, *args: Any, **kwargs: Any) -> Any:
            return getattr(self.module, method)(*args, **kwargs)

    return Dispatch


def _dispatcher(module: Any) -> Any:
    """The Dispatch class is built on first use so that importing this module never loads torch."""
    cls = _state.get("dispatch_cls")
    if cls is None:
        cls = _state["dispatch_cls"] = _dispatch_module_class()
    return cls(module)


class Replica:
    """A module seen through DDP (see :func:`wrap`)."""

    def __init__(self, module: Any, ddp: Any) -> None:
        self.module = module
        self.ddp = ddp

    def __getattr__(self, name: str) -> Any:
        from torch import nn

        if "module" not in self.__dict__:  # mid-unpickling: no module to forward to yet
            raise AttributeError(name)
        value = getattr(self.module, name)
        routed = name == "forward" or not hasattr(nn.Module, name)
        if routed and inspect.ismethod(value) and value.__self__ is self.module:
            ddp = self.ddp

            @functools.wraps(value)  # inspect.signature(replica.sequence) stays the module's
            def through_ddp(*args: Any, **kwargs: Any) -> Any:
                return ddp(name, *args, **kwargs)

            return through_ddp
        return value

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.ddp("forward", *args, **kwargs)


# --------------------------------------------------------------------------- data shards

class Shard:
    """Episodes ``rank::world`` of a benchmark, as a benchmark (everything else passes through).

    ``make_env(split, rank=i, world=n)`` on the shard is env i of n over the shard, i.e. episodes
    ``rank + world*i :: world*n`` of the whole split, so vector envs inside a rank stay disjoint
    from each other and from the other ranks. ``equal`` cuts every rank's episode list to the same
    length (a trainer that makes one pass over ``episodes()`` then runs as many updates on every
    rank, which DDP needs).
    """

    def __init__(self, benchmark: Any, rank: int, world: int, *, equal: bool) -> None:
        self.inner, self.shard_rank, self.shard_world, self.equal = benchmark, rank, world, equal

    def __getattr__(self, name: str) -> Any:
        if "inner" not in self.__dict__:  # mid-unpickling (AsyncVectorEnv ships env makers to workers)
            raise AttributeError(name)
        return getattr(self.inner, name)

    def episodes(self, split: str) -> Sequence[Any]:
        everything = list(self.inner.episodes(split))
        mine = everything[self.shard_rank::self.shard_world]
        return mine[: len(everything) // self.shard_world] if self.equal else mine

    def make_env(self, split: str, *, rank: int = 0, world: int = 1, **kwargs: Any) -> Any:
        return self.inner.make_env(split, rank=self.shard_rank + self.shard_world * rank,
                                   world=self.shard_world * world, **kwargs)


def shard(benchmark: Any) -> Any:
    """This rank's training shard of ``benchmark`` (the benchmark itself with one process)."""
    if world() == 1:
        return benchmark
    n = len(benchmark.episodes(benchmark.train_split))
    if n < world():
        raise UserError(f"env {benchmark.name}: {n} training episodes cannot be shared by {world()} ranks")
    return Shard(benchmark, rank(), world(), equal=True)


def evaluate(evaluate_fn: Callable[..., tuple[dict[str, float], list[dict[str, Any]]]], policy: Any,
             benchmark: Any, split: str, *, max_episodes: int | None = None, preemptible: bool = False,
             **kwargs: Any) -> tuple[dict[str, float], list[dict[str, Any]]]:
    """``evaluate_fn`` over this rank's share of the split; every rank gets the merged result.

    The share of rank r is episodes ``r, r+world, ...`` below ``max_episodes``, so the union is
    exactly the episodes a single process evaluates; the merged records are in split order and the
    means are recomputed from them as ``vln.metrics.summarize`` does for one process.
    ``preemptible``: a stop signal is heeded after an episode (``evaluate_fn``'s ``stop_checks``).
    The check is collective and shares differ by one, so the ranks check after each of the first
    ``total // world`` episodes, as many on every rank.
    """
    total = len(benchmark.episodes(split))
    if max_episodes is not None:
        total = min(total, int(max_episodes))
    if world() == 1:
        return evaluate_fn(policy, benchmark, split, max_episodes=max_episodes,
                           stop_checks=total if preemptible else 0, **kwargs)
    from vln.metrics import summarize

    quota = len(range(rank(), total, world()))
    records: list[dict[str, Any]] = []
    if quota:
        _, records = evaluate_fn(policy, Shard(benchmark, rank(), world(), equal=False), split,
                                 max_episodes=quota, stop_checks=total // world() if preemptible else 0,
                                 **kwargs)
    shares = gather_objects(records)
    merged: list[dict[str, Any]] = []
    for j in range(max(len(s) for s in shares)):
        merged.extend(s[j] for s in shares if j < len(s))  # share r, item j = split index r + j*world
    return summarize(r["metrics"] for r in merged), merged


# --------------------------------------------------------------------------- rank-0 writers

class MainOnlyCheckpoints:
    """A CheckpointManager that writes on rank 0 only; every rank reads (to resume)."""

    def __init__(self, manager: Any) -> None:
        self.manager = manager

    def __getattr__(self, name: str) -> Any:
        if "manager" not in self.__dict__:
            raise AttributeError(name)
        return getattr(self.manager, name)

    def save(self, step: int, state: dict[str, Any], tag: str | None = None) -> Path:
        if is_main():
            return self.manager.save(step, state, tag=tag)
        return self.manager.dir / (tag or f"step_{step:09d}")


def main_only(manager: Any) -> Any:
    return manager if world() == 1 else MainOnlyCheckpoints(manager)


# --------------------------------------------------------------------------- Hydra output dir

def _quote(value: str) -> str:
    """A Hydra override value that is taken literally (paths may hold ':' or '=')."""
    return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"


def output_dir_overrides(composed: Any) -> list[str]:
    """Overrides that make every rank use rank 0's output dir; ``[]`` for a one-process run.

    Each process would resolve ``${now:...}`` in ``hydra.run.dir`` at its own start time, so ranks
    could land in different directories a second apart. Rank 0 resolves the directories once and
    broadcasts them. Ranks > 0 also skip Hydra's ``.hydra/`` copy and log to ``<job>_rank<r>.log``.
    ``composed`` is the config composed with ``return_hydra_config=True`` (None: nothing to pin).
    """
    if composed is None or int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return []
    from omegaconf.errors import OmegaConfBaseException

    init(composed)
    dirs: dict[str, str] = {}
    if is_main():
        for key in ("run", "sweep"):
            try:
                dirs[key] = str(Path(str(composed.hydra[key].dir)).absolute())
            except OmegaConfBaseException:
                continue  # depends on values only Hydra's run sets; left to Hydra
    dirs = broadcast_object(dirs)
    out = [f"hydra.{key}.dir={_quote(path)}" for key, path in dirs.items()]
    if not is_main():
        out.append("hydra.output_subdir=null")
        handlers = composed.hydra.get("job_logging", {}).get("handlers", {}) or {}
        if "file" in handlers:
            out.append("hydra.job_logging.handlers.file.filename="
                       f"'${{hydra.runtime.output_dir}}/${{hydra.job.name}}_rank{rank()}.log'")
    return out
