"""IOBC against β = 0 on BabyAI tasks with minigrid's BabyAI bot as the guide, CleanRL-style (issue #21 §3).

    flock /tmp/sb3iobc-cpu-A.lock python experiments/babyai.py --tasks GoToRedBallGrey KeyCorridorS3R1 \
        --steps 30720 61440 --seeds 0 1 2 3 4 --out experiments/out/babyai

Anyone with ``pip install minigrid`` can rerun it: no ReLeGSim. For each task, arm and seed, one run of the
feed-forward :class:`~sb3_iobc.IOBCPPO` (``MlpPolicy`` on the 7x7x3 egocentric image, :data:`HYPERPARAMETERS`):

* ``iobc``: the bot of ``examples/minigrid_babyai_bot.py`` (:class:`~examples.minigrid_babyai_bot.BabyAIBotGuide`)
  guides every training env through :class:`~sb3_iobc.GuideWrapper`; β = 2 decays linearly to 0 over the first
  ``--decay-fraction`` of the budget (:class:`~sb3_iobc.BetaScheduleCallback`), so the rest of the run is PPO
  alone and the last evaluations measure what the agent kept without its guide;
* ``baseline``: ``iobc_beta=0`` and no guide in the env (β = 0 trains exactly like PPO; the bot is not even run).

At step 0, at ``--evals`` evenly spaced steps (the first rollout end past each) and after the last update, the
policy plays ``--eval-episodes`` episodes on held-out level seeds (:data:`EVAL_SEED`: the same levels at every
checkpoint and in every run; training envs draw theirs from ``1000 * seed + env``), with SB3's ``evaluate_policy``
and sampled actions (the policy is memoryless: its argmax can circle forever where the goal is out of view, so both
arms are evaluated as they act in training); after the last update also with the argmax.
A run writes ``runs/<task>_<arm>_s<seed>.json`` (skipped when it exists: the script
resumes); ``summary.md``, ``checkpoints.csv`` and ``success_<task>.png`` are rebuilt from all the runs there:
per task and arm the final success rate, median over seeds with a bootstrap 95 % interval, and the steps to a
success rate of :data:`TARGET`.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `examples` is a folder of the repository, not installed

TASKS = {
    "GoToRedBallGrey": "BabyAI-GoToRedBallGrey-v0",
    "KeyCorridorS3R1": "BabyAI-KeyCorridorS3R1-v0",
    "OneRoomS8": "BabyAI-OneRoomS8-v0",
    "UnlockLocal": "BabyAI-UnlockLocal-v0",
}
"""Short names of the BabyAI tasks this script knows. Each has one mission, so the image alone names the goal."""

DEFAULT_STEPS = {"GoToRedBallGrey": 30_720, "KeyCorridorS3R1": 61_440, "OneRoomS8": 30_720, "UnlockLocal": 61_440}
"""Budgets (multiples of a rollout, 8 x 128 steps) that fit 20 runs into about 45 minutes of one core."""

ARMS = ("iobc", "baseline")
N_ENVS = 8
HYPERPARAMETERS: dict[str, Any] = {
    "n_steps": 128,
    "batch_size": 128,
    "n_epochs": 10,
    "learning_rate": 1e-3,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "ent_coef": 0.01,
    "clip_range": 0.2,
    # The image holds small integer codes (object, colour, state), not pixels: no division by 255.
    "policy_kwargs": {"net_arch": [64, 64], "normalize_images": False},
}
"""PPO's settings, the same in both arms (rl-zoo's MiniGrid defaults with 8 envs, fewer epochs, a larger lr)."""

INITIAL_BETA = 2.0  # the paper's default
EVAL_SEED = 1_000_000  # held-out levels: far from the training envs' seeds 1000 * seed + env
EVAL_ENVS = 10
TARGET = 0.8  # "steps to reach TARGET success"
BOOTSTRAP = 10_000


# ---------------------------------------------------------------------------------------------------- one run
def make_env(env_id: str, n_envs: int, seed: int, guided: bool) -> Any:
    """A VecEnv of ``env_id`` with the image as observation and, with ``guided``, the bot in ``info["guide_action"]``."""
    from minigrid.wrappers import ImgObsWrapper
    from stable_baselines3.common.env_util import make_vec_env

    from examples.minigrid_babyai_bot import BabyAIBotGuide
    from sb3_iobc import GuideWrapper

    def wrap(env: Any) -> Any:
        env = ImgObsWrapper(env)
        # The bot reads the BabyAI env itself and the action taken: the wrapper is its source (its .unwrapped).
        return GuideWrapper(env, BabyAIBotGuide(), agent_source=lambda wrapper: wrapper) if guided else env

    return make_vec_env(env_id, n_envs=n_envs, seed=seed, wrapper_class=wrap)


def run_one(task: str, arm: str, seed: int, steps: int, eval_every: int, eval_episodes: int,
            decay_fraction: float) -> dict[str, Any]:  # fmt: skip
    """Train one (task, arm, seed) and return its record (no file written: :func:`run_and_save` does)."""
    import minigrid  # noqa: F401  (registers the BabyAI envs)
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.evaluation import evaluate_policy

    from sb3_iobc import IOBCPPO, BetaScheduleCallback

    th.set_num_threads(1)
    env_id = TASKS[task]
    guided = arm == "iobc"
    env = make_env(env_id, N_ENVS, 1000 * seed, guided)
    eval_env = make_env(env_id, min(EVAL_ENVS, eval_episodes), EVAL_SEED, guided=False)  # the policy on its own, no bot
    model = IOBCPPO("MlpPolicy", env, iobc_beta=INITIAL_BETA if guided else 0.0, seed=seed, **HYPERPARAMETERS)
    checkpoints: list[dict[str, Any]] = []
    episodes: list[tuple[int, int]] = []  # training episodes: (env step at their end, success)

    def evaluate(step: int, final: bool = False) -> None:
        row: dict[str, Any] = {"step": step, "beta": float(model.iobc_beta)}
        for mode, deterministic in (("sampled", False), ("argmax", True))[: 2 if final else 1]:
            eval_env.seed(EVAL_SEED)  # the same held-out levels at every checkpoint
            returns, lengths = evaluate_policy(model, eval_env, n_eval_episodes=eval_episodes,
                                               deterministic=deterministic, return_episode_rewards=True)  # fmt: skip
            row[f"success_{mode}"] = float(np.mean(np.asarray(returns) > 0))  # BabyAI rewards only a success
            row[f"return_{mode}"] = float(np.mean(returns))
            row[f"length_{mode}"] = float(np.mean(lengths))
        logged = model.logger.name_to_value  # the last update's records: not dumped before the next rollout ends
        for key in ("iobc/guide_agreement", "iobc/guided_fraction"):
            if key in logged:
                row[key.split("/")[1]] = float(logged[key])
        checkpoints.append(row)

    class Checkpoints(BaseCallback):
        def _on_training_start(self) -> None:
            evaluate(0)

        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
                if done:
                    episodes.append((int(self.num_timesteps), int(info.get("episode", {}).get("r", 0.0) > 0)))
            return True

        def _on_rollout_end(self) -> None:
            # The k-th checkpoint at the first rollout end at or past k * eval_every: the same steps in every run.
            if self.num_timesteps >= len(checkpoints) * eval_every and self.num_timesteps < steps:
                evaluate(int(self.num_timesteps))

    callbacks: list[BaseCallback] = [Checkpoints()]
    if guided:
        callbacks.append(BetaScheduleCallback(decay_steps=max(1, int(decay_fraction * steps))))
    started = time.perf_counter()
    model.learn(steps, callback=callbacks)
    evaluate(int(model.num_timesteps), final=True)  # after the last update, with the argmax as well
    wall_s = time.perf_counter() - started
    bot_failures = int(sum(guide.failures for guide in env.get_attr("guide"))) if guided else 0
    env.close()
    eval_env.close()
    return {
        "task": task, "env_id": env_id, "arm": arm, "seed": seed, "steps": steps, "num_timesteps": int(model.num_timesteps),
        "initial_beta": INITIAL_BETA if guided else 0.0, "decay_steps": int(decay_fraction * steps) if guided else 0,
        "eval_episodes": eval_episodes, "eval_seed": EVAL_SEED, "n_envs": N_ENVS, "algorithm": "IOBCPPO",
        "hyperparameters": HYPERPARAMETERS, "wall_s": round(wall_s, 1), "bot_failures": bot_failures,
        "checkpoints": checkpoints, "episodes": episodes,
    }  # fmt: skip


def guide_success(task: str, episodes: int) -> dict[str, float]:
    """The bot on its own on levels `EVAL_SEED + i` (held out, like the evaluation's): success rate and mean length."""
    import minigrid  # noqa: F401  (registers the BabyAI envs)

    env = make_env(TASKS[task], 1, EVAL_SEED, guided=True).envs[0]
    wins, lengths = [], []
    for episode in range(episodes):
        _, info = env.reset(seed=EVAL_SEED + episode)
        done, length, reward = False, 0, 0.0
        while not done:
            action = info.get("guide_action")
            _, reward, terminated, truncated, info = env.step(0 if action is None else int(action))  # 0 (left) if it gave up
            done, length = terminated or truncated, length + 1
        wins.append(float(reward) > 0)
        lengths.append(length)
    return {"success": float(np.mean(wins)), "mean_length": float(np.mean(lengths)), "episodes": episodes}


def run_path(out: Path, task: str, arm: str, seed: int) -> Path:
    return out / "runs" / f"{task}_{arm}_s{seed}.json"


def check_budget(path: Path, steps: int) -> None:
    """:raise ValueError: when the run recorded in ``path`` had another budget than ``steps``."""
    recorded = json.loads(path.read_text()).get("steps")
    if recorded != steps:
        raise ValueError(f"{path} is a run of {recorded} steps, not {steps}: give another --out")


def run_and_save(out: Path, task: str, arm: str, seed: int, **kwargs: Any) -> dict[str, Any] | None:
    """:func:`run_one` and its JSON; ``None`` (and no run) when the file exists already.

    :raise ValueError: when the existing file is a run of another budget (a folder holds one budget per task)
    """
    path = run_path(out, task, arm, seed)
    if path.exists():
        check_budget(path, kwargs["steps"])
        return None
    record = run_one(task, arm, seed, **kwargs)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(path)  # a run cut short leaves no half-written record behind
    return record


# ---------------------------------------------------------------------------------------------------- summary
def bootstrap_median(values: Sequence[float], n: int = BOOTSTRAP, seed: int = 0) -> tuple[float, float, float]:
    """Median of ``values`` and the 95 % percentile-bootstrap interval of the median (resampling the seeds)."""
    x = np.asarray(values, dtype=float)
    rng = np.random.default_rng(seed)
    medians = np.median(rng.choice(x, size=(n, len(x)), replace=True), axis=1)
    return float(np.median(x)), float(np.percentile(medians, 2.5)), float(np.percentile(medians, 97.5))


def steps_to(record: dict[str, Any], target: float = TARGET, mode: str = "sampled") -> float:
    """The first checkpoint's step with a success rate ≥ ``target``, ``inf`` when none reached it."""
    for row in record["checkpoints"]:
        if row[f"success_{mode}"] >= target:
            return float(row["step"])
    return float("inf")


def load_runs(out: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]


def _fmt_steps(value: float) -> str:
    return "never" if not np.isfinite(value) else f"{value / 1000:.0f} k"


def summarize(out: Path, mode: str = "sampled") -> str:
    """``summary.md``, ``checkpoints.csv`` and one ``success_<task>.png`` per task, from the runs in ``out/runs``."""
    runs = load_runs(out)
    with (out / "checkpoints.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        fields = ["success_sampled", "success_argmax", "return_sampled", "length_sampled", "beta", "guide_agreement"]
        writer.writerow(["task", "arm", "seed", "step", *fields])
        for r in runs:
            for row in r["checkpoints"]:
                writer.writerow([r["task"], r["arm"], r["seed"], row["step"], *(row.get(k, "") for k in fields)])
    lines = [
        f"Success rate on {runs[0]['eval_episodes'] if runs else '?'} held-out levels after the last update (sampled "
        "actions, and the argmax), median over seeds [percentile-bootstrap 95 % interval of the median]. Steps to "
        f"{TARGET:.0%}: the first checkpoint at or above it (sampled), median over seeds [bootstrap interval]; a seed "
        "that never reached it counts as never, so the median is 'never' when half the seeds or more did not.",
        "",
        f"| task | arm | seeds | budget | final success | final success (argmax) | steps to {TARGET:.0%} "
        f"| seeds reaching {TARGET:.0%} | per seed (final) | wall s per run |",
        "|---|---|---:|---:|---|---|---|---:|---|---:|",
    ]
    tasks = [t for t in TASKS if any(r["task"] == t for r in runs)]
    for task in tasks:
        for arm in ARMS:
            mine = sorted((r for r in runs if r["task"] == task and r["arm"] == arm), key=lambda r: r["seed"])
            if not mine:
                continue
            final = [r["checkpoints"][-1][f"success_{mode}"] for r in mine]
            final_argmax = [r["checkpoints"][-1]["success_argmax"] for r in mine]
            reach = [steps_to(r, TARGET, mode) for r in mine]
            med, lo, hi = bootstrap_median(final)
            amed, alo, ahi = bootstrap_median(final_argmax)
            finite = np.array(reach)
            # "Never" stands in as a step past any budget, so medians and percentiles sort it last without inf - inf.
            never = 10.0 * mine[0]["num_timesteps"] + 1.0
            rmed, rmed_lo, rmed_hi = (v if v < never else float("inf") for v in bootstrap_median(np.minimum(finite, never)))
            lines.append(
                f"| {task} | {arm} | {len(mine)} | {mine[0]['num_timesteps']:,} | {med:.2f} [{lo:.2f}, {hi:.2f}] | "
                f"{amed:.2f} [{alo:.2f}, {ahi:.2f}] | {_fmt_steps(rmed)} [{_fmt_steps(rmed_lo)}, {_fmt_steps(rmed_hi)}] | "
                f"{int(np.isfinite(finite).sum())}/{len(mine)} | {', '.join(f'{x:.2f}' for x in final)} | "
                f"{np.median([r['wall_s'] for r in mine]):.0f} |"
            )
    if runs:
        lines += ["", "Success rate (sampled) at each checkpoint, median over seeds:", ""]
        for task in tasks:
            steps = sorted({row["step"] for r in runs if r["task"] == task for row in r["checkpoints"]})
            lines.append(f"| {task} | " + " | ".join(f"{s / 1000:.0f} k" for s in steps) + " |")
            lines.append("|---|" + "---:|" * len(steps))
            for arm in ARMS:
                curves = _curves([r for r in runs if r["task"] == task and r["arm"] == arm], steps, mode)
                if curves is not None:
                    lines.append(f"| {arm} | " + " | ".join(f"{v:.2f}" for v in np.nanmedian(curves, axis=0)) + " |")
            lines.append("")
    guide_file = out / "guide.json"
    if guide_file.exists():
        guide = json.loads(guide_file.read_text())
        lines += ["The bot on its own (acting, not guiding), on held-out levels too: " + "; ".join(
            f"{task} success {g['success']:.2f} in {g['mean_length']:.1f} steps on average" for task, g in guide.items()
        ) + ".", ""]  # fmt: skip
    text = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(text)
    _plot(out, runs, tasks, mode)
    return text


def _curves(runs: list[dict[str, Any]], steps: list[int], mode: str) -> np.ndarray | None:
    """One row per run: its success rate at each of ``steps`` (the last checkpoint at or before it)."""
    if not runs:
        return None
    rows = []
    for r in runs:
        at = np.array([row["step"] for row in r["checkpoints"]])
        values = np.array([row[f"success_{mode}"] for row in r["checkpoints"]])
        idx = np.searchsorted(at, steps, side="right") - 1
        rows.append(np.where(idx >= 0, values[np.clip(idx, 0, None)], np.nan))
    return np.vstack(rows)


def _plot(out: Path, runs: list[dict[str, Any]], tasks: list[str], mode: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    for task in tasks:
        fig, ax = plt.subplots(figsize=(6.4, 3.6))
        steps = sorted({row["step"] for r in runs if r["task"] == task for row in r["checkpoints"]})
        for arm, color, label in (("iobc", "tab:blue", "IOBC (bot, β 2 → 0)"), ("baseline", "tab:gray", "β = 0")):
            mine = [r for r in runs if r["task"] == task and r["arm"] == arm]
            curves = _curves(mine, steps, mode)
            if curves is None:
                continue
            for row in curves:
                ax.plot(steps, row, color=color, alpha=0.25, lw=0.8)
            ax.plot(steps, np.nanmedian(curves, axis=0), color=color, lw=2, label=f"{label}, median of {len(mine)} seeds")
            if arm == "iobc" and mine[0]["decay_steps"]:
                ax.axvline(mine[0]["decay_steps"], color=color, ls=":", lw=1)
        ax.set_xlabel("env steps")
        ax.set_ylabel(f"success rate, {runs[0]['eval_episodes']} held-out levels")
        ax.set_title(f"{TASKS[task]}: IOBC vs β = 0 (thin: seeds; dotted: β reaches 0)", fontsize=9)
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=8, loc="lower right")
        fig.tight_layout()
        fig.savefig(out / f"success_{task}.png", dpi=110)
        plt.close(fig)


# ---------------------------------------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["GoToRedBallGrey", "KeyCorridorS3R1"], choices=list(TASKS))
    parser.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--steps", type=int, nargs="+", default=None,
                        help="env steps per run: one for every task, or one per task (default: DEFAULT_STEPS)")  # fmt: skip
    parser.add_argument("--evals", type=int, default=10, help="evaluations per run after step 0, evenly spaced")
    parser.add_argument("--eval-episodes", type=int, default=30, help="held-out episodes per evaluation")
    parser.add_argument("--decay-fraction", type=float, default=0.5, help="share of the budget over which β reaches 0")
    parser.add_argument("--out", default="experiments/out/babyai")
    parser.add_argument("--summary-only", action="store_true")
    args = parser.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if args.steps is None:
        budgets = {task: DEFAULT_STEPS[task] for task in args.tasks}
    elif len(args.steps) in (1, len(args.tasks)):
        budgets = dict(zip(args.tasks, args.steps * len(args.tasks) if len(args.steps) == 1 else args.steps, strict=True))
    else:
        parser.error("--steps takes one budget, or one per task")
    out = Path(args.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    guide_file = out / "guide.json"
    guide = json.loads(guide_file.read_text()) if guide_file.exists() else {}
    for task in args.tasks:
        if task not in guide:
            guide[task] = guide_success(task, args.eval_episodes)
    guide_file.write_text(json.dumps(guide, indent=1))
    if not args.summary_only:
        # Seed by seed, both arms of a task together: a run cut short leaves whole comparisons behind it.
        runs = [(t, a, s) for s in args.seeds for t in args.tasks for a in args.arms]
        for t, a, s in runs:
            if run_path(out, t, a, s).exists():
                check_budget(run_path(out, t, a, s), budgets[t])  # one budget per task in a folder
        todo = [(t, a, s) for t, a, s in runs if not run_path(out, t, a, s).exists()]
        print(f"{len(todo)} runs to do: {todo}", flush=True)
        for task, arm, seed in todo:
            eval_every = max(1, budgets[task] // args.evals)
            record = run_and_save(out, task, arm, seed, steps=budgets[task], eval_every=eval_every,
                                  eval_episodes=args.eval_episodes, decay_fraction=args.decay_fraction)  # fmt: skip
            if record is not None:
                last = record["checkpoints"][-1]
                print(f"{task} {arm} s{seed}: final success {last['success_sampled']:.2f} "
                      f"(argmax {last['success_argmax']:.2f}), steps to {TARGET:.0%} {_fmt_steps(steps_to(record))}, "
                      f"{record['wall_s']:.0f} s", flush=True)  # fmt: skip
    print(summarize(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
