"""The arms of ``sb3-iobc compare``: IOBC, the unguided baseline, the paper's ablations and our extra arms.

Pure data (no torch, no env): each arm names its zoo algorithm and the few overrides that make it what it is. β
decays are fractions of the run's budget, keeping the paper's ratios at CPU scale (Fig. 5: 100 M vs 300 M decay
steps → 1 : 3; Fig. 6: β = 1 vs β = 4 with the same decay).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Variant:
    """One arm of the comparison.

    :param name: file-name-safe name
    :param algo: zoo algorithm name
    :param beta: β override (None: the config's)
    :param decay_fraction: β decay length as a share of the run's budget (None: the config's ``decay_steps``)
    :param paper: what it stands for in the paper
    :param env_kwargs: extra env arguments (e.g. other guides)
    :param beta_schedule: ``BetaScheduleCallback`` arguments of the arm, over the config's (e.g. another schedule)
    :param curriculum: ``CurriculumCallback`` arguments of the arm, over the config's (e.g. ``guided_share``)
    :param level_guide_eval: if given, the arm also runs a ``LevelGuideEvalCallback`` with these arguments, its
        eval env made as the run's training env is (one env)
    """

    name: str
    algo: str
    beta: float | None = None
    decay_fraction: float | None = None
    paper: str = ""
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    beta_schedule: tuple[tuple[str, Any], ...] = ()
    curriculum: tuple[tuple[str, Any], ...] = ()
    level_guide_eval: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if self.decay_fraction is not None and "decay_steps" in dict(self.beta_schedule):
            raise ValueError(
                f"arm {self.name!r}: give its decay length once, as decay_fraction={self.decay_fraction} (a share of "
                f"the budget) or as beta_schedule's decay_steps={dict(self.beta_schedule)['decay_steps']} (steps), not both"
            )


MAIN = (
    Variant("iobc", "iobc_ppo_lstm", decay_fraction=0.5, paper="IOBC, β = 2 decayed over 40 M steps (Fig. 7-10, blue)"),
    Variant("baseline", "ppo_lstm", paper="RL without guidance (Fig. 7-10, green)"),
)
ABLATIONS = (
    Variant("decay_short", "iobc_ppo_lstm", beta=2.0, decay_fraction=0.25, paper="β = 2, 100 M decay steps (Fig. 5, red)"),
    Variant("decay_long", "iobc_ppo_lstm", beta=2.0, decay_fraction=0.75, paper="β = 2, 300 M decay steps (Fig. 5, green)"),
    Variant("beta_high", "iobc_ppo_lstm", beta=4.0, decay_fraction=0.25, paper="β = 4, 20 M decay steps (Fig. 6, blue)"),
    Variant("beta_low", "iobc_ppo_lstm", beta=1.0, decay_fraction=0.25, paper="β = 1, 20 M decay steps (Fig. 6, black)"),
)
GUIDE_WIN_RATES_SMALL = {1: 1.0, 2: 0.95, 3: 0.52}
"""The default guides' own win rates on ReLeGSim-Small's levels 1-3 (32x32 maps), the targets of the adaptive β:
``python -m rule_agents.evaluate --level K --episodes 200 --map-size 32 --agents move`` (levels 1, 2) / ``flank`` (3).
On the 64x64 maps of ReLeGSim-v0 they are 1.00, 0.96 and 0.77 (docs/guides.md)."""
REPEATING_GUIDES = {
    1: "rule_agents:RepeatingMoveToPositionAgent",
    2: "rule_agents:RepeatingMoveToPositionAgent",
    3: "rule_agents:RepeatingFlankingAttackAgent",
}
CONSISTENT_GUIDES = {3: "rule_agents:ConsistentFlankingAttackAgent"}
"""Level 3's guide re-issuing its flank order while a unit is off course (docs/results.md, the level-3 diagnosis, §3);
levels 1-2 keep the level table's guides."""
ADAPTIVE_SCHEDULE = (("schedule", "adaptive"), ("guide_win_rates", GUIDE_WIN_RATES_SMALL))
EXTRA = (
    Variant("iobc_repeating", "iobc_ppo_lstm", decay_fraction=0.5, env_kwargs=(("guides", REPEATING_GUIDES),),
            paper="IOBC as above, with guides that re-issue their orders every step (not in the paper)"),
    Variant("beta_small", "iobc_ppo_lstm", beta=0.25, decay_fraction=0.5,
            paper="IOBC with beta = 0.25 decayed over half the budget (not in the paper)"),
    Variant("beta_half", "iobc_ppo_lstm", beta=0.5, decay_fraction=0.5,
            paper="IOBC with beta = 0.5 decayed over half the budget (not in the paper)"),
    Variant("adaptive_beta", "iobc_ppo_lstm", decay_fraction=0.5,
            beta_schedule=ADAPTIVE_SCHEDULE,
            paper="IOBC as iobc, but beta's linear decay runs only while the agent wins the guided levels at >= 90 % of "
                  "their guides' win rates (performance matching, not in the paper)"),
    Variant("iobc_consistent", "iobc_ppo_lstm", decay_fraction=0.5, env_kwargs=(("guides", CONSISTENT_GUIDES),),
            paper="IOBC as iobc, with level 3's flanking guide re-issuing its flank order while a unit is off its "
                  "flank course (ConsistentFlankingAttackAgent, not in the paper)"),
    Variant("consistent_short", "iobc_ppo_lstm", beta=2.0, decay_fraction=0.25, env_kwargs=(("guides", CONSISTENT_GUIDES),),
            paper="IOBC as iobc_consistent, with β decayed over a quarter of the budget (Fig. 5's short decay; not in "
                  "the paper)"),
    Variant("consistent_short_share", "iobc_ppo_lstm", beta=2.0, decay_fraction=0.25,
            env_kwargs=(("guides", CONSISTENT_GUIDES),), curriculum=(("guided_share", 0.7),),
            paper="IOBC as consistent_short, with the guided levels 1-3 kept at 70 % of the episodes once unguided "
                  "levels open (level 3 at 35 % instead of 30 % / 20 %; not in the paper)"),
    Variant("consistent_short_floor", "iobc_ppo_lstm", beta=2.0, decay_fraction=0.25,
            env_kwargs=(("guides", CONSISTENT_GUIDES),), beta_schedule=(("final_beta", 0.25),),
            paper="IOBC as consistent_short, with β decayed to a floor of 0.25 instead of 0 and held there (the "
                  "guided levels keep a cloning term against the drift of the sentence distribution after the "
                  "hand-over; not in the paper)"),
    Variant("consistent_floor_20k", "iobc_ppo_lstm", beta=2.0, env_kwargs=(("guides", CONSISTENT_GUIDES),),
            beta_schedule=(("decay_steps", 20000), ("final_beta", 0.25)),
            paper="IOBC as consistent_short_floor, with the decay fixed at 20 k steps whatever the budget (at 80 k steps "
                  "the same run; for budgets past the baseline's censoring; not in the paper)"),
    Variant("consistent_reversible_20k", "iobc_ppo_lstm", beta=2.0, env_kwargs=(("guides", CONSISTENT_GUIDES),),
            beta_schedule=(*ADAPTIVE_SCHEDULE, ("decay_steps", 20000), ("per_level", True), ("reversible", True)),
            paper="IOBC with the consistent level-3 guide, each guided level's β decayed over 20 k steps during "
                  "which the agent matches that level's guide and raised again while it is observed below it "
                  "(per-level, reversible adaptive rule; the guide kept only while the agent needs it; not in the "
                  "paper)"),
    Variant("consistent_reversible_20k_share", "iobc_ppo_lstm", beta=2.0, env_kwargs=(("guides", CONSISTENT_GUIDES),),
            beta_schedule=(*ADAPTIVE_SCHEDULE, ("decay_steps", 20000), ("per_level", True), ("reversible", True)),
            curriculum=(("guided_share", 0.7),),
            paper="IOBC as consistent_reversible_20k, with the guided levels 1-3 kept at 70 % of the episodes once "
                  "unguided levels open (level 3 at 35 % instead of 30 % / 20 %: the agent goes on learning the level "
                  "it passed early; not in the paper)"),
    Variant("consistent_reversible_20k_self", "iobc_ppo_lstm", beta=2.0, env_kwargs=(("guides", CONSISTENT_GUIDES),),
            beta_schedule=(*ADAPTIVE_SCHEDULE, ("decay_steps", 20000), ("per_level", True), ("reversible", True)),
            curriculum=(("self_guide_levels", (3,)),),
            paper="IOBC as consistent_reversible_20k, with level 3 guided after its pass by the agent's own policy at "
                  "the pass (a frozen copy; its β's target the pass window's win rate, so β rises again when the agent "
                  "falls below it; not in the paper)"),
    Variant("consistent_reversible_20k_self_eval", "iobc_ppo_lstm", beta=2.0,
            env_kwargs=(("guides", CONSISTENT_GUIDES),),
            beta_schedule=(*ADAPTIVE_SCHEDULE, ("decay_steps", 20000), ("per_level", True), ("reversible", True)),
            curriculum=(("self_guide_levels", (3,)),),
            level_guide_eval=(("levels", (3,)), ("eval_freq", 10000), ("n_eval_episodes", 100)),
            paper="IOBC as consistent_reversible_20k_self, with level 3's copy measured on 100 episodes of its own "
                  "(its β's target that rate, not the pass window's) and replaced by the policy whenever the policy, "
                  "measured every 10 k steps and again on fresh episodes, plays level 3 better (the best policy "
                  "measured as the level's guide; not in the paper)"),
    Variant("adaptive_consistent", "iobc_ppo_lstm", decay_fraction=0.5, env_kwargs=(("guides", CONSISTENT_GUIDES),),
            beta_schedule=ADAPTIVE_SCHEDULE,
            paper="IOBC as adaptive_beta, with level 3's consistent flanking guide as in iobc_consistent (not in the "
                  "paper)"),
)  # fmt: skip
VARIANTS: dict[str, Variant] = {v.name: v for v in MAIN + ABLATIONS + EXTRA}
"""Every arm by name: what ``--variants`` accepts."""
