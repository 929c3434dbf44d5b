"""How fast does IOBC clone a guide on one fixed level? β held constant, no curriculum, no decay.

    python experiments/bc_plateau.py --level 2 --steps 8000 [--guide rule_agents:MoveToCenterAgent] \
        [--hp '{"n_epochs": 10}'] [--no-spatial-head] --out experiments/out/bc_plateau

Trains ``IOBCRecurrentPPO`` with the hyperparameters that ``zoo_configs/iobc_ppo_lstm.yml`` gives
``ReLeGSim-Small-Level{N}-v0`` (read from it: 4 envs, n_steps 64, batch 128, 4 epochs, lr 1e-3) and records, after
every update, the mean behavior-cloning loss (the guide sentence's negative log-likelihood, nats), the share of
guided steps where the agent's own sentence equals the guide's, and the win rate of the last 20 episodes. Writes
one JSON per run, and the model (for ``experiments/bc_diagnosis.py``, which splits the loss by sentence position).
"""

from __future__ import annotations

import argparse
import json
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

import relegsim_env  # noqa: F401  (registers the envs)
from sb3_iobc import IOBCRecurrentPPO
from sb3_iobc.app.zoo import default_config_file, load_config

# What this experiment sets itself: β (constant, --beta), no callbacks (no curriculum, no decay), the budget.
OWN_SETTINGS = ("iobc_beta", "callback", "n_timesteps")


def zoo_hyperparameters(level: int) -> dict[str, Any]:
    """The zoo config's entry for ``ReLeGSim-Small-Level{level}-v0`` (``zoo_configs/iobc_ppo_lstm.yml``), less
    :data:`OWN_SETTINGS`."""
    hp = load_config(default_config_file("iobc_ppo_lstm"), f"ReLeGSim-Small-Level{level}-v0", "iobc_ppo_lstm")
    return {k: v for k, v in hp.items() if k not in OWN_SETTINGS}


class _Recorder(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.rows: list[dict[str, float]] = []
        self.wins: deque[float] = deque(maxlen=20)

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
            if done and "is_success" in info:
                self.wins.append(float(info["is_success"]))
        return True

    def _on_rollout_end(self) -> None:
        logged = self.model.logger.name_to_value  # the previous update's values, not yet dumped
        if "iobc/bc_loss" in logged:
            self.rows.append({
                "steps": self.num_timesteps,
                "bc_loss": float(logged["iobc/bc_loss"]),
                "guide_agreement": float(logged.get("iobc/guide_agreement", float("nan"))),
                "win_rate_last_20": float(np.mean(self.wins)) if self.wins else float("nan"),
            })  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--level", type=int, default=2, choices=range(1, 4))
    parser.add_argument("--steps", type=int, default=8000)
    parser.add_argument("--beta", type=float, default=2.0)
    parser.add_argument("--guide", default=None, help="entry point of the guide (default: the level's own)")
    parser.add_argument("--hp", default="{}", help="JSON overrides of the hyperparameters")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-spatial-head", action="store_true", help="the policy without its spatial coordinate head")
    parser.add_argument("--out", default="experiments/out/bc_plateau")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    overrides = json.loads(args.hp)
    hp = zoo_hyperparameters(args.level)
    unknown = sorted(set(overrides) - set(hp))
    if unknown:
        parser.error(f"--hp: unknown hyperparameter(s) {unknown}; known: {sorted(hp)}")
    hp.update(overrides)
    if args.no_spatial_head:
        hp["policy_kwargs"] = {**hp["policy_kwargs"], "spatial_head": False}
    env_kwargs = {"guides": {args.level: args.guide}} if args.guide else None
    env_id = f"ReLeGSim-Small-Level{args.level}-v0"
    env = make_vec_env(env_id, n_envs=int(hp.pop("n_envs")), seed=args.seed, env_kwargs=env_kwargs)
    model = IOBCRecurrentPPO(hp.pop("policy"), env, iobc_beta=args.beta, seed=args.seed, verbose=0, **hp)
    recorder = _Recorder()
    started = time.perf_counter()
    model.learn(args.steps, callback=recorder)
    guide = (args.guide or "default").split(":")[-1]
    name = f"level{args.level}_{guide}" + "".join(f"_{k}{v}" for k, v in sorted(overrides.items()))
    name += "_pooled" if args.no_spatial_head else ""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    record = {"level": args.level, "guide": guide, "beta": args.beta, "hp_overrides": overrides, "seed": args.seed,
              "spatial_head": not args.no_spatial_head,
              "wall_s": round(time.perf_counter() - started, 1), "rows": recorder.rows}  # fmt: skip
    (out / f"{name}.json").write_text(json.dumps(record, indent=1))
    model.save(out / f"{name}.zip")  # for experiments/bc_diagnosis.py (per-position NLL); not committed
    last = recorder.rows[-5:]
    print(f"{name}: bc_loss over the last 5 updates {np.mean([r['bc_loss'] for r in last]):.2f} nats, "
          f"agreement {np.mean([r['guide_agreement'] for r in last]):.3f}, "
          f"win rate (last 20 episodes) {last[-1]['win_rate_last_20']:.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
