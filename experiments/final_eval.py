"""The final policies of a compare folder, each played on fixed levels for many episodes (issue #21 §1's keep bar).

The keep bar compares each arm's final level-3 win rate with the baseline's, seed by seed. In the compare records
that rate is the curriculum's window at the end of the run: 20-50 episodes (a standard error of about 0.06 at 0.8,
fewer episodes where a promotion restarted the window), while the differences it must tell apart are a few
hundredths. Here each model that ``sb3-iobc compare --save-models`` kept is played on each asked level for
``--episodes`` episodes, sampling its actions as in training (``--deterministic`` plays greedily), and the counts go
to ``<folder>/final_eval/<stem>.json`` (its own folder: the run globs of compare and the experiment scripts never see
it), where ``experiments/report.py --level3`` reads them. Every model plays the same seeded episode stream
(``--seed``). A model already measured with the same settings is skipped, unless its zip changed since (the file
records its SHA-256); a measurement with other settings replaces the file.

``--level-guide K`` plays instead the model's frozen copy of its policy that guided level K (``set_level_guide``,
``CurriculumCallback(self_guide_levels=[K])``: the policy at the pass), into ``<folder>/final_eval_level_guide_K/``
(report.py reads only ``final_eval/``): what the consolidation guide itself wins, beside what the final policy kept.
``--tag NAME`` writes into ``<folder>_NAME`` instead (e.g. ``final_eval_level_guide_3_greedy/``), so that a measurement
with other settings sits beside the first instead of replacing it.

python experiments/final_eval.py experiments/out/start3_160k_models --levels 3 --episodes 400 --workers 2
python experiments/final_eval.py experiments/out/start3_160k_self --levels 3 --episodes 400 --level-guide 3
python experiments/final_eval.py experiments/out/start3_160k_self --levels 3 --level-guide 3 --deterministic --tag greedy
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from sb3_iobc.app.compare.summary import run_records


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    settings = {"levels": args.levels, "episodes": args.episodes, "stochastic": not args.deterministic, "seed": args.seed}
    settings = settings if args.level_guide is None else {**settings, "level_guide": args.level_guide}
    return settings if args.tag is None else {**settings, "tag": args.tag}


def eval_path(model: Path, level_guide: int | None = None, tag: str | None = None) -> Path:
    """``<folder>/final_eval/<stem>.json`` for ``<folder>/<stem>.zip`` (its level-K copy: ``final_eval_level_guide_K``;
    with a tag, ``_<tag>`` appended to the folder's name)."""
    folder = "final_eval" if level_guide is None else f"final_eval_level_guide_{level_guide}"
    return model.parent / (folder if tag is None else f"{folder}_{tag}") / f"{model.stem}.json"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _done(model: Path, settings: dict[str, Any]) -> bool:
    try:
        recorded = json.loads(eval_path(model, settings.get("level_guide"), settings.get("tag")).read_text())
    except (OSError, ValueError):
        return False
    same = isinstance(recorded, dict) and {k: recorded.get(k) for k in settings} == settings
    return same and recorded.get("model_sha256") == _sha256(model)


def evaluate_one(model_path: str, env_id: str, settings: dict[str, Any], env_packages: tuple[str, ...]) -> str:
    """Play one saved model on each level; write its counts. :return: a one-line report"""
    import importlib

    import torch as th

    from sb3_iobc import safe_load
    from sb3_iobc.app.cli import evaluate_model, make_env
    from sb3_iobc.app.compare.files import write_text

    for package in env_packages:  # registers its envs in this worker process
        importlib.import_module(package)
    th.set_num_threads(1)
    path = Path(model_path)
    model: Any = safe_load(path, env=make_env(env_id, {}))
    level_guide = settings.get("level_guide")
    if level_guide is not None:  # the copy's weights into the policy: the same acting code plays it
        copies = getattr(model, "level_guide_policies", {})
        if str(level_guide) not in copies:
            raise SystemExit(f"{path.name}: no copy of the policy guides level {level_guide} (it has {sorted(copies)})")
        model.policy.load_state_dict(copies[str(level_guide)].state_dict())
    model.set_random_seed(settings["seed"])  # the sampled actions too are the same stream on every rerun
    rows = evaluate_model(model, env_id, {}, settings["levels"], settings["episodes"], not settings["stochastic"],
                          settings["seed"])  # fmt: skip
    levels = {}
    for row in rows:
        if row["win_rate"] is None:
            raise SystemExit(f"{env_id}: its episodes report no is_success; there is no win rate to measure")
        # the episodes that reported an outcome (a time limit's truncation reports none, and is not counted)
        levels[str(row["level"])] = {"episodes": row["outcomes"], "wins": row["wins"], "win_rate": row["win_rate"],
                                     "mean_length": row["mean_length"]}  # fmt: skip
    record = {**settings, "env_id": env_id, "model": path.name, "model_sha256": _sha256(path), "results": levels}
    out = eval_path(path, level_guide, settings.get("tag"))
    out.parent.mkdir(exist_ok=True)
    write_text(out, json.dumps(record))
    return f"{path.name}: " + ", ".join(f"level {k} {v['wins']}/{v['episodes']}" for k, v in levels.items())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="a compare folder whose runs kept their models (--save-models)")
    parser.add_argument("--levels", type=int, nargs="+", default=[3])
    parser.add_argument("--episodes", type=int, default=400)
    parser.add_argument("--deterministic", action="store_true", help="play greedily (default: sample, as in training)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the episode stream and of the sampled actions")
    parser.add_argument("--level-guide", type=int, default=None, metavar="K",
                        help="play the model's copy of its policy that guides level K instead of the policy")  # fmt: skip
    parser.add_argument("--tag", default=None, help="write into <the folder>_TAG (letters, digits, _ and -)")
    parser.add_argument("--workers", type=int, default=max(1, min(2, os.cpu_count() or 1)))
    parser.add_argument("--env-package", action="append", default=["relegsim_env"],
                        help="import this package first (registers its envs; relegsim_env always)")  # fmt: skip
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.workers < 1 or any(level < 1 for level in args.levels):
        parser.error("--episodes, --workers and --levels must be at least 1")
    if args.tag is not None and (not re.fullmatch(r"[A-Za-z0-9_-]+", args.tag) or args.tag.startswith("level_guide")):
        parser.error(f"--tag must be letters, digits, _ and - (it names a folder), not level_guide..., got {args.tag!r}")
    settings = _settings(args)
    jobs = []
    for record in run_records(args.folder):
        model = record.with_suffix(".zip")
        if not model.exists():
            print(f"{record.name}: no model beside it (run compare with --save-models); skipped", file=sys.stderr)
            continue
        env_id = json.loads(record.read_text())["env_id"]
        if _done(model, settings):
            print(f"{model.name}: measured already")
            continue
        jobs.append((str(model), env_id, settings, tuple(args.env_package)))
    if not jobs:
        return 0
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for line in pool.map(evaluate_one, *zip(*jobs, strict=True)):
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
