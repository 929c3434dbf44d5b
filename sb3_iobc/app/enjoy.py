"""``python -m sb3_iobc.enjoy``: rl_zoo3's enjoy, with ``iobc_ppo_lstm`` registered and saved configs read safely.

    python -m sb3_iobc.enjoy --algo iobc_ppo_lstm --env ReLeGSim-Small-v0 -f logs --no-render -n 500

rl_zoo3 reads a run's saved ``config.yml`` with ``yaml.UnsafeLoader``; here it is read with a safe loader that
only understands the ``OrderedDict`` tag rl_zoo3 writes.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from sb3_iobc.app.zoo import register_with_rl_zoo


def main(argv: Sequence[str] | None = None) -> int:
    register_with_rl_zoo()
    import rl_zoo3.enjoy

    args = list(sys.argv[1:] if argv is None else argv)
    if "--algo" not in args:
        args = ["--algo", "iobc_ppo_lstm", *args]
    sys.argv = ["python -m sb3_iobc.enjoy", *args]
    rl_zoo3.enjoy.enjoy()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
