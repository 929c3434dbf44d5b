"""``python -m sb3_iobc.app.compare`` is ``sb3-iobc compare``."""

from sb3_iobc.app.compare import main

raise SystemExit(main())
