"""``sb3-iobc compare``: IOBC vs the unguided baseline (and the paper's ablations) over seeds."""

from sb3_iobc.app.compare.runner import RunSpec, Variant, build, main, run_one, summarize

__all__ = ["RunSpec", "Variant", "build", "main", "run_one", "summarize"]
