#!/usr/bin/env bash
# The full-budget comparison behind docs/results.md (resumable: rerun the same command to continue).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
$PY -m sb3_iobc.compare --timesteps 80000 --seeds 0 1 2 --workers 2 --out experiments/out/main
$PY -m sb3_iobc.compare --timesteps 20000 --seeds 0 1 2 --workers 2 --variants decay_short decay_long beta_high beta_low \
  --out experiments/out/ablations
$PY -m sb3_iobc.compare --timesteps 40000 --seeds 0 1 2 --workers 2 --variants iobc_repeating --out experiments/out/repeating
