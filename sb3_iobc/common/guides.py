"""Guides for any env: :class:`GuideWrapper` fills the ``info["guide_action"]`` channel that IOBC learns from.

A guide answers an action for the observation an env returns. :class:`GuideWrapper` asks one at every ``reset``
and ``step`` and puts the answer into the info returned beside that observation, which is where
:class:`~sb3_iobc.IOBCRecurrentPPO` reads it (see :class:`sb3_iobc.protocols.GuidedEnv`). Three kinds of guide:

* a callable ``guide(obs, info) -> action | None`` (``None``: no guide for this observation);
* a trained model: anything with SB3's ``predict(obs, state=, episode_start=, deterministic=)``, recurrent ones
  included (the state is carried from step to step and reset at every episode start);
* a guide agent with ``reset(source)`` and ``act(source) -> action | None`` (:class:`GuideAgent`), where ``source``
  is ``agent_source(wrapper)``, by default the unwrapped env. Rule agents that read a simulation get it through
  ``agent_source``, e.g. ``lambda wrapper: wrapper.unwrapped.sim`` for ReLeGSim's.

:func:`as_action_space_element` is the one test of "is this guide action an element of the action space", used
by the wrapper and by ``IOBCRecurrentPPO._check_guide``. The library never imports an env or guide package: a
guide is whatever object the user passes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, SupportsFloat, runtime_checkable

import gymnasium as gym
import numpy as np
from gymnasium import spaces

# Kinds of numpy array a guide action may be: booleans and numbers. Strings and bytes convert to numbers
# (np.asarray("1", dtype=float) == 1.0) but are never actions; objects and complex numbers are not either.
_NUMERIC_KINDS = frozenset("biuf")

GuideCallable = Callable[[Any, dict[str, Any]], Any]
"""``guide(obs, info) -> action | None``: the guide's action for ``obs`` (``info`` is the env's, unchanged)."""


@runtime_checkable
class GuideAgent(Protocol):
    """A guide with an episode lifecycle, the protocol of :class:`GuideWrapper`'s third kind of guide.

    ``source`` is what the wrapper's ``agent_source(wrapper)`` returns (by default ``wrapper.unwrapped``):

    * ``reset(source)`` after every ``env.reset()``, before the first ``act`` of the episode;
    * ``act(source)`` once per observation returned by ``reset`` and by every ``step`` that does not end the
      episode; it answers the action for that observation, or ``None`` for none.

    ``rule_agents.RuleAgent`` (``reset(sim)``, ``act(sim)``) fits it with ``agent_source=lambda w: w.unwrapped.sim``.
    """

    def reset(self, source: Any) -> None: ...

    def act(self, source: Any) -> Any: ...


@runtime_checkable
class PredictingGuide(Protocol):
    """A trained model as a guide: SB3's ``predict`` (``BaseAlgorithm``, ``BasePolicy``, recurrent or not)."""

    def predict(
        self,
        observation: Any,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[Any, tuple[np.ndarray, ...] | None]: ...


def as_action_space_element(action: Any, space: spaces.Space) -> np.ndarray | None:
    """The guide action as an element of ``space`` (an array of the space's dtype and shape), or ``None``.

    ``None`` when the action is not an element: ``None`` itself, strings and bytes (even numeric ones), objects,
    complex or non-finite numbers, the wrong number of entries, non-integers for Discrete/MultiDiscrete/MultiBinary,
    values outside ``Discrete(n, start)``, ``MultiDiscrete(nvec, start)``, ``{0, 1}`` or a Box's bounds. A
    Discrete action comes back as a 0-d array; any action of the right size is reshaped to the space's shape.
    Other spaces (RecurrentPPO trains on none) get ``space.contains`` of the action as a numeric array.

    :param action: the guide's answer (a number, a sequence, an array)
    :param space: the env's action space
    :return: the action as ``space`` holds it, or ``None`` when it is not one of its elements
    """
    if action is None or isinstance(action, str | bytes):
        return None
    try:
        raw = np.asarray(action)
    except (TypeError, ValueError):  # ragged sequences
        return None
    if raw.dtype.kind not in _NUMERIC_KINDS:
        return None
    values = raw.astype(np.float64).reshape(-1)
    if not np.all(np.isfinite(values)):
        return None
    if isinstance(space, spaces.Discrete):
        if values.size != 1 or values[0] != np.round(values[0]):
            return None
        if not int(space.start) <= values[0] < int(space.start) + int(space.n):
            return None
        return np.asarray(values[0], dtype=space.dtype)
    if isinstance(space, spaces.MultiDiscrete | spaces.MultiBinary | spaces.Box):
        shape = tuple(space.shape)
        if values.size != int(np.prod(shape)):
            return None
        values = values.reshape(shape)
        if isinstance(space, spaces.MultiDiscrete):
            low, high = np.asarray(space.start, dtype=np.float64), np.asarray(space.start + space.nvec - 1, dtype=np.float64)
        elif isinstance(space, spaces.MultiBinary):
            low, high = np.zeros(shape), np.ones(shape)
        else:
            # Compare in the Box's dtype, as Box.contains does: a float64 guide rounded onto a float32 bound is inside.
            cast = values.astype(space.dtype)
            if np.issubdtype(space.dtype, np.integer) and not np.array_equal(cast, values):
                return None
            return cast if bool(np.all(cast >= space.low) and np.all(cast <= space.high)) else None
        if not np.array_equal(values, np.round(values)) or np.any(values < low) or np.any(values > high):
            return None
        return values.astype(space.dtype)
    return raw if space.contains(raw) else None


def _unwrapped(wrapper: GuideWrapper) -> Any:
    return wrapper.unwrapped


class GuideWrapper(gym.Wrapper):
    """Puts a guide's action for each observation into ``info[guide_key]``, the channel IOBC learns from.

    At ``reset`` and at every ``step`` that does not end the episode, the guide is asked for an action for the
    observation being returned. An element of the action space (:func:`as_action_space_element`) goes into
    ``info[guide_key]``; ``None`` leaves the key out; anything else is counted in :attr:`invalid_guide_actions`,
    flagged with ``info["guide_invalid"] = True`` and not sent. Steps that end the episode (terminated or
    truncated) carry no guide: their observation is never acted on (a VecEnv resets and IOBC reads the reset's).

    The wrapper owns the key: a value that the inner env put there is replaced, or removed when the guide has
    none. A callable that wants to keep it reads it from the ``info`` it receives
    (``lambda obs, info: info.get("guide_action", my_guide(obs))``).

    Which kind of guide ``guide`` is, in this order: it has ``predict`` (a trained model), it has ``reset`` and
    ``act`` (a :class:`GuideAgent`), it is callable (``guide(obs, info)``). The guide is the object itself, not a
    copy; with ``SubprocVecEnv`` each worker gets its own pickled copy.

    :param env: the env to guide
    :param guide: a callable ``guide(obs, info) -> action | None``, a trained model (``predict``), or a
        :class:`GuideAgent` (``reset(source)``, ``act(source) -> action | None``)
    :param guide_key: the info key to fill (``IOBCRecurrentPPO``'s ``guide_key``)
    :param deterministic: for a trained model: its most likely action (``True``) or a sampled one
    :param agent_source: for a guide agent: what its ``reset`` and ``act`` receive, computed from this wrapper at
        each call; by default the unwrapped env. This wrapper's :attr:`last_action` is there for guides that replan
        from the action actually taken.
    """

    def __init__(
        self,
        env: gym.Env,
        guide: GuideCallable | PredictingGuide | GuideAgent,
        guide_key: str = "guide_action",
        deterministic: bool = True,
        agent_source: Callable[[GuideWrapper], Any] | None = None,
    ) -> None:
        super().__init__(env)
        if callable(getattr(guide, "predict", None)):
            self.guide_kind = "model"
        elif callable(getattr(guide, "reset", None)) and callable(getattr(guide, "act", None)):
            self.guide_kind = "agent"
        elif callable(guide):
            self.guide_kind = "callable"
        else:
            raise TypeError(
                "guide must be a callable guide(obs, info), a trained model with predict(), or an object with "
                f"reset(source) and act(source); got {type(guide).__name__}"
            )
        self.guide = guide
        self.guide_key = guide_key
        self.deterministic = deterministic
        self.agent_source = agent_source if agent_source is not None else _unwrapped
        self.invalid_guide_actions = 0
        """Guide answers that were not elements of the action space (never sent), over the wrapper's life."""
        self.last_action: Any = None
        """The action of the step that returned the current observation (``None`` after ``reset``)."""
        self._model_state: tuple[np.ndarray, ...] | None = None
        self._episode_start = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.last_action = None
        self._model_state = None
        self._episode_start = True
        if self.guide_kind == "agent":
            self.guide.reset(self.agent_source(self))  # type: ignore[union-attr]
        return obs, self._with_guide(obs, info)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.last_action = action
        if terminated or truncated:
            info = dict(info)
            info.pop(self.guide_key, None)
            return obs, reward, terminated, truncated, info
        return obs, reward, terminated, truncated, self._with_guide(obs, info)

    def _ask_guide(self, obs: Any, info: dict[str, Any]) -> Any:
        """The guide's raw answer for ``obs``, whatever its kind."""
        if self.guide_kind == "model":
            action, self._model_state = self.guide.predict(  # type: ignore[union-attr]
                obs,
                state=self._model_state,
                episode_start=np.array([self._episode_start]),
                deterministic=self.deterministic,
            )
            self._episode_start = False
            return action
        if self.guide_kind == "agent":
            return self.guide.act(self.agent_source(self))  # type: ignore[union-attr]
        return self.guide(obs, info)  # type: ignore[operator]

    def _with_guide(self, obs: Any, info: dict[str, Any]) -> dict[str, Any]:
        raw = self._ask_guide(obs, info)
        out = dict(info)  # never change a dict the inner env may keep and hand out again
        out.pop(self.guide_key, None)
        if raw is None:
            return out
        action = as_action_space_element(raw, self.action_space)
        if action is None:
            self.invalid_guide_actions += 1
            out["guide_invalid"] = True
            return out
        out[self.guide_key] = action[()] if action.ndim == 0 else action  # Discrete: a numpy integer, as sample() gives
        return out


__all__ = ["GuideAgent", "GuideCallable", "GuideWrapper", "PredictingGuide", "as_action_space_element"]
