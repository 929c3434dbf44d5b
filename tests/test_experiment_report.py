"""experiments/report.py's issue-#21 tables from synthetic compare runs: each arm against the baseline of its start."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
report = pytest.importorskip("report", reason="experiments/report.py")  # the script, imported as a module


def _run(
    folder: Path, variant: str, seed: int, reached: dict[int, int], level3: float, start: int | None, budget: int = 80_000
) -> None:
    """One finished compare run: its last row says when each level opened and level 3's windowed win rate."""
    row = {"steps": budget, "reached_at": {str(k): v for k, v in reached.items()}, "win_rates": {"3": level3},
           "max_level": max(reached), "performance_index": 0.1 * max(reached)}  # fmt: skip
    stem = f"{variant}_s{seed}" + (f"_start{start}" if start else "") + ("" if budget == 80_000 else f"_{budget}")
    record: dict[str, Any] = {"variant": variant, "seed": seed, "timesteps": budget, "initial_levels": start,
                              "wall_s": 1.0, "rows": [row]}  # fmt: skip
    (folder / f"{stem}.json").write_text(json.dumps(record))


def test_each_arm_is_compared_with_the_baseline_of_its_own_start(tmp_path: Path) -> None:
    for seed in range(3):
        # start 3: the baseline passes level 3 at 40 k, IOBC at 10 k (ratio 0.25), and keeps level 3 higher
        _run(tmp_path, "baseline", seed, {1: 0, 2: 0, 3: 0, 4: 40_000}, 0.5, start=3)
        _run(tmp_path, "iobc", seed, {1: 0, 2: 0, 3: 0, 4: 10_000}, 0.7, start=3)
        # start 1: a baseline that never passes level 3, which the start-3 arm must not be compared with
        _run(tmp_path, "baseline", seed, {1: 0, 2: 5_000, 3: 20_000}, 0.2, start=None)
    text = report.level3_table(tmp_path)
    row = next(line for line in text.splitlines() if line.startswith("| iobc (start 3) |"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[2].startswith("10,000") and cells[3] == "0.25"  # against the start-3 baseline's 40 k, not censored
    assert cells[5].startswith("3 of 3")
    claims = report.claims_table([tmp_path])
    fig9 = next(line for line in claims.splitlines() if line.startswith("| iobc (start 3) | `"))
    assert "`baseline (start 3)`" in fig9 and "s0: L4 0.25" in fig9


def test_a_censored_baseline_bounds_the_ratio_by_its_own_budget(tmp_path: Path) -> None:
    for seed in range(3):
        _run(tmp_path, "baseline", seed, {1: 0, 2: 5_000, 3: 20_000}, 0.2, start=None)  # never passes level 3
        _run(tmp_path, "iobc", seed, {1: 0, 2: 900, 3: 1_400, 4: 20_000}, 0.65, start=None)
        # a longer baseline in the same folder: the 80 k arm's final rates are compared with the 80 k baseline's
        _run(tmp_path, "baseline", seed, {1: 0, 2: 5_000, 3: 20_000}, 0.9, start=None, budget=160_000)
    rows = report.level3_table(tmp_path).splitlines()
    cells = [c.strip() for c in next(line for line in rows if line.startswith("| iobc |")).split("|")[1:-1]]
    assert cells[3] == "< 0.25"  # 20 k over a median above the baseline's 80 k budget (not the folder's 160 k)
    assert cells[5].startswith("3 of 3")  # 0.65 against the 80 k baseline's 0.2, not the 160 k one's 0.9
    longer = next(line for line in rows if line.startswith("| baseline @ 160 k |"))
    assert "> 160,000" in longer


def test_a_folder_without_a_baseline_is_named(tmp_path: Path) -> None:
    _run(tmp_path, "iobc", 0, {1: 0, 2: 900}, 0.0, start=None)
    with pytest.raises(SystemExit, match="no 'baseline' runs"):
        report.level3_table(tmp_path)
