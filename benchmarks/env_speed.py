"""Env steps/s of ReLeGSim (with observation rendering, masks and the language) vs MiniGrid-Empty-16x16, one process.

    python -m benchmarks.env_speed [--steps 20000]

Only ``env.step`` (and resets) are timed; choosing the action is the agent's cost and is excluded for every env.
Every env is built with ``gym.make`` (64x64 maps for ReLeGSim), so both sides carry the same wrappers.
ReLeGSim runs in two modes: driven by random valid sentences (every step issues new orders, the worst case for
path finding) and driven by its own guide (``info["guide_action"]``, computed inside ``step``).
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import gymnasium as gym
import numpy as np


def minigrid_rate(steps: int) -> float:
    import minigrid  # noqa: F401  (registers MiniGrid)

    env = gym.make("MiniGrid-Empty-16x16-v0")
    env.reset(seed=0)
    elapsed = 0.0
    for _ in range(steps):
        action = env.action_space.sample()
        t = time.perf_counter()
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            env.reset()
        elapsed += time.perf_counter() - t
    return steps / elapsed


def relegsim_rate(level: int, steps: int, mode: str) -> float:
    import relegsim_env  # noqa: F401  (registers ReLeGSim)

    guided = (level,) if mode == "guide" else ()
    guides = {level: "rule_agents:FlankingAttackAgent"} if mode == "guide" else None
    # Through gym.make, as MiniGrid: the same wrappers (TimeLimit, OrderEnforcing, PassiveEnvChecker) on both sides.
    env = gym.make(f"ReLeGSim-Level{level}-v0", guided_levels=guided, guides=guides)
    language = env.unwrapped.language  # type: ignore[attr-defined]
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=0)
    elapsed = 0.0
    for _ in range(steps):
        action: Any = info.get("guide_action") if mode == "guide" else language.sample(rng, obs["token_mask"])
        if action is None:
            action = np.full(language.length, language.vocab.colon)
        t = time.perf_counter()
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            obs, info = env.reset()
        elapsed += time.perf_counter() - t
    return steps / elapsed


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=20_000)
    args = parser.parse_args(argv)
    ref = minigrid_rate(args.steps)
    out = {"minigrid_empty_16x16": ref}
    for level in (3, 12):
        for mode in ("random", "guide"):
            rate = relegsim_rate(level, args.steps, mode)
            out[f"level{level}_{mode}"] = rate
            out[f"level{level}_{mode}_vs_minigrid"] = rate / ref
    ref2 = minigrid_rate(args.steps)  # again, so drift on a shared machine shows
    out["minigrid_empty_16x16_again"] = ref2
    print(json.dumps({k: round(v, 3) for k, v in out.items()}, indent=1))
    return out


if __name__ == "__main__":
    main()
