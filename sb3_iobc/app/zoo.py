"""rl-baselines3-zoo integration: our algorithm name, safe and checked YAML, and resume that continues the run.

rl_zoo3 keeps its algorithms in ``rl_zoo3.utils.ALGOS`` and its ``train``/``enjoy`` scripts only accept names from
it, so plain ``python -m rl_zoo3.train --algo iobc_ppo_lstm`` cannot work: ``python -m sb3_iobc.train`` registers
the name first, then runs rl_zoo3's own ``train`` (Optuna, checkpoints, evaluation and ``-i`` all keep working).

Safety, where rl_zoo3 is lax:

* hyperparameters are plain YAML data; a class reference is a dotted name, resolved only if it is in
  :data:`ALLOWED_NAMES` (rl_zoo3 would ``eval`` strings in ``policy_kwargs``/``normalize``);
* an unknown hyperparameter, callback or wrapper is an error that names it, before anything is built;
* saved ``config.yml``/``args.yml`` are read with a safe loader (:func:`load_saved_yaml`), not ``UnsafeLoader``;
* ``-i`` resume continues the step count (so β and the curriculum continue too) instead of restarting at 0.
"""

from __future__ import annotations

import importlib
import inspect
from collections import OrderedDict
from pathlib import Path
from typing import Any

import yaml
from rl_zoo3.exp_manager import ExperimentManager
from sb3_contrib import RecurrentPPO

from sb3_iobc.iobc_ppo import IOBCRecurrentPPO

ALGO_NAMES: dict[str, type] = {"iobc_ppo_lstm": IOBCRecurrentPPO, "ppo_lstm": RecurrentPPO}
CONFIG_DIR = Path(__file__).resolve().parent / "zoo_configs"  # shipped in the wheel (package data)

ALLOWED_NAMES: frozenset[str] = frozenset(
    {
        "sb3_iobc.AutoregressiveLstmPolicy",
        "sb3_iobc.iobc_ppo.policies.AutoregressiveLstmPolicy",
        "sb3_iobc.common.extractors.TokenObsExtractor",
        "sb3_iobc.callbacks.BetaScheduleCallback",
        "sb3_iobc.callbacks.CurriculumCallback",
        "sb3_iobc.tensorboard.DashboardCallback",
        "stable_baselines3.common.callbacks.CheckpointCallback",
        "stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes",
        "stable_baselines3.common.torch_layers.CombinedExtractor",
        "stable_baselines3.common.torch_layers.FlattenExtractor",
        "torch.nn.ReLU",
        "torch.nn.Tanh",
        "torch.nn.ELU",
        "torch.nn.GELU",
        "torch.optim.Adam",
        "torch.optim.AdamW",
        "torch.optim.RMSprop",
    }
)
# Keys rl_zoo3 itself consumes; everything else must be a constructor argument of the algorithm.
ZOO_KEYS = frozenset(
    {"n_envs", "n_timesteps", "policy", "normalize", "env_wrapper", "vec_env_wrapper", "callback", "frame_stack",
     "env_kwargs", "monitor_kwargs", "policy_kwargs"}
)  # fmt: skip
CLASS_KWARGS = ("features_extractor_class", "activation_fn", "optimizer_class")


class ConfigError(ValueError):
    """A hyperparameter file or entry that cannot be used; the message names the file, entry and key."""


def resolve_name(name: str, where: str) -> Any:
    """The object behind an allow-listed dotted name."""
    if name not in ALLOWED_NAMES:
        raise ConfigError(f"{where}: {name!r} is not an allowed class name (allowed: {sorted(ALLOWED_NAMES)})")
    module, _, attr = name.rpartition(".")
    return getattr(importlib.import_module(module), attr)


def algorithm_parameters(algo_cls: type) -> set[str]:
    names: set[str] = set()
    for cls in algo_cls.__mro__:
        if "__init__" in cls.__dict__:
            names |= {p for p in inspect.signature(cls.__dict__["__init__"]).parameters if p not in ("self", "args", "kwargs")}
    return names - {"env", "_init_setup_model"}


def check_hyperparams(hyperparams: dict[str, Any], algo: str, where: str) -> dict[str, Any]:
    """Validate one env entry and resolve its class names; returns a new dict that rl_zoo3 can use as is."""
    if algo not in ALGO_NAMES:
        raise ConfigError(f"{where}: unknown algorithm {algo!r}; choose from {sorted(ALGO_NAMES)}")
    if not isinstance(hyperparams, dict):
        raise ConfigError(f"{where}: an entry must be a mapping of hyperparameters, got {type(hyperparams).__name__}")
    allowed = algorithm_parameters(ALGO_NAMES[algo]) | ZOO_KEYS
    unknown = sorted(set(hyperparams) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown hyperparameter(s) {unknown} for {algo}")
    out = dict(hyperparams)
    if "n_timesteps" not in out:
        raise ConfigError(f"{where}: missing 'n_timesteps'")
    policy = out.get("policy")
    if isinstance(policy, str) and "." in policy:
        resolve_name(policy, f"{where}: policy")  # checked here; rl_zoo3 imports the (allowed) name itself
    elif not isinstance(policy, str):
        raise ConfigError(f"{where}: 'policy' must be a policy name or an allowed dotted class name")
    pk = out.get("policy_kwargs", {})
    if not isinstance(pk, dict):
        raise ConfigError(f"{where}: policy_kwargs must be a YAML mapping, not {type(pk).__name__} (strings are never eval'd)")
    pk = dict(pk)
    for key in CLASS_KWARGS:
        if isinstance(pk.get(key), str):
            pk[key] = resolve_name(pk[key], f"{where}: policy_kwargs.{key}")
    if "policy_kwargs" in out:
        out["policy_kwargs"] = pk
    for key in ("normalize", "monitor_kwargs"):
        if isinstance(out.get(key), str):
            raise ConfigError(f"{where}: {key} must be a bool or a mapping, not a string (strings are never eval'd)")
    for key in ("callback", "env_wrapper", "vec_env_wrapper"):
        _check_class_entries(out.get(key) or [], f"{where}: {key}")
    return out


def _check_class_entries(entries: Any, where: str) -> None:
    """``dotted.Name`` or ``{dotted.Name: {kwargs}}`` entries: allowed names with arguments they accept."""
    for entry in entries if isinstance(entries, list) else [entries]:
        name = next(iter(entry)) if isinstance(entry, dict) else entry
        if not isinstance(name, str) or (isinstance(entry, dict) and len(entry) != 1):
            raise ConfigError(f"{where}: entries must be 'dotted.Name' or {{dotted.Name: {{kwargs}}}}, got {entry!r}")
        cls = resolve_name(name, where)
        kwargs = entry[name] if isinstance(entry, dict) else {}
        _check_kwargs(cls, kwargs or {}, f"{where} {name}")


def _check_kwargs(cls: Any, kwargs: dict[str, Any], where: str) -> None:
    params = inspect.signature(cls.__init__).parameters
    if any(p.kind == p.VAR_KEYWORD for p in params.values()):
        return
    unknown = sorted(set(kwargs) - set(params))
    if unknown:
        raise ConfigError(f"{where}: unknown argument(s) {unknown}")


def load_config(path: str | Path, env_id: str, algo: str) -> dict[str, Any]:
    """Read, validate and resolve the entry ``env_id`` of a zoo YAML file (``default`` is used when present)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: malformed YAML: {exc}") from exc
    except OSError as exc:
        raise ConfigError(f"cannot read hyperparameter file {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must map env ids to hyperparameters")
    key = env_id if env_id in data else "default" if "default" in data else None
    if key is None:
        ids = sorted(k for k in data if "-v" in k)
        raise ConfigError(f"{path}: no entry for {env_id!r}; entries: {ids}")
    return check_hyperparams(data[key], algo, f"{path}[{key}]")


def default_config_file(algo: str) -> Path:
    return CONFIG_DIR / f"{algo}.yml"


class _SavedConfigLoader(yaml.SafeLoader):
    """Safe loader that also reads the ``OrderedDict`` tag rl_zoo3 writes into ``config.yml``/``args.yml``."""


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> OrderedDict:
    (pairs,) = loader.construct_sequence(node, deep=True)  # type: ignore[arg-type]
    return OrderedDict((k, v) for k, v in pairs)


_SavedConfigLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict)


def load_saved_yaml(path: str | Path) -> Any:
    """Read a zoo-saved ``config.yml``/``args.yml`` without executing anything it contains."""
    with open(path) as f:
        return yaml.load(f, Loader=_SavedConfigLoader)


def register_with_rl_zoo() -> None:
    """Add our algorithm name to rl_zoo3, import our envs, and make rl_zoo3 check configs and resume properly."""
    import rl_zoo3
    import rl_zoo3.enjoy
    import rl_zoo3.exp_manager
    import rl_zoo3.train
    from rl_zoo3.utils import ALGOS

    import relegsim_env  # noqa: F401  (registers the envs: the entry point is the one place that imports it)

    ALGOS.update(ALGO_NAMES)
    vars(rl_zoo3.train)["ExperimentManager"] = CheckedExperimentManager
    vars(rl_zoo3.enjoy)["yaml"] = _SafeYaml


class _SafeYaml:
    """Stands in for the ``yaml`` module inside rl_zoo3.enjoy: ``yaml.load`` becomes :func:`load_saved_yaml`'s loader."""

    UnsafeLoader = _SavedConfigLoader
    Loader = _SavedConfigLoader
    SafeLoader = yaml.SafeLoader

    @staticmethod
    def load(stream: Any, Loader: Any = None) -> Any:
        return yaml.load(stream, Loader=_SavedConfigLoader)

    safe_load = staticmethod(yaml.safe_load)
    dump = staticmethod(yaml.dump)


class CheckedExperimentManager(ExperimentManager):
    """rl_zoo3's ExperimentManager with checked hyperparameters and a resume that keeps counting steps."""

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        hyperparams, saved = super().read_hyperparameters()
        checked = check_hyperparams(hyperparams, self.algo, f"{self.config}[{self.env_name.gym_id}]")
        return checked, saved

    def learn(self, model: Any) -> None:
        if not self.continue_training:
            super().learn(model)
            return
        learn = model.learn
        model.learn = lambda *a, **kw: learn(*a, reset_num_timesteps=False, **kw)
        try:
            super().learn(model)
        finally:
            del model.learn
