"""IOBC vs the unguided baseline (and the paper's ablations) over several seeds: runs, a tidy table and plots.

    sb3-iobc compare --timesteps 40000 --seeds 0 1 2 --workers 2 --out experiments/out

Every run takes its hyperparameters from the zoo configs (``iobc_ppo_lstm.yml`` / ``ppo_lstm.yml``) and applies only
the variant's overrides. Runs are resumable: a finished run is skipped, an interrupted one restarts from its last
checkpoint. The CPU scale is stated in the summary: β decays are fractions of the run's budget, keeping the paper's
ratios (Fig. 5: 100 M vs 300 M decay steps → 1 : 3; Fig. 6: β = 1 vs β = 4 with the same decay).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import time
import warnings
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_iobc.app.zoo import ALGO_NAMES, default_config_file, load_config, resolve_name


@dataclass(frozen=True)
class Variant:
    """One arm of the comparison.

    :param name: file-name-safe name
    :param algo: zoo algorithm name
    :param beta: β override (None: the config's)
    :param decay_fraction: β decay length as a share of the run's budget (None: the config's ``decay_steps``)
    :param paper: what it stands for in the paper
    :param env_kwargs: extra env arguments (e.g. other guides)
    """

    name: str
    algo: str
    beta: float | None = None
    decay_fraction: float | None = None
    paper: str = ""
    env_kwargs: tuple[tuple[str, Any], ...] = ()


MAIN = (
    Variant("iobc", "iobc_ppo_lstm", decay_fraction=0.5, paper="IOBC, β = 2 decayed over 40 M steps (Fig. 7-10, blue)"),
    Variant("baseline", "ppo_lstm", paper="RL without guidance (Fig. 7-10, green)"),
)
ABLATIONS = (
    Variant("decay_short", "iobc_ppo_lstm", beta=2.0, decay_fraction=0.25, paper="β = 2, 100 M decay steps (Fig. 5, red)"),
    Variant("decay_long", "iobc_ppo_lstm", beta=2.0, decay_fraction=0.75, paper="β = 2, 300 M decay steps (Fig. 5, green)"),
    Variant("beta_high", "iobc_ppo_lstm", beta=4.0, decay_fraction=0.25, paper="β = 4, 20 M decay steps (Fig. 6, blue)"),
    Variant("beta_low", "iobc_ppo_lstm", beta=1.0, decay_fraction=0.25, paper="β = 1, 20 M decay steps (Fig. 6, black)"),
)
REPEATING_GUIDES = {
    1: "rule_agents:RepeatingMoveToPositionAgent",
    2: "rule_agents:RepeatingMoveToPositionAgent",
    3: "rule_agents:RepeatingFlankingAttackAgent",
}
EXTRA = (
    Variant("iobc_repeating", "iobc_ppo_lstm", decay_fraction=0.5, env_kwargs=(("guides", REPEATING_GUIDES),),
            paper="IOBC as above, with guides that re-issue their orders every step (not in the paper)"),
    Variant("beta_small", "iobc_ppo_lstm", beta=0.25, decay_fraction=0.5,
            paper="IOBC with beta = 0.25 decayed over half the budget (not in the paper)"),
    Variant("beta_half", "iobc_ppo_lstm", beta=0.5, decay_fraction=0.5,
            paper="IOBC with beta = 0.5 decayed over half the budget (not in the paper)"),
)  # fmt: skip
VARIANTS = {v.name: v for v in MAIN + ABLATIONS + EXTRA}


@dataclass
class RunSpec:
    variant: str
    seed: int
    timesteps: int
    env_id: str
    out: str
    checkpoint_every: int = 10_000
    extra: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)  # merged into the config's policy_kwargs

    @property
    def stem(self) -> str:
        return f"{self.variant}_s{self.seed}"


def build(spec: RunSpec) -> tuple[Any, list[Any], Any]:
    """Model, callbacks and the curriculum callback of one run, from the zoo config plus the variant's overrides."""
    from stable_baselines3.common.env_util import make_vec_env

    import relegsim_env  # noqa: F401  (the entry point registers the envs)
    from sb3_iobc.callbacks import BetaScheduleCallback, CurriculumCallback

    variant = VARIANTS[spec.variant]
    hp = load_config(default_config_file(variant.algo), spec.env_id, variant.algo)
    hp = {**hp, **spec.extra}
    if spec.policy_kwargs:
        hp["policy_kwargs"] = {**(hp.get("policy_kwargs") or {}), **spec.policy_kwargs}
    env_kwargs = {**(hp.pop("env_kwargs", None) or {}), **dict(variant.env_kwargs)}
    env = make_vec_env(spec.env_id, n_envs=int(hp.pop("n_envs", 1)), seed=spec.seed, env_kwargs=env_kwargs)
    callbacks = []
    for entry in hp.pop("callback", None) or []:
        name = next(iter(entry)) if isinstance(entry, dict) else entry
        kwargs = dict(entry[name] or {}) if isinstance(entry, dict) else {}
        cls = resolve_name(name, "compare")
        if cls is BetaScheduleCallback and variant.decay_fraction is not None:
            kwargs["decay_steps"] = max(1, int(variant.decay_fraction * spec.timesteps))
        if name.endswith("DashboardCallback"):
            continue  # images are for people; the comparison records numbers
        callbacks.append(cls(**kwargs))
    for key in ("n_timesteps", "normalize", "env_wrapper", "vec_env_wrapper", "frame_stack", "monitor_kwargs"):
        hp.pop(key, None)
    if variant.beta is not None:
        hp["iobc_beta"] = variant.beta
    if "." in hp["policy"]:
        hp["policy"] = resolve_name(hp["policy"], "compare")
    algo_cls = ALGO_NAMES[variant.algo]
    model = algo_cls(env=env, seed=spec.seed, verbose=0, **hp)
    curriculum = next((c for c in callbacks if isinstance(c, CurriculumCallback)), None)
    return model, callbacks, curriculum


def _recorder(curriculum: Any, rows: list[dict[str, Any]], started: float) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class Recorder(BaseCallback):
        """One row per rollout: steps, level, win rates, performance index, β."""

        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            rows.append(
                {
                    "steps": int(self.num_timesteps),
                    "wall_s": round(time.time() - started, 1),
                    "max_level": curriculum.max_level if curriculum else None,
                    "performance_index": curriculum.performance_index() if curriculum else None,
                    "win_rates": {str(k): v for k, v in (curriculum.win_rates() if curriculum else {}).items()},
                    "reached_at": dict(curriculum.state["reached_at"]) if curriculum else {},
                    "beta": float(getattr(self.model, "iobc_beta", 0.0)),
                }
            )

    return Recorder()


def run_one(spec: RunSpec) -> str:
    """Train one run (resuming from its checkpoint if any); writes ``<out>/<variant>_s<seed>.json``."""
    import torch as th

    th.set_num_threads(1)
    out = Path(spec.out)
    out.mkdir(parents=True, exist_ok=True)
    result, ckpt, partial = out / f"{spec.stem}.json", out / f"{spec.stem}.ckpt.zip", out / f"{spec.stem}.partial.json"
    if result.exists():
        return f"{spec.stem}: done already"
    model, callbacks, curriculum = build(spec)
    rows: list[dict[str, Any]] = []
    started = time.time()
    if ckpt.exists() and partial.exists():
        model = type(model).load(ckpt, env=model.get_env())
        previous = json.loads(partial.read_text())
        rows = previous["rows"]
        started -= previous["wall_s"]
    recorder = _recorder(curriculum, rows, started)
    while model.num_timesteps < spec.timesteps:
        chunk = min(spec.checkpoint_every, spec.timesteps - model.num_timesteps)
        model.learn(chunk, callback=[*callbacks, recorder], reset_num_timesteps=False)
        model.save(ckpt)
        partial.write_text(json.dumps({"rows": rows, "wall_s": time.time() - started}))
    variant = VARIANTS[spec.variant]
    payload = {
        "variant": spec.variant,
        "paper": variant.paper,
        "seed": spec.seed,
        "env_id": spec.env_id,
        "timesteps": spec.timesteps,
        "policy_kwargs_override": spec.policy_kwargs,
        "wall_s": round(time.time() - started, 1),
        "rows": rows,
    }
    result.write_text(json.dumps(payload))
    for path in (ckpt, partial):
        path.unlink(missing_ok=True)
    return f"{spec.stem}: {len(rows)} rollouts in {payload['wall_s']} s"


# ---------------------------------------------------------------------------------------------- summary
def load_runs(out: str | Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted(Path(out).glob("*_s*.json")) if not p.name.endswith(".partial.json")]


def tidy_rows(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Long format: one row per (variant, seed, steps, metric, level)."""
    table = []
    for run in runs:
        for row in run["rows"]:
            base = {"variant": run["variant"], "seed": run["seed"], "steps": row["steps"]}
            table.append({**base, "metric": "max_level", "level": "", "value": row["max_level"]})
            table.append({**base, "metric": "performance_index", "level": "", "value": row["performance_index"]})
            table.append({**base, "metric": "beta", "level": "", "value": row["beta"]})
            for level, rate in row["win_rates"].items():
                table.append({**base, "metric": "win_rate", "level": int(level), "value": rate})
    return table


def reached(run: dict[str, Any], level: int) -> int | None:
    """Env steps at which ``level`` was unlocked in a run (None: never)."""
    value = run["rows"][-1]["reached_at"].get(str(level)) if run["rows"] else None
    return None if value is None else int(value)


def summarize(out: str | Path, levels: Sequence[int] = tuple(range(1, 13))) -> dict[str, Any]:
    """Write ``results.csv``, ``summary.json`` and the figures; return the summary."""
    out = Path(out)
    runs = load_runs(out)
    if not runs:
        raise FileNotFoundError(f"no finished runs in {out}")
    table = tidy_rows(runs)
    with open(out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["variant", "seed", "steps", "metric", "level", "value"])
        writer.writeheader()
        writer.writerows(table)
    summary: dict[str, Any] = {"variants": {}}
    for name in sorted({r["variant"] for r in runs}):
        group = [r for r in runs if r["variant"] == name]
        final = [r["rows"][-1] for r in group if r["rows"]]
        summary["variants"][name] = {
            "paper": group[0]["paper"],
            "seeds": [r["seed"] for r in group],
            "timesteps": group[0]["timesteps"],
            "wall_s": [r["wall_s"] for r in group],
            "final_max_level": [f["max_level"] for f in final],
            "final_performance_index": [round(f["performance_index"], 4) for f in final],
            "reached_at": {str(k): [reached(r, k) for r in group] for k in levels},
            "final_win_rates": {str(k): [f["win_rates"].get(str(k)) for f in final] for k in levels},
        }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    plot(runs, out)
    return summary


def _series(runs: list[dict[str, Any]], key: Any) -> tuple[np.ndarray, np.ndarray]:
    """Median-aligned series: (steps grid, values per run on the grid)."""
    grid = np.array(sorted({row["steps"] for run in runs for row in run["rows"]}))
    values = []
    for run in runs:
        steps = np.array([row["steps"] for row in run["rows"]])
        vals = np.array([np.nan if key(row) is None else key(row) for row in run["rows"]], dtype=float)
        values.append(np.interp(grid, steps, vals, left=np.nan, right=vals[-1]))
    return grid, np.array(values)


def plot(runs: list[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"iobc": "tab:blue", "baseline": "tab:green", "iobc_repeating": "tab:purple",
              "decay_short": "tab:red", "decay_long": "tab:green",
              "beta_high": "tab:blue", "beta_low": "black"}  # fmt: skip
    by_variant: dict[str, list[dict[str, Any]]] = {}
    for run in runs:
        by_variant.setdefault(run["variant"], []).append(run)

    def band(ax: Any, names: Sequence[str], key: Any, label: str) -> None:
        for name in names:
            if name not in by_variant:
                continue
            grid, vals = _series(by_variant[name], key)
            with warnings.catch_warnings():  # a level not played yet by any seed is an all-NaN column: not plotted
                warnings.simplefilter("ignore", RuntimeWarning)
                med, lo, hi = np.nanmedian(vals, axis=0), np.nanmin(vals, axis=0), np.nanmax(vals, axis=0)
            ax.plot(grid, med, color=colors.get(name), label=f"{name} (n={len(vals)})")
            ax.fill_between(grid, lo, hi, color=colors.get(name), alpha=0.2)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(label)
        ax.legend()

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), sharey=True)
    for ax, level in zip(axes, (1, 2, 3), strict=True):
        band(ax, ("iobc", "baseline"), lambda row, k=level: row["win_rates"].get(str(k)), f"win rate, level {level}")
        ax.set_title(f"Level {level} (guided)")
    fig.suptitle("Fig. 7 at CPU scale: win rate on the guided levels (median, min-max over seeds)")
    fig.tight_layout()
    fig.savefig(out / "fig7_guided_levels.png", dpi=110)
    plt.close(fig)

    for fname, names, title in (
        ("fig8_performance_index.png", ("iobc", "baseline"), "Fig. 8 at CPU scale: performance index"),
        ("fig5_decay.png", ("decay_short", "decay_long"), "Fig. 5 at CPU scale: β decay length"),
        ("fig6_beta.png", ("beta_high", "beta_low"), "Fig. 6 at CPU scale: initial β"),
    ):
        if not any(n in by_variant for n in names):
            continue
        fig, ax = plt.subplots(figsize=(6, 3.8))
        band(ax, names, lambda row: row["performance_index"], "performance index")
        ax.set_title(title)
        fig.tight_layout()
        fig.savefig(out / fname, dpi=110)
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.8))
    for name in ("iobc", "baseline"):
        for n, run in enumerate(by_variant.get(name, [])):
            levels = sorted(int(k) for k in run["rows"][-1]["reached_at"]) if run["rows"] else []
            steps = [reached(run, k) for k in levels] + [run["timesteps"]]
            ax.step(steps, [*levels, levels[-1]] if levels else [], where="post", color=colors[name], alpha=0.8,
                    label=name if n == 0 else None)  # fmt: skip
    ax.set_xlabel("environment steps")
    ax.set_ylabel("highest unlocked level")
    ax.set_title("Fig. 9 at CPU scale: level reached vs steps (each seed)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "fig9_level_reached.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.8))
    width = 0.38
    for j, name in enumerate(("iobc", "baseline")):
        finals = [run["rows"][-1]["win_rates"] for run in by_variant.get(name, []) if run["rows"]]
        med = [float(np.median([f.get(str(k), 0.0) for f in finals])) if finals else 0.0 for k in range(4, 13)]
        ax.bar(np.arange(4, 13) + (j - 0.5) * width, med, width, color=colors[name], label=name)
    ax.set_xlabel("level (unguided)")
    ax.set_ylabel("final win rate (median; unplayed = 0)")
    ax.set_title("Fig. 10 at CPU scale: final win rate per unguided level")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "fig10_final_unguided.png", dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sb3-iobc compare", description="IOBC vs baseline (and ablations) over seeds")
    parser.add_argument("--env", default="ReLeGSim-Small-v0", help="env id with entries in both zoo configs")
    parser.add_argument("--timesteps", type=int, default=40_000, help="env steps per run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--variants", nargs="+", default=[v.name for v in MAIN], choices=sorted(VARIANTS))
    parser.add_argument("--ablations", action="store_true", help="also run the decay-length and β ablations")
    parser.add_argument("--workers", type=int, default=max(1, min(2, os.cpu_count() or 1)), help="parallel processes")
    parser.add_argument("--out", default="experiments/out", help="folder for runs, table and plots")
    parser.add_argument("--checkpoint-every", type=int, default=10_000, help="env steps between checkpoints")
    parser.add_argument("--summary-only", action="store_true", help="only rebuild the table and plots")
    parser.add_argument("--policy-kwargs", default="{}", metavar="JSON",
                        help='merged into every run\'s policy_kwargs, e.g. \'{"spatial_head": false}\'')  # fmt: skip
    args = parser.parse_args(argv)
    if args.timesteps < 1 or args.workers < 1:
        parser.error("--timesteps and --workers must be positive")
    try:
        policy_kwargs = json.loads(args.policy_kwargs)
    except json.JSONDecodeError as err:
        parser.error(f"--policy-kwargs is not JSON: {err}")
    if not isinstance(policy_kwargs, dict):
        parser.error(f"--policy-kwargs must be a JSON object, got {args.policy_kwargs!r}")
    variants = list(dict.fromkeys([*args.variants, *([v.name for v in ABLATIONS] if args.ablations else [])]))
    specs = [RunSpec(v, s, args.timesteps, args.env, args.out, args.checkpoint_every, policy_kwargs=policy_kwargs)
             for v in variants for s in args.seeds]  # fmt: skip
    if not args.summary_only:
        for spec in specs:  # fail fast on a bad config, before starting processes
            load_config(default_config_file(VARIANTS[spec.variant].algo), spec.env_id, VARIANTS[spec.variant].algo)
        if args.workers == 1:
            for spec in specs:
                print(run_one(spec), flush=True)
        else:
            with ProcessPoolExecutor(max_workers=args.workers) as pool:
                for message in pool.map(run_one, specs):
                    print(message, flush=True)
    summary = summarize(args.out)
    print(json.dumps({k: {"final_max_level": v["final_max_level"], "reached_at_4": v["reached_at"]["4"]}
                      for k, v in summary["variants"].items()}, indent=1))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
