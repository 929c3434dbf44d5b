"""Data-parallel training on torch.distributed (DD-PPO style): ranks, the process group and the collectives of training.

DD-PPO (Wijmans et al. 2020, "DD-PPO: Learning Near-Perfect PointGoal Navigators from 2.5 Billion Frames") runs
N synchronous workers: each steps its own envs and computes the loss on its own minibatches, and the gradients are
averaged across workers before every optimizer step, so all workers hold the same weights at all times without a
parameter server. Here a worker is a rank that ``torchrun`` starts; the rank and world size come from the
variables it sets (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``LOCAL_WORLD_SIZE``, ``MASTER_ADDR``/``MASTER_PORT``).

What uses it: :class:`~sb3_iobc.IOBCRecurrentPPO` (:func:`setup_data_parallel` at the start of ``learn``,
:func:`mean_across_ranks` for the KL of early stopping, :func:`average_gradients` between ``backward`` and gradient
clipping) and :class:`~sb3_iobc.callbacks.CurriculumCallback` (:func:`gather_objects` of the episode outcomes). In
one process (no ``WORLD_SIZE`` above 1) every function returns at once and nothing changes.

The step count is global: ``model.num_timesteps`` counts the env steps of all ranks together (each rank adds the
other ranks' envs every step), so the budget of ``learn``, schedules, β, the curriculum's ``reached_at``, the
TensorBoard x-axis and a saved model's step count mean the same in one process or in N, and a model saved by N
ranks resumes in any number. docs/distributed.md has the commands and the rules.
"""

from __future__ import annotations

import atexit
import importlib
import os
from collections.abc import Iterable
from typing import Any, overload

import torch as th
import torch.distributed as dist

BACKEND_VARIABLE = "SB3_IOBC_DIST_BACKEND"
"""Environment variable that overrides the backend :func:`init_distributed` picks (e.g. ``gloo`` for ranks that
share one GPU, which NCCL refuses)."""


_BIND_BEFORE_THE_GROUP = (
    "torch.distributed.nn",  # 10 functions with group=group.WORLD; the first optimizer imports it (via torch._dynamo)
    "torch.distributed.optim",  # ZeroRedundancyOptimizer(process_group=dist.group.WORLD)
    "torch.distributed.fsdp.sharded_grad_scaler",  # ShardedGradScaler(process_group=dist.group.WORLD)
)
"""Modules imported before the process group is made. Some of their functions take ``dist.group.WORLD`` as a default
argument, evaluated when the module is imported: imported after ``init_process_group``, they would hold the group
for good, ``destroy_process_group`` could not free it, and gloo's threads would still run while the interpreter
shuts down, which aborts a rank now and then ("terminate called without an active exception"). Imported before,
their default is ``None``."""


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name, "")
    return int(value) if value.strip() else default


def get_world_size() -> int:
    """The number of ranks: the process group's, else ``WORLD_SIZE`` (1 outside ``torchrun``)."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_world_size()
    return _env_int("WORLD_SIZE", 1)


def get_rank() -> int:
    """This process's rank: the process group's, else ``RANK`` (0 outside ``torchrun``)."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank()
    return _env_int("RANK", 0)


def get_local_rank() -> int:
    """This process's rank on its machine (``LOCAL_RANK``; 0 outside ``torchrun``): the GPU it uses."""
    return _env_int("LOCAL_RANK", 0)


def is_distributed() -> bool:
    """Whether this process is one of several data-parallel ranks."""
    return get_world_size() > 1


def is_main_process() -> bool:
    """Rank 0, the one that logs, saves and evaluates (always true in one process)."""
    return get_rank() == 0


@overload
def rank_seed(seed: int, n_envs: int = 1) -> int: ...
@overload
def rank_seed(seed: None, n_envs: int = 1) -> None: ...
def rank_seed(seed: int | None, n_envs: int = 1) -> int | None:
    """The seed of this rank's model and envs: ``seed + rank * n_envs``.

    SB3's ``make_vec_env`` seeds env ``i`` with ``seed + i``, so with ``seed + rank`` the envs of neighbouring ranks
    would share seeds; with this offset the ranks' envs get ``seed .. seed + world_size * n_envs - 1``, the seeds of
    one process stepping all of them, and rank 0 keeps ``seed`` (its initial weights are broadcast to the others).

    :param seed: the run's seed (``None``: unseeded)
    :param n_envs: envs per rank
    """
    return None if seed is None else int(seed) + get_rank() * int(n_envs)


def default_backend() -> str:
    """``cpu:gloo,cuda:nccl`` when this machine has a GPU for each of its ranks, else ``gloo`` (CPU and shared GPUs).

    The mixed backend sends CUDA tensors (gradients) through NCCL and CPU ones (scalars, pickled objects) through gloo.
    """
    local_ranks = _env_int("LOCAL_WORLD_SIZE", get_world_size())
    if th.cuda.is_available() and dist.is_nccl_available() and th.cuda.device_count() >= local_ranks:
        return "cpu:gloo,cuda:nccl"
    return "gloo"


def init_distributed(backend: str | None = None) -> bool:
    """Join the process group if this process is one of several ranks and has not joined yet.

    Call it before building a model on GPUs: it makes ``cuda`` mean this rank's GPU (``LOCAL_RANK``), and SB3 moves
    a model to ``cuda`` when it is built. The training code calls it too (a no-op once joined), so CPU scripts may
    leave it out.

    :param backend: a torch.distributed backend; ``None`` takes ``$SB3_IOBC_DIST_BACKEND``, else
        :func:`default_backend`
    :return: whether this process is one of several ranks
    """
    if not dist.is_available():
        if is_distributed():
            raise RuntimeError("WORLD_SIZE > 1 but this torch build has no torch.distributed")
        return False
    if dist.is_initialized():
        return dist.get_world_size() > 1
    if not is_distributed():
        return False
    if th.cuda.is_available():
        th.cuda.set_device(get_local_rank() % th.cuda.device_count())
    for module in _BIND_BEFORE_THE_GROUP:
        try:
            importlib.import_module(module)
        except ImportError:  # a torch build without it: nothing can bind the group through it either
            pass
    dist.init_process_group(backend=backend or os.environ.get(BACKEND_VARIABLE) or default_backend())
    # Leaving without destroying the group makes NCCL warn at exit; destroying it is local and waits for no peer.
    atexit.register(_destroy)
    return True


def _destroy() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()


def _scalar_device() -> th.device:
    """Where small tensors of the collectives live: NCCL alone only moves CUDA tensors."""
    return th.device("cuda", th.cuda.current_device()) if dist.get_backend() == "nccl" else th.device("cpu")


def broadcast_module(module: th.nn.Module, src: int = 0) -> None:
    """Overwrite the parameters and buffers of ``module`` with rank ``src``'s (in place; no-op in one process).

    :param module: a module with the same structure on every rank
    :param src: the rank whose values everyone takes
    """
    if not init_distributed():
        return
    with th.no_grad():
        for tensor in [*module.parameters(), *module.buffers()]:
            dist.broadcast(tensor.data, src=src)


def average_gradients(parameters: Iterable[th.nn.Parameter]) -> None:
    """Replace every gradient by its mean over the ranks, as the gradient of the mean of the ranks' losses.

    One all-reduce per device and dtype over a flat copy of the gradients. A parameter without a gradient on some
    rank counts as zero there (its loss does not depend on it); it gets one wherever any rank had one, and stays
    ``None`` where no rank did, as in one process. Call it between ``backward()`` and gradient clipping, so every
    rank clips the same averaged gradient and takes the same optimizer step.

    :param parameters: the parameters the optimizer steps (the same list, in the same order, on every rank)
    """
    if not init_distributed():
        return
    world = dist.get_world_size()
    groups: dict[tuple[th.device, th.dtype], list[th.nn.Parameter]] = {}
    for p in parameters:
        if p.requires_grad:
            groups.setdefault((p.device, p.dtype), []).append(p)
    for (device, dtype), params in groups.items():
        flags = th.tensor([0.0 if p.grad is None else 1.0 for p in params], device=device, dtype=dtype)
        flat = th.cat([*(th.zeros_like(p).reshape(-1) if p.grad is None else p.grad.reshape(-1) for p in params), flags])
        dist.all_reduce(flat)
        had_grad = flat[-len(params) :].tolist()
        offset = 0
        for p, anyone in zip(params, had_grad, strict=True):
            n = p.numel()
            if anyone > 0:
                mean = flat[offset : offset + n].view_as(p).div_(world)
                if p.grad is None:
                    p.grad = mean.clone()
                else:
                    p.grad.copy_(mean)
            offset += n


def mean_across_ranks(value: float) -> float:
    """The mean of ``value`` over the ranks (``value`` itself in one process), the same float on every rank.

    :param value: this rank's value
    """
    if not init_distributed():
        return value
    t = th.tensor([float(value)], dtype=th.float64, device=_scalar_device())
    dist.all_reduce(t)
    return float(t.item()) / dist.get_world_size()


def gather_objects(obj: Any) -> list[Any]:
    """Every rank's ``obj`` (picklable), in rank order, on every rank; ``[obj]`` in one process.

    :param obj: this rank's object
    """
    if not init_distributed():
        return [obj]
    out: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(out, obj)
    return out


def setup_data_parallel(model: Any) -> int:
    """Start of ``learn`` on every rank: check the ranks run the same configuration, give every rank rank 0's weights.

    The ranks must agree on the algorithm, ``n_envs``, ``n_steps``, ``batch_size``, ``n_epochs``, ``target_kl`` and the
    step count (a fresh start, or every rank loaded the same file): each rank must take as many optimizer steps per rollout as
    the others, or the gradient all-reduce would wait forever; and on the levels guided by copies of the policy
    (``set_level_guide``), whose weights are rank 0's too. A difference raises on every rank at once.

    :param model: an SB3 on-policy algorithm (``IOBCRecurrentPPO``)
    :return: the env steps the other ranks add to the global step count per step (0 in one process)
    """
    if not init_distributed():
        return 0
    keys = ("n_envs", "n_steps", "batch_size", "n_epochs", "num_timesteps")
    mine = {"algorithm": type(model).__name__, **{key: int(getattr(model, key)) for key in keys}}
    mine["target_kl"] = repr(getattr(model, "target_kl", None))  # with it, the KL is all-reduced every minibatch
    mine["level guides"] = repr(sorted(getattr(model, "level_guide_win_rates", None) or {}))  # set_level_guide's
    everyone = gather_objects(mine)
    different = [key for key in mine if len({rank[key] for rank in everyone}) > 1]
    if different:
        per_rank = "; ".join(f"rank {r}: " + ", ".join(f"{k}={v[k]}" for k in different) for r, v in enumerate(everyone))
        raise RuntimeError(f"data-parallel training needs the same {', '.join(different)} on every rank ({per_rank})")
    broadcast_module(model.policy)
    for guide in getattr(model, "level_guide_policies", {}).values():  # a copy taken before learn() is per-rank too
        broadcast_module(guide)
    return int(model.n_envs) * (dist.get_world_size() - 1)
