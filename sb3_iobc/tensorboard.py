"""TensorBoard dashboards: a custom-scalars layout, hyperparameters, map images of evaluation episodes and value maps.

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

from sb3_iobc.common.acting import RecurrentActor

NOT_TEXT = ("stdout", "log", "json", "csv")

LAYOUT: dict[str, dict[str, list[Any]]] = {
    "IOBC": {
        "beta": ["Multiline", ["iobc/beta"]],
        "behavior cloning": ["Multiline", ["iobc/bc_loss", "iobc/guide_log_prob"]],
        "guide agreement": ["Multiline", ["iobc/guide_agreement", "iobc/guided_fraction"]],
        "invalid guide actions": ["Multiline", ["iobc/invalid_guide_actions"]],
    },
    "Curriculum": {
        "max level": ["Multiline", ["curriculum/max_level"]],
        "win rate per level": ["Multiline", [r"curriculum/win_rate/level_\d+"]],
        "performance index": ["Multiline", ["curriculum/performance_index"]],
        "level reached at": ["Multiline", [r"curriculum/level_reached_at/level_\d+"]],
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


class DashboardCallback(BaseCallback):
    """Writes the custom-scalars layout and the run's hyperparameters, and every ``eval_freq`` steps the map of an
    evaluation episode (start and end, with fog) and the value map.

    :param eval_env: a single (not vectorized) env for the images; by default one made like the training env's
        first sub-env via ``spec`` (only when the training env has a spec)
    :param eval_freq: env steps between images
    :param max_episode_steps: cap on the evaluation episode's length
    :param deterministic: act greedily in the evaluation episode
    :param verbose: verbosity
    """

    def __init__(
        self,
        eval_env: Any = None,
        eval_freq: int = 10_000,
        max_episode_steps: int = 500,
        deterministic: bool = True,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        self.eval_env = eval_env
        self.eval_freq = int(eval_freq)
        self.max_episode_steps = max_episode_steps
        self.deterministic = deterministic
        self._next = 0

    def _writers(self) -> list[Any]:
        return [f.writer for f in self.logger.output_formats if isinstance(f, TensorBoardOutputFormat)]

    def _on_training_start(self) -> None:
        for writer in self._writers():
            writer.add_custom_scalars(LAYOUT)
        hparams: dict[str, Any] = {}
        for key in (
            "learning_rate",
            "n_steps",
            "batch_size",
            "n_epochs",
            "gamma",
            "gae_lambda",
            "ent_coef",
            "iobc_beta_initial",
        ):
            value = getattr(self.model, key, None)
            if isinstance(value, int | float) and not isinstance(value, bool):
                hparams[key] = value
        hparams["algorithm"] = type(self.model).__name__
        metrics = {"curriculum/performance_index": 0.0, "curriculum/max_level": 0.0, "rollout/success_rate": 0.0}
        self.logger.record("hparams", HParam(hparams, metrics), exclude=NOT_TEXT)
        if self.eval_env is None:
            self.eval_env = self._make_eval_env()
        self._next = self.num_timesteps  # first images right away

    def _make_eval_env(self) -> Any:
        import gymnasium as gym

        specs = self.training_env.get_attr("spec", indices=[0])
        if not specs or specs[0] is None:
            return None
        spec = specs[0]
        return gym.make(spec.id, **{**spec.kwargs, "render_mode": "rgb_array"})

    def _on_step(self) -> bool:
        if self.eval_env is not None and self.num_timesteps >= self._next:
            self._next = self.num_timesteps + self.eval_freq
            self.log_images()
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
