"""Acting with a recurrent SB3 model in ONE (not vectorized) env: the LSTM state and episode starts, kept for you."""

from __future__ import annotations

from typing import Any

import numpy as np


class RecurrentActor:
    """Calls ``model.predict`` one observation at a time, carrying the recurrent state through the episode.

    :param model: a RecurrentPPO / IOBCRecurrentPPO (or any model whose ``predict`` takes ``state``/``episode_start``)
    :param deterministic: greedy actions
    """

    def __init__(self, model: Any, deterministic: bool = True) -> None:
        self.model = model
        self.deterministic = deterministic
        self.reset()

    def reset(self) -> None:
        """Call at the start of every episode."""
        self.state: Any = None
        self.episode_start = True

    def __call__(self, obs: Any) -> np.ndarray:
        batch = {k: v[None] for k, v in obs.items()} if isinstance(obs, dict) else np.asarray(obs)[None]
        action, self.state = self.model.predict(
            batch, state=self.state, episode_start=np.array([self.episode_start]), deterministic=self.deterministic
        )
        self.episode_start = False
        return action[0]
