"""Guides and masks for the zoo configs of the feed-forward algorithms on Gymnasium's CartPole-v1.

A zoo config can only name classes (``env_wrapper: [dotted.Name]``), never pass a guide object, so the CartPole
guide of ``examples/cartpole_heuristic_guide.py`` is a :class:`~sb3_iobc.GuideWrapper` subclass here, named by
``iobc_ppo.yml``, ``iobc_a2c.yml`` and ``iobc_maskable_ppo.yml`` (both classes are in the zoo's allow-list).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_iobc.common.guides import GuideWrapper


def lean_guide(obs: np.ndarray, info: dict[str, Any]) -> int:
    """Push right (1) when the pole leans, or is falling, to the right; else left (0).

    :param obs: CartPole's observation ``[x, x_dot, angle, angular_velocity]``
    :param info: the env's info (unused: this guide needs only the observation)
    :return: the guide's action for ``obs``
    """
    return int(float(obs[2]) + 0.5 * float(obs[3]) > 0)


class LeanCartPoleGuide(GuideWrapper):
    """CartPole with :func:`lean_guide`'s action for every observation in ``info[guide_key]``.

    :param env: a CartPole env
    :param guide_key: the info key to fill (the algorithm's ``guide_key``)
    """

    def __init__(self, env: gym.Env, guide_key: str = "guide_action") -> None:
        super().__init__(env, guide=lean_guide, guide_key=guide_key)


class AllActionsAllowed(gym.Wrapper):
    """``action_masks()`` allowing every action, for MaskablePPO on an env without illegal actions (CartPole).

    :param env: an env with a Discrete action space
    """

    def __init__(self, env: gym.Env) -> None:
        if not isinstance(env.action_space, spaces.Discrete):
            raise TypeError(f"AllActionsAllowed needs a Discrete action space, got {env.action_space}")
        super().__init__(env)

    def action_masks(self) -> np.ndarray:
        return np.ones(int(self.env.action_space.n), dtype=bool)  # type: ignore[attr-defined]
