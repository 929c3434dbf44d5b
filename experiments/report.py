"""Markdown tables for docs/results.md from the comparison runs (every seed that ran is listed).

python experiments/report.py experiments/out/main experiments/out/ablations
python experiments/report.py experiments/out/bc_plateau     # the cloning runs of experiments/bc_plateau.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np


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


def table(folder: Path) -> str:
    runs = [json.loads(p.read_text()) for p in sorted(folder.glob("*_s*.json")) if ".partial" not in p.name]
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


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        folder = Path(arg)
        print(plateau_table(folder) if any(folder.glob("level*.json")) else table(folder))
