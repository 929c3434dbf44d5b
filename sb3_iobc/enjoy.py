"""``python -m sb3_iobc.enjoy``: an alias of :mod:`sb3_iobc.app.enjoy` (rl-zoo's enjoy, saved configs read safely)."""

from sb3_iobc.app.enjoy import main

if __name__ == "__main__":
    raise SystemExit(main())
