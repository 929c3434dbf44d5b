"""Win rate, episode length and invalid commands of the guides and of the random valid policy, per level.

python -m rule_agents.evaluate --level 3 --episodes 100
python -m rule_agents.evaluate --level all --episodes 50 --markdown
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from relegsim_env.core.levels import NUM_LEVELS, get_level
from relegsim_env.env import ReLeGSimEnv
from relegsim_env.language import Language
from rule_agents.base import RuleAgent
from rule_agents.flanking import ConsistentFlankingAttackAgent, FlankingAttackAgent
from rule_agents.move_to_position import MoveToCenterAgent, MoveToPositionAgent
from rule_agents.random_agent import RandomValidAgent
from rule_agents.repeating import RepeatingFlankingAttackAgent, RepeatingMoveToCenterAgent, RepeatingMoveToPositionAgent

AGENTS: dict[str, Callable[[Language, int], RuleAgent]] = {
    "move": lambda lang, seed: MoveToPositionAgent(lang),
    "move-centre": lambda lang, seed: MoveToCenterAgent(lang),
    "flank": lambda lang, seed: FlankingAttackAgent(lang),
    "flank-consistent": lambda lang, seed: ConsistentFlankingAttackAgent(lang),
    "random": lambda lang, seed: RandomValidAgent(lang, seed=seed),
    "move-repeat": lambda lang, seed: RepeatingMoveToPositionAgent(lang),
    "flank-repeat": lambda lang, seed: RepeatingFlankingAttackAgent(lang),
    "move-centre-repeat": lambda lang, seed: RepeatingMoveToCenterAgent(lang),
}


@dataclass
class Result:
    agent: str
    level: int
    episodes: int
    win_rate: float
    mean_length: float
    invalid_commands: int
    mask_violations: int


def evaluate(agent_name: str, level: int, episodes: int, map_size: int = 64, seed: int = 0) -> Result:
    """Play ``episodes`` seeded episodes of ``level`` with one agent; sentences are checked against the mask."""
    get_level(level)
    env = ReLeGSimEnv(level=level, map_size=map_size, guided_levels=())
    agent = AGENTS[agent_name](env.language, seed)
    wins, lengths, invalid, violations = 0, [], 0, 0
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed * 100_003 + ep)
        assert env.sim is not None
        agent.reset(env.sim)
        done, steps = False, 0
        while not done:
            action = agent.act(env.sim)
            violations += not env.language.is_valid(action, obs["token_mask"])
            obs, _, term, trunc, info = env.step(action)
            invalid += info["invalid_commands"]
            steps += 1
            done = term or trunc
        wins += bool(info.get("is_success"))
        lengths.append(steps)
    return Result(agent_name, level, episodes, wins / episodes, float(np.mean(lengths)), invalid, violations)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rule_agents.evaluate", description=__doc__.split("\n")[0])
    parser.add_argument("--level", default="all", help=f"a level 1..{NUM_LEVELS} or 'all'")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--agents", default="move,flank,random", help=f"comma-separated, from: {', '.join(AGENTS)}")
    parser.add_argument("--map-size", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--markdown", action="store_true", help="print a markdown table (for the docs)")
    args = parser.parse_args(argv)
    try:
        levels = list(range(1, NUM_LEVELS + 1)) if args.level == "all" else [get_level(int(args.level)).index]
    except ValueError as exc:
        parser.error(f"--level: {exc}")
    names = [a.strip() for a in args.agents.split(",") if a.strip()]
    bad = [a for a in names if a not in AGENTS]
    if bad:
        parser.error(f"--agents: unknown agent(s) {bad}; choose from {sorted(AGENTS)}")
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    header = "| level | agent | win rate | mean length | invalid commands |"
    print(header if args.markdown else f"{'level':>5} {'agent':>7} {'win rate':>9} {'mean len':>9} {'invalid':>8}")
    if args.markdown:
        print("|---:|---|---:|---:|---:|")
    for level in levels:
        for name in names:
            r = evaluate(name, level, args.episodes, args.map_size, args.seed)
            if args.markdown:
                print(f"| {level} | {name} | {r.win_rate:.0%} | {r.mean_length:.0f} | {r.invalid_commands} |")
            else:
                print(f"{level:>5} {name:>7} {r.win_rate:>9.1%} {r.mean_length:>9.1f} {r.invalid_commands:>8}")
            if r.mask_violations:
                print(f"  !! {name} emitted {r.mask_violations} sentences that break the mask", file=sys.stderr)
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
