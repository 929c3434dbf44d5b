"""Callbacks of IOBC: the β schedule (paper §3.7) and the level curriculum (paper §3.4, §3.8).

Both keep their state ON THE MODEL (``model.iobc_beta*``, ``model.curriculum_state``), so ``model.save`` /
``Model.load`` and rl-zoo's ``-i`` resume continue at the same β and level.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from statistics import NormalDist
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import TensorBoardOutputFormat

from sb3_iobc.common import distributed
from sb3_iobc.protocols import curriculum_env_attributes

TIME_SCHEDULES = ("linear", "constant", "exponential")
"""Schedules where β is a function of the step count alone (:func:`beta_at`)."""
SCHEDULES = (*TIME_SCHEDULES, "adaptive")
"""Every ``BetaScheduleCallback(schedule=...)``: the time schedules and the performance-matching ``adaptive`` one."""
SAMPLINGS = ("linear", "uniform", "highest")


def beta_at(step: int, initial: float, final: float, decay_steps: int, schedule: str) -> float:
    """β after ``step`` environment steps.

    * ``linear``: from ``initial`` to ``final`` in a straight line over ``decay_steps``, then ``final``;
    * ``exponential``: ``final + (initial - final) · (e^{-5f} - e^{-5}) / (1 - e^{-5})`` with ``f = step / decay_steps``,
      a fast early decay that still reaches ``final`` exactly at ``decay_steps``;
    * ``constant``: ``initial`` forever.

    ``adaptive`` is the ``linear`` formula with ``step`` the env steps during which the agent matched the guides
    (:class:`BetaScheduleCallback`).
    """
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")
    if schedule == "constant":
        return initial
    frac = min(max(step / decay_steps, 0.0), 1.0)
    if schedule in ("linear", "adaptive"):
        return initial + (final - initial) * frac
    shape = (math.exp(-5.0 * frac) - math.exp(-5.0)) / (1.0 - math.exp(-5.0))
    return final + (initial - final) * shape


def guide_match(
    windows: Mapping[int, Sequence[float]], guide_win_rates: Mapping[int, float], match_ratio: float, min_episodes: int
) -> tuple[bool, dict[int, float]]:
    """Whether the agent wins its guided levels about as often as their guides do: the ``adaptive`` schedule's signal.

    A watched level (a key of ``guide_win_rates``) counts once the agent has played it (its window is not empty);
    it matches when its window holds at least ``min_episodes`` outcomes and their mean reaches ``match_ratio`` times
    the guide's own win rate. The agent matches when at least one watched level counts and every one that counts
    matches, so a level just reached (too few episodes yet) or one the agent wins less often than its guide holds β,
    while a level never played (locked by the curriculum) does not.

    :param windows: the agent's recent outcomes (1 win, 0 loss) per level
    :param guide_win_rates: the guide's win rate per guided level, each in (0, 1]
    :param match_ratio: the share of the guide's win rate that counts as matching it, in (0, 1]
    :param min_episodes: outcomes a level needs before it can match
    :return: the verdict, and per counted level the agent's windowed win rate divided by the guide's
    """
    ratios: dict[int, float] = {}
    matched = True
    for level, guide_rate in sorted(guide_win_rates.items()):
        window = windows.get(level) or ()
        if not len(window):
            continue
        ratios[level] = float(np.mean(window)) / guide_rate
        # The tolerance keeps exact ties (19 of 20 at 0.95 · 1.0) on the matching side despite float rounding.
        matched &= len(window) >= min_episodes and ratios[level] >= match_ratio - 1e-12
    return matched and bool(ratios), ratios


def level_match(
    windows: Mapping[int, Sequence[float]], guide_win_rates: Mapping[int, float], match_ratio: float, min_episodes: int
) -> dict[int, bool]:
    """Per watched level, whether the agent matches that level's guide (the per-level clocks of the ``adaptive``
    schedule): at least ``min_episodes`` outcomes in its window whose mean reaches ``match_ratio`` times the guide's
    rate. A level never played does not match (it keeps its guidance until the agent has shown it)."""
    return {
        level: len(windows.get(level) or ()) >= min_episodes
        and float(np.mean(windows[level])) / rate >= match_ratio - 1e-12  # the tolerance of guide_match
        for level, rate in sorted(guide_win_rates.items())
    }


def is_finite_non_negative(value: Any) -> bool:
    """Whether ``value`` is a real number, finite and >= 0: what every β must be. A bool is not (a YAML ``yes`` is
    ``True``, an int), nor is a string (it would reach ``math.isfinite``'s TypeError)."""
    return not isinstance(value, bool) and isinstance(value, numbers.Real) and math.isfinite(value) and float(value) >= 0


def is_positive_integer(value: Any) -> bool:
    """Whether ``value`` is an integer >= 1 (a Python or numpy int, not a bool): a level, a count, a step period."""
    return not isinstance(value, bool) and isinstance(value, int | np.integer) and bool(value >= 1)


def is_win_rate(value: Any) -> bool:
    """Whether ``value`` is a win rate in (0, 1] (an int or a float, not a bool): a guide's, or a copy's at the pass."""
    return not isinstance(value, bool) and isinstance(value, int | float) and 0.0 < value <= 1.0


def check_level_beta(level_beta: Any, name: str = "iobc_level_beta") -> dict[int, float] | None:
    """A per-level β table (``iobc_level_beta``, ``level_final_beta``) as ``{level: β}`` with levels >= 1 and finite
    β >= 0 (``None`` stays ``None``), or a ValueError that names ``name`` and the bad entry. Levels may be strings of
    digits (YAML, JSON, a saved model); 0 is kept for "no level", the steps whose info names none."""
    if level_beta is None:
        return None
    if not isinstance(level_beta, Mapping):
        raise ValueError(f"{name} must be a mapping {{level: beta}}, got {level_beta!r}")
    checked: dict[int, float] = {}
    for level, beta in level_beta.items():
        if isinstance(level, str) and level.strip().isdigit():
            key = int(level)
        elif isinstance(level, int | np.integer) and not isinstance(level, bool):
            key = int(level)
        else:
            key = 0
        if key < 1:
            raise ValueError(f"{name}: levels must be integers >= 1, got {level!r}")
        if key in checked:
            raise ValueError(f"{name}: level {key} is named twice ({level!r})")
        if not is_finite_non_negative(beta):
            raise ValueError(f"{name}[{level!r}] must be a finite number >= 0, got {beta!r}")
        checked[key] = float(beta)
    return checked


def _check_level_final_beta(
    level_final_beta: Any, per_level: bool, watched: Mapping[int, float], initial_beta: float | None
) -> dict[int, float]:
    """``level_final_beta`` as ``{level: floor}`` for watched levels (:func:`check_level_beta`, then the watched levels
    and ``initial_beta``), or a ValueError that names the bad entry."""
    if level_final_beta is None:
        return {}
    if not per_level:
        raise ValueError("level_final_beta is per_level=True's (a floor per level's own clock); per_level is False")
    floors = check_level_beta(level_final_beta, "level_final_beta") or {}
    for level, value in floors.items():
        if level not in watched:
            raise ValueError(f"level_final_beta: level {level!r} is not one of the watched levels {sorted(watched)}")
        if initial_beta is not None and value > initial_beta:
            raise ValueError(f"level_final_beta[{level!r}]={value!r} must not exceed initial_beta={initial_beta!r}")
    return floors


def _check_guide_win_rates(guide_win_rates: Any) -> dict[int, float]:
    """``guide_win_rates`` as ``{level: rate}`` (YAML and JSON may give the levels as strings), or a ValueError."""
    if not isinstance(guide_win_rates, Mapping) or not guide_win_rates:
        raise ValueError(
            "schedule='adaptive' needs guide_win_rates, the guide's win rate per guided level, e.g. "
            f"{{1: 1.0, 2: 0.95, 3: 0.52}} (python -m rule_agents.evaluate measures them), got {guide_win_rates!r}"
        )
    rates: dict[int, float] = {}
    for level, rate in guide_win_rates.items():
        try:
            key = int(level)
        except (TypeError, ValueError):
            key = 0
        if key < 1 or isinstance(level, bool | float):
            raise ValueError(f"guide_win_rates: levels must be positive integers, got {level!r}")
        if not is_win_rate(rate):
            raise ValueError(f"guide_win_rates[{level!r}] must be a win rate in (0, 1], got {rate!r}")
        rates[key] = float(rate)
    return rates


def _finished_episodes(locals_: dict[str, Any], level_key: str, success_key: str) -> list[tuple[int, int, bool]]:
    """``(env index, level, won)`` of the episodes that ended at this step of the training env (SB3's ``locals``)."""
    infos = locals_.get("infos", [])
    dones = locals_.get("dones", np.zeros(len(infos), dtype=bool))
    return [
        (i, int(info[level_key]), bool(info[success_key]))
        for i, (done, info) in enumerate(zip(dones, infos, strict=False))
        if done and level_key in info and success_key in info
    ]


def _in_global_order(per_rank: list[list[tuple[int, int, int, bool]]]) -> list[tuple[int, bool]]:
    """Every rank's ``(step, env, level, won)`` episodes as ``(level, won)``, by step, then rank, then env: the order
    one process stepping every rank's envs would record them in, the same on every rank."""
    episodes = sorted((step, rank, env, level, won) for rank, mine in enumerate(per_rank) for step, env, level, won in mine)
    return [(level, won) for *_, level, won in episodes]


class BetaScheduleCallback(BaseCallback):
    """Decays the IOBC weight ``model.iobc_beta`` before every ``train()`` (at the end of each rollout).

    **Time schedules** (``linear``, ``exponential``, ``constant``: :func:`beta_at`): β is a function of
    ``model.num_timesteps``, which is saved with the model, so a reloaded model resumes with the right β. The paper
    decays β = 2 linearly to 0 over 40 M steps. In a data-parallel run ``num_timesteps`` counts the steps of all
    ranks (:mod:`sb3_iobc.common.distributed`), so β follows the global step count.

    **Adaptive** (``schedule="adaptive"``, performance matching): the linear schedule's clock runs only while the agent
    wins its guided levels about as often as their guides do. At the end of every rollout the agent's windowed win rate
    on each guided level it has played is compared with the guide's own win rate (``guide_win_rates``, measured
    beforehand: ``python -m rule_agents.evaluate``; on a level guided by a copy of the agent's own policy, the copy's
    rate, :meth:`target_win_rates`); when every such level reaches ``match_ratio`` times its guide's
    rate (:func:`guide_match`), the rollout's env steps are added to the matched steps ``m``, and β =
    ``initial + (final - initial) · min(m / decay_steps, 1)``. So β never rises (but see ``reversible``), stays in
    [``final``, ``initial``], reaches ``final`` after ``decay_steps`` matched steps, and holds while the agent is still
    below the guide, e.g. on a level the curriculum has just opened. With ``reversible=True`` the clock also runs
    backwards (never below 0) over a rollout that ends with the agent *observed* below a guide (a level with at least
    ``min_episodes`` outcomes in its window, under ``match_ratio`` of its guide's rate): β rises again, at the rate it
    fell, when the agent forgets what it had matched, and a level without enough outcomes still only holds it. A
    reversible clock stops at ``decay_steps``, so β starts rising at the first rollout the agent is seen below, however
    long it had matched before (an uncapped clock would first run back through every matched step past the decay). The idea
    is that of Jump-Start RL (Uchendu et al., 2023), which hands control from a guide-policy to the learner as the
    learner's measured performance reaches a reference; docs/algorithm.md compares it with the Q-filter of Nair et al.
    (2018). Outcomes are read like the curriculum reads them (``info[level_key]``, ``info[success_key]`` of every
    finished episode of the training env) and kept in the callback's own windows, so the rule neither needs a
    :class:`CurriculumCallback` nor depends on the order of the callbacks. Its state (``model.iobc_beta_state``: the
    matched steps, the step of the last check and the windows) is saved with the model. Data parallel: each rank keeps
    the rollout's outcomes and at its end every rank records every rank's, in the same order, so β is the same on all
    ranks.

    **Per level** (``schedule="adaptive", per_level=True``): besides the rule above, each watched level has a clock
    of its own that runs only while the agent matches THAT level's guide (its window holds ``min_episodes`` outcomes
    whose mean reaches ``match_ratio`` times the level's rate), and the model's ``iobc_level_beta[level]`` follows
    it: a level hands over as soon as the agent has caught up with its guide, whatever the other levels do, and a
    level the agent still loses keeps its guidance. The steps of levels that are not watched keep ``iobc_beta``,
    the all-levels rule. Use it where the guides of different levels are learnt at different speeds (one agent
    distilled from per-level experts: docs/results.md).

    TensorBoard, adaptive only (``iobc/adaptive/``): ``matched`` (1 when the agent matched the guides at this
    rollout's end, so β fell unless already at ``final_beta``), with ``reversible`` ``below`` (1 when it was observed
    below a guide, so the clock ran back unless already at 0), ``matched_steps``, and per counted guided level
    ``win_rate_ratio/level_K`` (the agent's windowed win rate over the guide's), per level with ``per_level``
    ``matched_steps/level_K``; ``iobc/beta`` (and ``iobc/beta_level_K``) are recorded by the model.

    :param decay_steps: environment steps (summed over envs) over which β reaches ``final_beta``; with ``adaptive``,
        steps during which the agent matched the guides
    :param initial_beta: β at step 0; ``None`` uses the model's ``iobc_beta_initial`` (its constructor's ``iobc_beta``)
    :param final_beta: β after ``decay_steps``
    :param schedule: ``"linear"`` (default), ``"exponential"``, ``"constant"`` or ``"adaptive"``
    :param guide_win_rates: ``adaptive`` only, and required there: the guide's own win rate per guided level,
        ``{level: rate}`` with rates in (0, 1]; the levels named are the ones watched
    :param match_ratio: ``adaptive``: the share of a guide's win rate the agent must reach on its level, in (0, 1]
    :param window: ``adaptive``: outcomes per level in the agent's win-rate window
    :param min_episodes: ``adaptive``: outcomes a level needs in its window before it can match
    :param level_key: ``adaptive``: info key of the episode's level
    :param success_key: ``adaptive``: info key of the episode's outcome
    :param per_level: ``adaptive`` only: also one β per watched level, from that level's own matched steps
        (``model.iobc_level_beta``)
    :param level_final_beta: ``per_level`` only: ``{level: β}``, the floor a watched level's β decays to instead of
        ``final_beta`` (e.g. a small cloning term kept on levels whose guide the agent can match, none on a level it
        must outgrow)
    :param reversible: ``adaptive`` only: the matched-step clocks (the all-levels one and, with ``per_level``, each
        level's) run backwards while the agent is observed below the guide, so β rises back toward ``initial_beta``
        on a level the agent has forgotten; they stop at ``decay_steps``, so β rises at the first rollout below
    :param verbose: 1 prints when an adaptive β starts to fall, when it reaches ``final_beta`` and, with
        ``reversible``, when it rises again
    """

    def __init__(
        self,
        decay_steps: int,
        initial_beta: float | None = None,
        final_beta: float = 0.0,
        schedule: str = "linear",
        guide_win_rates: Mapping[int, float] | None = None,
        match_ratio: float = 0.9,
        window: int = 50,
        min_episodes: int = 20,
        level_key: str = "level",
        success_key: str = "is_success",
        per_level: bool = False,
        level_final_beta: Mapping[int, float] | None = None,
        reversible: bool = False,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")
        if isinstance(decay_steps, bool) or not isinstance(decay_steps, int | float) or int(decay_steps) <= 0:
            raise ValueError(f"decay_steps must be a positive number of environment steps, got {decay_steps!r}")
        for name, value in (("initial_beta", initial_beta), ("final_beta", final_beta)):
            if value is not None and not is_finite_non_negative(value):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if initial_beta is not None and final_beta > initial_beta:
            raise ValueError(f"final_beta={final_beta!r} must not exceed initial_beta={initial_beta!r}: β decays toward it")
        if schedule == "adaptive":
            self.guide_win_rates = _check_guide_win_rates(guide_win_rates)
        elif guide_win_rates is not None:
            raise ValueError(f"guide_win_rates is used by schedule='adaptive' only, and schedule is {schedule!r}")
        else:
            self.guide_win_rates = {}
        for name, flag in (("per_level", per_level), ("reversible", reversible)):
            if not isinstance(flag, bool | np.bool_):  # a YAML "false" is a string, and bool("false") is True
                raise ValueError(f"{name} must be true or false, got {flag!r}")
        if per_level and schedule != "adaptive":
            raise ValueError(f"per_level=True needs schedule='adaptive' (one clock per level), got schedule={schedule!r}")
        if reversible and schedule != "adaptive":
            raise ValueError(f"reversible=True runs the adaptive clocks backwards: it needs schedule='adaptive', got "
                             f"schedule={schedule!r}")  # fmt: skip
        self.level_final_beta = _check_level_final_beta(level_final_beta, per_level, self.guide_win_rates, initial_beta)
        if isinstance(match_ratio, bool) or not isinstance(match_ratio, int | float) or not 0.0 < match_ratio <= 1.0:
            raise ValueError(f"match_ratio must be in (0, 1], got {match_ratio!r}")
        if (
            any(isinstance(n, bool) or not isinstance(n, int) for n in (window, min_episodes))
            or window < 1
            or not 1 <= min_episodes <= window
        ):
            raise ValueError(
                f"need window >= 1 and 1 <= min_episodes <= window, got window={window!r}, min_episodes={min_episodes!r}"
            )
        self.decay_steps = int(decay_steps)
        self.initial_beta = initial_beta
        self.final_beta = float(final_beta)
        self.schedule = schedule
        self.match_ratio = float(match_ratio)
        self.window = window
        self.min_episodes = min_episodes
        self.level_key = level_key
        self.success_key = success_key
        self.per_level = bool(per_level)
        self.reversible = bool(reversible)
        # adaptive: this rollout's finished episodes on watched levels, (step, env, level, won), recorded at its end
        self._pending: list[tuple[int, int, int, bool]] = []

    def _init_callback(self) -> None:
        if not hasattr(self.model, "iobc_beta"):
            raise TypeError(
                "BetaScheduleCallback needs a model with an iobc_beta attribute (an IOBC algorithm), "
                f"got {type(self.model).__name__}"
            )
        if self.schedule == "adaptive" and not getattr(self.model, "iobc_beta_state", None):
            self.model.iobc_beta_state = {  # type: ignore[attr-defined]
                "matched_steps": 0,
                "checked_at": int(self.model.num_timesteps),
                "windows": {},
            }
        if self.per_level:
            if not hasattr(self.model, "iobc_level_beta"):
                raise TypeError(
                    f"BetaScheduleCallback(per_level=True) needs a model with per-level β (iobc_level_beta), got "
                    f"{type(self.model).__name__}"
                )
            # A level new to the state (a run saved before per_level, or a level added to guide_win_rates) starts at
            # the all-levels clock: every level the agent had played matched while that clock ran, so β does not jump.
            steps = self.state.setdefault("level_matched_steps", {})
            for level in self.guide_win_rates:
                steps.setdefault(str(level), int(self.state["matched_steps"]))
        self._pending = []

    @property
    def state(self) -> dict[str, Any]:
        """``adaptive``: the matched steps, the step of the last check and the outcome windows (on the model)."""
        return self.model.iobc_beta_state  # type: ignore[attr-defined]

    def _initial(self) -> float:
        if self.initial_beta is not None:
            return self.initial_beta
        model: Any = self.model
        return float(getattr(model, "iobc_beta_initial", model.iobc_beta))

    def current_beta(self) -> float:
        step = int(self.state["matched_steps"]) if self.schedule == "adaptive" else self.model.num_timesteps
        return beta_at(step, self._initial(), self.final_beta, self.decay_steps, self.schedule)

    def current_level_beta(self) -> dict[int, float]:
        """``per_level``: β of each watched level, from that level's matched steps."""
        steps = self.state["level_matched_steps"]
        initial = self._initial()
        return {
            level: beta_at(
                int(steps[str(level)]),
                initial,
                min(self.level_final_beta.get(level, self.final_beta), initial),
                self.decay_steps,
                self.schedule,
            )
            for level in sorted(self.guide_win_rates)
        }

    def _apply(self) -> None:
        self.model.iobc_beta = self.current_beta()  # type: ignore[attr-defined]
        if self.per_level:  # over the model's table: levels the callback does not watch keep their entries
            own = check_level_beta(getattr(self.model, "iobc_level_beta", None)) or {}
            self.model.iobc_level_beta = {**own, **self.current_level_beta()}  # type: ignore[attr-defined]

    def target_win_rates(self) -> dict[int, float]:
        """``adaptive``: the win rate each watched level's agent is measured against: its guide's
        (``guide_win_rates``), or, on a level the model guides with a copy of its own policy
        (``model.level_guide_win_rates``, :meth:`~sb3_iobc.common.iobc.IOBCMixin.set_level_guide`), the copy's."""
        own = getattr(self.model, "level_guide_win_rates", None) or {}
        return {
            level: rate if own.get(str(level)) is None else float(own[str(level)])
            for level, rate in self.guide_win_rates.items()
        }

    def windows(self) -> dict[int, list[float]]:
        """``adaptive``: the agent's recent outcomes per watched level (oldest first)."""
        return {int(k): v for k, v in self.state["windows"].items()}

    def _on_training_start(self) -> None:
        self._apply()

    def _on_step(self) -> bool:
        if self.schedule != "adaptive":
            return True
        for i, level, won in _finished_episodes(self.locals, self.level_key, self.success_key):
            if level in self.guide_win_rates:
                self._pending.append((self.n_calls, i, level, won))
        return True

    def _on_rollout_end(self) -> None:
        if self.schedule == "adaptive":
            self._check_guide_match()
        self._apply()

    def _moved_clock(self, steps: int, matched: bool, below: bool, elapsed: int) -> int:
        """A matched-step clock after a rollout of ``elapsed`` env steps: forward while ``matched``; with ``reversible``,
        back (never below 0) while observed ``below`` a guide, and stopped at ``decay_steps``, where β is final: steps
        matched past it would have to be run back before β could rise, so a level forgotten after a long hand-over
        would get no guidance back (a state saved uncapped is capped when it runs back)."""
        cap = int(self.decay_steps)
        if matched:
            return min(cap, steps + elapsed) if self.reversible else steps + elapsed
        if self.reversible and below:
            return max(0, min(cap, steps) - elapsed)
        return steps

    def _check_guide_match(self) -> None:
        """Record every rank's episodes of this rollout (by step, then rank, then env: the same order on every rank),
        and advance the matched steps by the rollout's env steps if the agent now matches the guides (with
        ``reversible``, take them back if it is observed below one; with ``per_level``, each level's clock too)."""
        gathered = distributed.gather_objects(self._pending)
        self._pending = []
        state = self.state
        for level, won in _in_global_order(gathered):
            window = state["windows"].setdefault(str(level), [])
            window.append(1.0 if won else 0.0)
            del window[: -self.window]
        windows = self.windows()
        targets = self.target_win_rates()
        matched, ratios = guide_match(windows, targets, self.match_ratio, self.min_episodes)
        now = int(self.model.num_timesteps)  # global in a data-parallel run, complete at the rollout's end
        before = self.current_beta()
        elapsed = max(0, now - int(state["checked_at"]))
        verdicts = level_match(windows, targets, self.match_ratio, self.min_episodes)
        below = {level for level, ok in verdicts.items() if not ok and len(windows.get(level) or ()) >= self.min_episodes}
        state["matched_steps"] = self._moved_clock(int(state["matched_steps"]), matched, bool(below), elapsed)
        if self.per_level:
            for level, level_matched in verdicts.items():
                key = str(level)
                steps = int(state["level_matched_steps"][key])
                state["level_matched_steps"][key] = self._moved_clock(steps, level_matched, level in below, elapsed)
                self.logger.record(f"iobc/adaptive/matched_steps/level_{level}", int(state["level_matched_steps"][key]))
        state["checked_at"] = now
        self.logger.record("iobc/adaptive/matched", float(matched))
        if self.reversible:
            self.logger.record("iobc/adaptive/below", float(bool(below)))
        self.logger.record("iobc/adaptive/matched_steps", int(state["matched_steps"]))
        for level, ratio in ratios.items():
            self.logger.record(f"iobc/adaptive/win_rate_ratio/level_{level}", ratio)
        after = self.current_beta()
        rates = ", ".join(f"level {k}: {r:.0%} of its guide's win rate" for k, r in ratios.items())
        if self.verbose and distributed.is_main_process() and after > before:
            print(f"Adaptive β: the agent is below a guide ({rates}); β rises to {after:.3g} at {now} steps")
        if self.verbose and distributed.is_main_process() and after < before:
            if before == self._initial():
                print(f"Adaptive β: the agent matches the guides ({rates}); β starts to fall at {now} steps")
            if after == self.final_beta:
                print(f"Adaptive β: β reached {self.final_beta:g} at {now} steps")


def level_weights(
    max_level: int, sampling: str, guided_levels: tuple[int, ...], guided_share: float | None, num_levels: int
) -> np.ndarray:
    """Sampling probabilities over levels ``1..num_levels`` given the highest unlocked level.

    * ``linear`` (default): weight ∝ level index over the unlocked levels (higher levels more often, paper §3.8);
    * ``uniform``: equal weights over the unlocked levels;
    * ``highest``: only the highest unlocked level.

    With ``guided_share`` set and both guided and unguided levels unlocked, the guided levels together get that
    share of the probability (their weights keep their ratios).
    """
    w = np.zeros(num_levels)
    unlocked = np.arange(1, max_level + 1)
    if sampling == "linear":
        w[unlocked - 1] = unlocked
    elif sampling == "uniform":
        w[unlocked - 1] = 1.0
    else:
        w[max_level - 1] = 1.0
    if guided_share is not None:
        guided = np.isin(np.arange(1, num_levels + 1), guided_levels) & (w > 0)
        other = ~guided & (w > 0)
        if guided.any() and other.any():
            w[guided] *= guided_share / w[guided].sum()
            w[other] *= (1.0 - guided_share) / w[other].sum()
    return w / w.sum()


def wilson_interval(wins: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a win rate after ``wins`` wins in ``n`` episodes (NaNs for ``n = 0``).

    ``z`` is the standard-normal quantile (1.96: a two-sided 95 % interval); sound at 0 % and 100 %, unlike the
    normal approximation.
    """
    if n <= 0:
        return math.nan, math.nan
    p = wins / n
    zz = z * z
    centre = p + zz / (2 * n)
    spread = z * math.sqrt(p * (1.0 - p) / n + zz / (4 * n * n))
    return max(0.0, (centre - spread) / (1.0 + zz / n)), min(1.0, (centre + spread) / (1.0 + zz / n))


def wilson_lower_bound(wins: float, n: int, z: float) -> float:
    """One-sided Wilson score lower bound of a win rate after ``wins`` wins in ``n`` episodes (0 for ``n = 0``).

    ``z`` is the standard-normal quantile of the confidence (1.645 for 95 %); at ``z = 0`` it is the plain mean.
    Wilson rather than the normal approximation because it stays inside [0, 1] and is accurate for small ``n`` and
    rates near 1, exactly where promotion decisions are made.
    """
    return 0.0 if n <= 0 else wilson_interval(wins, n, z)[0]


def required_wins(n: int, threshold: float, confidence: float) -> int:
    """The fewest wins out of ``n`` whose :func:`wilson_lower_bound` at ``confidence`` reaches ``threshold``.

    ``n + 1`` when even ``n`` wins out of ``n`` are not enough (too few episodes to be that sure).
    """
    z = NormalDist().inv_cdf(confidence)
    for k in range(n + 1):
        # The tolerance keeps exact ties (e.g. 7/10 at 0.7 with z = 0) on the promoting side despite float rounding.
        if wilson_lower_bound(k, n, z) >= threshold - 1e-12:
            return k
    return n + 1


class CurriculumCallback(BaseCallback):
    """Unlocks the next level when the highest unlocked one has proven a win rate; sends the level distribution to the envs.

    Reads every finished episode's ``info[level_key]`` (1-based level) and ``info[success_key]`` (win) from the
    training env's step infos; any env that reports those two keys works. Episodes of an ``EvalCallback``'s env are
    never seen, so evaluation cannot promote. The distribution goes to every env with
    ``env_method("set_level_distribution", probs)`` (which reaches through VecEnv wrappers and subprocesses). The
    env must be a :class:`sb3_iobc.protocols.CurriculumEnv`; ``num_levels`` and ``guided_levels`` come from it unless
    given here.

    Promotion rule: the highest unlocked level promotes when its window holds at least ``min_episodes`` outcomes and
    the one-sided Wilson lower bound (:func:`wilson_lower_bound`) of their win rate at ``confidence`` reaches
    ``promotion_threshold``: "we are ``confidence`` sure this level is won at least that often", so a lucky streak
    does not promote. The test runs after every episode on a sliding window, thousands of times per level, hence
    the high default (97.5 %, z = 1.96): at ``promotion_threshold=0.7`` it asks for 19 of 20, 42 of 50 or 79 of
    100 wins. Simulated (2 000 seeded runs, ``window=50, min_episodes=20``): a level won 50 % of the time was
    promoted within 10 000 episodes in 0.05 % of the runs (the windowed mean alone: 98 %), one won 90 % after a
    median 21 episodes (90th percentile 39), 80 % after 53, 70 % after 404. A short window is retested on fresh
    samples more often: with ``window=20`` the 50 % level promoted in 7.7 % of the runs, so keep ``window >= 50``.
    docs/curriculum.md has the full table. ``confidence=0.5`` (z = 0) is the plain windowed mean of earlier versions.

    State (``model.curriculum_state``): the highest unlocked level, the per-level windows of recent wins, episode
    counts and the env step at which each level was reached. On a resumed ``learn()`` the distribution is re-applied
    and, if every env is at a fresh episode start, the envs are reset again so even the first episodes sample from it.

    Data parallel (``torchrun``, docs/distributed.md): the curriculum is global. The episodes that end on each rank are
    kept until the end of the rollout, then every rank records all ranks' episodes in the same order, so promotions
    happen at rollout ends, on every rank at once, from the union of the ranks' episodes.

    TensorBoard (``curriculum/``): ``max_level``, ``win_rate/level_K``, ``performance_index`` (mean win rate over ALL
    levels, locked or unplayed levels counting 0: the paper's aggregated win rate), ``level_reached_at/level_K``,
    ``level_probability/level_K`` (the sampling distribution, every level), ``episodes/level_K`` (finished episodes
    so far) and a text summary at the end of training; with an IOBC model also ``iobc/guide_agreement/level_K``,
    the share of the rollout's guided steps of level K where the agent's action equalled the guide's.

    :param num_levels: number of levels; ``None`` (default) takes the env's ``num_levels``
    :param initial_levels: levels unlocked at the start (the paper: 3 of 12)
    :param promotion_threshold: win rate of the highest unlocked level that unlocks the next one (the paper: 0.7)
    :param window: episodes per level in the win-rate window
    :param min_episodes: episodes of the highest level needed in its window before it can promote
    :param sampling: ``"linear"``, ``"uniform"`` or ``"highest"`` (see :func:`level_weights`)
    :param guided_levels: the levels that have a guide (for ``guided_share``); ``None`` (default) takes the env's
        ``guided_levels`` (none when it has no such attribute)
    :param guided_share: if set, the probability mass of the guided levels once unguided ones are unlocked
    :param confidence: one-sided confidence of the promotion's Wilson lower bound, in [0.5, 1); 0.5 promotes on the
        windowed mean alone
    :param self_guide_levels: levels whose guide becomes the agent's own policy once the curriculum promotes past
        them: at the end of the rollout in which level K unlocked level K+1 (before that rollout's update), an IOBC
        model's :meth:`~sb3_iobc.common.iobc.IOBCMixin.set_level_guide` copies the policy as level K's guide, with
        the win rate of the window that promoted it (a consolidation guide: what the agent had when it passed,
        against forgetting it while the later levels train). Only promotions count, so each level must be one the
        curriculum can promote past: ``initial_levels`` (the highest level open at the start) or above, below the
        last level. Default: none
    :param level_key: info key of the episode's level
    :param success_key: info key of the episode's outcome
    :param verbose: 1 prints promotions
    """

    def __init__(
        self,
        num_levels: int | None = None,
        initial_levels: int = 3,
        promotion_threshold: float = 0.7,
        window: int = 100,
        min_episodes: int = 20,
        sampling: str = "linear",
        guided_levels: tuple[int, ...] | list[int] | None = None,
        guided_share: float | None = None,
        confidence: float = 0.975,
        self_guide_levels: tuple[int, ...] | list[int] | None = None,
        level_key: str = "level",
        success_key: str = "is_success",
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if num_levels is not None and int(num_levels) < 1:
            raise ValueError(f"num_levels must be >= 1, got {num_levels}")
        if initial_levels < 1 or (num_levels is not None and initial_levels > num_levels):
            raise ValueError(f"initial_levels must be in 1..num_levels={num_levels}, got {initial_levels}")
        if not 0.0 < promotion_threshold <= 1.0:
            raise ValueError(f"promotion_threshold must be in (0, 1], got {promotion_threshold}")
        if not 0.5 <= confidence < 1.0:
            raise ValueError(f"confidence must be in [0.5, 1), got {confidence}")
        if promotion_threshold >= 1.0 and confidence > 0.5:
            raise ValueError(
                "promotion_threshold=1 cannot be proven by a confidence bound; use confidence=0.5 or a lower threshold"
            )
        if window < 1 or not 1 <= min_episodes <= window:
            raise ValueError(
                f"need window >= 1 and 1 <= min_episodes <= window, got window={window}, min_episodes={min_episodes}"
            )
        if sampling not in SAMPLINGS:
            raise ValueError(f"sampling must be one of {SAMPLINGS}, got {sampling!r}")
        if guided_share is not None and not 0.0 <= guided_share <= 1.0:
            raise ValueError(f"guided_share must be in [0, 1], got {guided_share}")
        levels = () if self_guide_levels is None else self_guide_levels
        if isinstance(levels, str | bytes) or not isinstance(levels, tuple | list):
            raise ValueError(f"self_guide_levels must be a list of levels, got {self_guide_levels!r}")
        if not all(map(is_positive_integer, levels)) or len(set(levels)) != len(levels):
            raise ValueError(f"self_guide_levels must be distinct levels (integers >= 1), got {self_guide_levels!r}")
        self.self_guide_levels = tuple(sorted(int(k) for k in levels))
        self._num_levels_arg = None if num_levels is None else int(num_levels)
        self._guided_levels_arg = None if guided_levels is None else tuple(int(k) for k in guided_levels)
        # Set at _init_callback from the arguments or the env; until then the library assumes nothing about the env.
        self.num_levels = self._num_levels_arg or 0
        self.guided_levels: tuple[int, ...] = self._guided_levels_arg or ()
        self.initial_levels = initial_levels
        self.promotion_threshold = promotion_threshold
        self.window = window
        self.min_episodes = min_episodes
        self.sampling = sampling
        self.guided_share = guided_share
        self.confidence = confidence
        self.level_key = level_key
        self.success_key = success_key
        # Wins needed for each window length, so that record() (called every episode) only compares two ints.
        self._required = [required_wins(n, promotion_threshold, confidence) for n in range(window + 1)]
        self._agreement: dict[int, list[int]] = {}  # level -> [steps where action == guide, guided steps], per rollout
        # Data parallel only: this rollout's (step, env, level, won), recorded at its end over every rank's episodes.
        self._pending: list[tuple[int, int, int, bool]] | None = None

    # ------------------------------------------------------------------ state on the model
    @property
    def state(self) -> dict[str, Any]:
        return self.model.curriculum_state  # type: ignore[attr-defined]

    @property
    def max_level(self) -> int:
        return int(self.state["max_level"])

    @property
    def windows(self) -> dict[int, list[float]]:
        """The recent outcomes per level (the lists in ``model.curriculum_state``, oldest first)."""
        return {int(k): v for k, v in self.state["windows"].items()}

    def required_wins(self, n: int) -> int:
        """Wins among the last ``n`` episodes (``min_episodes <= n <= window``) that promote the highest level."""
        return self._required[n]

    def _init_callback(self) -> None:
        self._resolve_env_attributes()
        state = getattr(self.model, "curriculum_state", None)
        if not state:
            state = {
                "max_level": self.initial_levels,
                "windows": {},
                "episodes": {},
                "reached_at": {str(k): 0 for k in range(1, self.initial_levels + 1)},
            }
            self.model.curriculum_state = state  # type: ignore[attr-defined]
        self._pending = [] if distributed.is_distributed() else None

    def _resolve_env_attributes(self) -> None:
        """Check the env is a CurriculumEnv, and take ``num_levels`` / ``guided_levels`` from it where not given."""
        env = self.training_env
        protocol = "sb3_iobc.protocols.CurriculumEnv"
        if env is None:
            raise TypeError(f"CurriculumCallback needs a model with a training env (a {protocol})")
        if not env.has_attr("set_level_distribution"):
            raise TypeError(
                "CurriculumCallback needs a training env with a set_level_distribution(probs) method to send the level "
                f"distribution to, and {type(env).__name__}'s envs have none: implement {protocol}"
            )
        found = curriculum_env_attributes(env)
        if self._num_levels_arg is not None:
            self.num_levels = self._num_levels_arg
        elif found is not None:
            self.num_levels = found[0]
        else:
            raise TypeError(
                "CurriculumCallback(num_levels=None) takes num_levels from the env, which has none: "
                f"implement {protocol} or pass num_levels"
            )
        if self._guided_levels_arg is not None:
            self.guided_levels = self._guided_levels_arg
        else:
            self.guided_levels = found[1] if found is not None else ()
        if not 1 <= self.initial_levels <= self.num_levels:
            raise ValueError(f"initial_levels must be in 1..num_levels={self.num_levels}, got {self.initial_levels}")
        never = [k for k in self.self_guide_levels if not self.initial_levels <= k < self.num_levels]
        if never:
            raise ValueError(
                f"self_guide_levels {never}: a level is handed over when the curriculum promotes past it, which it does "
                f"from level initial_levels={self.initial_levels} to level {self.num_levels - 1} (level "
                f"{self.num_levels} is the last; the levels below the start's highest are open and never promoted)"
            )
        if self.self_guide_levels and not callable(getattr(self.model, "set_level_guide", None)):
            raise TypeError(
                f"CurriculumCallback(self_guide_levels={list(self.self_guide_levels)}) needs an IOBC model "
                f"(set_level_guide), got {type(self.model).__name__}"
            )

    def probabilities(self) -> np.ndarray:
        return level_weights(self.max_level, self.sampling, self.guided_levels, self.guided_share, self.num_levels)

    def _apply(self) -> None:
        self.training_env.env_method("set_level_distribution", self.probabilities())

    def _on_training_start(self) -> None:
        self._apply()
        model: Any = self.model
        # learn() reset the envs before callbacks started; when that reset is all the envs have done, redo it so
        # the first episodes already follow the (possibly resumed) distribution.
        if model._last_episode_starts is not None and np.all(model._last_episode_starts):
            model._last_obs = self.training_env.reset()
            refresh = getattr(model, "_refresh_guides_after_reset", None)
            if refresh is not None:
                refresh()
        self._agreement = {}
        self._log()

    # ------------------------------------------------------------------ counting and promotion
    def _on_step(self) -> bool:
        self._count_guide_agreement(self.locals.get("infos", []))
        for i, level, won in _finished_episodes(self.locals, self.level_key, self.success_key):
            if self._pending is not None:
                self._pending.append((self.n_calls, i, level, won))
            else:
                self.record(level, won)
        return True

    def _count_guide_agreement(self, infos: list[dict[str, Any]]) -> None:
        """Per level, how often this step's action equalled the guide of the observation it was taken on.

        ``on_step`` runs right after ``env.step`` and before IOBCRecurrentPPO's ``_update_info_buffer``, so
        ``model.guide_of_last_observation()`` is still the guide of the observation the actions were taken on (level
        guides included, the same the buffer stores); the step's info
        carries that episode's level (a final info still names the finished episode's level).
        """
        complete = getattr(self.model, "guide_of_last_observation", None)
        last = complete() if callable(complete) else getattr(self.model, "_last_guide", None)
        actions = self.locals.get("actions")
        if last is None or actions is None:
            return
        guides, flags = last[0], last[1]
        n = len(flags)
        acts = np.asarray(actions, dtype=np.float64).reshape(n, -1)
        if acts.shape[1] != guides.shape[1]:
            return
        agree = np.all(np.isclose(acts, guides, atol=1e-6), axis=1)  # the buffer's guide_statistics() rule
        for i in np.flatnonzero(flags > 0):
            level = infos[i].get(self.level_key) if i < len(infos) else None
            if level is not None:
                counts = self._agreement.setdefault(int(level), [0, 0])
                counts[0] += int(agree[i])
                counts[1] += 1

    def record(self, level: int, won: bool) -> None:
        """Count one finished episode, and promote if the highest unlocked level has proven the threshold."""
        if not 1 <= level <= self.num_levels:
            return
        state = self.state
        key = str(level)
        window = state["windows"].setdefault(key, [])
        window.append(1.0 if won else 0.0)
        if len(window) > self.window:
            del window[: -self.window]
        state["episodes"][key] = int(state["episodes"].get(key, 0)) + 1
        top = int(state["max_level"])
        if level != top or top >= self.num_levels or len(window) < self.min_episodes:
            return
        n, wins = len(window), int(sum(window))
        if wins >= self._required[n]:
            state["max_level"] = top + 1
            state["reached_at"][str(top + 1)] = int(self.num_timesteps)
            state.setdefault("passed_with", {})[key] = [wins, n]  # the promoting window: wins of n
            window.clear()  # stale wins must not promote twice
            if self.verbose and distributed.is_main_process():
                print(
                    f"Curriculum: level {top} won {wins} of its last {n} episodes (win rate >= "
                    f"{self.promotion_threshold:.0%} at {self.confidence:.1%} confidence), "
                    f"unlocking level {top + 1} at {self.num_timesteps} steps"
                )
            self._apply()

    def win_rates(self) -> dict[int, float]:
        return {k: float(np.mean(w)) for k, w in self.windows.items() if len(w)}

    def performance_index(self) -> float:
        """Mean win rate over all levels; locked or unplayed levels count 0."""
        rates = self.win_rates()
        return float(sum(rates.get(k, 0.0) for k in range(1, self.num_levels + 1)) / self.num_levels)

    def _log(self) -> None:
        self.logger.record("curriculum/max_level", self.max_level)
        for level, rate in sorted(self.win_rates().items()):
            self.logger.record(f"curriculum/win_rate/level_{level}", rate)
        self.logger.record("curriculum/performance_index", self.performance_index())
        for level, step in sorted(self.state["reached_at"].items(), key=lambda kv: int(kv[0])):
            self.logger.record(f"curriculum/level_reached_at/level_{level}", int(step))
        for level, prob in enumerate(self.probabilities(), start=1):
            self.logger.record(f"curriculum/level_probability/level_{level}", float(prob))
        for level, count in sorted(self.state["episodes"].items(), key=lambda kv: int(kv[0])):
            self.logger.record(f"curriculum/episodes/level_{level}", int(count))

    def _log_guide_agreement(self) -> None:
        for level, (agreed, guided) in sorted(self._agreement.items()):
            self.logger.record(f"iobc/guide_agreement/level_{level}", agreed / guided)
        self._agreement = {}

    def _record_every_ranks_episodes(self) -> None:
        """Data parallel: record the episodes of this rollout of ALL ranks, on every rank and in the same order (by
        step, then rank, then env: as one process stepping every rank's envs would), so that every rank makes the
        same promotions and sends its envs the same level distribution. Guide agreement counts are summed."""
        gathered = distributed.gather_objects((self._pending, self._agreement))
        self._pending, self._agreement = [], {}
        self.num_timesteps = self.model.num_timesteps  # the global step count (reached_at), complete at the rollout's end
        for level, won in _in_global_order([mine for mine, _ in gathered]):
            self.record(level, won)
        for _, agreement in gathered:
            for level, (agreed, guided) in agreement.items():
                counts = self._agreement.setdefault(level, [0, 0])
                counts[0] += agreed
                counts[1] += guided

    def _on_rollout_end(self) -> None:
        if self._pending is not None:
            self._record_every_ranks_episodes()
        self._hand_over_passed_levels()
        self._log()
        self._log_guide_agreement()

    def _hand_over_passed_levels(self) -> None:
        """``self_guide_levels``: the policy as the guide of each such level passed since the last rollout's end
        (before ``train()``: the policy of the rollout in which the level promoted; the window's earlier episodes
        were played by earlier versions of it)."""
        model: Any = self.model
        passed = self.state.get("passed_with", {})
        for level in self.self_guide_levels:
            key = str(level)
            if key in passed and key not in model.level_guide_win_rates:
                wins, n = passed[key]
                model.set_level_guide(level, win_rate=wins / n)
                if self.verbose and distributed.is_main_process():
                    print(
                        f"Curriculum: the policy that passed level {level} ({wins} of {n}) guides level {level} from "
                        f"{self.num_timesteps} steps"
                    )

    def _on_training_end(self) -> None:
        self._log()
        rates = self.win_rates()
        lines = ["| level | win rate | episodes | reached at (env steps) |", "|---:|---:|---:|---:|"]
        for k in range(1, self.max_level + 1):
            reached = self.state["reached_at"].get(str(k), "")
            lines.append(f"| {k} | {rates.get(k, 0.0):.2f} | {self.state['episodes'].get(str(k), 0)} | {reached} |")
        for fmt in self.logger.output_formats:
            if isinstance(fmt, TensorBoardOutputFormat):
                fmt.writer.add_text("curriculum/summary", "\n".join(lines), self.num_timesteps)
                fmt.writer.flush()


class LevelGuideEvalCallback(BaseCallback):
    """Each level's copy of the policy measured on its own episodes, and replaced by the policy once it plays better.

    The curriculum's hand-over (``CurriculumCallback(self_guide_levels=...)``) credits a level's copy with the
    window that promoted the level. That window is the first to cross the promotion bound, so its rate is optimistic
    (docs/algorithm.md): with an adaptive ``BetaScheduleCallback`` the agent is then measured against a target its
    own copy does not reach, and cloned toward a copy weaker than it was credited. This callback, at the end of a
    rollout (put it after the ``CurriculumCallback``, so that a copy handed over in a rollout is measured in it):

    * plays a copy it has not measured yet on ``n_eval_episodes`` episodes of its level in ``eval_env``, and credits
      the copy with that rate (:meth:`~sb3_iobc.common.iobc.IOBCMixin.set_level_guide_win_rate`: the adaptive β's
      target);
    * every ``eval_freq`` steps after that, plays the current policy there. If it wins more often than the copy was
      measured to, it plays it again on fresh episodes (the first measurement picked it, so it is optimistic too);
      if it is still ahead, the policy becomes the level's copy (:meth:`~sb3_iobc.common.iobc.IOBCMixin.set_level_guide`),
      credited with the second measurement.

    So a level's guide is the best policy the agent has been on that level among those measured, as SB3's
    ``EvalCallback`` keeps a best model, and its target a rate measured on episodes that did not select it. A copy
    that wins none of its episodes is credited with nothing (``None``: the env guide's rate stays the target), and
    any policy that then wins twice replaces it. Actions are played as the copies play them
    (``model.level_guide_deterministic``) unless ``deterministic`` says otherwise; the LSTM state is carried through
    each episode (SB3's ``evaluate_policy``, sb3-contrib's for a maskable policy, with the eval env's masks).

    The state (per level: the measured rate, its counts, when, how many refreshes, every measurement) is
    ``model.level_guide_evaluations``, saved with the model; ``set_level_guide`` drops a level's record, so a copy
    made by hand is measured anew. Data parallel: each rank plays its share of the episodes on its own ``eval_env``
    and the counts are summed, so every rank takes the same decision.

    TensorBoard: ``iobc/level_guide_win_rate/level_K`` (the copy's measured rate), ``iobc/level_guide_refreshes/level_K``.

    :param eval_env: the env to play the level in: an env, a VecEnv of one env, or a Gymnasium id (made with SB3's
        ``make_vec_env(eval_env, env_kwargs=env_kwargs)``, so a training env with wrappers needs the object); it must
        have ``set_level_distribution`` (:class:`sb3_iobc.protocols.CurriculumEnv`) and report ``level_key`` and
        ``success_key``; behind a ``VecNormalize`` exactly when the training env is (its statistics are synced)
    :param levels: the levels to watch; ``None`` (default): every level a copy guides
    :param eval_freq: env steps between two measurements of the current policy on a level
    :param n_eval_episodes: episodes per measurement
    :param deterministic: play the most likely actions (``True``) or sampled ones (``False``); ``None`` (default): as
        the copies answer (``model.level_guide_deterministic``)
    :param env_kwargs: arguments of a Gymnasium id's env
    :param level_key: info key of the episode's level (checked: an episode on another level is an error)
    :param success_key: info key of the episode's outcome
    :param verbose: 1 prints measurements and refreshes
    """

    def __init__(
        self,
        eval_env: Any,
        levels: Sequence[int] | None = None,
        eval_freq: int = 10_000,
        n_eval_episodes: int = 100,
        deterministic: bool | None = None,
        env_kwargs: dict[str, Any] | None = None,
        level_key: str = "level",
        success_key: str = "is_success",
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if not is_positive_integer(eval_freq):
            raise ValueError(f"eval_freq must be an integer >= 1 (env steps), got {eval_freq!r}")
        if not is_positive_integer(n_eval_episodes):
            raise ValueError(f"n_eval_episodes must be an integer >= 1, got {n_eval_episodes!r}")
        if levels is not None:
            bad = isinstance(levels, str | bytes) or not isinstance(levels, Sequence)
            if bad or not all(map(is_positive_integer, levels)):
                raise ValueError(f"levels must be a list of levels (integers >= 1) or None, got {levels!r}")
        if env_kwargs is not None and not isinstance(eval_env, str):
            raise ValueError("env_kwargs is for an eval_env given as a Gymnasium id; this eval_env is built already")
        if deterministic is not None and not isinstance(deterministic, bool):
            raise ValueError(f"deterministic must be True, False or None, got {deterministic!r}")
        self._eval_env_arg = eval_env
        self.eval_env: Any = None
        self.levels = None if levels is None else tuple(sorted({int(k) for k in levels}))
        self.eval_freq = int(eval_freq)
        self.n_eval_episodes = int(n_eval_episodes)
        self.deterministic = deterministic
        self.env_kwargs = env_kwargs
        self.level_key = level_key
        self.success_key = success_key
        self._num_levels = 0

    @property
    def state(self) -> dict[str, dict[str, Any]]:
        return self.model.level_guide_evaluations  # type: ignore[attr-defined]

    def _init_callback(self) -> None:
        from stable_baselines3.common.env_util import make_vec_env
        from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, unwrap_vec_normalize

        model: Any = self.model
        if not callable(getattr(model, "set_level_guide", None)):
            raise TypeError(f"LevelGuideEvalCallback needs an IOBC model (set_level_guide), got {type(model).__name__}")
        if self.eval_env is None:
            env = self._eval_env_arg
            if isinstance(env, str):
                seed = None if model.seed is None else distributed.rank_seed(int(model.seed) + 10_000)
                env = make_vec_env(env, n_envs=1, seed=seed, env_kwargs=self.env_kwargs)
            elif not isinstance(env, VecEnv):
                env = DummyVecEnv([lambda env=env: env])  # type: ignore[misc]  # binds this env
            if env.num_envs != 1:
                raise ValueError(f"LevelGuideEvalCallback: eval_env must hold one env, it holds {env.num_envs}")
            if not env.has_attr("set_level_distribution"):
                raise TypeError(
                    "LevelGuideEvalCallback plays one level at a time through the eval env's "
                    f"set_level_distribution(probs), which {type(env).__name__}'s env has not: implement "
                    "sb3_iobc.protocols.CurriculumEnv"
                )
            found = curriculum_env_attributes(env)
            if found is None:
                raise TypeError("LevelGuideEvalCallback: the eval env names no num_levels (sb3_iobc.protocols.CurriculumEnv)")
            self._num_levels = int(found[0])
            self.eval_env = env
        trained, played = unwrap_vec_normalize(self.training_env), unwrap_vec_normalize(self.eval_env)
        if (trained is None) != (played is None):
            raise TypeError(
                "LevelGuideEvalCallback: the training env is "
                f"{'' if trained is not None else 'not '}behind a VecNormalize and the eval env is "
                f"{'' if played is not None else 'not '}; make the eval env as the training env is made"
            )
        if self._maskable(model.policy):
            from sb3_contrib.common.maskable.utils import is_masking_supported

            if not is_masking_supported(self.eval_env):
                raise TypeError(
                    "LevelGuideEvalCallback: a maskable policy is played under the eval env's action masks, and its "
                    "env has no action_masks() (sb3-contrib's ActionMasker adds one)"
                )
        if getattr(model, "level_guide_evaluations", None) is None:
            model.level_guide_evaluations = {}

    @staticmethod
    def _maskable(policy: Any) -> bool:
        import inspect

        return "action_masks" in inspect.signature(policy.predict).parameters

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        model: Any = self.model
        now = int(model.num_timesteps)
        for key in sorted(model.level_guide_win_rates, key=int):
            level = int(key)
            if self.levels is not None and level not in self.levels:
                continue
            record = self.state.get(key)
            if record is None:  # a copy not measured yet: credit it with its own episodes
                wins, n = self.measure(model.level_guide_policies[key], level)
                model.set_level_guide_win_rate(level, wins / n if wins else None)
                record = {"win_rate": wins / n, "wins": wins, "episodes": n, "measured_at": now, "evaluated_at": now,
                          "refreshes": 0, "history": [[now, "copy", wins, n]]}  # fmt: skip
                self.state[key] = record
                self._print(f"level {level}'s copy won {wins} of {n} episodes; credited with {wins / n:.3f}")
            elif now - int(record["evaluated_at"]) >= self.eval_freq:
                record["evaluated_at"] = now
                wins, n = self.measure(model.policy, level)
                record["history"].append([now, "policy", wins, n])
                if wins / n > record["win_rate"]:
                    wins, n = self.measure(model.policy, level)  # fresh episodes: the first count selected it
                    record["history"].append([now, "confirm", wins, n])
                    if wins / n > record["win_rate"]:
                        model.set_level_guide(level, win_rate=wins / n)  # drops the level's record: put back below
                        record.update(win_rate=wins / n, wins=wins, episodes=n, measured_at=now)
                        record["refreshes"] = int(record["refreshes"]) + 1
                        self.state[key] = record
                        self._print(f"level {level}: the policy won {wins} of {n} episodes; it is the level's copy now")
            self.logger.record(f"iobc/level_guide_win_rate/level_{level}", float(record["win_rate"]))
            self.logger.record(f"iobc/level_guide_refreshes/level_{level}", int(record["refreshes"]))

    def _print(self, text: str) -> None:
        if self.verbose and distributed.is_main_process():
            print(f"LevelGuideEvalCallback at {self.model.num_timesteps} steps: {text}")

    def measure(self, policy: Any, level: int) -> tuple[int, int]:
        """Play ``policy`` on ``level`` for ``n_eval_episodes`` episodes (over all ranks) of the eval env.

        :return: wins and episodes with an outcome (``success_key`` in the final info)
        :raises ValueError: if the level is not one of the eval env's, or an episode (on any rank) reports another
            level or none
        :raises RuntimeError: if no episode reports an outcome
        """
        from stable_baselines3.common.evaluation import evaluate_policy
        from stable_baselines3.common.vec_env import sync_envs_normalization

        if not 1 <= level <= self._num_levels:
            raise ValueError(f"LevelGuideEvalCallback: level {level} is not one of the eval env's 1..{self._num_levels}")
        probs = np.zeros(self._num_levels)
        probs[level - 1] = 1.0
        self.eval_env.env_method("set_level_distribution", probs)
        sync_envs_normalization(self.training_env, self.eval_env)
        outcomes: list[bool] = []
        others: list[Any] = []  # the levels reported instead (raised after every rank's counts are in)

        def count(local: dict[str, Any], _: dict[str, Any]) -> None:
            if local["done"]:
                played = local["info"].get(self.level_key)
                if played is None or int(played) != level:
                    others.append(played)
                elif self.success_key in local["info"]:
                    outcomes.append(bool(local["info"][self.success_key]))

        deterministic = self.deterministic
        if deterministic is None:
            deterministic = bool(getattr(self.model, "level_guide_deterministic", False))
        episodes = -(-self.n_eval_episodes // distributed.get_world_size())  # this rank's share
        if self._maskable(policy):  # a maskable policy plays under its masks
            from sb3_contrib.common.maskable.evaluation import evaluate_policy as evaluate_maskable

            evaluate_maskable(policy, self.eval_env, episodes, deterministic, callback=count, warn=False)
        else:
            evaluate_policy(policy, self.eval_env, episodes, deterministic, callback=count, warn=False)
        wins, n, wrong = int(sum(outcomes)), len(outcomes), others[:1]
        if distributed.is_distributed():
            counts = distributed.gather_objects((wins, n, wrong))
            wins, n = sum(c[0] for c in counts), sum(c[1] for c in counts)
            wrong = [w for c in counts for w in c[2]][:1]
        if wrong:
            raise ValueError(
                f"LevelGuideEvalCallback: the eval env ended an episode with info[{self.level_key!r}] = {wrong[0]!r} "
                f"after set_level_distribution asked for level {level} only"
            )
        if n == 0:
            raise RuntimeError(
                f"LevelGuideEvalCallback: no episode of level {level} reported info[{self.success_key!r}]; there is "
                "no win rate to measure"
            )
        return wins, n
