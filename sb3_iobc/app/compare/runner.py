"""One run of ``sb3-iobc compare``: its spec, its model (built the way ``sb3-iobc train`` builds one), checkpoints, resume.

**Building.** A run's hyperparameters are its zoo entry plus the run's overrides, checked together by
:func:`sb3_iobc.app.zoo.check_hyperparams`; then rl-zoo's own ExperimentManager preprocessing (the code ``sb3-iobc
train`` runs) turns them into the algorithm's arguments and its env, so every zoo key means what it means in train:
``normalize`` (VecNormalize, with the algorithm's γ), ``env_wrapper`` and ``vec_env_wrapper`` (allow-listed classes,
resolved by :func:`sb3_iobc.app.zoo.resolve_name`), ``frame_stack`` (VecFrameStack), ``monitor_kwargs`` (the Monitor's
arguments), ``env_kwargs`` and ``lin_<x>`` schedules. A value compare cannot honour is a :class:`ConfigError` naming
the key. Differences from train, on purpose: the budget is the run's ``timesteps`` (the config's ``n_timesteps`` is
replaced, as train's ``-n`` does), the β decay is the variant's share of it, the DashboardCallback is left out (images
are for people; the comparison records numbers), and no log folder, Monitor file, evaluation or final model is written.

**Nothing lost.** One ``learn()`` per run (so schedules span the whole budget); every ``checkpoint_every`` env steps,
at the next rollout boundary (after the update, so weights and rows agree), the run writes ``<stem>.ckpt.zip``: SB3's
model zip plus, inside the same zip, the rows recorded so far, the step count they end at and the VecNormalize
statistics. It is one file written atomically (:mod:`sb3_iobc.app.compare.files`), so rows can never be a checkpoint
behind or ahead of the weights, and the one before it is kept as ``<stem>.ckpt.prev.zip``. On resume the newest
usable checkpoint wins: a damaged one is reported (:class:`CheckpointWarning`), removed, and the previous one is used;
with neither the run starts over. Loading goes through :func:`sb3_iobc.common.safe_load.safe_load` and the extra
members are plain JSON, so nothing in a checkpoint is unpickled. The finished run is ``<stem>.json`` (atomic too);
its checkpoints are then removed. A run that records no rollout writes no result file.
"""

from __future__ import annotations

import argparse
import inspect
import itertools
import json
import time
import warnings
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from sb3_iobc.app.compare.files import atomic_file, temporary_path, write_text
from sb3_iobc.app.compare.variants import VARIANTS
from sb3_iobc.app.envs import import_env_packages
from sb3_iobc.app.zoo import (
    ALGO_NAMES,
    CheckedExperimentManager,
    ConfigError,
    check_hyperparams,
    class_entries,
    decay_steps,
    default_config_file,
    load_config,
    resolve_name,
    trust_modules,
)
from sb3_iobc.common.safe_load import CheckpointError, safe_load

STATE_MEMBER = "sb3_iobc_compare/state.json"
"""The checkpoint zip's member with the rows so far (SB3's loader ignores members that are not ``data``/``*.pth``)."""
VECNORMALIZE_MEMBER = "sb3_iobc_compare/vecnormalize.json"
"""The member with the VecNormalize statistics, as plain JSON: resuming must not unpickle anything from the file."""


class CheckpointWarning(UserWarning):
    """A checkpoint or result file that could not be used (torn by a kill, truncated, inconsistent) was removed."""


@dataclass
class RunSpec:
    """One run: an arm, a seed and a budget.

    :param variant: a name of :data:`sb3_iobc.app.compare.variants.VARIANTS`
    :param seed: seed of the env and the algorithm
    :param timesteps: env steps of the run (replaces the config's ``n_timesteps``)
    :param env_id: env id with an entry (or a ``default``) in the algorithm's zoo config
    :param out: output folder
    :param checkpoint_every: env steps between checkpoints, taken at the next rollout boundary; at least 1
    :param extra: hyperparameter overrides applied over the zoo entry, like train's ``--hyperparams``
    :param policy_kwargs: merged into the config's ``policy_kwargs`` (the config's other entries are kept)
    :param config: the zoo YAML to read (None: the algorithm's shipped file)
    :param env_packages: modules to import so that they register their envs (train's ``--env-package``)
    :param trusted_modules: modules whose classes the config may name (train's ``--trust-module``)
    :param initial_levels: levels unlocked at the start, over the config's ``CurriculumCallback`` (None: the
        config's; the paper starts with 3, the CPU config with 1)
    :param save_model: also keep the trained model, ``<stem>.zip`` beside the result (for ``sb3-iobc evaluate``)
    """

    variant: str
    seed: int
    timesteps: int
    env_id: str
    out: str
    checkpoint_every: int = 10_000
    extra: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    config: str | None = None
    env_packages: tuple[str, ...] = ()
    trusted_modules: tuple[str, ...] = ()
    initial_levels: int | None = None
    save_model: bool = False

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; choose from {sorted(VARIANTS)}")
        if self.timesteps < 1:
            raise ValueError(f"timesteps must be at least 1, got {self.timesteps}")
        # Below 1, earlier versions looped on learn(0) forever (and a kill left a 0-byte checkpoint behind).
        if self.checkpoint_every < 1:
            raise ValueError(f"checkpoint_every must be at least 1 env step, got {self.checkpoint_every}")
        if self.initial_levels is not None and self.initial_levels < 1:
            raise ValueError(f"initial_levels must be at least 1, got {self.initial_levels}")

    @property
    def stem(self) -> str:
        # A start other than the config's is part of the name: a resume or a "done already" never mixes two starts.
        start = "" if self.initial_levels is None else f"_start{self.initial_levels}"
        return f"{self.variant}_s{self.seed}{start}"


@dataclass(frozen=True)
class RunFiles:
    """The files of one run inside the output folder.

    :param out: the output folder
    :param stem: ``<variant>_s<seed>``
    """

    out: Path
    stem: str

    @property
    def result(self) -> Path:
        return self.out / f"{self.stem}.json"

    @property
    def model(self) -> Path:
        """The trained model, kept with ``save_model``."""
        return self.out / f"{self.stem}.zip"

    @property
    def checkpoint(self) -> Path:
        return self.out / f"{self.stem}.ckpt.zip"

    @property
    def previous(self) -> Path:
        return self.out / f"{self.stem}.ckpt.prev.zip"

    @property
    def legacy_partial(self) -> Path:
        """Rows beside the checkpoint, as earlier versions of compare wrote them (read once on resume, then removed)."""
        return self.out / f"{self.stem}.partial.json"

    def remove_temporaries(self) -> None:
        """Remove what a killed write left behind (never read: see :mod:`sb3_iobc.app.compare.files`)."""
        for path in (self.result, self.checkpoint, self.model):
            temporary_path(path).unlink(missing_ok=True)

    def remove_checkpoints(self) -> None:
        for path in (self.checkpoint, self.previous, self.legacy_partial):
            path.unlink(missing_ok=True)
        self.remove_temporaries()


# ---------------------------------------------------------------------------------------------- building
def hyperparameters(spec: RunSpec) -> dict[str, Any]:
    """The run's checked hyperparameters: the zoo entry, then ``spec.extra``, ``spec.policy_kwargs``, the variant.

    Class names stay names here (rl-zoo's form); :func:`build` resolves them. Cheap: nothing is built, so ``main``
    checks every run with it before starting any.

    :raise ConfigError: naming the file, entry and key of anything train would reject, or compare cannot honour
    """
    from sb3_iobc.callbacks import BetaScheduleCallback, CurriculumCallback, LevelGuideEvalCallback
    from sb3_iobc.tensorboard import DashboardCallback

    trust_modules(*spec.trusted_modules, *spec.env_packages)  # as import_env_packages will, before build imports them
    variant = VARIANTS[spec.variant]
    path = Path(spec.config) if spec.config else default_config_file(variant.algo)
    hp = {**load_config(path, spec.env_id, variant.algo), **spec.extra}
    if spec.policy_kwargs:
        hp["policy_kwargs"] = {**(hp.get("policy_kwargs") or {}), **spec.policy_kwargs}
    if variant.env_kwargs:
        hp["env_kwargs"] = {**(hp.get("env_kwargs") or {}), **dict(variant.env_kwargs)}
    if variant.beta is not None:
        hp["iobc_beta"] = variant.beta
    hp["n_timesteps"] = spec.timesteps
    where = f"{path}[{spec.env_id}] with the run's overrides"
    hp = check_hyperparams(hp, variant.algo, where)
    _check_env_keys(hp, where)
    callbacks = []
    found: set[type] = set()
    for name, kwargs in class_entries(hp.get("callback")):
        cls = resolve_name(name, f"{where}: callback")
        if issubclass(cls, DashboardCallback):
            continue  # images are for people; the comparison records numbers
        if issubclass(cls, BetaScheduleCallback):
            found.add(BetaScheduleCallback)
            kwargs = {**kwargs, **_arm_arguments(variant.beta_schedule, cls, variant.name, "beta_schedule")}
            if variant.decay_fraction is not None:
                kwargs["decay_steps"] = decay_steps(variant.decay_fraction, spec.timesteps)
        if issubclass(cls, CurriculumCallback):
            found.add(CurriculumCallback)
            kwargs = {**kwargs, **_arm_arguments(variant.curriculum, cls, variant.name, "curriculum")}
            if spec.initial_levels is not None:
                kwargs = {**kwargs, "initial_levels": spec.initial_levels}
        callbacks.append({name: kwargs})
    # What the arm or the run asks of a callback the entry does not have would otherwise be dropped without a word.
    asked = {
        CurriculumCallback: [f"initial_levels={spec.initial_levels}"] * (spec.initial_levels is not None)
        + [f"arm {variant.name!r}: curriculum arguments"] * bool(variant.curriculum),
        BetaScheduleCallback: [f"arm {variant.name!r}: beta_schedule arguments"] * bool(variant.beta_schedule)
        + [f"arm {variant.name!r}: decay_fraction"] * (variant.decay_fraction is not None),
    }
    missing = [f"{', '.join(asks)} given, but the entry has no {cls.__name__}" for cls, asks in asked.items()
               if asks and cls not in found]  # fmt: skip
    if missing:
        raise ConfigError(f"{where}: {'; '.join(missing)}")
    if variant.level_guide_eval:  # its eval env is made in build, as the training env is
        if "eval_env" in dict(variant.level_guide_eval):
            raise ConfigError(f"arm {variant.name!r}: level_guide_eval's eval_env is the run's env (made by build)")
        args = _arm_arguments(variant.level_guide_eval, LevelGuideEvalCallback, variant.name, "level_guide_eval")
        callbacks.append({f"{LevelGuideEvalCallback.__module__}.{LevelGuideEvalCallback.__name__}": args})
    hp["callback"] = callbacks
    return hp


def _arm_arguments(arguments: tuple[tuple[str, Any], ...], cls: type, arm: str, field_name: str) -> dict[str, Any]:
    """An arm's arguments for ``cls``, every name checked against its signature (they bypass the config check)."""
    unknown = sorted(set(dict(arguments)) - _parameters(cls))
    if unknown:
        raise ConfigError(f"arm {arm!r}: {field_name} names {unknown}, which {cls.__name__} does not take")
    return dict(arguments)


def _parameters(cls: type, *skip: str) -> set[str]:
    return set(inspect.signature(cls).parameters) - set(skip)


def _check_env_keys(hp: dict[str, Any], where: str) -> None:
    """The zoo keys that shape the env, beyond :func:`check_hyperparams`: values rl-zoo would only fail on later."""
    normalize = hp.get("normalize", False)
    if isinstance(normalize, dict):
        unknown = sorted(set(normalize) - _parameters(VecNormalize, "venv"))
        if unknown:
            raise ConfigError(f"{where}: normalize: unknown VecNormalize argument(s) {unknown}")
    elif not isinstance(normalize, bool):
        raise ConfigError(f"{where}: normalize must be true, false or a mapping of VecNormalize arguments, got {normalize!r}")
    monitor_kwargs = hp.get("monitor_kwargs")
    if monitor_kwargs is not None:
        if not isinstance(monitor_kwargs, dict):
            raise ConfigError(f"{where}: monitor_kwargs must be a mapping of Monitor arguments, got {monitor_kwargs!r}")
        if "filename" in monitor_kwargs:
            raise ConfigError(f"{where}: monitor_kwargs: 'filename' is not supported (compare writes no Monitor files)")
        unknown = sorted(set(monitor_kwargs) - _parameters(Monitor, "env", "filename"))
        if unknown:
            raise ConfigError(f"{where}: monitor_kwargs: unknown Monitor argument(s) {unknown}")


class _ZooEnvironments(CheckedExperimentManager):
    """The ExperimentManager of ``sb3-iobc train``, used for its hyperparameter preprocessing and env construction only.

    :param spec: the run
    :param algo: its zoo algorithm name
    """

    def __init__(self, spec: RunSpec, algo: str) -> None:
        super().__init__(
            argparse.Namespace(), algo, spec.env_id, log_folder=spec.out, n_timesteps=spec.timesteps, seed=spec.seed, verbose=0
        )

    def _maybe_normalize(self, env: VecEnv, eval_env: bool) -> VecEnv:
        # rl-zoo would first load "<folder of the pretrained agent>/<env id>/vecnormalize.pkl", which without one is a
        # path relative to the working directory. A compare run never starts from such statistics: a resumed run
        # restores its own from its checkpoint (see load_checkpoint).
        if not self.normalize:
            return env
        if eval_env:  # statistics synced from the training env's (LevelGuideEvalCallback), never updated by evaluation
            return VecNormalize(env, **{**self.normalize_kwargs, "training": False, "norm_reward": False})
        return VecNormalize(env, **self.normalize_kwargs)


def build(spec: RunSpec) -> tuple[Any, list[Any], Any]:
    """Model, callbacks and the curriculum callback (None without one) of one run, built as ``sb3-iobc train`` builds them.

    :raise ConfigError: see :func:`hyperparameters`
    """
    from sb3_iobc.callbacks import CurriculumCallback, LevelGuideEvalCallback

    import_env_packages(spec.env_packages)
    variant = VARIANTS[spec.variant]
    hp = hyperparameters(spec)
    where = f"{spec.env_id} config"
    entries = [(resolve_name(name, f"{where}: callback"), kwargs) for name, kwargs in class_entries(hp.pop("callback"))]
    # Names become classes here, through the allow-list, so rl-zoo never imports a name itself; rl-zoo accepts classes.
    policy = hp.pop("policy")
    for key in ("env_wrapper", "vec_env_wrapper"):
        if hp.get(key) is not None:
            hp[key] = [{resolve_name(name, f"{where}: {key}"): kwargs} for name, kwargs in class_entries(hp[key])]
    manager = _ZooEnvironments(spec, variant.algo)
    model_kwargs, manager.env_wrapper, _, manager.vec_env_wrapper = manager._preprocess_hyperparams(hp)
    env = manager.create_envs(manager.n_envs, no_log=True)
    manager.eval_env_kwargs = manager.env_kwargs  # an eval env is the training env's (rl-zoo's are --eval-env-kwargs)
    callbacks = [
        cls(**{"eval_env": manager.create_envs(1, eval_env=True, no_log=True), **kwargs})
        if issubclass(cls, LevelGuideEvalCallback) and "eval_env" not in kwargs  # the run's env, one of it
        else cls(**kwargs)
        for cls, kwargs in entries
    ]
    model_kwargs["policy"] = resolve_name(policy, f"{where}: policy") if "." in policy else policy
    model = ALGO_NAMES[variant.algo](env=env, seed=spec.seed, verbose=0, **model_kwargs)
    curriculum = next((c for c in callbacks if isinstance(c, CurriculumCallback)), None)
    return model, callbacks, curriculum


def software_versions() -> dict[str, str]:
    """What a run's numbers depend on beyond its spec: SB3's own system report (OS, Python, SB3, PyTorch, NumPy,
    Gymnasium...) plus the packages it does not name. Kept in each result, because another installation replays a
    seed only for its first few updates (docs/results.md): a seed's curve is one draw, and the versions say which
    installation drew it. A resumed run (a retry on another Ray node, a rerun after an upgrade) is several draws:
    ``run_one`` keeps each segment's versions (``segments`` in the result). Run from a source checkout (an editable
    install), ``sb3-iobc commit`` names its commit, with ``+modified`` when tracked files differ from it."""
    from importlib.metadata import PackageNotFoundError, version

    from stable_baselines3.common.utils import get_system_info

    versions = {k: str(v) for k, v in get_system_info(print_info=False)[0].items()}
    for package in ("sb3-contrib", "rl_zoo3", "numba", "sb3-iobc"):
        try:
            versions[package] = version(package)
        except PackageNotFoundError:
            continue
    commit = source_commit()
    if commit:
        versions["sb3-iobc commit"] = commit
    return versions


def source_commit() -> str | None:
    """The git commit of the checkout sb3_iobc is imported from (``+modified`` when its tracked files differ), or
    None for an installed wheel, a checkout without git, or any git failure. Only a checkout whose root holds both
    ``.git`` and this package counts, so a wheel installed into a virtualenv inside a repository names no commit."""
    import subprocess

    import sb3_iobc

    root = Path(sb3_iobc.__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return None

    def git(*args: str) -> str:
        done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10, check=True)
        return done.stdout.strip()

    try:
        head = git("rev-parse", "HEAD")
        modified = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{head}+modified" if modified else head


# ---------------------------------------------------------------------------------------------- checkpoints
class _DamagedCheckpoint(Exception):
    """The file cannot be what :func:`save_checkpoint` wrote (torn, truncated, or rows that disagree with it)."""


def save_checkpoint(model: Any, rows: list[dict[str, Any]], wall_s: float, files: RunFiles) -> None:
    """Write the model, its rows and its VecNormalize statistics as ONE atomic file; keep the one before it.

    :param model: the model, between two rollouts (``rows`` must end at ``model.num_timesteps``)
    :param rows: every row recorded so far
    :param wall_s: wall-clock seconds the run has taken so far
    :param files: the run's files
    """
    files.out.mkdir(parents=True, exist_ok=True)
    state = {"num_timesteps": int(model.num_timesteps), "wall_s": wall_s, "rows": rows}
    with atomic_file(files.checkpoint, previous=files.previous) as f:
        model.save(f)
        with zipfile.ZipFile(f, "a", compression=zipfile.ZIP_DEFLATED) as archive:
            archive.writestr(STATE_MEMBER, json.dumps(state))
            vec_normalize = model.get_vec_normalize_env()
            if vec_normalize is not None:
                stats = {
                    "obs_rms": _rms_state(getattr(vec_normalize, "obs_rms", None)),
                    "ret_rms": _rms_state(vec_normalize.ret_rms),
                }
                archive.writestr(VECNORMALIZE_MEMBER, json.dumps(stats))
    files.legacy_partial.unlink(missing_ok=True)  # its rows are inside the checkpoint from now on


def _check_rows(rows: Any, num_timesteps: int) -> list[dict[str, Any]]:
    if not isinstance(rows, list) or not rows or not all(isinstance(row, dict) for row in rows):
        raise _DamagedCheckpoint("no rows")
    if not all(isinstance(row.get("steps"), int) for row in rows):
        raise _DamagedCheckpoint("a row without its step count")
    steps = [r["steps"] for r in rows]
    if any(b <= a for a, b in itertools.pairwise(steps)):
        raise _DamagedCheckpoint("rows out of order or duplicated")
    if steps[-1] != num_timesteps:
        raise _DamagedCheckpoint(f"rows end at {steps[-1]} steps, the model at {num_timesteps}")
    return rows


def _read_checkpoint(path: Path, legacy_partial: Path) -> tuple[list[dict[str, Any]], float, Any]:
    """Rows, wall time and VecNormalize statistics (or None) of a checkpoint, checked without building anything."""
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()  # every member's CRC: a torn file must fail here, not inside torch.load
            if bad is not None:
                raise _DamagedCheckpoint(f"member {bad!r} is corrupt")
            num_timesteps = int(json.loads(archive.read("data"))["num_timesteps"])
            names = set(archive.namelist())
            if STATE_MEMBER in names:
                state = json.loads(archive.read(STATE_MEMBER))
            else:  # written by an older version: its rows are in <stem>.partial.json, which may lag behind
                state = json.loads(legacy_partial.read_text())
            stats = json.loads(archive.read(VECNORMALIZE_MEMBER)) if VECNORMALIZE_MEMBER in names else None
        return _check_rows(state["rows"], num_timesteps), float(state["wall_s"]), stats
    except (zipfile.BadZipFile, zlib.error, OSError, EOFError, KeyError, TypeError, ValueError) as exc:
        raise _DamagedCheckpoint(f"{type(exc).__name__}: {exc}") from exc


def load_checkpoint(path: Path, model: Any, legacy_partial: Path) -> tuple[Any, list[dict[str, Any]], float]:
    """The model of a checkpoint (on ``model``'s env), its rows and its wall time so far.

    :param path: a file written by :func:`save_checkpoint` (or an older version's checkpoint)
    :param model: a freshly built model of the same run: its env is reused
    :param legacy_partial: the rows file of an older version's checkpoint
    :raise _DamagedCheckpoint: the file is torn, truncated or inconsistent
    :raise RuntimeError: the file is intact but SB3 cannot load it (another policy, another version): it is kept
    """
    rows, wall_s, stats = _read_checkpoint(path, legacy_partial)
    try:  # the project's safe loader: nothing in the file is unpickled (SB3's load would)
        loaded = safe_load(path, env=model.get_env(), device=model.device, algorithm=type(model))
    except CheckpointError as exc:
        raise RuntimeError(f"{path}: an intact checkpoint that cannot be loaded ({exc}); move it away to start over") from exc
    vec_normalize = loaded.get_vec_normalize_env()
    try:
        if vec_normalize is None and stats is None:
            return loaded, rows, wall_s
        if vec_normalize is None or stats is None:
            raise ValueError("normalize is on in only one of the config and the checkpoint")
        restored = _restored_rms(getattr(vec_normalize, "obs_rms", None), stats["obs_rms"])
        vec_normalize.ret_rms = _restored_rms(vec_normalize.ret_rms, stats["ret_rms"])
        if restored is not None:
            vec_normalize.obs_rms = restored
    except (KeyError, TypeError, ValueError) as exc:
        message = f"{path}: VecNormalize statistics not restored ({exc}); they start over"
        warnings.warn(CheckpointWarning(message), stacklevel=2)
    return loaded, rows, wall_s


def _rms_state(rms: Any) -> Any:
    """RunningMeanStd statistics (one, a dict of them per observation key, or None) as plain JSON (exact floats)."""
    if rms is None:
        return None
    if isinstance(rms, dict):
        return {key: _rms_state(value) for key, value in rms.items()}
    return {"mean": np.asarray(rms.mean).tolist(), "var": np.asarray(rms.var).tolist(), "count": float(rms.count)}


def _restored_rms(rms: Any, state: Any) -> Any:
    """New RunningMeanStd object(s) shaped like ``rms`` with the statistics of ``state``; ValueError if they differ."""
    if rms is None or state is None:
        if rms is not None or state is not None:
            raise ValueError("the normalized observation keys changed")
        return None
    if isinstance(rms, dict):
        if not isinstance(state, dict) or set(state) != set(rms):
            raise ValueError("the normalized observation keys changed")
        return {key: _restored_rms(value, state[key]) for key, value in rms.items()}
    shape = np.shape(rms.mean)
    restored = RunningMeanStd(shape=shape)
    restored.mean = np.asarray(state["mean"], dtype=np.float64).reshape(shape)
    restored.var = np.asarray(state["var"], dtype=np.float64).reshape(shape)
    restored.count = float(state["count"])
    return restored


def _resume(model: Any, files: RunFiles) -> tuple[Any, list[dict[str, Any]], float, Path] | None:
    """The newest usable checkpoint's model, rows and wall time, and its path; None: start over."""
    for path in (files.checkpoint, files.previous):
        if not path.exists():
            continue
        try:
            loaded, rows, wall_s = load_checkpoint(path, model, files.legacy_partial)
        except _DamagedCheckpoint as exc:
            fallback = path == files.checkpoint and files.previous.exists()
            then = "falling back to the previous one" if fallback else "starting over"
            warnings.warn(CheckpointWarning(f"{path}: not a usable checkpoint ({exc}); removed it, {then}"), stacklevel=2)
            path.unlink(missing_ok=True)
            continue
        return loaded, rows, wall_s, path
    return None


# ---------------------------------------------------------------------------------------------- one run
class _Recorder(BaseCallback):
    """One row per rollout (steps, level, win rates, performance index, β) and the checkpoints between rollouts.

    :param files: the run's files
    :param curriculum: the run's curriculum callback, if any
    :param rows: the rows so far (appended to)
    :param started: ``time.time()`` at the run's start, less the time of earlier attempts
    :param every: env steps between checkpoints
    """

    def __init__(self, files: RunFiles, curriculum: Any, rows: list[dict[str, Any]], started: float, every: int) -> None:
        super().__init__()
        self.files, self.curriculum, self.rows, self.started, self.every = files, curriculum, rows, started, every
        self.saved_at: int | None = None
        self.versions = software_versions()
        self._segment: dict[str, Any] | None = None  # this process's segment, put into its first row

    def _on_training_start(self) -> None:
        self.saved_at = int(self.model.num_timesteps)
        self._segment = {"from_step": self.saved_at, "versions": self.versions}

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        # Here the last rollout is both recorded and trained on: the weights and the rows end at the same step.
        steps = int(self.model.num_timesteps)
        if self.saved_at is not None and steps - self.saved_at >= self.every:
            save_checkpoint(self.model, self.rows, time.time() - self.started, self.files)
            self.saved_at = steps

    def _on_rollout_end(self) -> None:
        self.rows.append(rollout_row(self.model, self.curriculum, wall_s=round(time.time() - self.started, 1)))
        if self._segment is not None:  # inside the rows, so a checkpoint carries it to the process that resumes
            self.rows[-1]["segment"], self._segment = self._segment, None


def rollout_row(model: Any, curriculum: Any, wall_s: float | None = None) -> dict[str, Any]:
    """One row of a run's curve, recorded at a rollout's end: the step count, the curriculum's state (``None`` /
    empty without a :class:`CurriculumCallback`) and β (with a per-level β table, ``level_beta`` too); ``wall_s`` after
    the steps when given. Instrumented runs (experiments/level3_diagnosis.py) build theirs with it, so their rows are
    compare's."""
    row: dict[str, Any] = {"steps": int(model.num_timesteps)}
    if wall_s is not None:
        row["wall_s"] = wall_s
    row.update(
        {
            "max_level": curriculum.max_level if curriculum else None,
            "performance_index": curriculum.performance_index() if curriculum else None,
            "win_rates": {str(k): v for k, v in (curriculum.win_rates() if curriculum else {}).items()},
            "reached_at": dict(curriculum.state["reached_at"]) if curriculum else {},
            "beta": float(getattr(model, "iobc_beta", 0.0)),
        }
    )
    level_beta = getattr(model, "iobc_level_beta", None)
    if level_beta:  # the per-level adaptive rule's β of each watched level (absent for the other arms)
        row["level_beta"] = {str(k): float(v) for k, v in sorted(level_beta.items(), key=lambda kv: int(kv[0]))}
    return row


def _finished(result: Path) -> bool:
    """Whether ``result`` is a finished run; an empty or unreadable one (torn by an older version) is removed."""
    if not result.exists():
        return False
    try:
        run = json.loads(result.read_text())
        if isinstance(run, dict) and isinstance(run.get("rows"), list) and run["rows"]:
            return True
    except (OSError, ValueError):
        pass
    message = f"{result}: not a finished run (empty or unreadable); removed it, running the run again"
    warnings.warn(CheckpointWarning(message), stacklevel=2)
    result.unlink(missing_ok=True)
    return False


def run_one(spec: RunSpec) -> str:
    """Train one run, resuming from its newest usable checkpoint; writes ``<out>/<variant>_s<seed>.json`` (and, with
    ``save_model``, the trained model ``<out>/<variant>_s<seed>.zip``).

    :return: a one-line report
    :raise RuntimeError: if the run's callbacks stopped it before its first rollout ended (there is nothing to
        record, and no result file is written)
    """
    import torch as th

    th.set_num_threads(1)
    files = RunFiles(Path(spec.out), spec.stem)
    if _finished(files.result):
        files.remove_checkpoints()  # left by a kill between writing the result and removing them
        if spec.save_model and not files.model.exists():
            why = f"it finished without --save-models; delete {files.result.name} to train it again"
            return f"{spec.stem}: done already, without its model ({why})"
        return f"{spec.stem}: done already"
    model, callbacks, curriculum = build(spec)
    if spec.save_model and model.get_vec_normalize_env() is not None:
        raise ValueError(f"{spec.stem}: --save-models keeps the policy alone, and this run normalizes its env "
                         "(normalize in its config), whose statistics sb3-iobc evaluate would not apply")  # fmt: skip
    files.remove_temporaries()
    rows: list[dict[str, Any]] = []
    wall_s, note = 0.0, ""
    resumed = _resume(model, files)
    if resumed is not None:
        model, rows, wall_s, path = resumed
        note = f", resumed from {path.name} at {model.num_timesteps} steps"
    started = time.time() - wall_s
    recorder = _Recorder(files, curriculum, rows, started, spec.checkpoint_every)
    if model.num_timesteps < spec.timesteps:
        model.learn(spec.timesteps - model.num_timesteps, callback=[*callbacks, recorder], reset_num_timesteps=False)
    if not rows:
        raise RuntimeError(f"{spec.stem}: a callback stopped training before the first rollout ended; nothing to record")
    if rows[-1]["steps"] != model.num_timesteps:  # a callback ended training mid-rollout, as it would in train
        note += f", stopped by a callback at {model.num_timesteps} steps"
    variant = VARIANTS[spec.variant]
    payload = {
        "variant": spec.variant,
        "paper": variant.paper,
        "seed": spec.seed,
        "env_id": spec.env_id,
        "timesteps": spec.timesteps,
        "policy_kwargs_override": spec.policy_kwargs,
        "hyperparams_override": spec.extra,
        "initial_levels": spec.initial_levels,
        "wall_s": round(time.time() - started, 1),
        "versions": recorder.versions,  # the installation that finished the run; each segment's in "segments"
        "segments": [row["segment"] for row in rows if "segment" in row],
        "rows": rows,
    }
    files.out.mkdir(parents=True, exist_ok=True)
    if spec.save_model:  # before the result: a finished run always has its model
        with atomic_file(files.model) as f:
            model.save(f)
    write_text(files.result, json.dumps(payload, default=str))  # an override that is no JSON must not lose the run
    files.remove_checkpoints()
    return f"{spec.stem}: {len(rows)} rollouts in {payload['wall_s']} s{note}"
