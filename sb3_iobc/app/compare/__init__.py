"""``sb3-iobc compare``: IOBC vs the unguided baseline (and the paper's ablations) over seeds: runs, a tidy table, plots.

    sb3-iobc compare --timesteps 40000 --seeds 0 1 2 --workers 2 --out experiments/out
    python -m sb3_iobc.app.compare ...   # the same command

Every run takes its hyperparameters from the zoo configs (``iobc_ppo_lstm.yml`` / ``ppo_lstm.yml``), built the way
``sb3-iobc train`` builds them, and applies only the variant's overrides (and ``--hyperparams`` / ``--policy-kwargs``).
Runs are resumable: a finished run is skipped, an interrupted one restarts from its last good checkpoint, even after a
kill in the middle of a write. The CPU scale is stated in the summary: β decays are fractions of the run's budget,
keeping the paper's ratios (Fig. 5: 100 M vs 300 M decay steps → 1 : 3; Fig. 6: β = 1 vs β = 4 with the same decay).

One module per job: :mod:`.variants` (the arms), :mod:`.runner` (building and running one run, checkpoints,
resume), :mod:`.summary` (table and ``summary.json``), :mod:`.plots` (figures), :mod:`.files` (atomic writes).
Exit codes: 0 success, 1 a run failed (the others still run and are summarized), 2 bad arguments or configuration.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import sys
import traceback
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from sb3_iobc.app.compare.runner import CheckpointWarning, RunSpec, build, hyperparameters, run_one
from sb3_iobc.app.compare.summary import summarize
from sb3_iobc.app.compare.variants import ABLATIONS, MAIN, VARIANTS, Variant
from sb3_iobc.app.zoo import ConfigError

__all__ = ["CheckpointWarning", "RunSpec", "Variant", "build", "main", "run_one", "summarize"]


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


def _override(text: str) -> tuple[str, Any]:
    """``key:value`` as rl-zoo's ``--hyperparams`` takes it; the value is a Python literal or else a plain string.

    rl-zoo ``eval``s the value; a literal is what configs need (numbers, booleans, lists, mappings) and runs nothing.
    """
    key, sep, value = text.partition(":")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected key:value, got {text!r}")
    try:
        return key, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return key, value  # a name (a policy, 'lin_1e-3'): checked like the config's own strings


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-iobc compare", description="IOBC vs baseline (and ablations) over seeds")
    parser.add_argument("--env", default="ReLeGSim-Small-v0", help="env id with entries in both zoo configs")
    parser.add_argument("--timesteps", type=_positive_int, default=40_000, help="env steps per run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--variants", nargs="+", default=[v.name for v in MAIN], choices=sorted(VARIANTS))
    parser.add_argument("--ablations", action="store_true", help="also run the decay-length and β ablations")
    parser.add_argument("--workers", type=_positive_int, default=max(1, min(2, os.cpu_count() or 1)),
                        help="parallel processes")  # fmt: skip
    parser.add_argument("--out", default="experiments/out", help="folder for runs, table and plots")
    parser.add_argument("--checkpoint-every", type=_positive_int, default=10_000,
                        help="env steps between checkpoints (taken at the next rollout boundary)")  # fmt: skip
    parser.add_argument("--summary-only", action="store_true", help="only rebuild the table and plots")
    parser.add_argument("--policy-kwargs", default="{}", metavar="JSON",
                        help='merged into every run\'s policy_kwargs, e.g. \'{"spatial_head": false}\'')  # fmt: skip
    parser.add_argument("--hyperparams", type=_override, nargs="+", default=[], metavar="KEY:VALUE",
                        help="override hyperparameters of every run, as in train, e.g. n_envs:2 n_steps:32")  # fmt: skip
    parser.add_argument("--env-package", action="append", default=[], help="import this package first (registers its envs)")
    parser.add_argument("--trust-module", action="append", default=[], help="let configs name classes of this module")
    return parser


def _run_all(specs: Sequence[RunSpec], workers: int) -> list[str]:
    """Run every spec (skipping finished ones); a failing run is reported and the others go on.

    :return: the stems of the runs that failed
    """
    failed = []

    def report(spec: RunSpec, exc: BaseException) -> None:
        traceback.print_exception(exc)
        print(f"{spec.stem}: failed: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        failed.append(spec.stem)

    if workers == 1:
        for spec in specs:
            try:
                print(run_one(spec), flush=True)
            except Exception as exc:
                report(spec, exc)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(run_one, spec): spec for spec in specs}
            for future in as_completed(futures):
                try:
                    print(future.result(), flush=True)
                except Exception as exc:
                    report(futures[future], exc)
    return failed


def main(argv: Sequence[str] | None = None) -> int:
    """``sb3-iobc compare`` (``argv``: the arguments after ``compare``; None: ``sys.argv``); returns the exit code."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        policy_kwargs = json.loads(args.policy_kwargs)
    except json.JSONDecodeError as err:
        parser.error(f"--policy-kwargs is not JSON: {err}")
    if not isinstance(policy_kwargs, dict):
        parser.error(f"--policy-kwargs must be a JSON object, got {args.policy_kwargs!r}")
    variants = list(dict.fromkeys([*args.variants, *([v.name for v in ABLATIONS] if args.ablations else [])]))
    extra = dict(args.hyperparams)
    specs = [
        RunSpec(v, s, args.timesteps, args.env, args.out, args.checkpoint_every, extra=extra, policy_kwargs=policy_kwargs,
                env_packages=tuple(args.env_package), trusted_modules=tuple(args.trust_module))
        for v in variants
        for s in args.seeds
    ]  # fmt: skip
    failed: list[str] = []
    if not args.summary_only:
        try:
            for spec in specs:  # fail fast on a bad config or override, before starting any run
                hyperparameters(spec)
        except ConfigError as exc:
            print(f"sb3-iobc compare: error: {exc}", file=sys.stderr)
            return 2
        failed = _run_all(specs, args.workers)
    try:
        summary = summarize(args.out)
    except FileNotFoundError as exc:
        print(f"sb3-iobc compare: error: {exc}", file=sys.stderr)
        return 1
    print(json.dumps({k: {"final_max_level": v["final_max_level"], "reached_at_4": v["reached_at"]["4"]}
                      for k, v in summary["variants"].items()}, indent=1))  # fmt: skip
    if failed:
        print(f"sb3-iobc compare: {len(failed)} run(s) failed: {' '.join(failed)}", file=sys.stderr)
        return 1
    return 0
