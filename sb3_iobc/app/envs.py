"""Env packages: the modules that register Gymnasium envs, imported by the application only (never by the library).

Installed packages declare theirs as an entry point (this project declares ``relegsim_env``)::

    [options.entry_points]
    sb3_iobc.env_packages =
        mypkg = mypkg

and ``--env-package mypkg`` (like rl-zoo's ``--gym-packages``) imports one more for a single command. An env
package's classes are also trusted by the config allow-list (:func:`sb3_iobc.app.zoo.trusted_modules`).
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from importlib.metadata import entry_points

from sb3_iobc.app.zoo import ENV_PACKAGES_GROUP, ConfigError, trust_modules


def import_env_packages(extra: Sequence[str] = ()) -> list[str]:
    """Import the ``sb3_iobc.env_packages`` entry points and ``extra``; ``extra`` is trusted like them.

    :param extra: more module names (``--env-package``)
    :return: the modules imported, in order
    """
    names = [ep.value.partition(":")[0] for ep in entry_points(group=ENV_PACKAGES_GROUP)]
    trust_modules(*extra)
    imported = []
    for name in dict.fromkeys([*names, *extra]):
        try:
            importlib.import_module(name)
        except ImportError as exc:
            raise ConfigError(f"cannot import env package {name!r}: {exc}") from exc
        imported.append(name)
    return imported
