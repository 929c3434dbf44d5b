"""The figures of ``sb3-iobc compare``: the paper's Fig. 5-10 at CPU scale, as PNG files beside the table.

Bands are the median and the min-max over seeds (no bootstrap: three seeds do not support one). matplotlib is
imported here only, inside :func:`plot`, so everything else in compare (and a ``--help``) works without it.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_iobc.app.compare.files import atomic_file

COLORS = {"iobc": "tab:blue", "baseline": "tab:green", "iobc_repeating": "tab:purple",
          "decay_short": "tab:red", "decay_long": "tab:green",
          "beta_high": "tab:blue", "beta_low": "black"}  # fmt: skip


def _series(runs: list[dict[str, Any]], key: Any) -> tuple[np.ndarray, np.ndarray]:
    """Median-aligned series: (steps grid, values per run on the grid)."""
    grid = np.array(sorted({row["steps"] for run in runs for row in run["rows"]}))
    values = []
    for run in runs:
        steps = np.array([row["steps"] for row in run["rows"]])
        vals = np.array([np.nan if key(row) is None else key(row) for row in run["rows"]], dtype=float)
        values.append(np.interp(grid, steps, vals, left=np.nan, right=vals[-1]))
    return grid, np.array(values)


def _save(fig: Any, path: Path) -> None:
    """Write a figure atomically: a failure while rendering leaves the previous PNG (or none), never a partial one."""
    import matplotlib.pyplot as plt

    try:
        with atomic_file(path) as f:
            fig.savefig(f, format="png", dpi=110)
    finally:
        plt.close(fig)


def plot(runs: list[dict[str, Any]], out: Path) -> None:
    """Fig. 5-10 at CPU scale from finished runs, written into ``out`` (a figure whose variants are absent is skipped).

    :param runs: finished runs (:func:`sb3_iobc.app.compare.summary.load_runs`)
    :param out: the output folder
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
            ax.plot(grid, med, color=COLORS.get(name), label=f"{name} (n={len(vals)})")
            ax.fill_between(grid, lo, hi, color=COLORS.get(name), alpha=0.2)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(label)
        ax.legend()

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), sharey=True)
    for ax, level in zip(axes, (1, 2, 3), strict=True):
        band(ax, ("iobc", "baseline"), lambda row, k=level: row["win_rates"].get(str(k)), f"win rate, level {level}")
        ax.set_title(f"Level {level} (guided)")
    fig.suptitle("Fig. 7 at CPU scale: win rate on the guided levels (median, min-max over seeds)")
    fig.tight_layout()
    _save(fig, out / "fig7_guided_levels.png")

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
        _save(fig, out / fname)

    fig, ax = plt.subplots(figsize=(6, 3.8))
    for name in ("iobc", "baseline"):
        for n, run in enumerate(by_variant.get(name, [])):
            unlocked = run["rows"][-1]["reached_at"] if run["rows"] else {}
            levels = sorted(int(k) for k in unlocked)
            steps = [int(unlocked[str(k)]) for k in levels] + [run["timesteps"]]
            ax.step(steps, [*levels, levels[-1]] if levels else [], where="post", color=COLORS[name], alpha=0.8,
                    label=name if n == 0 else None)  # fmt: skip
    ax.set_xlabel("environment steps")
    ax.set_ylabel("highest unlocked level")
    ax.set_title("Fig. 9 at CPU scale: level reached vs steps (each seed)")
    ax.legend()
    fig.tight_layout()
    _save(fig, out / "fig9_level_reached.png")

    fig, ax = plt.subplots(figsize=(6, 3.8))
    width = 0.38
    for j, name in enumerate(("iobc", "baseline")):
        finals = [run["rows"][-1]["win_rates"] for run in by_variant.get(name, []) if run["rows"]]
        med = [float(np.median([f.get(str(k), 0.0) for f in finals])) if finals else 0.0 for k in range(4, 13)]
        ax.bar(np.arange(4, 13) + (j - 0.5) * width, med, width, color=COLORS[name], label=name)
    ax.set_xlabel("level (unguided)")
    ax.set_ylabel("final win rate (median; unplayed = 0)")
    ax.set_title("Fig. 10 at CPU scale: final win rate per unguided level")
    ax.legend()
    fig.tight_layout()
    _save(fig, out / "fig10_final_unguided.png")
