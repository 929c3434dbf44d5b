"""ReLeGSim-like battalion ground-combat simulation with a token command language, as Gymnasium envs.

Importing this package registers ``ReLeGSim-v0`` and its variants (see :func:`relegsim_env.registration.env_ids`).
Every input the package refuses raises a :class:`ReLeGSimError` (see :mod:`relegsim_env.errors`).
"""

from relegsim_env.core.levels import LEVELS, NUM_LEVELS, Level, get_level
from relegsim_env.env import IMAGE_CHANNELS, ReLeGSimEnv
from relegsim_env.errors import ActionError, ReLeGSimError, ReLeGSimTypeError, TerrainError
from relegsim_env.language import Language, TokenActionSpace, TokenGrammar
from relegsim_env.registration import env_ids, register_envs
from relegsim_env.version import __version__

register_envs()

__all__ = [
    "IMAGE_CHANNELS",
    "LEVELS",
    "NUM_LEVELS",
    "ActionError",
    "Language",
    "Level",
    "ReLeGSimEnv",
    "ReLeGSimError",
    "ReLeGSimTypeError",
    "TerrainError",
    "TokenActionSpace",
    "TokenGrammar",
    "__version__",
    "env_ids",
    "get_level",
    "register_envs",
]
