"""What the library expects of an env, as ``typing.Protocol`` classes: the only way it knows an env's features.

The library never imports an env package. Each feature below is optional and found by duck typing on
``env.unwrapped`` (or on the action space); ``isinstance(x, Protocol)`` works for all of them
(``runtime_checkable``: it checks that the names exist, not their signatures). docs/protocols.md is this module
on one page.

=====================  ==========================================  ==================================================
protocol               who reads it                                what it enables
=====================  ==========================================  ==================================================
:class:`GuidedEnv`     :class:`~sb3_iobc.IOBCRecurrentPPO`         the guide's action in ``info["guide_action"]``
:class:`TokenGrammar`  :class:`~sb3_iobc.AutoregressiveLstmPolicy`  masked autoregressive sentences (``token_grammar``
                                                                   on a ``MultiDiscrete`` action space)
:class:`CurriculumEnv` :class:`~sb3_iobc.CurriculumCallback`        levels sampled from a distribution the callback sets
:class:`RenderableMap` :class:`~sb3_iobc.tensorboard.DashboardCallback`  map images and value maps in TensorBoard
=====================  ==========================================  ==================================================
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class GuidedEnv(Protocol):
    """An env whose ``info`` carries the guide's action for the observation returned beside it.

    Nothing needs to be implemented: ``reset`` and ``step`` put ``info["guide_action"]`` (an element of the action
    space) for the observation they return, and leave it out where there is no guide. ``IOBCRecurrentPPO(...,
    guide_key=...)`` reads another key. :class:`sb3_iobc.GuideWrapper` adds the channel to any env from a callable,
    a rule agent or a trained model.
    """

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]: ...

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]: ...


@runtime_checkable
class TokenGrammar(Protocol):
    """A token-sentence grammar automaton, the ``token_grammar`` attribute of a ``MultiDiscrete([V] * L)`` space.

    With S automaton states and V tokens:

    * ``num_states`` S and ``initial_state``;
    * ``transitions``: ``(S, V)`` ints, the state after each token;
    * ``allowed``: ``(S, V)`` bools, the tokens the grammar allows in each state (never a row of all False);
    * ``mask_rows``: ``(S,)`` ints, the row of the observation's ``(K, V)`` mask that further restricts each state
      (-1: none), and ``mask_key``, that mask's observation key;
    * optionally ``coordinate_axes`` (``(S,)``: 0 for a map column, 1 for a map row, -1 elsewhere) and
      ``spatial_key`` (the ``(C, N, N)`` image those coordinate tokens index), for the policy's spatial head.
    """

    num_states: int
    initial_state: int
    transitions: np.ndarray
    allowed: np.ndarray
    mask_rows: np.ndarray
    mask_key: str | None


@runtime_checkable
class CurriculumEnv(Protocol):
    """An env that samples its level at every reset from a distribution over levels ``1..num_levels``.

    :class:`~sb3_iobc.CurriculumCallback` calls ``set_level_distribution`` through ``VecEnv.env_method`` and reads
    each finished episode's ``info["level"]`` (1-based) and ``info["is_success"]``. ``guided_levels`` (optional)
    names the levels whose guide fills the guide channel; the callback uses it for ``guided_share``.
    """

    num_levels: int

    def set_level_distribution(self, probs: Sequence[float] | np.ndarray) -> None: ...

    def get_level_distribution(self) -> np.ndarray: ...


@runtime_checkable
class RenderableMap(Protocol):
    """An env that draws its state as a map, for the TensorBoard images of :class:`~sb3_iobc.tensorboard.DashboardCallback`.

    * ``render_frame(overlay=None)``: ``(H, W, 3)`` uint8, the current state; ``overlay`` an optional ``(N, N)``
      heatmap in [0, 1] blended over the map;
    * ``spatial_probe(obs, unit=0, stride=1)`` (optional): copies of ``obs`` with one own unit on every
      ``stride``-th cell and the grid's shape, for :func:`~sb3_iobc.tensorboard.value_map`.
    """

    def render_frame(self, overlay: np.ndarray | None = None) -> np.ndarray: ...


def curriculum_env_attributes(env: Any) -> tuple[int, tuple[int, ...]] | None:
    """``(num_levels, guided_levels)`` of a VecEnv's first sub-env if it is a :class:`CurriculumEnv`, else ``None``.

    Works through VecEnv wrappers and subprocesses (``get_attr`` / ``has_attr``).
    """
    try:
        has = env.has_attr("set_level_distribution") and env.has_attr("num_levels")
    except (AttributeError, EOFError, BrokenPipeError):
        return None
    if not has:
        return None
    num_levels = int(env.get_attr("num_levels", indices=[0])[0])
    guided: tuple[int, ...] = ()
    if env.has_attr("guided_levels"):
        guided = tuple(int(k) for k in env.get_attr("guided_levels", indices=[0])[0])
    return num_levels, guided


__all__ = ["CurriculumEnv", "GuidedEnv", "RenderableMap", "TokenGrammar", "curriculum_env_attributes"]
