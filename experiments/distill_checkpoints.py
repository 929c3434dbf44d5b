"""Evaluate a distilled student's checkpoints on one level, beside what its adaptive clock's window held then.

    python experiments/distill.py ... --seeds 1 --checkpoint-every 5120 --stop-after distill --out DIR
    python experiments/distill_checkpoints.py DIR --seed 1 --level 2 --episodes 100

Writes ``DIR/checkpoints_seed{S}_level{L}.md``: per checkpoint (and the final zip) the sampled win rate on the
level's evaluation episodes (``distill.evaluate_model``: the same seeded episodes as the distillation's evaluation)
and the outcomes in ``BetaScheduleCallback``'s window for that level (``model.iobc_beta_state``), so a level that
comes and goes between updates can be told from one the clock saw fail (docs/results.md, issue #22 §3).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import zipfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import distill  # the evaluation of the distillation itself


def window(zip_path: Path, level: int) -> list[float]:
    """The adaptive clock's outcome window of ``level`` saved in a model zip (empty without one)."""
    with zipfile.ZipFile(zip_path) as archive:
        data = json.loads(archive.read("data"))
    state = data.get("iobc_beta_state") or {}
    return list((state.get("windows") or {}).get(str(level), []))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out", type=Path, help="the distillation's --out folder")
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--level", type=int, required=True)
    parser.add_argument("--episodes", type=int, default=100)
    args = parser.parse_args(argv)
    folder = args.out / "distilled" / f"seed{args.seed}_checkpoints"
    found = sorted(folder.glob(f"seed{args.seed}_*_steps.zip"), key=lambda p: int(re.findall(r"_(\d+)_steps", p.name)[0]))
    final = args.out / "distilled" / f"seed{args.seed}.zip"
    if not found:
        raise SystemExit(f"no checkpoints in {folder}: run experiments/distill.py with --checkpoint-every")
    rows = [f"| checkpoint | level-{args.level} win rate (sampled, {args.episodes} episodes) | mean length | "
            f"the clock's level-{args.level} window: outcomes, wins |", "|---|---:|---:|---|"]  # fmt: skip
    for path in [*found, *([final] if final.exists() else [])]:
        result = distill.evaluate_model(str(path), args.level, args.episodes, False)
        held = window(path, args.level)
        rows.append(f"| {path.name} | {result['win_rate']:.2f} | {result['mean_length']:.1f} | "
                    f"{len(held)}, {int(sum(held))} |")  # fmt: skip
        print(rows[-1], flush=True)
    (args.out / f"checkpoints_seed{args.seed}_level{args.level}.md").write_text("\n".join(rows) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
