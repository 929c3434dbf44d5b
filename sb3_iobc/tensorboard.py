"""TensorBoard dashboards: a custom-scalars layout, hyperparameters, map images of evaluation episodes, value maps and
evaluation win rates per level.

Everything goes through SB3's logger (images and hparams are excluded from the stdout/csv/json formats).

Image and value-map protocol (duck typing, so this module does not import an env package): the evaluation env's
``unwrapped`` may provide

* ``render_frame(overlay=None) -> (H, W, 3) uint8``: the current state, optionally with an ``(N, N)`` heatmap in
  [0, 1] blended over the map;
* ``spatial_probe(obs, unit=0, stride=1) -> (batch_obs, (rows, cols))``: copies of ``obs`` in which one own unit
  stands on every ``stride``-th cell, for :func:`value_map`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import HParam, Image, TensorBoardOutputFormat

from sb3_iobc.callbacks import BetaScheduleCallback, CurriculumCallback
from sb3_iobc.common.acting import RecurrentActor

NOT_TEXT = ("stdout", "log", "json", "csv")

LAYOUT: dict[str, dict[str, list[Any]]] = {
    "IOBC": {
        "beta": ["Multiline", ["iobc/beta"]],
        "behavior cloning": ["Multiline", ["iobc/bc_loss", "iobc/guide_log_prob"]],
        "guide agreement": ["Multiline", ["iobc/guide_agreement", "iobc/guided_fraction"]],
        "guide agreement per level": ["Multiline", [r"iobc/guide_agreement/level_\d+"]],
        "invalid guide actions": ["Multiline", ["iobc/invalid_guide_actions"]],
    },
    "Curriculum": {
        "max level": ["Multiline", ["curriculum/max_level"]],
        "win rate per level": ["Multiline", [r"curriculum/win_rate/level_\d+"]],
        "performance index": ["Multiline", ["curriculum/performance_index"]],
        "level reached at": ["Multiline", [r"curriculum/level_reached_at/level_\d+"]],
        "level distribution": ["Multiline", [r"curriculum/level_probability/level_\d+"]],
        "episodes per level": ["Multiline", [r"curriculum/episodes/level_\d+"]],
    },
    "Evaluation": {
        "win rate per level": ["Multiline", [r"eval/win_rate/level_\d+"]],
        "image episode": ["Multiline", ["eval/episode_won", "eval/episode_length"]],
        "value range": ["Multiline", ["eval/value_range"]],
    },
    "PPO": {
        "losses": ["Multiline", ["train/policy_gradient_loss", "train/value_loss", "train/entropy_loss", "train/loss"]],
        "approx kl / clip fraction": ["Multiline", ["train/approx_kl", "train/clip_fraction"]],
        "episode": ["Multiline", ["rollout/ep_rew_mean", "rollout/ep_len_mean", "rollout/success_rate"]],
    },
}


def value_map(policy: Any, env: Any, obs: dict[str, np.ndarray], unit: int = 0, stride: int = 1) -> np.ndarray:
    """The critic's value if own unit ``unit`` stood on each cell (paper §3.1), as a ``(rows, cols)`` array.

    Evaluated at the start of an episode (zero LSTM state), in chunks so memory stays small.
    """
    batch, shape = env.unwrapped.spatial_probe(obs, unit=unit, stride=stride)
    n = len(next(iter(batch.values())))
    values = []
    hidden = policy.lstm_actor.hidden_size
    layers = policy.lstm_actor.num_layers
    with th.no_grad():
        for start in range(0, n, 256):
            chunk = {k: v[start : start + 256] for k, v in batch.items()}
            m = len(next(iter(chunk.values())))
            obs_t, _ = policy.obs_to_tensor(chunk)
            zeros = th.zeros(layers, m, hidden, device=policy.device)
            values.append(policy.predict_values(obs_t, (zeros, zeros), th.ones(m, device=policy.device)).cpu().numpy())
    return np.concatenate(values).reshape(shape)


def _walk_callbacks(callback: Any) -> list[Any]:
    """Every callback inside ``callback``: a CallbackList's members and an EventCallback's child, recursively."""
    found = [callback]
    for child in [*getattr(callback, "callbacks", []), getattr(callback, "callback", None)]:
        if isinstance(child, BaseCallback):
            found += _walk_callbacks(child)
    return found


class DashboardCallback(BaseCallback):
    """Writes the custom-scalars layout and the run's hyperparameters, and every ``eval_freq`` steps the map of an
    evaluation episode (start and end, with fog), the value map and the evaluation win rate of each unlocked level.

    HParams: the model's learning rate (its value at the start when it is a schedule), ``n_envs``, ``seed``, PPO's
    main settings, β (``iobc_beta_initial``) and, from a :class:`~sb3_iobc.callbacks.BetaScheduleCallback` in the
    same callback list, its final value, decay steps and schedule, and from a
    :class:`~sb3_iobc.callbacks.CurriculumCallback` its settings (``curriculum_*``: threshold, confidence, window,
    min episodes, initial and total levels, sampling).

    Per-level win rates (``eval/win_rate/level_K``): ``level_eval_episodes`` greedy (``deterministic``) episodes on
    each unlocked level (``model.curriculum_state``, else the levels the training env samples), all played at once
    with batched ``predict`` calls, so an evaluation costs about as much as its longest episode (measured on the
    CPU zoo config's policy, 5 levels on 2 shared cores: 10 s with one episode per level, 14 s with two). They need
    envs made from the training env's ``spec`` that are :class:`~sb3_iobc.protocols.CurriculumEnv` (the level is
    set with ``set_level_distribution``); otherwise, or with ``level_eval_episodes=0``, they are skipped.

    :param eval_env: a single (not vectorized) env for the images; by default one made like the training env's
        first sub-env via ``spec`` (only when the training env has a spec)
    :param eval_freq: env steps between evaluations
    :param max_episode_steps: cap on an evaluation episode's length (a capped episode counts as lost)
    :param deterministic: act greedily in the evaluation episodes
    :param level_eval_episodes: episodes per unlocked level for ``eval/win_rate/level_K`` (0: none)
    :param verbose: verbosity
    """

    def __init__(
        self,
        eval_env: Any = None,
        eval_freq: int = 10_000,
        max_episode_steps: int = 500,
        deterministic: bool = True,
        level_eval_episodes: int = 1,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if int(level_eval_episodes) < 0:
            raise ValueError(f"level_eval_episodes must be >= 0, got {level_eval_episodes}")
        self.eval_env = eval_env
        self.eval_freq = int(eval_freq)
        self.max_episode_steps = max_episode_steps
        self.deterministic = deterministic
        self.level_eval_episodes = int(level_eval_episodes)
        self._level_envs: list[Any] = []  # made from the training env's spec as more levels unlock
        self._next = 0

    def _writers(self) -> list[Any]:
        return [f.writer for f in self.logger.output_formats if isinstance(f, TensorBoardOutputFormat)]

    def _on_training_start(self) -> None:
        for writer in self._writers():
            writer.add_custom_scalars(LAYOUT)
        metrics = {"curriculum/performance_index": 0.0, "curriculum/max_level": 0.0, "rollout/success_rate": 0.0}
        self.logger.record("hparams", HParam(self.hyperparameters(), metrics), exclude=NOT_TEXT)
        if self.eval_env is None:
            self.eval_env = self._make_env(render_mode="rgb_array")
        self._next = self.num_timesteps  # first images right away

    def hyperparameters(self) -> dict[str, Any]:
        """The run's hyperparameters for the HParams tab (numbers and strings only)."""
        model: Any = self.model
        hparams: dict[str, Any] = {"algorithm": type(model).__name__}
        lr = model.learning_rate
        hparams["learning_rate"] = float(model.lr_schedule(1.0)) if callable(lr) else lr
        for key in (
            "n_envs",
            "seed",
            "n_steps",
            "batch_size",
            "n_epochs",
            "gamma",
            "gae_lambda",
            "ent_coef",
            "iobc_beta_initial",
        ):
            value = getattr(model, key, None)
            if isinstance(value, int | float) and not isinstance(value, bool):
                hparams[key] = value
        # learn() passes its own locals, whose "callback" is the CallbackList this callback is part of.
        others = _walk_callbacks(self.locals["callback"]) if isinstance(self.locals.get("callback"), BaseCallback) else []
        beta = next((c for c in others if isinstance(c, BetaScheduleCallback)), None)
        if beta is not None:
            if beta.initial_beta is not None:
                hparams["iobc_beta_initial"] = beta.initial_beta
            hparams.update(
                iobc_beta_final=beta.final_beta, iobc_beta_decay_steps=beta.decay_steps, iobc_beta_schedule=beta.schedule
            )
        curriculum = next((c for c in others if isinstance(c, CurriculumCallback)), None)
        if curriculum is not None:
            for key in ("promotion_threshold", "confidence", "window", "min_episodes", "initial_levels", "num_levels"):
                hparams[f"curriculum_{key}"] = getattr(curriculum, key)
            hparams["curriculum_sampling"] = curriculum.sampling
            if curriculum.guided_share is not None:
                hparams["curriculum_guided_share"] = curriculum.guided_share
        return {k: v for k, v in hparams.items() if isinstance(v, int | float | str) and not isinstance(v, bool)}

    def _make_env(self, render_mode: str | None = None) -> Any:
        import gymnasium as gym

        specs = self.training_env.get_attr("spec", indices=[0])
        if not specs or specs[0] is None:
            return None
        spec = specs[0]
        kwargs = {**spec.kwargs, "render_mode": render_mode}
        if render_mode is None:  # make_vec_env asked for rgb_array frames; evaluation envs never draw
            kwargs.pop("render_mode")
        return gym.make(spec.id, **kwargs)

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._next = self.num_timesteps + self.eval_freq
            if self.eval_env is not None:
                self.log_images()
            if self.level_eval_episodes:
                self.log_level_win_rates()
        return True

    def log_images(self) -> None:
        """Play one evaluation episode; log its first and last map and the value map at its start."""
        env = self.eval_env
        base = env.unwrapped
        if not hasattr(base, "render_frame"):
            return
        if hasattr(base, "set_level_distribution"):  # show what the agent is training on now
            probs = self.training_env.env_method("get_level_distribution", indices=[0])[0]
            base.set_level_distribution(probs)
        obs, _ = env.reset()
        frames = [base.render_frame()]
        if hasattr(base, "spatial_probe"):
            size = obs["image"].shape[-1] if isinstance(obs, dict) and "image" in obs else 32
            values = value_map(self.model.policy, env, obs, stride=max(1, size // 32))
            lo, hi = float(values.min()), float(values.max())
            heat = (values - lo) / (hi - lo) if hi > lo else np.zeros_like(values)
            scale = size // heat.shape[0]
            heat = np.kron(heat, np.ones((scale, scale)))[:size, :size]
            self.logger.record("eval/value_map", Image(base.render_frame(overlay=heat), "HWC"), exclude=NOT_TEXT)
            self.logger.record("eval/value_range", hi - lo)
        actor = RecurrentActor(self.model, self.deterministic)
        done, steps, info = False, 0, {}
        while not done and steps < self.max_episode_steps:
            obs, _, term, trunc, info = env.step(actor(obs))
            done = term or trunc
            steps += 1
        frames.append(base.render_frame())
        self.logger.record("eval/map_start", Image(frames[0], "HWC"), exclude=NOT_TEXT)
        self.logger.record("eval/map_end", Image(frames[1], "HWC"), exclude=NOT_TEXT)
        self.logger.record("eval/episode_length", steps)
        self.logger.record("eval/episode_won", float(bool(done and info.get("is_success", False))))

    def unlocked_levels(self) -> list[int]:
        """The levels the agent trains on now: ``1..max_level`` of a curriculum, else those the training env samples."""
        state = getattr(self.model, "curriculum_state", None)
        if state:
            return list(range(1, int(state["max_level"]) + 1))
        if self.training_env.has_attr("get_level_distribution"):
            probs = np.asarray(self.training_env.env_method("get_level_distribution", indices=[0])[0])
            return [int(k) + 1 for k in np.flatnonzero(probs > 0)]
        return []

    def log_level_win_rates(self) -> dict[int, float]:
        """Play ``level_eval_episodes`` episodes on each unlocked level, all at once; log ``eval/win_rate/level_K``."""
        levels = self.unlocked_levels()
        plan = [level for level in levels for _ in range(self.level_eval_episodes)]
        while len(self._level_envs) < len(plan):
            env = self._make_env()
            if env is None or not hasattr(env.unwrapped, "set_level_distribution"):
                if env is not None:
                    env.close()
                self.level_eval_episodes = 0  # not a curriculum env: no per-level evaluation, and no retry every time
                return {}
            env.reset(seed=(self.model.seed or 0) + 10_000 + len(self._level_envs))  # reproducible evaluations
            self._level_envs.append(env)
        if not plan:
            return {}
        envs = self._level_envs[: len(plan)]
        obs_list = []
        for env, level in zip(envs, plan, strict=True):
            base = env.unwrapped
            num_levels = int(getattr(base, "num_levels", len(base.get_level_distribution())))
            base.set_level_distribution((np.arange(1, num_levels + 1) == level).astype(np.float64))
            obs_list.append(env.reset()[0])
        active = np.ones(len(plan), dtype=bool)
        won = np.zeros(len(plan), dtype=bool)
        state: Any = None
        starts = np.ones(len(plan), dtype=bool)
        for _ in range(self.max_episode_steps):
            # Finished envs keep their last observation in the batch (ignored), so the LSTM states stay aligned.
            batch: Any = (
                {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}
                if isinstance(obs_list[0], dict)
                else np.stack(obs_list)
            )
            actions, state = self.model.predict(batch, state=state, episode_start=starts, deterministic=self.deterministic)
            starts = np.zeros(len(plan), dtype=bool)
            for i in np.flatnonzero(active):
                obs_list[i], _, term, trunc, info = envs[i].step(actions[i])
                if term or trunc:
                    active[i] = False
                    won[i] = bool(info.get("is_success", False))
            if not active.any():
                break
        rates = {}
        for level in levels:
            rates[level] = float(np.mean([w for w, lv in zip(won, plan, strict=True) if lv == level]))
            self.logger.record(f"eval/win_rate/level_{level}", rates[level])
        return rates

    def _on_training_end(self) -> None:
        for env in self._level_envs:
            env.close()
        self._level_envs = []
