"""``python -m sb3_iobc.train``: an alias of :mod:`sb3_iobc.app.train` (rl-zoo's train with our algorithms)."""

from sb3_iobc.app.train import main

if __name__ == "__main__":
    raise SystemExit(main())
