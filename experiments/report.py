"""Markdown tables for docs/results.md from the comparison runs (every seed that ran is listed).

python experiments/report.py experiments/out/main experiments/out/ablations
python experiments/report.py experiments/out/bc_plateau     # the cloning runs of experiments/bc_plateau.py
python experiments/report.py --level3 experiments/out/level3_fix   # issue #21 §1's test: passing level 3 and keeping it
python experiments/report.py --level3 --plain-baseline A B  # ... every arm against the baseline run without overrides
python experiments/report.py --claims experiments/out/A experiments/out/B  # issue #21 §2: bootstrap intervals, Fig. 9
"""

from __future__ import annotations

import hashlib
import json
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from babyai import bootstrap_median
from final_eval import eval_path

LEVEL3_KEEP = 0.6  # issue #21 §1: the final level-3 win rate IOBC must keep


def _fmt(values: list[Any], digits: int = 2) -> str:
    """``median [min, max]`` of the finite values, plus how many runs never got there."""
    finite = [float(v) for v in values if v is not None]
    missing = len(values) - len(finite)
    if not finite:
        return f"never ({missing}/{len(values)})"
    med, lo, hi = np.median(finite), min(finite), max(finite)
    text = f"{med:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]" if digits else f"{med:,.0f} [{lo:,.0f}, {hi:,.0f}]"
    return text + (f", never in {missing}/{len(values)}" if missing else "")


def _at(run: dict[str, Any], share: float, key: str) -> float | None:
    """A metric at the first rollout past ``share`` of the budget."""
    for row in run["rows"]:
        if row["steps"] >= share * run["timesteps"]:
            return row[key]
    return run["rows"][-1][key] if run["rows"] else None


def _unique_folders(folders: list[Path]) -> list[Path]:
    """The folders by their resolved paths, in order, each once (two spellings of one path are one folder)."""
    return list(dict.fromkeys(Path(f).resolve() for f in folders))


def _load_runs(folders: list[Path]) -> list[dict[str, Any]]:
    """The finished compare runs (``<variant>_s<seed>[...].json``) of the folders (:func:`_unique_folders`), each with
    its file as ``_record``."""
    from sb3_iobc.app.compare.summary import run_records  # here: the package's import is not needed for the tables

    return [{**json.loads(p.read_text()), "_record": str(p)} for f in _unique_folders(folders) for p in run_records(f)]


def table(folder: Path) -> str:
    runs = _load_runs([folder])
    first = ("iobc", "baseline")
    variants = sorted({r["variant"] for r in runs}, key=lambda v: (first.index(v) if v in first else len(first), v))
    names = ", ".join(f"{r['variant']} s{r['seed']}" for r in runs)
    out = [f"Runs in `{folder}`: {len(runs)} ({names}).\n"]
    out.append("| variant | seeds | budget | wall time per run (s) | final max level | final performance index "
               "| performance index at 1/3 of the budget | steps to unlock level 2 | steps to unlock level 3 "
               "| steps to unlock level 4 (first unguided) |")  # fmt: skip
    out.append("|---|---|---:|---|---|---|---|---|---|---|")
    for name in variants:
        group = [r for r in runs if r["variant"] == name]
        final = [r["rows"][-1] for r in group]
        reached = {k: [f["reached_at"].get(str(k)) for f in final] for k in (2, 3, 4)}
        out.append(
            f"| {name} | {', '.join(str(r['seed']) for r in group)} | {group[0]['timesteps']:,} | "
            f"{_fmt([r['wall_s'] for r in group], 0)} | {_fmt([f['max_level'] for f in final], 0)} | "
            f"{_fmt([f['performance_index'] for f in final])} | {_fmt([_at(r, 1 / 3, 'performance_index') for r in group])} | "
            f"{_fmt(reached[2], 0)} | {_fmt(reached[3], 0)} | {_fmt(reached[4], 0)} |"
        )
    out.append("\nPer seed (final windowed win rate per level played; unlock step per level):\n")
    out.append("| variant | seed | final win rates | unlocked at (env steps) |")
    out.append("|---|---:|---|---|")
    for r in runs:
        f = r["rows"][-1]
        rates = ", ".join(f"L{k}: {v:.2f}" for k, v in sorted(f["win_rates"].items(), key=lambda kv: int(kv[0])))
        unlocked = ", ".join(f"L{k}: {v:,}" for k, v in sorted(f["reached_at"].items(), key=lambda kv: int(kv[0])))
        out.append(f"| {r['variant']} | {r['seed']} | {rates} | {unlocked} |")
    return "\n".join(out) + "\n"


def plateau_table(folder: Path) -> str:
    """The cloning runs of ``experiments/bc_plateau.py``: loss, agreement and win rate at the end of each run."""
    out = ["| level | guide | spatial head | overrides | steps | bc loss, last 5 updates (nats) | agreement "
           "| win rate, last 20 episodes | wall (s) |", "|---:|---|---|---|---:|---:|---:|---:|---:|"]  # fmt: skip
    runs = [json.loads(p.read_text()) for p in folder.glob("level*.json")]
    for run in sorted(runs, key=lambda r: (r["level"], r["guide"] != "default", r["guide"], not r["spatial_head"])):
        last = run["rows"][-5:]
        overrides = ", ".join(f"{k}={v}" for k, v in run["hp_overrides"].items()) or "-"
        out.append(
            f"| {run['level']} | {run['guide']} | {'yes' if run['spatial_head'] else 'no'} | {overrides} | "
            f"{run['rows'][-1]['steps']:,} | "
            f"{np.mean([r['bc_loss'] for r in last]):.2f} | {np.mean([r['guide_agreement'] for r in last]):.3f} | "
            f"{last[-1]['win_rate_last_20']:.2f} | {run['wall_s']:.0f} |"
        )
    return "\n".join(out) + "\n"


def censored_median(values: Any) -> tuple[float, bool]:
    """The median of ``values`` in which ``inf`` marks a censored value (never reached within the budget), and
    whether it is only a lower bound: with an even count whose upper middle value is censored, the median lies above
    the lower middle one; a censored middle value of an odd count gives ``inf``."""
    x = np.sort(np.asarray(values, dtype=float))
    n = len(x)
    if n % 2:
        return float(x[n // 2]), not np.isfinite(x[n // 2])
    a, b = float(x[n // 2 - 1]), float(x[n // 2])
    return ((a + b) / 2, False) if np.isfinite(b) else (a, True)


def censored_bootstrap(values: Any, n: int = 10_000, seed: int = 0) -> tuple[float, bool, float, float]:
    """:func:`censored_median` and a percentile-bootstrap 95 % interval of it (resampling the seeds); a resample whose
    median is censored counts as ``inf``, and the ends are sample medians (no interpolation with ``inf``)."""
    x = np.asarray(values, dtype=float)
    point, bound = censored_median(x)
    samples = np.sort(np.random.default_rng(seed).choice(x, size=(n, len(x)), replace=True), axis=1)
    k = len(x)
    if k % 2:
        medians = samples[:, k // 2]
    else:
        a, b = samples[:, k // 2 - 1], samples[:, k // 2]
        medians = np.where(np.isfinite(b), (a + b) / 2, np.inf)
    return (
        point,
        bound,
        float(np.percentile(medians, 2.5, method="lower")),
        float(np.percentile(medians, 97.5, method="higher")),
    )


def _censored(values: list[float | None], budget: int) -> str:
    """Median [bootstrap 95 % interval] of steps, a seed that never got there counting as above the budget."""
    point, bound, lo, hi = censored_bootstrap([np.inf if v is None else float(v) for v in values])

    def show(x: float) -> str:
        return f"> {budget:,}" if not np.isfinite(x) else f"{x:,.0f}"

    shown = f"> {point:,.0f}" if bound and np.isfinite(point) else show(point)
    missing = sum(v is None for v in values)
    return f"{shown} [{show(lo)}, {show(hi)}]" + (f", never in {missing}/{len(values)}" if missing else "")


def _arms(folders: list[Path]) -> dict[str, dict[int, dict[str, Any]]]:
    """Runs of several folders by arm and seed; an arm recorded at two budgets becomes two arms (``name @ 80 k``),
    and one that a later folder recorded again too (``name [folder]``: the same arm run again, never merged; so the
    seeds of one arm split over two folders are two arms; a folder is named by its path where two share a name)."""
    runs = _load_runs(folders)
    unique = _unique_folders(folders)
    names = [f.name for f in unique]
    label = {f: f.name if names.count(f.name) == 1 else str(f) for f in unique}
    budgets: dict[str, set[int]] = {}
    for r in runs:
        budgets.setdefault(r["variant"], set()).add(int(r["timesteps"]))
    arms: dict[str, dict[int, dict[str, Any]]] = {}
    owner: dict[str, Path] = {}
    for r in runs:
        name = r["variant"] if len(budgets[r["variant"]]) == 1 else f"{r['variant']} @ {int(r['timesteps']) // 1000} k"
        if r.get("initial_levels"):
            name += f" (start {r['initial_levels']})"
        if overrides := _overrides(r):  # `compare --hyperparams` / policy kwargs: another configuration, never merged
            name += " {" + ", ".join(f"{k}={v}" for k, v in overrides) + "}"
        folder = Path(r["_record"]).parent
        if owner.setdefault(name, folder) != folder:
            name += f" [{label[folder]}]"
        arms.setdefault(name, {})[int(r["seed"])] = r
    return arms


def _overrides(run: dict[str, Any]) -> tuple[tuple[str, str], ...]:
    """The hyperparameters and policy kwargs the run was given over its arm's config (``compare --hyperparams``)."""
    given = {**(run.get("hyperparams_override") or {}), **(run.get("policy_kwargs_override") or {})}
    return tuple(sorted((str(k), str(v)) for k, v in given.items()))


def _evaluated(run: dict[str, Any], level: int = 3, level_guide: int | None = None) -> dict[str, Any] | None:
    """The final policy's measurement on ``level`` by experiments/final_eval.py (``final_eval/<stem>.json`` in the
    run's folder; with ``level_guide``, its level-K copy's, ``final_eval_level_guide_K/``), if any. Where the run's
    model is still beside it, the measurement must be of that model (its SHA-256): a run redone after it was measured
    is refused, not reported with the old policy's rates."""
    record = Path(run["_record"])
    model = record.with_suffix(".zip")
    path = eval_path(model, level_guide)
    if not path.exists():
        return None
    recorded = json.loads(path.read_text())
    if model.exists() and recorded.get("model_sha256") != hashlib.sha256(model.read_bytes()).hexdigest():
        why = "SHA-256 differs" if recorded.get("model_sha256") else "it records no SHA-256 to check"
        again = "" if level_guide is None else f" --level-guide {level_guide}"
        raise SystemExit(f"{path} measured another model than {model} ({why}): run "
                         f"experiments/final_eval.py {record.parent}{again} again")  # fmt: skip
    result = recorded["results"].get(str(level))
    return None if result is None else {**result, "stochastic": recorded["stochastic"], "seed": recorded["seed"]}


def _budget(group: dict[int, dict[str, Any]]) -> int:
    return max(int(r["timesteps"]) for r in group.values())


def _start(group: dict[int, dict[str, Any]]) -> Any:
    return next(iter(group.values())).get("initial_levels")


def _variant(group: dict[int, dict[str, Any]]) -> str:
    return str(next(iter(group.values()))["variant"])


def _folder(group: dict[int, dict[str, Any]]) -> Path:
    return Path(next(iter(group.values()))["_record"]).parent


def _configuration(group: dict[int, dict[str, Any]]) -> tuple[tuple[str, str], ...]:
    return _overrides(next(iter(group.values())))


def _pick(arms: dict[str, dict[int, dict[str, Any]]], names: list[str], arm: str, plain: bool = False) -> str:
    """Of several equally good baselines, the one run with ``arm``'s overrides (the same hyperparameters; ``plain``:
    with none, the baseline's own configuration) and in its folder (the same install), else the one with those
    overrides, else the one in its folder, else the first."""
    group = arms[arm]
    wanted = () if plain else _configuration(group)
    return min(names, key=lambda n: (_configuration(arms[n]) != wanted, _folder(arms[n]) != _folder(group)))


def _reference(arms: dict[str, dict[int, dict[str, Any]]], arm: str, baseline: str, plain: bool = False) -> str | None:
    """The Fig. 9 reference of ``arm``: the ``baseline`` arm of its curriculum start (``initial_levels``, None: the
    config's) with the largest budget (the one that got furthest); None if its start has none. Arms are only compared
    with a baseline of their own start."""
    own = [n for n, g in arms.items() if _variant(g) == baseline and _start(g) == _start(arms[arm])]
    if not own:
        return None
    top = max(_budget(arms[n]) for n in own)
    return _pick(arms, [n for n in own if _budget(arms[n]) == top], arm, plain)


def _baseline_at_equal_budget(
    arms: dict[str, dict[int, dict[str, Any]]], arm: str, baseline: str, plain: bool = False
) -> str | None:
    """The ``baseline`` arm of ``arm``'s start and budget (final win rates compare at equal budget), else the one of
    its start with the largest budget; None if its start has none (``plain``: see :func:`_pick`)."""
    group = arms[arm]
    equal = [
        n for n, g in arms.items() if _variant(g) == baseline and _start(g) == _start(group) and _budget(g) == _budget(group)
    ]
    return _pick(arms, equal, arm, plain) if equal else _reference(arms, arm, baseline, plain)


def _reached(run: dict[str, Any], level: int) -> float | None:
    v = run["rows"][-1]["reached_at"].get(str(level))
    return None if v is None else float(v)


def level3_table(folders: Path | list[Path], baseline: str = "baseline", plain: bool = False) -> str:
    """Issue #21 §1's test: the steps to pass level 3 (level 4 unlocked) and the final level-3 win rate, per arm.

    Against ``baseline`` of the same seeds: the ratio of the median steps (≤ 0.5 asked), and per seed whether the
    arm's final level-3 win rate is ≥ ``LEVEL3_KEEP`` and above the baseline's (4 of 5 seeds asked). Medians with a
    percentile-bootstrap 95 % interval over the seeds; a seed that never passed counts as above the budget. Where
    experiments/final_eval.py measured the final policies, the same test on those measurements follows, and where it
    measured the runs' level-3 copies (``--level-guide 3``), a table of those. ``plain``: every arm against the
    baseline run without overrides (its own configuration) rather than the one run with the arm's.
    """
    folders = [folders] if isinstance(folders, Path) else folders
    by_arm = _arms(folders)
    is_base = {a for a, g in by_arm.items() if _variant(g) == baseline}
    if not is_base:
        where = ", ".join(map(str, folders))
        raise SystemExit(f"{where}: no {baseline!r} runs to compare with (arms: {sorted(by_arm)})")

    def passed(r: dict[str, Any]) -> float | None:
        return _reached(r, 4)

    def final3(r: dict[str, Any]) -> float:
        return float(r["rows"][-1]["win_rates"].get("3", 0.0))

    out = [
        "| arm | seeds | steps to pass level 3 (level 4 unlocked), median [95 % CI] | ratio to the baseline's median "
        "| final level-3 win rate, median [95 % CI] | seeds ≥ " + f"{LEVEL3_KEEP} and above the baseline's |",
        "|---|---|---|---:|---|---|",
    ]

    def median_steps(group: dict[int, dict[str, Any]]) -> tuple[float, bool]:
        return censored_median([np.inf if passed(r) is None else passed(r) for r in group.values()])

    for arm in sorted(by_arm, key=lambda a: (a in is_base, a)):
        group = by_arm[arm]
        base_name = None if arm in is_base else _baseline_at_equal_budget(by_arm, arm, baseline, plain)
        base = by_arm[base_name] if base_name else {}
        seeds = sorted(group)
        steps = [passed(group[s]) for s in seeds]
        med, bound = median_steps(group)
        base_med, base_bound = median_steps(base) if base else (np.inf, True)
        base_low = base_med if np.isfinite(base_med) else float(_budget(base) if base else 0)  # a lower bound
        if arm in is_base or not base or bound or not np.isfinite(med):
            ratio = "-"  # the arm's own median is unknown (censored)
        else:
            ratio = f"< {med / base_low:.2f}" if base_bound else f"{med / base_med:.2f}"
        rates = [final3(group[s]) for s in seeds]
        rmed, rlo, rhi = bootstrap_median(rates)
        kept = [s for s in seeds if s in base and final3(group[s]) >= LEVEL3_KEEP and final3(group[s]) > final3(base[s])]
        keep = (
            "-"
            if arm in is_base
            else "no baseline of its start"
            if not base
            else f"{len(kept)} of {len([s for s in seeds if s in base])} ({', '.join(map(str, kept)) or 'none'})"
        )
        out.append(f"| {arm} | {', '.join(map(str, seeds))} | {_censored(steps, _budget(group))} | {ratio} | "
                   f"{rmed:.2f} [{rlo:.2f}, {rhi:.2f}] | {keep} |")  # fmt: skip
    out.append("\nPer seed: steps to pass level 3 / final level-3 win rate\n")
    arms = sorted(by_arm, key=lambda a: (a in is_base, a))
    out.append("| seed | " + " | ".join(arms) + " |")
    out.append("|---:|" + "---|" * len(arms))
    for s in sorted({s for g in by_arm.values() for s in g}):
        cells = []
        for arm in arms:
            r = by_arm[arm].get(s)
            played = r is not None and "3" in r["rows"][-1]["win_rates"]
            cells.append("-" if r is None else
                         f"{'never' if passed(r) is None else f'{passed(r):,.0f}'} / "
                         + (f"{final3(r):.2f}" if played else "level 3 never opened"))  # fmt: skip
        out.append(f"| {s} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n" + _evaluated_table(by_arm, is_base, baseline, plain) + _copies_table(by_arm)


def _copies_table(by_arm: dict[str, dict[int, dict[str, Any]]], level: int = 3) -> str:
    """Per run, its level-``level`` copy as experiments/final_eval.py ``--level-guide`` measured it, beside the final
    policy's measurement, and, for a run with LevelGuideEvalCallback, its own last count and how often the copy was
    replaced (``level_guide_evaluations`` in the model's data); empty if no copy was measured."""
    out = []
    for arm in sorted(by_arm):
        cells = []
        for s, run in sorted(by_arm[arm].items()):
            copy = _evaluated(run, level, level_guide=level)
            if copy is None:
                continue
            model = Path(run["_record"]).with_suffix(".zip")
            cell = f"s{s}: {copy['win_rate']:.3f} ({copy['wins']}/{copy['episodes']})"
            final = _evaluated(run, level)
            if final is not None:
                cell += f", final {final['win_rate'] - copy['win_rate']:+.3f}"
            if model.exists():
                with zipfile.ZipFile(model) as z:
                    own = (json.loads(z.read("data")).get("level_guide_evaluations") or {}).get(str(level))
                if own:
                    cell += (f", its own count {own['wins']}/{own['episodes']} at {own['measured_at']:,} steps, "
                             f"replaced {own['refreshes']}x")  # fmt: skip
            cells.append(cell)
        if cells:
            out.append(f"| {arm} | {'; '.join(cells)} |")
    if not out:
        return ""
    head = [f"\nThe level-{level} copies (experiments/final_eval.py --level-guide {level}, the same episodes): win rate "
            "(wins / episodes), the final policy's difference to it, and, with LevelGuideEvalCallback, the count that "
            "credited the last copy and how often the copy was replaced:\n", "| arm | per seed |", "|---|---|"]  # fmt: skip
    return "\n".join(head + out) + "\n"


def _evaluated_table(
    by_arm: dict[str, dict[int, dict[str, Any]]], is_base: set[str], baseline: str, plain: bool = False
) -> str:
    """The keep test on the final policies as experiments/final_eval.py measured them (empty if it did not)."""
    measured = {a: {s: m for s, r in g.items() if (m := _evaluated(r)) is not None} for a, g in by_arm.items()}
    measured = {a: m for a, m in measured.items() if m}
    if not measured:
        return ""
    settings = {(m["stochastic"], m["seed"]) for group in measured.values() for m in group.values()}
    if len(settings) > 1:
        raise SystemExit(f"the final policies were measured in different ways (sampled, seed): {sorted(settings)}; "
                         "measure them all alike (experiments/final_eval.py) before comparing them")  # fmt: skip
    stochastic, seed = settings.pop()
    play = "sampled" if stochastic else "greedy"
    out = [f"\nThe final policies played on level 3 (experiments/final_eval.py; {play} actions, episode stream seed "
           f"{seed}): win rate (wins / episodes) and, against the baseline of the same seed, the difference "
           "with its 95 % interval (normal approximation):\n",
           f"| arm | seeds measured | level-3 win rate, median [95 % CI] | seeds ≥ {LEVEL3_KEEP} and above the baseline's "
           "| above the baseline's by more than the interval |", "|---|---|---|---|---|"]  # fmt: skip
    rows = []
    for arm in sorted(measured, key=lambda a: (a in is_base, a)):
        mine = measured[arm]
        base_name = None if arm in is_base else _baseline_at_equal_budget(by_arm, arm, baseline, plain)
        base = measured.get(base_name or "", {})
        rates = [mine[s]["win_rate"] for s in sorted(mine)]
        rmed, rlo, rhi = bootstrap_median(rates)
        cells = []
        kept, resolved, paired = [], [], 0
        for s in sorted(mine):
            m = mine[s]
            cell = f"{m['win_rate']:.3f} ({m['wins']}/{m['episodes']})"
            if s in base:
                b = base[s]
                paired += 1
                diff = m["win_rate"] - b["win_rate"]
                half = 1.96 * float(np.sqrt(sum(x["win_rate"] * (1 - x["win_rate"]) / x["episodes"] for x in (m, b))))
                cell += f", {diff:+.3f} ± {half:.3f}"
                if m["win_rate"] >= LEVEL3_KEEP and diff > 0:
                    kept.append(s)
                    if diff > half:
                        resolved.append(s)
            cells.append(f"s{s}: {cell}")
        rows.append((arm, cells))
        keep = "-" if arm in is_base or not base else f"{len(kept)} of {paired} ({', '.join(map(str, kept)) or 'none'})"
        sure = "-" if arm in is_base or not base else f"{len(resolved)} of {paired}"
        out.append(f"| {arm} | {', '.join(map(str, sorted(mine)))} | {rmed:.3f} [{rlo:.3f}, {rhi:.3f}] | {keep} | {sure} |")
    out += ["", "| arm | per seed |", "|---|---|"] + [f"| {arm} | {'; '.join(cells)} |" for arm, cells in rows]
    return "\n".join(out) + "\n"


def claims_table(folders: list[Path], baseline: str = "baseline", levels: tuple[int, ...] = (2, 3, 4, 5)) -> str:
    """Issue #21 §2: per arm, the steps to unlock each level and the final performance index, median and a
    percentile-bootstrap 95 % interval over seeds (a seed that never unlocked a level counts as above the budget);
    and the paper's Fig. 9 measure against ``baseline``: per seed, the steps for the arm to reach the highest level
    the baseline reached, as a fraction of the baseline's steps (seeds where the baseline never passed the levels
    open from the start have none; the arm not reaching that level within its budget is censored: above its bound)."""
    arms = _arms(folders)
    candidates = [a for a, g in arms.items() if _variant(g) == baseline]
    if not candidates:
        raise SystemExit(f"{[str(f) for f in folders]}: no {baseline!r} runs (arms: {sorted(arms)})")
    order = sorted(arms, key=lambda a: (a in candidates, a))
    out = ["| arm | seeds | budget | " + " | ".join(f"steps to unlock level {k}" for k in levels)
           + " | final performance index | final max level |", "|---|---|---:|" + "---|" * (len(levels) + 2)]  # fmt: skip
    for arm in order:
        group = arms[arm]
        seeds = sorted(group)
        budget = _budget(group)
        cells = [_censored([_reached(group[s], k) for s in seeds], budget) for k in levels]
        pmed, plo, phi = bootstrap_median([group[s]["rows"][-1]["performance_index"] for s in seeds])
        lmed, llo, lhi = bootstrap_median([group[s]["rows"][-1]["max_level"] for s in seeds])
        out.append(f"| {arm} | {', '.join(map(str, seeds))} | {budget:,} | " + " | ".join(cells)
                   + f" | {pmed:.3f} [{plo:.3f}, {phi:.3f}] | {lmed:.0f} [{llo:.0f}, {lhi:.0f}] |")  # fmt: skip
    out += ["", "Fig. 9 measure against the baseline of the same start at its largest budget (per seed: the level, the "
            "arm's steps / the baseline's):", "",
            "| arm | baseline | per seed | median [95 % CI] | seeds |", "|---|---|---|---|---:|"]  # fmt: skip
    for arm in order:
        if arm in candidates:
            continue
        reference = _reference(arms, arm, baseline)
        if reference is None:
            out.append(f"| {arm} | none of its start | - | - | 0 |")
            continue
        base = arms[reference]
        group, per_seed, ratios, bounds = arms[arm], [], [], []
        for s in sorted(set(group) & set(base)):
            top = int(base[s]["rows"][-1]["max_level"])
            mine, theirs = _reached(group[s], top), _reached(base[s], top)
            if not theirs:  # None cannot happen (top is a level it reached); 0: open from the start
                per_seed.append(f"s{s}: baseline never passed its starting levels")
                continue
            if mine is None:  # not reached within the arm's budget: censored (its ratio is above this bound)
                bound = (int(group[s]["timesteps"]) + 1) / theirs
                ratios.append(np.inf)
                bounds.append(bound)
                per_seed.append(f"s{s}: L{top} > {bound:.2f}")
            else:
                ratios.append(mine / theirs)
                bounds.append(mine / theirs)
                per_seed.append(f"s{s}: L{top} {mine / theirs:.2f}")
        if ratios:
            med, bound, lo, hi = censored_bootstrap(ratios)
            ends = ", ".join(f"{x:.2f}" if np.isfinite(x) else "censored" for x in (lo, hi))
            if not np.isfinite(med) or bound:
                summary = f"> {censored_median(bounds)[0]:.2f} (censored) [{ends}]"
            else:
                summary = f"{med:.2f} [{ends}]"
        else:
            summary = "-"
        out.append(f"| {arm} | `{reference}` | {'; '.join(per_seed)} | {summary} | {len(ratios)} |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    args = sys.argv[1:]
    if args and args[0] == "--claims":
        print(claims_table([Path(a) for a in args[1:]]))
        sys.exit(0)
    if args and args[0] == "--level3":  # one table over the folders: an arm against the baseline of any of them
        plain = args[1:2] == ["--plain-baseline"]
        print(level3_table([Path(a) for a in args[1 + plain :]], plain=plain))
        sys.exit(0)
    for arg in args:
        folder = Path(arg)
        print(plateau_table(folder) if any(folder.glob("level*.json")) else table(folder))
