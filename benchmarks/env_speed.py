"""Env steps/s of ReLeGSim (with observation rendering, masks and the language) vs MiniGrid-Empty-16x16, one process.

    python -m benchmarks.env_speed [--steps 20000] [--rounds 10]

Only ``env.step`` (and resets) are timed; choosing the action is the agent's cost and is excluded for every env.
Every env is built with ``gym.make`` (64x64 maps for ReLeGSim), so both sides carry the same wrappers.
ReLeGSim runs in two modes: driven by random valid sentences (every step issues new orders, the worst case for
path finding) and driven by its own guide (``info["guide_action"]``, computed inside ``step``).

Each ReLeGSim row is measured against MiniGrid in alternating blocks (``--rounds`` blocks of each, the envs
carrying on from block to block), so that drift on a shared machine hits both sides alike; the ratio is MiniGrid's
time for its steps over ReLeGSim's time for as many.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import gymnasium as gym
import numpy as np


class Stepper:
    """One env and its current observation; :meth:`run` steps it and returns the seconds spent in ``step``/``reset``."""

    def __init__(self, env_id: str, mode: str = "random", **kwargs: Any) -> None:
        self.env = gym.make(env_id, **kwargs)
        self.mode = mode
        self.language = getattr(self.env.unwrapped, "language", None)
        self.rng = np.random.default_rng(0)
        self.obs, self.info = self.env.reset(seed=0)

    def _action(self) -> Any:
        if self.language is None:
            return self.env.action_space.sample()
        if self.mode == "guide":  # the guide's sentence, or padding where it has none (episode end)
            action = self.info.get("guide_action")
            return action if action is not None else np.full(self.language.length, self.language.vocab.colon)
        return self.language.sample(self.rng, self.obs["token_mask"])

    def run(self, steps: int) -> float:
        elapsed = 0.0
        for _ in range(steps):
            action = self._action()
            t = time.perf_counter()
            self.obs, _, term, trunc, self.info = self.env.step(action)
            if term or trunc:
                self.obs, self.info = self.env.reset()
            elapsed += time.perf_counter() - t
        return elapsed


def relegsim(level: int, mode: str) -> Stepper:
    import relegsim_env  # noqa: F401  (registers ReLeGSim)

    guided = (level,) if mode == "guide" else ()
    guides = {level: "rule_agents:FlankingAttackAgent"} if mode == "guide" else None
    # Through gym.make, as MiniGrid: the same wrappers (TimeLimit, OrderEnforcing, PassiveEnvChecker) on both sides.
    return Stepper(f"ReLeGSim-Level{level}-v0", mode, guided_levels=guided, guides=guides)


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=20_000, help="steps of each env per row")
    parser.add_argument("--rounds", type=int, default=10, help="alternating blocks per row")
    args = parser.parse_args(argv)
    import minigrid  # noqa: F401  (registers MiniGrid)

    reference = Stepper("MiniGrid-Empty-16x16-v0")
    block = max(1, args.steps // args.rounds)
    reference.run(block)  # warm-up (and numba's first compile for ReLeGSim below)
    out: dict[str, float] = {}
    for level in (3, 12):
        for mode in ("random", "guide"):
            env = relegsim(level, mode)
            env.run(block)
            t_ref = t_env = 0.0
            for _ in range(args.rounds):
                t_ref += reference.run(block)
                t_env += env.run(block)
            key = f"level{level}_{mode}"
            out[key] = block * args.rounds / t_env
            out[f"{key}_minigrid"] = block * args.rounds / t_ref
            out[f"{key}_vs_minigrid"] = t_ref / t_env
    print(json.dumps({k: round(v, 3) for k, v in out.items()}, indent=1))
    return out


if __name__ == "__main__":
    main()
