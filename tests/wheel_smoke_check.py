"""After ``make wheel-smoke``'s training run: the run folder holds a model and TensorBoard events with IOBC scalars.

    python tests/wheel_smoke_check.py RUN_FOLDER

Run with the wheel's venv (it needs only tensorboard, a dependency of the package).
"""

from __future__ import annotations

import sys
from pathlib import Path

from tensorboard.backend.event_processing.event_file_loader import EventFileLoader


def main(folder: str) -> int:
    run = Path(folder)
    models = sorted(run.glob("logs/iobc_ppo_lstm/*/*.zip"))
    events = sorted(run.glob("runs/**/events.out.tfevents*"))
    tags = {value.tag for path in events for event in EventFileLoader(str(path)).Load() for value in event.summary.value}
    missing = [prefix for prefix in ("iobc/", "curriculum/") if not any(tag.startswith(prefix) for tag in tags)]
    if not models or not events or missing:
        print(f"wheel smoke: models {models}, {len(events)} event files, missing tag families {missing}", file=sys.stderr)
        return 1
    print(f"wheel smoke: {models[0]} saved; {len(tags)} TensorBoard tags incl. {sorted(t for t in tags if '/' in t)[:4]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1]))
