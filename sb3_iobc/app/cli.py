"""The ``sb3-iobc`` command: train, evaluate, watch, compare.

    sb3-iobc train                      # the CPU-sized IOBC run on ReLeGSim-Small-v0, progress bar, TensorBoard in runs/
    sb3-iobc evaluate logs/iobc_ppo_lstm/ReLeGSim-Small-v0_1/ReLeGSim-Small-v0.zip --levels 1 2 3
    sb3-iobc watch --guide flank --level 3 --out flank.gif
    sb3-iobc compare --timesteps 40000 --seeds 0 1 2

Exit codes: 0 success, 2 bad arguments or configuration (the message names the argument, file or key).
This module is an entry point: it is the one place (with train/enjoy/compare) that imports the env and guides.
"""

from __future__ import annotations

import argparse
import sys
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sb3_iobc.common.acting import RecurrentActor


class UsageError(Exception):
    """A bad argument or file, reported in one line with exit code 2."""


def _levels(values: Sequence[str]) -> list[int]:
    from relegsim_env.core.levels import NUM_LEVELS, get_level

    if list(values) == ["all"]:
        return list(range(1, NUM_LEVELS + 1))
    try:
        return [get_level(int(v)).index for v in values]
    except ValueError as exc:
        raise UsageError(f"--levels: {exc}") from exc


def load_model(path: str) -> Any:
    """Load an IOBCRecurrentPPO or RecurrentPPO checkpoint; a clear error for a missing or corrupt file."""
    from sb3_iobc import IOBCRecurrentPPO

    p = Path(path)
    if not p.is_file():
        raise UsageError(f"model file {path!r} does not exist")
    try:
        return IOBCRecurrentPPO.load(p, device="cpu")
    except (zipfile.BadZipFile, KeyError, ValueError, EOFError, RuntimeError) as exc:
        raise UsageError(f"model file {path!r} is not a readable SB3 checkpoint ({type(exc).__name__}: {exc})") from exc


def cmd_train(args: argparse.Namespace, extra: list[str]) -> int:
    from sb3_iobc.app.train import main as zoo_train

    argv = [
        "--algo",
        args.algo,
        "--env",
        args.env,
        "-tb",
        args.tensorboard_log,
        "-f",
        args.log_folder,
        "--seed",
        str(args.seed),
    ]
    argv += ["--eval-freq", str(args.eval_freq)]
    if args.timesteps:
        argv += ["-n", str(args.timesteps)]
    if args.conf_file:
        argv += ["--conf-file", args.conf_file]
    if args.resume:
        if not Path(args.resume).is_file():
            raise UsageError(f"--resume: {args.resume!r} does not exist")
        argv += ["-i", args.resume]
    if not args.no_progress:
        argv.append("-P")
    return zoo_train([*argv, *extra])


def evaluate_model(model: Any, levels: Sequence[int], episodes: int, scenario_set: str, seed: int = 0) -> dict[int, float]:
    """Win rate of a model per level (deterministic actions, LSTM state carried through each episode)."""
    from relegsim_env.env import ReLeGSimEnv

    size = int(model.observation_space["image"].shape[-1])
    rates = {}
    for level in levels:
        env = ReLeGSimEnv(level=level, map_size=size, scenario_set=scenario_set, guided_levels=())
        wins = 0
        actor = RecurrentActor(model)
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            actor.reset()
            done = False
            info: dict[str, Any] = {}
            while not done:
                obs, _, term, trunc, info = env.step(actor(obs))
                done = term or trunc
            wins += bool(info.get("is_success"))
        rates[level] = wins / episodes
    return rates


def cmd_evaluate(args: argparse.Namespace, extra: list[str]) -> int:
    model = load_model(args.model)
    levels = _levels(args.levels)
    print(f"{'level':>5} {'win rate':>9}  ({args.episodes} episodes each, {args.scenario_set} scenarios)")
    for level, rate in evaluate_model(model, levels, args.episodes, args.scenario_set, args.seed).items():
        print(f"{level:>5} {rate:>9.1%}")
    return 0


def cmd_watch(args: argparse.Namespace, extra: list[str]) -> int:
    from relegsim_env.env import ReLeGSimEnv
    from rule_agents.evaluate import AGENTS

    if (args.model is None) == (args.guide is None):
        raise UsageError("give exactly one of MODEL or --guide")
    level = _levels([str(args.level)])[0]
    model = load_model(args.model) if args.model else None
    size = int(model.observation_space["image"].shape[-1]) if model else args.map_size
    env = ReLeGSimEnv(level=level, map_size=size, guided_levels=(), render_mode="rgb_array")
    obs, _ = env.reset(seed=args.seed)
    guide = AGENTS[args.guide](env.language, args.seed) if args.guide else None
    if guide is not None:
        assert env.sim is not None
        guide.reset(env.sim)
    actor = RecurrentActor(model) if model is not None else None
    frames, done, steps = [env.render_frame()], False, 0
    info: dict[str, Any] = {}
    while not done and steps < args.max_steps:
        if actor is not None:
            action = actor(obs)
        else:
            assert guide is not None and env.sim is not None
            action = guide.act(env.sim)
        obs, _, term, trunc, info = env.step(action)
        done = term or trunc
        steps += 1
        frames.append(env.render_frame())
    try:
        from PIL import Image
    except ImportError as exc:  # pragma: no cover - pillow comes with matplotlib
        raise UsageError("writing a GIF needs pillow: pip install 'sb3-iobc[plots]'") from exc
    images = [Image.fromarray(f) for f in frames]
    images[0].save(args.out, save_all=True, append_images=images[1:], duration=int(1000 / args.fps), loop=0)
    outcome = "won" if info.get("is_success") else "lost" if done else "not finished"
    print(f"level {level}: {outcome} after {steps} steps; {len(frames)} frames written to {args.out}")
    return 0


def cmd_compare(args: argparse.Namespace, extra: list[str]) -> int:
    from sb3_iobc.app.compare import main as compare_main

    return compare_main(extra)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-iobc", description="Curriculum Interleaved Online Behavior Cloning for SB3")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("train", help="train through rl-zoo (extra arguments go to rl_zoo3.train)")
    p.add_argument("--algo", default="iobc_ppo_lstm", choices=["iobc_ppo_lstm", "ppo_lstm"])
    p.add_argument("--env", default="ReLeGSim-Small-v0", help="env id with an entry in the config")
    p.add_argument("--timesteps", type=int, default=0, help="override the config's n_timesteps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--conf-file", default=None, help="zoo YAML (default: zoo_configs/<algo>.yml)")
    p.add_argument("--log-folder", default="logs", help="models and zoo logs")
    p.add_argument("--tensorboard-log", default="runs", help="TensorBoard folder")
    p.add_argument("--eval-freq", type=int, default=-1, help="rl-zoo evaluation every N steps (-1: off)")
    p.add_argument("--resume", default=None, help="a saved .zip to continue (steps, β and level continue)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="a saved model's win rate per level")
    p.add_argument("model", help="path to a saved .zip")
    p.add_argument("--levels", nargs="+", default=["all"], help="levels 1..12 or 'all'")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--scenario-set", default="validation", choices=["train", "validation", "operations"])
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("watch", help="one episode of a saved model or a guide, as a GIF")
    p.add_argument("model", nargs="?", default=None, help="path to a saved .zip")
    p.add_argument("--guide", choices=["move", "flank", "random"], default=None, help="watch a guide instead")
    p.add_argument("--level", type=int, default=3)
    p.add_argument("--map-size", type=int, default=32, help="map size for guides (a model brings its own)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--fps", type=int, default=8)
    p.add_argument("--out", default="episode.gif")
    p.set_defaults(func=cmd_watch)

    p = sub.add_parser("compare", help="IOBC vs baseline over seeds (arguments: sb3-iobc compare --help)", add_help=False)
    p.set_defaults(func=cmd_compare)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(sys.argv[1:] if argv is None else argv)
    if extra and args.command not in ("train", "compare"):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    if args.command in ("evaluate",) and args.episodes < 1:
        parser.error("--episodes must be at least 1")
    try:
        return int(args.func(args, extra))
    except UsageError as exc:
        print(f"sb3-iobc {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        from sb3_iobc.app.zoo import ConfigError

        if isinstance(exc, ConfigError):
            print(f"sb3-iobc {args.command}: error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    raise SystemExit(main())
