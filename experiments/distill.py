"""Distillation: RL experts of levels 4 and 5 and the rule guides of levels 1-3 routed into ONE IOBC agent.

    python experiments/distill.py --expert-steps 50000 --distill-steps 60000 --seeds 0 1 --episodes 100 \
        --out experiments/out/distill

1. experts: ``IOBCRecurrentPPO`` at β = 0 (plain RecurrentPPO, tests/test_iobc.py::test_beta_zero_matches_recurrent_ppo)
   on the fixed levels ``ReLeGSim-Small-Level4-v0`` and ``-Level5-v0``, unguided, with the CPU hyperparameters of
   ``zoo_configs/iobc_ppo_lstm.yml`` (``ReLeGSim-Small-v0``: 4 envs, n_steps 64, batch 128, 4 epochs, lr 1e-3), one
   process each, in parallel;
2. the "experts" of every level, evaluated on the same seeded episodes (``--episodes`` per level): the rule guides
   of levels 1-3 and the two RL experts, greedy (``deterministic``, as a guide acts; ``--sampled``: sampled too);
3. the distilled agent: ``IOBCRecurrentPPO`` (β = 2, decayed linearly to ``--final-beta``, default 0, over its
   budget or ``--decay-steps``; ``--adaptive``: only while it wins every level at >= 90 % of that level's evaluated
   expert; ``--per-level``: each level's β only while it wins that level at >= 90 %) on ``ReLeGSim-Small-v0``
   playing levels 1-5 (``--level-probs``), guided through :class:`sb3_iobc.app.zoo_guides.ReLeGSimGuideTable` by
   ``{1: move_to_position, 2: move_to_position, 3: flanking, 4: level4.zip, 5: level5.zip}`` (the expert zips read
   by the safe loader; they guide with sampled sentences, ``--greedy-experts``: their most likely ones); one run per
   seed, in parallel;
4. each distilled agent, evaluated per level on the same episodes (greedy and sampled), and the summary: its win
   rate over the expert's per level (in the mode the experts guided in), against the target of 90 %.

Resumable: every step writes its result (a zip or a JSON) under ``--out`` and is skipped when that file exists; run
the same command again to continue. Each process uses one torch thread.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

EVAL_SEED = 900_000  # evaluation episodes use seeds EVAL_SEED + episode (none of training's)


def eval_dir(out: str | Path, eval_seed: int = EVAL_SEED) -> Path:
    """Where the evaluations on the episodes seeded from ``eval_seed`` go: ``eval/`` for the default episodes,
    ``eval_seed{N}/`` for another set (``--eval-seed``: the same players measured again on other episodes)."""
    return Path(out) / ("eval" if eval_seed == EVAL_SEED else f"eval_seed{eval_seed}")


RULE_GUIDES = {1: "move_to_position", 2: "move_to_position", 3: "flanking"}
EXPERT_LEVELS = (4, 5)
OWN_SETTINGS = ("iobc_beta", "callback", "n_timesteps")


def _threads() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch as th

    th.set_num_threads(1)


def zoo_hyperparameters() -> dict[str, Any]:
    """The CPU hyperparameters: ``iobc_ppo_lstm.yml``'s ``ReLeGSim-Small-v0`` entry, less :data:`OWN_SETTINGS`."""
    from sb3_iobc.app.zoo import default_config_file, load_config

    hp = load_config(default_config_file("iobc_ppo_lstm"), "ReLeGSim-Small-v0", "iobc_ppo_lstm")
    return {k: v for k, v in hp.items() if k not in OWN_SETTINGS}


def _write(path: Path, record: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(path)


# ---------------------------------------------------------------------------------------------- training
def _progress(label: str, every: int = 5000) -> Any:
    """A callback that prints ``label: N steps, T s`` every ``every`` steps (the runs are long on a shared machine)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Progress(BaseCallback):
        def _on_training_start(self) -> None:
            self.started, self.next = time.perf_counter(), every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next:
                print(f"  {label}: {self.num_timesteps} steps, {time.perf_counter() - self.started:.0f} s", flush=True)
                self.next += every
            return True

    return Progress()


def train_expert(level: int, steps: int, seed: int, out: str) -> str:
    """An unguided expert of one fixed level; writes ``experts/level{level}.zip`` and its JSON."""
    _threads()
    from stable_baselines3.common.env_util import make_vec_env

    import relegsim_env  # noqa: F401  (registers the envs)
    from sb3_iobc import IOBCRecurrentPPO

    zip_path = Path(out) / "experts" / f"level{level}.zip"
    hp = zoo_hyperparameters()
    env = make_vec_env(
        f"ReLeGSim-Small-Level{level}-v0", n_envs=int(hp.pop("n_envs")), seed=seed, env_kwargs={"guided_levels": ()}
    )
    model = IOBCRecurrentPPO(hp.pop("policy"), env, iobc_beta=0.0, seed=seed, verbose=0, **hp)
    started = time.perf_counter()
    model.learn(steps, callback=_progress(f"expert level {level}"))
    wall = time.perf_counter() - started
    zip_path.parent.mkdir(parents=True, exist_ok=True)
    model.save(zip_path)
    _write(zip_path.with_suffix(".json"), {"level": level, "steps": int(model.num_timesteps), "seed": seed,
                                           "wall_s": round(wall, 1), "iobc_beta": 0.0})  # fmt: skip
    return f"expert level {level}: {model.num_timesteps} steps in {wall:.0f} s"


def _checkpoints(zip_path: Path, every: int | None, n_envs: int) -> list[Any]:
    """``[CheckpointCallback]`` saving every ``every`` env steps beside ``zip_path``, or ``[]``."""
    from stable_baselines3.common.callbacks import CheckpointCallback

    if not every:
        return []
    folder = zip_path.with_name(f"{zip_path.stem}_checkpoints")
    return [CheckpointCallback(save_freq=max(1, every // n_envs), save_path=str(folder), name_prefix=zip_path.stem)]


class _StopAt:
    """A callback factory: stop learning at a wall-clock time (Unix seconds), so a run fits the time it was given."""

    @staticmethod
    def make(deadline: float | None) -> Any:
        from stable_baselines3.common.callbacks import BaseCallback

        class StopAt(BaseCallback):
            stopped_early = False

            def _on_step(self) -> bool:
                if deadline is not None and time.time() >= deadline:
                    StopAt.stopped_early = True
                    return False
                return True

        return StopAt()


def distill(
    seed: int,
    steps: int,
    level_probs: list[float],
    out: str,
    greedy_experts: bool = False,
    deadline: float | None = None,
    level3_guide: str = RULE_GUIDES[3],
    final_beta: float = 0.0,
    decay_steps: int | None = None,
    guide_win_rates: dict[int, float] | None = None,
    per_level: bool = False,
    level_final_beta: dict[int, float] | None = None,
    reversible: bool = False,
    checkpoint_every: int | None = None,
    level_balance: bool = False,
    final_lr: float | None = None,
) -> str:
    """The distilled agent of one seed, guided by the table; writes ``distilled/seed{seed}.zip`` and its JSON.

    ``level3_guide``: the rule guide of level 3 in the table (e.g. ``consistent_flanking``). ``final_beta``: β at the
    end of the decay, reached linearly from 2 (2: constant, the student imitates to the end) over ``decay_steps``
    (default: the budget). ``guide_win_rates`` (per level, the experts' measured win rates): the ``adaptive``
    schedule instead, whose decay clock runs only while the student wins every level at >= 90 % of its expert;
    ``per_level``: one clock per level besides (``BetaScheduleCallback(per_level=True)``), so each level's β falls
    while the student matches that level's expert, whatever the other levels do; ``level_final_beta``: with it, the
    floor of each named level's β (``--final-beta`` for the others); ``reversible``: the adaptive clocks also run
    back while the student is below an expert, so a level it forgets gets its β back
    (``BetaScheduleCallback(reversible=True)``). ``checkpoint_every``: also save the student every that many steps
    (summed over envs) under ``distilled/seed{seed}_checkpoints/`` (the run is the same: saving draws nothing).
    ``level_balance``: every level the rollout played holds an equal share of the cloning term
    (``IOBCRecurrentPPO(iobc_level_balance=True)``) instead of its share of the steps. ``final_lr``: the student's
    learning rate falls linearly from the config's to this over its budget (SB3's ``LinearSchedule``, rl-zoo's
    ``lin_``), so that its last updates are small and the saved policy is not one point of an oscillation; default:
    the config's constant rate.

    ``deadline`` (Unix seconds): stop there if the budget is not spent yet (the JSON records the steps made)."""
    _threads()
    from stable_baselines3.common.env_util import make_vec_env

    import relegsim_env  # noqa: F401
    from sb3_iobc import IOBCRecurrentPPO
    from sb3_iobc.app.zoo_guides import ReLeGSimGuideTable
    from sb3_iobc.callbacks import BetaScheduleCallback
    from sb3_iobc.common.guides import GuideStatsCallback

    zip_path = Path(out) / "distilled" / f"seed{seed}.zip"
    experts = {lv: str(Path(out) / "experts" / f"level{lv}.zip") for lv in EXPERT_LEVELS}
    table: dict[int, str] = {**RULE_GUIDES, 3: level3_guide, **experts}
    hp = zoo_hyperparameters()
    lr = float(hp["learning_rate"])
    if final_lr is not None:
        from stable_baselines3.common.utils import LinearSchedule

        hp["learning_rate"] = LinearSchedule(start=lr, end=final_lr, end_fraction=1.0)
    probs = list(level_probs) + [0.0] * (12 - len(level_probs))
    env = make_vec_env(
        "ReLeGSim-Small-v0",
        n_envs=int(hp.pop("n_envs")),
        seed=seed,
        env_kwargs={"level_distribution": probs},
        wrapper_class=ReLeGSimGuideTable,
        wrapper_kwargs={"table": table, "deterministic": greedy_experts},
    )
    model = IOBCRecurrentPPO(hp.pop("policy"), env, iobc_beta=2.0, seed=seed, verbose=0,
                             iobc_level_balance=level_balance, **hp)  # fmt: skip
    started = time.perf_counter()
    model.learn(
        steps,
        callback=[
            beta := BetaScheduleCallback(
                decay_steps=decay_steps or steps,
                final_beta=final_beta,
                schedule="adaptive" if guide_win_rates else "linear",
                guide_win_rates=guide_win_rates or None,
                per_level=per_level,
                level_final_beta=level_final_beta or None,
                reversible=reversible,
            ),
            GuideStatsCallback(),
            _progress(f"distilled seed {seed}"),
            stop := _StopAt.make(deadline),
            *_checkpoints(zip_path, checkpoint_every, env.num_envs),
        ],
    )
    wall = time.perf_counter() - started
    zip_path.parent.mkdir(parents=True, exist_ok=True)
    model.save(zip_path)
    stats: dict[str, int] = {}
    matched = beta.state["matched_steps"] if beta.schedule == "adaptive" else None  # steps β decayed over
    level_matched = beta.state.get("level_matched_steps") if per_level else None  # per level, with --per-level
    for s in env.env_method("guide_stats"):
        for k, v in s.items():
            stats[k] = stats.get(k, 0) + v
    _write(zip_path.with_suffix(".json"), {"seed": seed, "steps": int(model.num_timesteps), "wall_s": round(wall, 1),
                                           "table": {str(k): v for k, v in table.items()}, "level_probs": level_probs,
                                           "iobc_beta": 2.0, "beta_decay_steps": decay_steps or steps,
                                           "beta_decayed_to": final_beta, "beta_schedule": beta.schedule,
                                           "guide_win_rates": {str(k): v for k, v in (guide_win_rates or {}).items()},
                                           "matched_steps": matched, "per_level": per_level,
                                           "level_final_beta": {str(k): v for k, v in (level_final_beta or {}).items()},
                                           "level_matched_steps": level_matched, "reversible": reversible,
                                           "final_level_beta": {str(k): v for k, v in (model._level_beta()).items()},
                                           "level_balance": level_balance, "greedy_experts": greedy_experts,
                                           "learning_rate": lr, "final_learning_rate": final_lr,
                                           "stopped_at_deadline": bool(stop.stopped_early),
                                           "final_beta": float(model.iobc_beta),
                                           "guide_stats": stats})  # fmt: skip
    return f"distilled seed {seed}: {model.num_timesteps} steps in {wall:.0f} s, guide stats {stats}"


# ---------------------------------------------------------------------------------------------- evaluation
def _level_env(level: int) -> Any:
    import gymnasium as gym

    import relegsim_env  # noqa: F401

    return gym.make(f"ReLeGSim-Small-Level{level}-v0", guided_levels=())


def evaluate_model(
    path: str, level: int, episodes: int, deterministic: bool, parallel: int = 100, eval_seed: int = EVAL_SEED
) -> dict[str, Any]:
    """Win rate of a saved model on ``episodes`` seeded episodes of ``level`` (seeds ``eval_seed`` + episode),
    ``parallel`` envs in one batch."""
    from sb3_iobc.common.safe_load import safe_load

    k = min(parallel, episodes)
    envs = [_level_env(level) for _ in range(k)]
    model = safe_load(path, observation_space=envs[0].observation_space, action_space=envs[0].action_space, device="cpu")
    obs: list[Any] = [None] * k
    playing = [-1] * k  # the episode each env plays (-1: done)
    wins = np.zeros(episodes, dtype=bool)
    lengths = np.zeros(episodes, dtype=np.int64)
    starts = np.ones(k, dtype=bool)
    next_episode = 0
    for i in range(k):
        obs[i], _ = envs[i].reset(seed=eval_seed + next_episode)
        playing[i], next_episode = next_episode, next_episode + 1
    state = None
    while any(p >= 0 for p in playing):
        batch = {key: np.stack([o[key] for o in obs]) for key in obs[0]}
        actions, state = model.predict(batch, state=state, episode_start=starts, deterministic=deterministic)
        starts[:] = False
        for i in range(k):
            if playing[i] < 0:
                continue
            obs[i], _, term, trunc, info = envs[i].step(actions[i])
            lengths[playing[i]] += 1
            if term or trunc:
                wins[playing[i]] = bool(info.get("is_success"))
                if next_episode < episodes:
                    obs[i], _ = envs[i].reset(seed=eval_seed + next_episode)
                    playing[i], next_episode = next_episode, next_episode + 1
                    starts[i] = True
                else:
                    playing[i] = -1
    return {"level": level, "episodes": episodes, "deterministic": deterministic, "win_rate": float(wins.mean()),
            "wins": int(wins.sum()), "mean_length": float(lengths.mean())}  # fmt: skip


def evaluate_rule(name: str, level: int, episodes: int, eval_seed: int = EVAL_SEED) -> dict[str, Any]:
    """Win rate of a rule guide on the same seeded episodes (``sb3_iobc.app.actors.guide_actor``)."""
    from sb3_iobc.app.actors import guide_actor
    from sb3_iobc.app.zoo_guides import RULE_GUIDES as NAMES

    env = _level_env(level)
    act = guide_actor(NAMES.get(name, name), env, seed=0)
    wins, lengths = 0, []
    for ep in range(episodes):
        obs, _ = env.reset(seed=eval_seed + ep)
        start, done, steps = True, False, 0
        while not done:
            obs, _, term, trunc, info = env.step(act(obs, start))
            start, steps, done = False, steps + 1, term or trunc
        wins += bool(info.get("is_success"))
        lengths.append(steps)
    return {"level": level, "episodes": episodes, "agent": name, "win_rate": wins / episodes, "wins": wins,
            "mean_length": float(np.mean(lengths))}  # fmt: skip


def eval_job(
    kind: str,
    name: str,
    levels: list[int],
    episodes: int,
    out: str,
    agent: str = "",
    sampled: bool = True,
    greedy: bool = True,
    eval_seed: int = EVAL_SEED,
) -> str:
    """Evaluate one player on ``levels``, writing ``eval/{kind}_{name}.json`` (:func:`eval_dir` of ``eval_seed``).

    ``kind``: ``expert`` / ``distilled`` (the zip ``name`` in its folder, played greedily unless not ``greedy`` and,
    with ``sampled``, with sampled actions too) or ``rule`` (the rule guide ``agent``)."""
    _threads()
    path = eval_dir(out, eval_seed) / f"{kind}_{name}.json"
    started = time.perf_counter()
    rows = []
    for level in levels:
        if kind == "rule":
            rows.append(evaluate_rule(agent, level, episodes, eval_seed=eval_seed))
            continue
        zip_path = Path(out) / ("experts" if kind == "expert" else "distilled") / f"{name}.zip"
        for deterministic in [True] * greedy + [False] * sampled:
            rows.append(evaluate_model(str(zip_path), level, episodes, deterministic, eval_seed=eval_seed))
    _write(path, {"kind": kind, "name": name, "rows": rows, "eval_seed": eval_seed,
                  "wall_s": round(time.perf_counter() - started, 1)})  # fmt: skip
    return f"eval {kind} {name}: " + ", ".join(f"L{r['level']}{'' if r.get('deterministic', True) else ' sampled'} "
                                              f"{r['win_rate']:.2f}" for r in rows)  # fmt: skip


# ---------------------------------------------------------------------------------------------- summary
def _eval_rows(out: Path, kind: str, name: str, eval_seed: int = EVAL_SEED) -> list[dict[str, Any]]:
    return json.loads((eval_dir(out, eval_seed) / f"{kind}_{name}.json").read_text())["rows"]


def _rate(rows: list[dict[str, Any]], level: int, greedy: bool) -> float:
    found = [r["win_rate"] for r in rows if r["level"] == level and r.get("deterministic", True) == greedy]
    return found[0] if found else float("nan")


def reference_rates(
    out: Path, deterministic: bool, rule_guides: dict[int, str] | None = None, eval_seed: int = EVAL_SEED
) -> dict[int, float]:
    """Each level's expert win rate, from the expert evaluations: the rule guide's on levels 1-3, the RL expert's
    in the mode it guides in (``deterministic``: greedy; else sampled) on levels 4-5. A rule evaluation of another
    guide than ``rule_guides`` names (a copied file) is an error."""
    rates = {}
    for level, agent in (rule_guides or RULE_GUIDES).items():
        rows = _eval_rows(out, "rule", f"level{level}", eval_seed)
        if any(r.get("agent", agent) != agent for r in rows):
            where = eval_dir(out, eval_seed) / f"rule_level{level}.json"
            raise SystemExit(f"{where} evaluates {rows[0].get('agent')!r}, not {agent!r}")
        rates[level] = _rate(rows, level, True)
    for level in EXPERT_LEVELS:
        rates[level] = _rate(_eval_rows(out, "expert", f"level{level}", eval_seed), level, deterministic)
    return rates


def summary(
    out: Path,
    seeds: list[int],
    deterministic: bool = False,
    rule_guides: dict[int, str] | None = None,
    eval_seed: int = EVAL_SEED,
) -> str:
    """The per-level table (markdown): each level's expert, each distilled seed, and their ratio, on the evaluation
    episodes seeded from ``eval_seed``.

    The reference of levels 1-3 is the rule guide; of levels 4-5 the RL expert in the mode it guided in
    (``deterministic``: greedy; else sampled). The distilled agent is compared in that same mode."""
    mode = "greedy" if deterministic else "sampled"

    def both(rs: list[dict[str, Any]], level: int) -> str:
        return " / ".join("-" if np.isnan(x) else f"{x:.2f}" for x in (_rate(rs, level, True), _rate(rs, level, False)))

    rates = reference_rates(out, deterministic, rule_guides, eval_seed)
    reference: dict[int, tuple[str, str, float]] = {}
    for level, name in (rule_guides or RULE_GUIDES).items():
        reference[level] = (f"rule agent `{name}`", f"{rates[level]:.2f}", rates[level])
    for level in EXPERT_LEVELS:
        shown = both(_eval_rows(out, "expert", f"level{level}", eval_seed), level)
        reference[level] = (f"RL expert `level{level}.zip`", shown, rates[level])
    distilled = {s: _eval_rows(out, "distilled", f"seed{s}", eval_seed) for s in seeds}
    lines = [
        "| level | expert (guide) | expert win rate (greedy / sampled) | "
        + " | ".join(f"distilled seed {s} (greedy / sampled)" for s in seeds)
        + f" | distilled / expert ({mode}, per seed) | ≥ 90 % ? |",
        "|---:|---|---|" + "---|" * len(seeds) + "---|---|",
    ]
    met_all = True
    for level in sorted(reference):
        label, shown, e = reference[level]
        ratios = [_rate(distilled[s], level, deterministic) / e if e > 0 else float("inf") for s in seeds]
        met = all(r >= 0.9 for r in ratios)
        met_all &= met
        lines.append(
            f"| {level} | {label} | {shown} | " + " | ".join(both(distilled[s], level) for s in seeds) + " | "
            + ", ".join(f"{r:.2f}" for r in ratios) + f" | {'yes' if met else 'no'} |"
        )  # fmt: skip
    experts = [json.loads((out / "experts" / f"level{lv}.json").read_text()) for lv in EXPERT_LEVELS]
    runs = [json.loads((out / "distilled" / f"seed{s}.json").read_text()) for s in seeds]
    lines += [
        "",
        "Budgets: experts " + " + ".join(f"{e['steps']:,} (level {e['level']}, {e['wall_s']:.0f} s)" for e in experts)
        + f" = {sum(e['steps'] for e in experts):,} steps; distilled "
        + ", ".join(f"{r['steps']:,} (seed {r['seed']}, {r['wall_s']:.0f} s"
                    + (f"; stopped at the time limit, β at {r['final_beta']:.2f}" if r.get("stopped_at_deadline") else "")
                    + ")" for r in runs) + " steps per seed.",
        f"Target (≥ 90 % of the expert on every level, every seed, {mode}): {'met' if met_all else 'NOT met'}"
        + ("." if eval_seed == EVAL_SEED else f" (evaluation episodes seeded from {eval_seed}).")
    ]  # fmt: skip
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- main
def _run(jobs: list[tuple[Callable[..., str], tuple[Any, ...]]], workers: int) -> None:
    if not jobs:
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        for line in pool.map(_call, jobs):
            print(line, flush=True)


def _call(job: tuple[Callable[..., str], tuple[Any, ...]]) -> str:
    fn, args = job
    return fn(*args)


def _checked(parser: argparse.ArgumentParser, args: argparse.Namespace) -> dict[int, float]:
    """Refuse contradictory or out-of-range arguments by name (``parser.error``); return ``--level-final-beta``'s
    floors ``{level: β}``."""
    out = Path(args.out)
    if args.per_level and not args.adaptive:
        parser.error("--per-level gives each level its own adaptive clock: it needs --adaptive")
    level_floors: dict[int, float] = {}
    for item in args.level_final_beta:
        level, _, value = item.partition("=")
        try:
            level_floors[int(level)] = float(value)
        except ValueError:
            parser.error(f"--level-final-beta takes LEVEL=BETA items, got {item!r}")
        if not 1 <= int(level) <= 5 or not 0 <= float(value) <= 2:
            parser.error(f"--level-final-beta {item!r}: levels are 1-5 and β is in [0, 2]")
    if args.reversible and not args.adaptive:
        parser.error("--reversible runs the adaptive clocks backwards: it needs --adaptive")
    if level_floors and not args.per_level:
        parser.error("--level-final-beta sets the floors of the per-level clocks: it needs --per-level")
    if args.decay_steps is not None and args.decay_steps < 1:
        parser.error(f"--decay-steps must be at least 1, got {args.decay_steps}")
    if args.adaptive and (args.sampled_only if args.greedy_experts else not (args.sampled or args.sampled_only)):
        parser.error(
            "--adaptive paces β by the experts' win rates in the mode they guide in: evaluate it "
            "(--sampled or --sampled-only; with --greedy-experts, not --sampled-only)"
        )
    if args.distill_steps >= args.expert_steps * len(EXPERT_LEVELS):
        parser.error("--distill-steps must be smaller than the experts' budget together (the point of the experiment)")
    if args.final_lr is not None and not 0 <= args.final_lr <= 1:
        parser.error(f"--final-lr is a learning rate in [0, 1], got {args.final_lr}")
    if args.eval_seed < 100_000:
        parser.error(f"--eval-seed must be at least 100000 (apart from the training seeds), got {args.eval_seed}")
    untrained = [s for s in args.seeds if not (out / "distilled" / f"seed{s}.zip").exists()]
    if args.eval_seed != EVAL_SEED and untrained:
        parser.error(
            f"--eval-seed evaluates trained students again, but seeds {untrained} have no student in {out}/distilled: "
            "train them first (without --eval-seed)"
        )
    return level_floors


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--expert-steps", type=int, default=50_000)
    parser.add_argument("--distill-steps", type=int, default=60_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="seeds of the distilled agent")
    parser.add_argument("--expert-seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes per level")
    parser.add_argument("--level-probs", type=float, nargs=5, default=[0.1, 0.1, 0.3, 0.25, 0.25],
                        help="the distilled agent's sampling probabilities of levels 1-5")  # fmt: skip
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--sampled", action="store_true", help="evaluate the experts' sampled actions too")
    parser.add_argument("--sampled-only", action="store_true",
                        help="evaluate experts and distilled agents with sampled actions only (the target's)")  # fmt: skip
    parser.add_argument("--train-until", default=None, metavar="HH:MM",
                        help="UTC time at which the distillation stops even if its budget is not spent")  # fmt: skip
    parser.add_argument("--greedy-experts", action="store_true",
                        help="the RL experts guide with their most likely sentence (default: sampled sentences)")  # fmt: skip
    parser.add_argument("--level3-guide", default=RULE_GUIDES[3],
                        help="the rule guide of level 3 (a guide-table name, e.g. consistent_flanking)")  # fmt: skip
    parser.add_argument("--final-beta", type=float, default=0.0,
                        help="β at the end of the decay, from 2 linearly (default 0; 2: constant)")  # fmt: skip
    parser.add_argument("--decay-steps", type=int, default=None,
                        help="steps over which β decays (default: the budget); with --adaptive, matched steps")  # fmt: skip
    parser.add_argument("--adaptive", action="store_true",
                        help="β's decay clock runs only while the student wins every level at >= 90 %% of its expert "
                             "(the experts' evaluated win rates; BetaScheduleCallback(schedule='adaptive'))")  # fmt: skip
    parser.add_argument("--per-level", action="store_true",
                        help="with --adaptive: one β per level, falling while the student matches that level's expert "
                             "(BetaScheduleCallback(per_level=True))")  # fmt: skip
    parser.add_argument("--level-final-beta", nargs="+", default=[], metavar="LEVEL=BETA",
                        help="with --per-level: the floor of these levels' β (the others: --final-beta)")  # fmt: skip
    parser.add_argument("--reversible", action="store_true",
                        help="with --adaptive: the clocks run back while the student is below an expert, so β rises "
                             "again on a level it forgets (BetaScheduleCallback(reversible=True))")  # fmt: skip
    parser.add_argument("--checkpoint-every", type=int, default=None, metavar="STEPS",
                        help="also save each student every STEPS env steps (distilled/seed<S>_checkpoints/; "
                             "experiments/distill_checkpoints.py evaluates them)")  # fmt: skip
    parser.add_argument("--level-balance", action="store_true",
                        help="each level the rollout played holds an equal share of the cloning term, not its share "
                             "of the steps (IOBCRecurrentPPO(iobc_level_balance=True))")  # fmt: skip
    parser.add_argument("--final-lr", type=float, default=None, metavar="LR",
                        help="the student's learning rate falls linearly from the config's to LR over its budget "
                             "(default: the config's, constant)")  # fmt: skip
    parser.add_argument("--eval-seed", type=int, default=EVAL_SEED,
                        help="first seed of the evaluation episodes (default %(default)s); another value evaluates "
                             "every player again on other episodes, into eval_seed<N>/ and summary_eval<N>.md")  # fmt: skip
    parser.add_argument("--stop-after", choices=("experts", "expert-eval", "distill", "eval"), default=None)
    parser.add_argument("--out", default="experiments/out/distill")
    args = parser.parse_args(argv)
    out = Path(args.out)
    deadline = None
    if args.train_until:
        hh, mm = (int(x) for x in args.train_until.split(":"))
        now = time.gmtime()
        deadline = time.mktime((now.tm_year, now.tm_mon, now.tm_mday, hh, mm, 0, 0, 0, 0)) - time.timezone
    level_floors = _checked(parser, args)
    rule_guides = {**RULE_GUIDES, 3: args.level3_guide}
    eval_seed, evals = args.eval_seed, eval_dir(out, args.eval_seed)

    def distill_jobs() -> list[tuple[Callable[..., str], tuple[Any, ...]]]:
        # the adaptive rule's targets are the experts' evaluated win rates: read once the expert-eval phase is done
        pending = [s for s in args.seeds if not (out / "distilled" / f"seed{s}.zip").exists()]
        # the training targets are always the default episodes' (a student trained once serves every --eval-seed)
        rates = reference_rates(out, args.greedy_experts, rule_guides) if args.adaptive and pending else None
        if rates and not all(0 < r <= 1 for r in rates.values()):  # nan: that mode was not evaluated
            raise SystemExit(f"--adaptive needs every expert's win rate in (0, 1], got {rates}")
        return [(distill, (s, args.distill_steps, args.level_probs, args.out, args.greedy_experts, deadline,
                           args.level3_guide, args.final_beta, args.decay_steps, rates, args.per_level, level_floors,
                           args.reversible, args.checkpoint_every, args.level_balance, args.final_lr))
                for s in pending]  # fmt: skip

    phases: list[tuple[str, Callable[[], list[tuple[Callable[..., str], tuple[Any, ...]]]]]] = [
        ("experts", lambda: [(train_expert, (lv, args.expert_steps, args.expert_seed, args.out)) for lv in EXPERT_LEVELS
                     if not (out / "experts" / f"level{lv}.zip").exists()]),
        ("expert-eval", lambda: [(eval_job, ("expert", f"level{lv}", [lv], args.episodes, args.out, "",
                                     args.sampled or args.sampled_only, not args.sampled_only, eval_seed))
                         for lv in EXPERT_LEVELS
                         if not (evals / f"expert_level{lv}.json").exists()]
                        + [(eval_job, ("rule", f"level{lv}", [lv], args.episodes, args.out, rule_guides[lv], False, True,
                                       eval_seed))
                           for lv in rule_guides
                           if not (evals / f"rule_level{lv}.json").exists()]),
        ("distill", distill_jobs),
        ("eval", lambda: [(eval_job, ("distilled", f"seed{s}", [1, 2, 3, 4, 5], args.episodes, args.out, "", True,
                              not args.sampled_only, eval_seed))
                  for s in args.seeds
                  if not (evals / f"distilled_seed{s}.json").exists()]),
    ]  # fmt: skip
    for name, make_jobs in phases:
        started = time.perf_counter()
        jobs = make_jobs()
        _run(jobs, args.workers)
        print(f"phase {name}: {len(jobs)} job(s) in {time.perf_counter() - started:.0f} s", flush=True)
        if args.stop_after == name:
            return 0
    table = summary(out, args.seeds, deterministic=args.greedy_experts, rule_guides=rule_guides, eval_seed=eval_seed)
    (out / ("summary.md" if eval_seed == EVAL_SEED else f"summary_eval{eval_seed}.md")).write_text(table + "\n")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
