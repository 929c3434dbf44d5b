"""Where ReLeGSim's step time goes: per-part timers around the env's own calls (not a speed figure to compare).

    python -m benchmarks.env_breakdown [--level 3] [--mode random|guide] [--steps 3000]

Each part is timed by wrapping it on this one env (the timers add a little to every part). Parts: the whole
``step``, the resets, and inside them the simulation's ``step``, the observation, the parser, the guide's sentence
and the path fields (``kernels.shortest_paths``, in steps and in resets).
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from relegsim_env.core import kernels
from relegsim_env.core import sim as sim_module
from relegsim_env.env import ReLeGSimEnv


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--level", type=int, default=3)
    parser.add_argument("--mode", choices=("random", "guide"), default="random")
    parser.add_argument("--steps", type=int, default=3000)
    args = parser.parse_args(argv)
    guided = (args.level,) if args.mode == "guide" else ()
    env = ReLeGSimEnv(level=args.level, guided_levels=guided, guides={args.level: "rule_agents:FlankingAttackAgent"})
    spent: dict[str, float] = dict.fromkeys(("step", "reset", "sim_step", "observation", "parse", "guide", "paths"), 0.0)

    def timed(key: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(fn)
        def wrapper(*a: Any, **k: Any) -> Any:
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                spent[key] += time.perf_counter() - t

        return wrapper

    paths = timed("paths", kernels.shortest_paths)
    originals = (kernels.shortest_paths, sim_module.Simulation.step)
    # terrain.py calls it through the module, so patching the module's attribute times every path field.
    kernels.shortest_paths = paths  # type: ignore[assignment]
    sim_module.Simulation.step = timed("sim_step", sim_module.Simulation.step)  # type: ignore[method-assign]
    try:
        env._observation = timed("observation", env._observation)  # type: ignore[method-assign]
        env._add_guide = timed("guide", env._add_guide)  # type: ignore[method-assign]
        env.language.parse = timed("parse", env.language.parse)  # type: ignore[method-assign]
        rng = np.random.default_rng(0)
        obs, info = env.reset(seed=0)
        for key in spent:
            spent[key] = 0.0
        episodes = 0
        for _ in range(args.steps):
            action = info.get("guide_action") if args.mode == "guide" else env.language.sample(rng, obs["token_mask"])
            if action is None:
                action = np.full(env.language.length, env.language.vocab.colon)
            t = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(action)
            spent["step"] += time.perf_counter() - t
            if terminated or truncated:
                t = time.perf_counter()
                obs, info = env.reset()
                spent["reset"] += time.perf_counter() - t
                episodes += 1
    finally:
        kernels.shortest_paths, sim_module.Simulation.step = originals  # type: ignore[method-assign]
    out = {f"{k}_us_per_step": round(v / args.steps * 1e6, 1) for k, v in spent.items()}
    out["episodes"] = episodes
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
