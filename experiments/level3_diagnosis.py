"""Why level 3's advantage is lost in the curriculum (issue #21 §1): the recorded runs, and the flanking guide's labels.

    python experiments/level3_diagnosis.py curves experiments/out/spatial_head experiments/out/spatial_head_6d35bb7 \
        experiments/out/spatial_head_c21a827 experiments/out/adaptive_beta --out experiments/out/level3_diagnosis
    python experiments/level3_diagnosis.py labels --episodes 40 --out experiments/out/level3_diagnosis

``curves`` reads compare runs (``sb3-iobc compare`` JSONs: a row per rollout with β, the highest unlocked level and
each level's windowed win rate) and no CPU beyond that: per run, level 3's windowed win rate in four phases of the
run (β ≥ 1; 0 < β < 1; β = 0 while level 3 is still the highest level; any β once level 4 is open, where level 3's
sampling share falls from 3/6 to 3/10 and 3/15 under the linear sampling), its peak and its final value, as
``curves.md`` and one figure per folder ``curves_<folder>.png`` (level 3's win rate, β and level 3's sampling share
over the run).

``labels`` plays level-3 episodes (``ReLeGSim-Small``'s 32x32 maps, the env's own flanking guide online) with four
acting policies, the guide's sentence executed with probability 1, 0.5 and 0 (the empty sentence otherwise), and a
random valid sentence, and records at every step what the online guide answers and in which of its phases it is:
``pre`` (no enemy detected yet), ``flank`` (flank points assigned, not attacking yet), ``attack``. It counts the
flank-phase steps whose label is the empty sentence although a unit is not on its way to its flank point: there
the guide's answer depends on its memory (it spoke the flank order once, when it assigned the points), not on the
state, so IOBC is taught "say nothing" in states where the guide itself would be flanking. ``labels.md``.

``policy-run`` is one ``sb3-iobc compare`` run of any arm (its rows equal compare's) with level 3's sentence entropy
and its agreement with a shadow consistent guide recorded per rollout, and ``policy-table`` their table per step bin
(``policy.md``; docs/results.md, "What the agent does on level 3 after β = 0"):

    python experiments/level3_diagnosis.py policy-run --variant consistent_short_floor --seed 0 --steps 80000
    python experiments/level3_diagnosis.py policy-table experiments/out/level3_diagnosis/policy
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rule_agents import FlankingAttackAgent
from rule_agents.flanking import off_course
from sb3_iobc.app.compare.summary import run_records

LEVEL = 3
MAP_SIZE = 32  # ReLeGSim-Small
NUM_LEVELS = 6


GUIDES = {
    "original": "rule_agents.flanking:FlankingAttackAgent",
    "consistent": "rule_agents:ConsistentFlankingAttackAgent",
}


# ---------------------------------------------------------------------------------------------------- curves
def level3_share(max_level: int) -> float:
    """Level 3's probability under the curriculum's linear sampling (weight ∝ level index over the open levels)."""
    return LEVEL / sum(range(1, max_level + 1)) if max_level >= LEVEL else 0.0


def level3_beta(row: dict[str, Any]) -> float:
    """The β of level 3's guided steps at a row: its per-level entry where the run had a per-level table
    (``level_beta``, e.g. ``consistent_reversible_20k``), else the run's β."""
    return float((row.get("level_beta") or {}).get(str(LEVEL), row.get("beta", 0.0)))


def phases(run: dict[str, Any]) -> dict[str, Any]:
    """Level 3's windowed win rate per phase of one run, its peak and final value, and where β and level 4 came."""
    rows = [r for r in run["rows"] if str(LEVEL) in r["win_rates"]]
    out: dict[str, Any] = {"variant": run["variant"], "seed": run["seed"], "timesteps": run["timesteps"]}
    groups: dict[str, list[float]] = {"beta>=1": [], "0<beta<1": [], "beta=0,L3 top": [], "L4+ open": []}
    for r in rows:
        rate, beta = r["win_rates"][str(LEVEL)], level3_beta(r)
        key = "L4+ open" if r["max_level"] > LEVEL else "beta>=1" if beta >= 1 else "0<beta<1" if beta > 0 else "beta=0,L3 top"
        groups[key].append(rate)
    out["phases"] = {k: (float(np.mean(v)) if v else None, len(v)) for k, v in groups.items()}
    if rows:
        peak = max(rows, key=lambda r: r["win_rates"][str(LEVEL)])
        out["peak"], out["peak_step"], out["peak_beta"] = peak["win_rates"][str(LEVEL)], peak["steps"], level3_beta(peak)
        out["final"] = rows[-1]["win_rates"][str(LEVEL)]
        late = [r["win_rates"][str(LEVEL)] for r in rows if r["steps"] >= 2 / 3 * run["timesteps"]]
        out["last_third"] = float(np.mean(late)) if late else None
    beta0 = next((r["steps"] for r in run["rows"] if level3_beta(r) == 0.0), None)
    out["beta0_step"] = beta0 if any(level3_beta(r) > 0 for r in run["rows"]) else None
    out["level3_at"] = run["rows"][-1]["reached_at"].get(str(LEVEL))
    out["level4_at"] = run["rows"][-1]["reached_at"].get(str(LEVEL + 1))
    return out


def _cell(value: float | None, n: int) -> str:
    return "-" if value is None else f"{value:.2f} ({n})"


def curves(folders: Sequence[Path], out: Path) -> str:
    lines = [
        "Level 3's windowed win rate, mean over the rollouts of each phase (rollouts in brackets); the phases: "
        "β ≥ 1, 0 < β < 1, β = 0 with level 3 still the highest open level, and level 4 or higher open (any β; "
        "level 3's sampling share under the linear sampling 0.30 with 4 levels open, 0.20 with 5; 0.35 for arms "
        "with guided_share=0.7).",
        "",
        "| folder | variant | seed | L3 open at | β = 0 from | L4 open at | β ≥ 1 | 0 < β < 1 | β = 0, L3 top | L4+ open "
        "| peak (step, β) | last third | final |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    for folder in folders:
        runs = [json.loads(p.read_text()) for p in run_records(folder)]
        for run in runs:
            p = phases(run)
            if "peak" not in p:
                continue
            ph = p["phases"]
            beta0 = "never" if p["beta0_step"] is None else f"{p['beta0_step']:,}"
            level4 = "never" if p["level4_at"] is None else f"{p['level4_at']:,}"
            lines.append(
                f"| {folder.name} | {p['variant']} | {p['seed']} | {p['level3_at']:,} | {beta0} | {level4} | "
                + " | ".join(_cell(*ph[k]) for k in ("beta>=1", "0<beta<1", "beta=0,L3 top", "L4+ open"))
                + f" | {p['peak']:.2f} ({p['peak_step']:,}, {p['peak_beta']:.2f}) | {p['last_third']:.2f} | {p['final']:.2f} |"
            )
        _plot_folder(folder, runs, out)
    text = "\n".join(lines) + "\n"
    (out / "curves.md").write_text(text)
    return text


def _plot_folder(folder: Path, runs: list[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = sorted({r["variant"] for r in runs})
    fig, axes = plt.subplots(len(variants), 1, figsize=(8, 2.6 * len(variants)), sharex=True, squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, variant in zip(axes[:, 0], variants, strict=True):
        twin = ax.twinx()
        for k, run in enumerate(r for r in runs if r["variant"] == variant):
            rows = run["rows"]
            color = colors[k % len(colors)]
            l3 = [(r["steps"], r["win_rates"][str(LEVEL)]) for r in rows if str(LEVEL) in r["win_rates"]]
            ax.plot([s for s, _ in l3], [w for _, w in l3], color=color, lw=1.2, label=f"s{run['seed']} L3 win rate")
            twin.plot([r["steps"] for r in rows], [level3_beta(r) / 2 for r in rows], color=color, ls="--", lw=0.8)
            twin.plot([r["steps"] for r in rows], [level3_share(r["max_level"]) for r in rows], color=color, ls=":", lw=1)
            at4 = rows[-1]["reached_at"].get(str(LEVEL + 1))
            if at4 is not None:
                ax.axvline(at4, color=color, lw=0.6, alpha=0.6)
        ax.set_ylim(0, 1)
        twin.set_ylim(0, 1.05)
        ax.set_ylabel(f"{variant}\nL3 windowed win rate")
        twin.set_ylabel("β / 2 (dashed), L3 share (dotted)", fontsize=7)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("env steps (thin vertical: level 4 opens)")
    fig.suptitle(f"{folder}: level 3 against β and its sampling share", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / f"curves_{folder.name}.png", dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------------- labels
def _sentence_kind(commands: list[Any]) -> str:
    if not commands:
        return "empty"
    kinds = set()
    for c in commands:
        verb = getattr(c, "verb", type(c).__name__)
        kinds.add("move side" if verb == "move" and getattr(c, "side", None) else verb)
    return "+".join(sorted(kinds))


def play_labels(policy: str, episodes: int, guide_name: str = "original", seed: int = 0) -> dict[str, Any]:
    """Level-3 episodes acted by ``policy`` (``guide:<p>`` or ``random``), the online guide's labels counted."""
    from relegsim_env.env import ReLeGSimEnv
    from rule_agents.random_agent import RandomValidAgent

    env = ReLeGSimEnv(level=LEVEL, map_size=MAP_SIZE, guides={LEVEL: GUIDES[guide_name]})
    rng = np.random.default_rng(seed)
    random_agent = RandomValidAgent(env.language, seed=seed)
    empty = env.language.encode([])
    steps = Counter()  # (phase, label kind) -> steps
    stale = flank_orders = flank_orders_at_start = wins = timeouts = 0
    flank_steps_per_episode = []
    for episode in range(episodes):
        obs, info = env.reset(seed=10_000 + episode)
        guide = env._guide  # the online guide of this episode (the env's own FlankingAttackAgent)
        done, in_flank = False, 0
        while not done:
            sim = env.sim
            label = info.get("guide_action")
            commands = env.language.parse(label, obs["token_mask"])[0] if label is not None else []
            kind = _sentence_kind(commands)
            phase = "attack" if guide.attacking else "flank" if guide.flank_points else "pre"
            steps[(phase, kind)] += 1
            spoken = sum(1 for c in commands if getattr(c, "side", None) and c.verb == "move")
            flank_orders += spoken
            flank_orders_at_start += spoken if sim.t == 0 else 0
            if phase == "flank":
                in_flank += 1
                if kind == "empty":
                    stale += any(off_course(u, guide.flank_points[u.index]) for u in sim.alive_own()
                                 if u.index in guide.flank_points)  # fmt: skip
            if policy == "random":
                action = random_agent.act(sim)
            else:
                p = float(policy.split(":")[1])
                action = label if label is not None and rng.random() < p else empty
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        wins += int(bool(info.get("is_success")))
        timeouts += int(in_flank >= 60)
        flank_steps_per_episode.append(in_flank)
    total = sum(steps.values())
    flank_total = sum(v for (ph, _), v in steps.items() if ph == "flank")
    flank_empty = steps[("flank", "empty")]
    return {
        "guide": guide_name, "policy": policy, "episodes": episodes, "steps": total, "win_rate": wins / episodes,
        "empty_share": sum(v for (_, k), v in steps.items() if k == "empty") / total,
        "flank_orders_per_episode": flank_orders / episodes,
        "flank_orders_at_first_step_share": flank_orders_at_start / flank_orders if flank_orders else float("nan"),
        "flank_steps": flank_total,
        "flank_empty": flank_empty, "flank_empty_off_course": stale,
        "flank_empty_off_course_share_of_flank": stale / flank_total if flank_total else float("nan"),
        "flank_phase_timeouts": timeouts, "mean_flank_steps": float(np.mean(flank_steps_per_episode)),
        "by_phase": {f"{ph}/{k}": v for (ph, k), v in sorted(steps.items())},
    }  # fmt: skip


def labels(episodes: int, out: Path) -> str:
    policies = ("guide:1.0", "guide:0.5", "guide:0.0", "random")
    results = [play_labels(policy, episodes, guide) for guide in GUIDES for policy in policies]
    (out / "labels.json").write_text(json.dumps(results, indent=1))
    lines = [
        f"The flanking guide online on {episodes} level-3 episodes (32x32, reset seeds 10 000 +), per acting policy "
        "('guide:p': the guide's sentence executed with probability p, else the empty sentence); 'original' is "
        "`rule_agents.flanking.FlankingAttackAgent` (the env's level-3 guide), 'consistent' the same with its flank "
        "order re-issued while a unit is off course (`rule_agents.ConsistentFlankingAttackAgent`).",
        "",
        "| guide | acting policy | win rate | steps | empty labels | flank orders spoken per episode (share at the first "
        "step) | flank-phase steps "
        "| of which empty although a unit is off its flank course | flank phases of ≥ 60 steps (timeout) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        lines.append(
            f"| {r['guide']} | {r['policy']} | {r['win_rate']:.2f} | {r['steps']} | {r['empty_share']:.0%} | "
            f"{r['flank_orders_per_episode']:.2f} ({r['flank_orders_at_first_step_share']:.0%}) | {r['flank_steps']} | "
            f"{r['flank_empty_off_course']} ({r['flank_empty_off_course_share_of_flank']:.0%}) | "
            f"{r['flank_phase_timeouts']}/{r['episodes']} |"
        )
    lines += ["", "Labels by the guide's phase and the kind of sentence (steps):", ""]
    for r in results:
        lines.append(f"- {r['guide']}, {r['policy']}: " + ", ".join(f"{k} {v}" for k, v in r["by_phase"].items()))
    text = "\n".join(lines) + "\n"
    (out / "labels.md").write_text(text)
    return text


# ---------------------------------------------------------------------------------------------------- run
def _base_envs(model: Any) -> list[Any]:
    """The unwrapped envs of a model built by compare (a DummyVecEnv under its VecEnv wrappers)."""
    venv = model.get_env()
    while hasattr(venv, "venv"):
        venv = venv.venv
    return [e.unwrapped for e in venv.envs]


def instrumented_run(guide_name: str, seed: int, steps: int, out: Path) -> dict[str, Any]:
    """One curriculum run of compare's ``iobc`` arm on ReLeGSim-Small with level 3 guided by ``guide_name``.

    Built by compare's own :func:`sb3_iobc.app.compare.runner.build` (the zoo's CPU entry, β = 2 decayed over half
    the budget), so its rows extend those of ``sb3-iobc compare`` (:func:`~sb3_iobc.app.compare.runner.rollout_row`)
    with, per rollout: the agent's agreement with its guide on level 3 (``iobc/guide_agreement/level_3``), the last
    update's BC loss (all levels), the level-3 episodes so far, and, from a shadow copy of the *original* flanking
    guide that watches the level-3 episodes, its flank-phase steps and how many of them it labelled "say nothing"
    while a unit was off its flank course (the stale labels it would have given this agent).
    """
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_iobc.app.compare.runner import RunSpec, build, rollout_row

    extra = {"env_kwargs": {"guides": {LEVEL: GUIDES[guide_name]}}} if guide_name != "original" else {}
    spec = RunSpec("iobc", seed, steps, "ReLeGSim-Small-v0", str(out), extra=extra,
                   trusted_modules=("level3_diagnosis",) if extra else ())  # fmt: skip
    model, callbacks, curriculum = build(spec)
    envs = _base_envs(model)

    class Instruments(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.rows: list[dict[str, Any]] = []
            self.shadows: list[FlankingAttackAgent | None] = [None] * len(envs)
            self.flank = self.stale = 0

        def _watch(self, i: int, env: Any) -> None:
            shadow = self.shadows[i]
            if env.sim is None or env.sim.level.index != LEVEL or env.sim.outcome is not None:
                self.shadows[i] = None
                return
            if shadow is None or env.sim.t == 0:
                shadow = self.shadows[i] = FlankingAttackAgent(env.language)
                shadow.reset(env.sim)
            said = shadow.commands(env.sim)  # what the original guide would answer for this observation
            if not shadow.attacking and shadow.flank_points:
                self.flank += 1
                self.stale += not said and any(
                    off_course(u, shadow.flank_points[u.index]) for u in env.sim.alive_own() if u.index in shadow.flank_points
                )

        def _on_training_start(self) -> None:
            for i, env in enumerate(envs):
                self._watch(i, env)

        def _on_step(self) -> bool:
            for i, env in enumerate(envs):
                self._watch(i, env)
            return True

        def _on_rollout_end(self) -> None:
            logged = self.model.logger.name_to_value
            self.rows.append({
                **rollout_row(self.model, curriculum),
                "agreement_level3": logged.get(f"iobc/guide_agreement/level_{LEVEL}"),
                "bc_loss": logged.get("iobc/bc_loss"), "level3_episodes": curriculum.state["episodes"].get(str(LEVEL), 0),
                "shadow_flank_steps": self.flank, "shadow_stale_labels": self.stale,
            })  # fmt: skip
            self.flank = self.stale = 0

    instruments = Instruments()
    started = time.perf_counter()
    model.learn(steps, callback=[*callbacks, instruments])  # after the curriculum: its agreement is logged by then
    record = {"variant": f"iobc_{guide_name}", "guide": GUIDES[guide_name], "seed": seed, "timesteps": steps,
              "env_id": spec.env_id, "wall_s": round(time.perf_counter() - started, 1), "rows": instruments.rows}  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    (out / f"iobc_{guide_name}_s{seed}.json").write_text(json.dumps(record, default=str))
    return record


def policy_run(variant: str, seed: int, steps: int, initial_levels: int | None, out: Path) -> dict[str, Any]:
    """One compare run of ``variant`` (built by compare's :func:`~sb3_iobc.app.compare.runner.build`), instrumented.

    Its rows extend ``sb3-iobc compare``'s (``steps``, ``max_level``, ``win_rates``, ``beta``) with, per rollout and
    per level, the policy's **entropy** as the mean negative log-likelihood of the sentences it sampled (an unbiased
    estimate of the entropy of the whole autoregressive sentence distribution, masks included, read from the
    rollout's ``log_probs``; ``nll``, with the step counts ``nll_steps``), and on level 3 its **agreement with the
    consistent flanking guide**, whether or not the run is guided: a shadow ``ConsistentFlankingAttackAgent`` per env
    labels every level-3 observation, and a step agrees when the sampled sentence equals that label token for token
    (``agree3`` of ``agree3_steps``). So the unguided baseline and IOBC are measured against the same labels.
    """
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback

    from rule_agents import ConsistentFlankingAttackAgent
    from sb3_iobc.app.compare.runner import RunSpec, build, rollout_row, software_versions
    from sb3_iobc.app.compare.variants import VARIANTS

    th.set_num_threads(1)  # as compare's run_one: the thread count can change float sums, and so the run
    spec = RunSpec(variant, seed, steps, "ReLeGSim-Small-v0", str(out), initial_levels=initial_levels)
    model, callbacks, curriculum = build(spec)
    envs = _base_envs(model)

    class Instruments(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.rows: list[dict[str, Any]] = []
            self.shadows: list[tuple[Any, Any] | None] = [None] * len(envs)  # (the sim it watches, the guide)
            self.labels: list[np.ndarray | None] = [None] * len(envs)
            self._clear()

        def _clear(self) -> None:
            self.nll: dict[int, list[float]] = {}
            self.agree = self.agree_steps = 0

        def _label(self, i: int, env: Any) -> None:
            """The shadow guide's sentence for env i's observation now (None off level 3)."""
            sim = env.sim
            if sim is None or sim.level.index != LEVEL or sim.outcome is not None:
                self.shadows[i], self.labels[i] = None, None
                return
            if self.shadows[i] is None or self.shadows[i][0] is not sim:
                guide = ConsistentFlankingAttackAgent(env.language)
                guide.reset(sim)
                self.shadows[i] = (sim, guide)
            self.labels[i] = np.asarray(self.shadows[i][1].act(sim), dtype=np.int64)

        def _on_training_start(self) -> None:
            for i, env in enumerate(envs):
                self._label(i, env)

        def _on_step(self) -> bool:
            infos = self.locals["infos"]
            nll = -self.locals["log_probs"].detach().cpu().numpy().reshape(-1)
            actions = np.asarray(self.locals["actions"]).reshape(len(envs), -1)
            for i, env in enumerate(envs):
                level = int(infos[i].get("level", 0))  # a final info still names the finished episode's level
                self.nll.setdefault(level, []).append(float(nll[i]))
                label = self.labels[i]
                if level == LEVEL and label is not None:
                    self.agree += int(np.array_equal(actions[i], label))
                    self.agree_steps += 1
                self._label(i, env)
            return True

        def _on_rollout_end(self) -> None:
            self.rows.append({
                **rollout_row(self.model, curriculum),
                "nll": {str(k): float(np.mean(v)) for k, v in sorted(self.nll.items())},
                "nll_steps": {str(k): len(v) for k, v in sorted(self.nll.items())},
                "agree3": self.agree, "agree3_steps": self.agree_steps,
            })  # fmt: skip
            self._clear()

    instruments = Instruments()
    started = time.perf_counter()
    model.learn(steps, callback=[*callbacks, instruments])
    record = {"variant": variant, "paper": VARIANTS[variant].paper, "seed": seed, "timesteps": steps,
              "initial_levels": initial_levels, "versions": software_versions(),
              "env_id": spec.env_id, "wall_s": round(time.perf_counter() - started, 1), "rows": instruments.rows}  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{spec.stem}.json").write_text(json.dumps(record, default=str))
    return record


BINS = ((0, 10_000), (10_000, 20_000), (20_000, 40_000), (40_000, 60_000), (60_000, 80_200))
"""Steps bins of :func:`policy_table`: for ``consistent_short`` (β decayed over 20 k of 80 k) β ≥ 1, 1 > β > 0, then
β = 0 in three bins; the baseline is cut the same way."""


def _binned(rows: list[dict[str, Any]], lo: int, hi: int) -> tuple[float, float, float]:
    """Level 3's sentence entropy (step-weighted mean NLL), agreement with the consistent guide, mean windowed win rate."""
    sel = [r for r in rows if lo < r["steps"] <= hi]
    n = sum(r["nll_steps"].get(str(LEVEL), 0) for r in sel)
    nll = sum(r["nll"].get(str(LEVEL), 0.0) * r["nll_steps"].get(str(LEVEL), 0) for r in sel) / n if n else float("nan")
    steps = sum(r["agree3_steps"] for r in sel)
    agree = sum(r["agree3"] for r in sel) / steps if steps else float("nan")
    wins = [r["win_rates"][str(LEVEL)] for r in sel if str(LEVEL) in r["win_rates"]]
    return nll, agree, float(np.mean(wins)) if wins else float("nan")


def policy_table(folder: Path) -> str:
    """Per arm and seed of ``policy-run``'s records: level 3's entropy / agreement / win rate per step bin."""
    runs = sorted((json.loads(p.read_text()) for p in folder.glob("*_s*_start*.json")),
                  key=lambda r: (r["variant"] != "baseline", r["variant"], r["seed"]))  # fmt: skip
    other = sorted({f"{r['variant']}_s{r['seed']}: {r['timesteps']}" for r in runs if r["timesteps"] != 80_000})
    if other:  # the bins are those of an 80 k run with consistent_short's 20 k decay
        raise SystemExit(f"policy-table bins 80 000-step runs; these are not: {other}")
    heads = " | ".join(f"{lo // 1000}-{min(hi, 80_000) // 1000} k" for lo, hi in BINS)
    lines = [
        "Level 3 per step bin: sentence entropy in nats (the mean NLL of the sampled sentences) / agreement with the "
        "consistent flanking guide (per step, whole sentence) / mean windowed win rate.",
        "",
        f"| arm | seed | {heads} | final L3 | L4 unlocked at |",
        "|---|---:|" + "---|" * len(BINS) + "---:|---:|",
    ]
    for run in runs:
        cells = []
        for lo, hi in BINS:
            nll, agree, win = _binned(run["rows"], lo, hi)
            cells.append(f"{nll:.2f} / {agree:.2f} / {win:.2f}")
        last = run["rows"][-1]
        unlocked = last["reached_at"].get("4")
        final = last["win_rates"].get(str(LEVEL), 0.0)
        lines.append(f"| `{run['variant']}` | {run['seed']} | {' | '.join(cells)} | {final:.2f} | "
                     f"{'never' if unlocked is None else f'{int(unlocked):,}'} |")  # fmt: skip
    text = "\n".join(lines) + "\n"
    (folder / "policy.md").write_text(text)
    return text


def plot_run(run_path: Path, reference_path: Path, out: Path) -> None:
    """An instrumented run against a recorded compare run of the same seed: level 3's win rate and β (top), the
    run's level-3 agreement with its guide and the shadow original guide's stale-label share per rollout (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run, reference = json.loads(run_path.read_text()), json.loads(reference_path.read_text())
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5.2), sharex=True)
    for r, color, label in (
        (run, "tab:orange", run["variant"]),
        (reference, "tab:blue", f"{reference['variant']} (recorded)"),
    ):
        l3 = [(x["steps"], x["win_rates"][str(LEVEL)]) for x in r["rows"] if str(LEVEL) in x["win_rates"]]
        top.plot([a for a, _ in l3], [b for _, b in l3], color=color, label=f"{label} s{r['seed']}: level 3 windowed win rate")
    top.plot([x["steps"] for x in run["rows"]], [x["beta"] / 2 for x in run["rows"]], color="grey", ls="--", label="β / 2")
    top.axhline(0.52, color="black", lw=0.8, ls=":", label="the guide's own 0.52")
    top.set_ylim(0, 1)
    top.legend(fontsize=7)
    rows = [x for x in run["rows"] if x["agreement_level3"] is not None]
    bottom.plot([x["steps"] for x in rows], [x["agreement_level3"] for x in rows], color="tab:orange",
                label="agreement with its guide on level 3 (per step)")  # fmt: skip
    stale = [(x["steps"], x["shadow_stale_labels"] / x["shadow_flank_steps"]) for x in run["rows"] if x["shadow_flank_steps"]]
    bottom.plot([a for a, _ in stale], [b for _, b in stale], color="tab:red", lw=0.8,
                label="original guide (shadow): flank-phase labels 'say nothing' while off course")  # fmt: skip
    bottom.set_ylim(0, 1)
    bottom.set_xlabel("env steps")
    bottom.legend(fontsize=7)
    fig.suptitle(f"{run['env_id']}, seed {run['seed']}: the consistent flanking guide against the original", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("curves", help="level 3 against β and its sampling share in recorded compare runs")
    c.add_argument("folders", nargs="+", type=Path)
    c.add_argument("--out", type=Path, default=Path("experiments/out/level3_diagnosis"))
    lab = sub.add_parser("labels", help="the online flanking guide's labels under several acting policies")
    lab.add_argument("--episodes", type=int, default=40)
    lab.add_argument("--out", type=Path, default=Path("experiments/out/level3_diagnosis"))
    run = sub.add_parser("run", help="one instrumented curriculum run (compare's iobc arm) with a chosen level-3 guide")
    run.add_argument("--guide", choices=list(GUIDES), default="consistent")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--steps", type=int, default=30_000)
    run.add_argument("--out", type=Path, default=Path("experiments/out/level3_diagnosis/runs"))
    pol = sub.add_parser("policy-run", help="one compare run of any arm with per-level entropy and level-3 agreement")
    pol.add_argument("--variant", default="consistent_short")
    pol.add_argument("--seed", type=int, default=0)
    pol.add_argument("--steps", type=int, default=80_000)
    pol.add_argument("--initial-levels", type=int, default=3)
    pol.add_argument("--out", type=Path, default=Path("experiments/out/level3_diagnosis/policy"))
    pt = sub.add_parser("policy-table", help="the policy-run records of a folder as one table (policy.md)")
    pt.add_argument("folder", type=Path)
    pr = sub.add_parser("plot-run", help="an instrumented run against a recorded compare run of the same seed")
    pr.add_argument("run_json", type=Path)
    pr.add_argument("reference_json", type=Path)
    pr.add_argument("--out", type=Path, default=Path("experiments/out/level3_diagnosis/runs/run_vs_reference.png"))
    args = parser.parse_args(argv)
    if args.command == "plot-run":
        plot_run(args.run_json, args.reference_json, args.out)
        return 0
    if args.command == "policy-table":
        print(policy_table(args.folder))
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    if args.command == "run":
        done = args.out / f"iobc_{args.guide}_s{args.seed}.json"
        if done.exists():  # resumable: a finished run is kept
            print(f"{done}: done already")
            return 0
        record = instrumented_run(args.guide, args.seed, args.steps, args.out)
        print(f"{record['variant']} s{args.seed}: {record['wall_s']} s, {len(record['rows'])} rollouts")
        return 0
    if args.command == "policy-run":
        from sb3_iobc.app.compare.runner import RunSpec

        stem = RunSpec(args.variant, args.seed, args.steps, "ReLeGSim-Small-v0", str(args.out),
                       initial_levels=args.initial_levels).stem  # the file name policy_run writes  # fmt: skip
        if (args.out / f"{stem}.json").exists():  # resumable: a finished run is kept
            print(f"{stem}: done already")
            return 0
        record = policy_run(args.variant, args.seed, args.steps, args.initial_levels, args.out)
        print(f"{stem}: {record['wall_s']} s, {len(record['rows'])} rollouts")
        return 0
    print(curves(args.folders, args.out) if args.command == "curves" else labels(args.episodes, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
