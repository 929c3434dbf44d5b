"""Data-parallel scaling: env-steps/s of 2 ranks x 1 thread vs one process with 2 threads, the same envs in total.

    python -m benchmarks.ddp_scaling [--steps 16384] [--repeats 3]

Both sides train IOBCRecurrentPPO with ``AutoregressiveLstmPolicy`` at β = 2 on ``ReLeGSim-Small-Level1-v0`` with the
CPU configuration (``zoo_configs/iobc_ppo_lstm.yml``: n_steps 64, batch 128, 4 epochs, LSTM 64): one process
stepping ``--envs`` envs on ``--threads`` torch threads, against ``--ranks`` data-parallel ranks (gloo,
:mod:`sb3_iobc.common.distributed`) of ``envs / ranks`` envs and one thread each. ``batch_size`` is per rank, as in
any data-parallel run, so the ranks take half as many optimizer steps per rollout, each on twice the samples.

Each measurement runs in fresh processes: a warm-up (one rollout and one update), then ``--steps`` env steps of the
whole run timed on rank 0 between two barriers. The two sides are measured alternately (A B A B ...), best of
``--repeats`` each, so a change of load on the machine hits both; the ratio is DDP over one process. Measure on an
otherwise idle machine with at least ``--ranks`` cores.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import tempfile
import time
from pathlib import Path
from typing import Any

ENV_ID = "ReLeGSim-Small-Level1-v0"
PPO: dict[str, Any] = {
    "iobc_beta": 2.0,
    "n_steps": 64,
    "batch_size": 128,
    "n_epochs": 4,
    "learning_rate": 1e-3,
    "ent_coef": 0.01,
    "max_grad_norm": 0.5,
    "policy_kwargs": {"lstm_hidden_size": 64, "net_arch": [64]},
    "verbose": 0,
}
DIST_VARIABLES = ("RANK", "LOCAL_RANK", "WORLD_SIZE", "LOCAL_WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT")


def _worker(rank: int, world: int, port: int, threads: int, n_envs: int, steps: int, out: str, barrier: Any = None) -> None:
    """One process of a measurement: ``world`` ranks (1: a plain process) of ``n_envs`` envs and ``threads`` threads.

    ``barrier`` (a multiprocessing barrier) is given to plain processes run side by side: they start the clock
    together, as the ranks do at their torch.distributed barrier, and each writes its own result.
    """
    for name in DIST_VARIABLES:
        os.environ.pop(name, None)
    if world > 1:
        os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), LOCAL_RANK=str(rank),
                          WORLD_SIZE=str(world), LOCAL_WORLD_SIZE=str(world))  # fmt: skip
    import torch as th
    from stable_baselines3.common.env_util import make_vec_env

    import relegsim_env  # noqa: F401
    from sb3_iobc import IOBCRecurrentPPO
    from sb3_iobc.common import distributed

    th.set_num_threads(threads)
    seed = distributed.rank_seed(0, n_envs)
    env = make_vec_env(ENV_ID, n_envs=n_envs, seed=seed)
    model = IOBCRecurrentPPO("AutoregressiveLstmPolicy", env, seed=seed, **PPO)
    model.learn(model.n_steps * n_envs * world)  # warm-up: one rollout and one update on every rank
    distributed.gather_objects(None)  # barrier: every rank starts the clock together
    if barrier is not None:
        barrier.wait()
    start, t = model.num_timesteps, time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    distributed.gather_objects(None)  # barrier: the slowest rank's end
    elapsed = time.perf_counter() - t
    if rank == 0 or barrier is not None:
        Path(f"{out}.{rank}").write_text(json.dumps({"env_steps": model.num_timesteps - start, "seconds": elapsed}))
    env.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _spawn(nprocs: int, world: int, port: int, threads: int, n_envs: int, steps: int, barrier: Any = None) -> list[Any]:
    """Run ``nprocs`` fresh :func:`_worker` processes; the results they wrote (rank 0's only, unless ``barrier``)."""
    import torch.multiprocessing as mp

    with tempfile.TemporaryDirectory() as folder:
        out = str(Path(folder) / "result.json")
        mp.start_processes(_worker, args=(world, port, threads, n_envs, steps, out, barrier), nprocs=nprocs,
                           start_method="spawn")  # fmt: skip
        return [json.loads(p.read_text()) for p in sorted(Path(folder).glob("result.json.*"))]


def measure(world: int, threads: int, n_envs: int, steps: int) -> float:
    """Env steps per second (all ranks together) of one fresh run of ``world`` processes."""
    (result,) = _spawn(world, world, _free_port(), threads, n_envs, steps)
    return float(result["env_steps"] / result["seconds"])


def measure_independent(processes: int, n_envs: int, steps: int) -> float:
    """Env steps per second of ``processes`` plain 1-thread processes of ``n_envs`` envs side by side: all their steps
    over the slowest one's time, as the ranks are measured.

    Nothing is shared between them: this is the ceiling of data-parallel training on this machine, what the ranks
    would reach if their synchronization cost nothing.
    """
    import torch.multiprocessing as mp

    results = _spawn(processes, 1, 0, 1, n_envs, steps, mp.get_context("spawn").Barrier(processes))
    assert len(results) == processes
    # As the ranks are timed: all the steps over the slowest process's time (a process that ends first must not
    # leave the other running alone on both cores while still counting at its own rate).
    return float(sum(r["env_steps"] for r in results) / max(r["seconds"] for r in results))


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=16384, help="timed env steps of the whole run, per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="measurements of each side (best is kept)")
    parser.add_argument("--envs", type=int, default=4, help="envs in total (split over the ranks)")
    parser.add_argument("--ranks", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2, help="torch threads of the one process")
    parser.add_argument(
        "--independent",
        action="store_true",
        help="also measure --ranks plain 1-thread processes side by side, sharing nothing (the ceiling)",
    )
    args = parser.parse_args(argv)
    if args.envs % args.ranks:
        parser.error(f"--envs {args.envs} must split evenly over --ranks {args.ranks}")
    single_rates, ddp_rates, free_rates = [], [], []
    for _ in range(args.repeats):
        single_rates.append(measure(1, args.threads, args.envs, args.steps))
        ddp_rates.append(measure(args.ranks, 1, args.envs // args.ranks, args.steps))
        if args.independent:
            free_rates.append(measure_independent(args.ranks, args.envs // args.ranks, args.steps))
    single, ddp = max(single_rates), max(ddp_rates)
    out = {
        "env": ENV_ID,
        "timed_env_steps": args.steps,
        "one_process": {"threads": args.threads, "envs": args.envs, "env_steps_per_s": single, "all": single_rates},
        "data_parallel": {"ranks": args.ranks, "threads_per_rank": 1, "envs_per_rank": args.envs // args.ranks,
                          "env_steps_per_s": ddp, "all": ddp_rates},
        "ratio": ddp / single,
        "cpu_count": os.cpu_count(),
    }  # fmt: skip
    if free_rates:
        free = max(free_rates)
        out["independent"] = {"processes": args.ranks, "threads_each": 1, "envs_each": args.envs // args.ranks,
                              "env_steps_per_s": free, "all": free_rates}  # fmt: skip
        out["ceiling_ratio"] = free / single
        out["ddp_of_ceiling"] = ddp / free
    print(json.dumps(out, indent=1, default=lambda x: round(x, 3) if isinstance(x, float) else str(x)))
    return out


if __name__ == "__main__":
    main()
