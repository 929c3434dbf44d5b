"""Tiny envs with exact guides, for the IOBC tests (importable by SubprocVecEnv workers)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class GuidedIdentityEnv(gym.Env):
    """Each step shows a random symbol; the right action is a function of that symbol only.

    ``info["guide_action"]`` is the right action for the observation returned beside it (exact guide), or, with
    ``shift=1``, the right action of the PREVIOUS observation (a guide one step late). Reward: 1 for a right
    action when ``rewarded``, else 0 (so only the guide can teach). Episodes last ``episode_length`` steps, so
    VecEnvs auto-reset often.

    :param kind: ``"discrete"``, ``"multidiscrete"``, ``"box"`` or ``"multibinary"``
    """

    def __init__(
        self, kind: str = "discrete", n: int = 4, episode_length: int = 7, shift: int = 0, rewarded: bool = False
    ) -> None:
        self.kind, self.n, self.episode_length, self.shift, self.rewarded = kind, n, episode_length, shift, rewarded
        self.observation_space = spaces.Box(0.0, 1.0, (n,), dtype=np.float32)
        if kind == "discrete":
            self.action_space: spaces.Space = spaces.Discrete(n)
        elif kind == "multidiscrete":
            self.action_space = spaces.MultiDiscrete([n, 2])
        elif kind == "box":
            self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        elif kind == "multibinary":
            self.action_space = spaces.MultiBinary(n)
        else:
            raise ValueError(kind)
        self._symbol = 0
        self._previous = 0
        self._t = 0

    def correct(self, symbol: int) -> np.ndarray | int:
        if self.kind == "discrete":
            return symbol
        if self.kind == "multidiscrete":
            return np.array([symbol, symbol % 2], dtype=np.int64)
        if self.kind == "box":
            return np.array([symbol / self.n - 0.5, 0.5 - symbol / self.n], dtype=np.float32)
        return (np.arange(self.n) == symbol).astype(np.int8)

    def _obs(self) -> np.ndarray:
        return (np.arange(self.n) == self._symbol).astype(np.float32)

    def _info(self) -> dict[str, Any]:
        return {"guide_action": self.correct(self._previous if self.shift else self._symbol)}

    def _draw(self) -> None:
        self._previous = self._symbol
        self._symbol = int(self.np_random.integers(self.n))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._t = 0
        self._draw()
        return self._obs(), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        right = self.correct(self._symbol)
        ok = np.allclose(np.asarray(action, dtype=np.float64), np.asarray(right, dtype=np.float64), atol=0.15)
        self._t += 1
        self._draw()
        done = self._t >= self.episode_length
        info = {} if done else self._info()
        return self._obs(), float(ok) if self.rewarded else 0.0, done, False, info


class CombinationLockEnv(gym.Env):
    """Sparse reward: the agent must answer the shown digit at each of ``length`` steps; reward 1 only if ALL right.

    A random policy succeeds with probability ``n**-length``; an exact guide shows the way at every step.
    """

    def __init__(self, n: int = 4, length: int = 6) -> None:
        self.n, self.length = n, length
        self.observation_space = spaces.Box(0.0, 1.0, (n,), dtype=np.float32)
        self.action_space = spaces.Discrete(n)
        self._digit, self._t, self._ok = 0, 0, True

    def _obs(self) -> np.ndarray:
        return (np.arange(self.n) == self._digit).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._t, self._ok = 0, True
        self._digit = int(self.np_random.integers(self.n))
        return self._obs(), {"guide_action": self._digit}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self._ok = self._ok and int(action) == self._digit
        self._t += 1
        done = self._t >= self.length
        self._digit = int(self.np_random.integers(self.n))
        info: dict[str, Any] = {"is_success": self._ok} if done else {"guide_action": self._digit}
        return self._obs(), float(done and self._ok), done, False, info


class LevelWinEnv(gym.Env):
    """One-step episodes whose win probability depends on the level; for curriculum tests.

    :param win_probs: win probability of each level 1..K
    """

    def __init__(self, win_probs: tuple[float, ...] = (0.9, 0.9, 0.9, 0.9, 0.9), start_level: int | None = None) -> None:
        self.win_probs = tuple(win_probs)
        self.observation_space = spaces.Box(0.0, 1.0, (1,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self.level_probs = np.full(len(win_probs), 1.0 / len(win_probs))
        if start_level is not None:  # until told otherwise, play only this level
            self.level_probs = (np.arange(1, len(win_probs) + 1) == start_level).astype(np.float64)
        self.level = 1

    def set_level_distribution(self, probs: np.ndarray) -> None:
        self.level_probs = np.asarray(probs, dtype=np.float64)[: len(self.win_probs)]
        self.level_probs = self.level_probs / self.level_probs.sum()

    def get_level_distribution(self) -> np.ndarray:
        return self.level_probs.copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.level = int(self.np_random.choice(len(self.win_probs), p=self.level_probs)) + 1
        return np.zeros(1, dtype=np.float32), {"level": self.level}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        won = bool(self.np_random.random() < self.win_probs[self.level - 1])
        return np.zeros(1, dtype=np.float32), float(won), True, False, {"level": self.level, "is_success": won}


class TokenTargetEnv(gym.Env):
    """One-step episodes: the observation names a target (one of ``n``); the right action is the sentence ``f(target)``.

    Action ``MultiDiscrete([n] * length)`` without grammar; ``obs["action_mask"]`` (flat, MaskablePPO layout) forbids
    one wrong value per position. Reward: the share of right tokens; ``info["guide_action"]`` is the right sentence.
    """

    def __init__(self, n: int = 4, length: int = 3) -> None:
        self.n, self.length = n, length
        self.observation_space = spaces.Dict(
            {
                "vector": spaces.Box(0.0, 1.0, (n,), dtype=np.float32),
                "action_mask": spaces.Box(0, 1, (n * length,), dtype=np.uint8),
            }
        )
        self.action_space = spaces.MultiDiscrete([n] * length)
        self.target = 0

    def sentence(self, target: int) -> np.ndarray:
        return (target + np.arange(self.length)) % self.n

    def _obs(self) -> dict[str, np.ndarray]:
        mask = np.ones((self.length, self.n), dtype=np.uint8)
        right = self.sentence(self.target)
        mask[np.arange(self.length), (right + 1) % self.n] = 0  # one wrong token per position is masked out
        return {"vector": (np.arange(self.n) == self.target).astype(np.float32), "action_mask": mask.reshape(-1)}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        self.target = int(self.np_random.integers(self.n))
        return self._obs(), {"guide_action": self.sentence(self.target)}

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        right = np.asarray(action) == self.sentence(self.target)
        return self._obs(), float(right.mean()), True, False, {"is_success": bool(right.all())}
