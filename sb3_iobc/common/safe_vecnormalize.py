"""Loading ``VecNormalize`` statistics (rl-zoo's ``vecnormalize.pkl``) without running code from the file.

SB3's ``VecNormalize.load`` is ``pickle.load``: a crafted ``vecnormalize.pkl`` beside a model runs whatever it likes
when ``enjoy`` or ``train -i`` loads it. :func:`safe_load_vecnormalize` reads the same file with an unpickler that
resolves only an allow-list of names (:data:`ALLOWED_GLOBALS`): numpy's array, dtype and scalar reconstructors, and
stand-ins for ``VecNormalize`` and ``RunningMeanStd`` that only record the state the file gives them. A name of any
other class of an already imported module (the recorded spaces, their random generators) also gets an inert
stand-in, so no code of that class runs. Any other name (``os.system``, ``builtins.eval``, a module not imported)
is refused with :class:`~sb3_iobc.common.safe_load.UnsafeCheckpointError` naming it, before anything is called.

From the recorded state it then builds a **new** ``VecNormalize`` around ``venv`` with the recorded settings
(``training``, ``norm_obs``, ``norm_reward``, ``clip_obs``, ``clip_reward``, ``gamma``, ``epsilon``,
``norm_obs_keys``) and copies in the running statistics (``mean``, ``var``, ``count`` of ``obs_rms``, per key for
Dict observations, and of ``ret_rms``), each checked against the shapes ``venv`` implies: a file for another env is a
:class:`~sb3_iobc.common.safe_load.CheckpointError` naming the key and both shapes. Nothing else in the file is
used (the recorded spaces are ignored: ``venv``'s are the truth, as in SB3's ``set_venv``).

``sb3_iobc.app`` uses it wherever rl_zoo3 would call ``VecNormalize.load`` (``enjoy``, ``train -i``), unless
``--unsafe-load``.
"""

from __future__ import annotations

import importlib
import io
import math
import os
import pickle
import sys
from typing import Any

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from sb3_iobc.common.safe_load import UNSAFE_HINT, CheckpointError, UnsafeCheckpointError

MAX_FILE_BYTES = 64 * 1024 * 1024  # statistics are kilobytes; a larger file is not one


class _Recorded:
    """Stands in for an allowed class in the file: remembers the state the pickle builds it with, runs nothing."""

    kind = "object"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args = args
        self.state: Any = None

    def __setstate__(self, state: Any) -> None:
        self.state = state


class _VecNormalizeState(_Recorded):
    kind = "VecNormalize"


class _RunningMeanStdState(_Recorded):
    kind = "RunningMeanStd"


def _reconstructor(cls: Any, base: Any, state: Any) -> Any:
    """``copyreg._reconstructor`` (protocols 0 and 1) for the stand-ins only."""
    if not (isinstance(cls, type) and issubclass(cls, _Recorded)):
        raise UnsafeCheckpointError(f"copyreg._reconstructor of {cls!r}: not an allowed class")
    return cls()


def _numpy(submodule: str, name: str) -> Any:
    """numpy's own function (``numpy._core`` since numpy 2, ``numpy.core`` before), for files of either version."""
    for package in ("numpy._core", "numpy.core"):
        try:
            return getattr(importlib.import_module(f"{package}.{submodule}"), name)
        except (ImportError, AttributeError):
            continue
    raise ImportError(f"numpy has no {submodule}.{name}")


ALLOWED_GLOBALS: dict[tuple[str, str], Any] = {
    ("numpy", "dtype"): np.dtype,
    ("numpy", "ndarray"): np.ndarray,
    **{
        (f"{core}.{sub}", name): _numpy(sub, name)
        for core in ("numpy.core", "numpy._core")
        for sub, name in (("multiarray", "_reconstruct"), ("multiarray", "scalar"), ("numeric", "_frombuffer"))
    },
    ("copyreg", "_reconstructor"): _reconstructor,
    ("builtins", "object"): object,
    ("collections", "OrderedDict"): dict,
    ("stable_baselines3.common.vec_env.vec_normalize", "VecNormalize"): _VecNormalizeState,
    ("stable_baselines3.common.running_mean_std", "RunningMeanStd"): _RunningMeanStdState,
    # A seeded space's generator, as numpy pickles it: recorded by the stand-in, never built.
    **{("numpy.random._pickle", f): _Recorded for f in ("__generator_ctor", "__bit_generator_ctor", "__randomstate_ctor")},
    ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"): _Recorded,
}
"""``(module, name)`` → what the unpickler gives for it. Any other name that is a class of an already imported module
(a gymnasium space, an env's own space, a space's random generator) gets an inert :class:`_Recorded` stand-in;
anything else (a function, a module not imported) is refused."""


def _imported_class(module: str, name: str) -> type | None:
    """The class ``module.name`` if ``module`` is already imported (nothing is imported here), else ``None``."""
    obj: Any = sys.modules.get(module)
    for part in name.split("."):
        obj = getattr(obj, part, None)
    return obj if isinstance(obj, type) else None


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BytesIO, where: str) -> None:
        super().__init__(file)
        self.where = where

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in ALLOWED_GLOBALS:
            return ALLOWED_GLOBALS[(module, name)]
        if _imported_class(module, name) is not None:
            return _Recorded  # e.g. the recorded spaces: their state is kept, never used, no code of theirs runs
        raise UnsafeCheckpointError(
            f"{self.where}: refers to {module}.{name}, which is not part of VecNormalize statistics; nothing was "
            f"run. {UNSAFE_HINT}"
        )

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafeCheckpointError(f"{self.where}: holds a persistent reference ({pid!r}); not VecNormalize statistics")


def _state(obj: Any, kind: type[_Recorded], where: str, name: str) -> dict[str, Any]:
    if not isinstance(obj, kind) or not isinstance(obj.state, dict):
        raise CheckpointError(f"{where}: {name} is not a recorded {kind.kind} (got {type(obj).__name__})")
    return obj.state


def _number(state: dict[str, Any], key: str, where: str) -> float:
    value = state.get(key)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise CheckpointError(f"{where}: {key} must be a finite number, got {value!r}")
    return float(value)


def _flag(state: dict[str, Any], key: str, where: str) -> bool:
    value = state.get(key)
    if isinstance(value, np.bool_):
        value = bool(value)
    if not isinstance(value, bool):
        raise CheckpointError(f"{where}: {key} must be a bool, got {value!r}")
    return value


def _copy_rms(recorded: Any, target: RunningMeanStd, where: str, name: str) -> None:
    state = _state(recorded, _RunningMeanStdState, where, name)
    for field in ("mean", "var"):
        value = state.get(field)
        if isinstance(value, float | np.floating):  # a scalar statistic (ret_rms) may be a plain float
            value = np.asarray(value, dtype=np.float64)
        if not isinstance(value, np.ndarray) or value.dtype.kind != "f":
            raise CheckpointError(f"{where}: {name}.{field} must be a float array, got {type(value).__name__}")
        if value.shape != target.mean.shape:
            raise CheckpointError(
                f"{where}: {name}.{field} has shape {value.shape}, the env's observations need {target.mean.shape} "
                "(statistics of another env?)"
            )
        if not np.isfinite(value).all() or (field == "var" and (value < 0).any()):
            raise CheckpointError(f"{where}: {name}.{field} holds non-finite{' or negative' if field == 'var' else ''} values")
        setattr(target, field, value.astype(np.float64))
    count = _number(state, "count", where)
    if count < 0:
        raise CheckpointError(f"{where}: {name}.count must be >= 0, got {count}")
    target.count = count


def safe_load_vecnormalize(load_path: str | os.PathLike[str], venv: VecEnv) -> VecNormalize:
    """A ``VecNormalize`` around ``venv`` with the settings and statistics of ``load_path`` (SB3's
    ``VecNormalize.save`` / rl-zoo's ``vecnormalize.pkl``), read without running code from the file.

    :raises UnsafeCheckpointError: the file names anything outside :data:`ALLOWED_GLOBALS`
    :raises CheckpointError: a missing, truncated or corrupt file, or statistics that do not fit ``venv``
    """
    where = os.fspath(load_path)
    try:
        size = os.path.getsize(where)
        if size > MAX_FILE_BYTES:
            raise CheckpointError(f"{where}: {size} bytes, too large for VecNormalize statistics")
        with open(where, "rb") as f:
            raw = f.read()
    except OSError as exc:
        raise CheckpointError(f"{where}: cannot read VecNormalize statistics ({exc})") from exc
    try:
        loaded = _RestrictedUnpickler(io.BytesIO(raw), where).load()
    except CheckpointError:
        raise
    except Exception as exc:  # a truncated or corrupt pickle: EOFError, UnpicklingError, ValueError, ...
        raise CheckpointError(f"{where}: not a readable VecNormalize file ({type(exc).__name__}: {exc})") from exc
    state = _state(loaded, _VecNormalizeState, where, "the file's object")
    keys = state.get("norm_obs_keys")
    if keys is not None and not (isinstance(keys, list) and all(isinstance(k, str) for k in keys)):
        raise CheckpointError(f"{where}: norm_obs_keys must be a list of strings or None, got {keys!r}")
    norm_obs = _flag(state, "norm_obs", where)
    try:
        vec_normalize = VecNormalize(
            venv,
            training=_flag(state, "training", where),
            norm_obs=norm_obs,
            norm_reward=_flag(state, "norm_reward", where),
            clip_obs=_number(state, "clip_obs", where),
            clip_reward=_number(state, "clip_reward", where),
            gamma=_number(state, "gamma", where),
            epsilon=_number(state, "epsilon", where),
            norm_obs_keys=keys if norm_obs else None,
        )
    except (ValueError, AssertionError, KeyError) as exc:
        raise CheckpointError(f"{where}: its settings do not fit the env ({type(exc).__name__}: {exc})") from exc
    if norm_obs:
        recorded = state.get("obs_rms")
        if isinstance(vec_normalize.obs_rms, dict):
            if not isinstance(recorded, dict) or sorted(recorded) != sorted(vec_normalize.obs_rms):
                have = sorted(recorded) if isinstance(recorded, dict) else type(recorded).__name__
                raise CheckpointError(f"{where}: obs_rms has keys {have}, the env normalizes {sorted(vec_normalize.obs_rms)}")
            for key, target in vec_normalize.obs_rms.items():
                _copy_rms(recorded[key], target, where, f"obs_rms[{key!r}]")
        else:
            _copy_rms(recorded, vec_normalize.obs_rms, where, "obs_rms")
    _copy_rms(state.get("ret_rms"), vec_normalize.ret_rms, where, "ret_rms")
    return vec_normalize
