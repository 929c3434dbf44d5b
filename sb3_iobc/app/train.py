"""``python -m sb3_iobc.train``: rl_zoo3's train, with ``iobc_ppo_lstm`` registered and configs checked first.

    python -m sb3_iobc.train --algo iobc_ppo_lstm --env ReLeGSim-Small-v0 [--conf-file zoo_configs/iobc_ppo_lstm.yml]

Every rl_zoo3 option works (``-i`` resume, ``-optimize``, ``--eval-freq``, ``--save-freq`` ...). Without
``--conf-file`` the algorithm's file in ``zoo_configs/`` is used. Plain ``python -m rl_zoo3.train`` cannot see
``iobc_ppo_lstm``: rl_zoo3 only knows the algorithms in its own ``ALGOS`` table.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from sb3_iobc.app.zoo import ConfigError, default_config_file, load_config, register_with_rl_zoo


def zoo_argv(argv: Sequence[str]) -> list[str]:
    """Fill in our defaults (algorithm, config file) and check the config before rl_zoo3 builds anything."""
    argv = list(argv)
    probe = argparse.ArgumentParser(add_help=False)
    probe.add_argument("--algo", default=None)
    probe.add_argument("--env", default="ReLeGSim-Small-v0")
    probe.add_argument("-conf", "--conf-file", default=None)
    probe.add_argument("--hyperparams", nargs="+", default=None)
    known, _ = probe.parse_known_args(argv)
    if known.algo is None:
        argv = ["--algo", "iobc_ppo_lstm", *argv]
        known.algo = "iobc_ppo_lstm"
    if "--env" not in argv:
        argv += ["--env", known.env]
    if known.conf_file is None:
        known.conf_file = str(default_config_file(known.algo))
        argv += ["--conf-file", known.conf_file]
    if known.conf_file.endswith((".yml", ".yaml")):
        load_config(known.conf_file, known.env, known.algo)
    return argv


def main(argv: Sequence[str] | None = None) -> int:
    register_with_rl_zoo()
    import rl_zoo3.train

    try:
        args = zoo_argv(sys.argv[1:] if argv is None else argv)
    except ConfigError as exc:
        print(f"sb3_iobc.train: error: {exc}", file=sys.stderr)
        return 2
    sys.argv = ["python -m sb3_iobc.train", *args]
    try:
        rl_zoo3.train.train()
    except ConfigError as exc:
        print(f"sb3_iobc.train: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
