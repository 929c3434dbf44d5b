"""The guides: good on their own levels, far above the random valid policy, never a sentence the mask forbids."""

from __future__ import annotations

import numpy as np
import pytest

from rule_agents.evaluate import evaluate, main

EPISODES = 50  # seeded: the same 50 scenarios every run


@pytest.mark.parametrize(
    ("agent", "level", "at_least"),
    [("move", 1, 0.95), ("move", 2, 0.85), ("flank", 3, 0.6), ("move-repeat", 1, 0.95), ("move-repeat", 2, 0.85),
     ("flank-repeat", 3, 0.6), ("move-centre", 1, 0.95), ("move-centre", 2, 0.85), ("move-centre-repeat", 2, 0.85)],
)  # fmt: skip
def test_guides_win_their_levels_far_above_random(agent: str, level: int, at_least: float) -> None:
    guide = evaluate(agent, level, EPISODES)
    random = evaluate("random", level, EPISODES)
    assert guide.win_rate >= at_least, guide
    assert guide.win_rate >= random.win_rate + 0.5, (guide, random)
    assert guide.invalid_commands == 0 and guide.mask_violations == 0
    assert random.invalid_commands == 0 and random.mask_violations == 0


def test_repeating_guides_give_the_same_sentence_for_the_same_state() -> None:
    from relegsim_env.env import ReLeGSimEnv
    from rule_agents import MoveToPositionAgent, RepeatingMoveToPositionAgent

    env = ReLeGSimEnv(level=1, map_size=32, guided_levels=())
    env.reset(seed=3)
    assert env.sim is not None
    quiet, repeating = MoveToPositionAgent(env.language), RepeatingMoveToPositionAgent(env.language)
    first = repeating.act(env.sim)
    env.step(quiet.act(env.sim))  # the order now stands ...
    assert env.language.to_text(quiet.act(env.sim)) == ""  # ... so the default guide falls silent,
    assert env.language.to_text(repeating.act(env.sim)).startswith("own_entity")  # the repeating one names them again
    assert env.language.to_text(first).startswith("own_entity")


def test_centre_guide_names_the_target_centre_for_every_unit() -> None:
    from relegsim_env.env import ReLeGSimEnv
    from rule_agents import MoveToCenterAgent

    env = ReLeGSimEnv(level=2, map_size=32, guided_levels=())
    env.reset(seed=5)
    assert env.sim is not None
    cx, cy = env.sim.scenario.target_center
    text = env.language.to_text(MoveToCenterAgent(env.language).act(env.sim))
    commands = [c.strip() for c in text.split("<colon>") if c.strip()]
    assert len(commands) == 2  # three units, two commands fit into one sentence; the third follows next step
    assert all(c.endswith(f"move x {cx} y {cy}") for c in commands), text


def test_flanking_beats_walking_in_on_level_3() -> None:
    assert evaluate("flank", 3, EPISODES).win_rate > evaluate("move", 3, EPISODES).win_rate + 0.4


@pytest.mark.parametrize("level", range(4, 13))
def test_guides_answer_valid_sentences_beyond_their_levels(level: int) -> None:
    for agent in ("move", "flank", "move-repeat", "flank-repeat", "move-centre", "move-centre-repeat"):
        result = evaluate(agent, level, 2, map_size=32)
        assert result.invalid_commands == 0 and result.mask_violations == 0, result


def test_evaluate_command_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--level", "1", "--episodes", "3", "--agents", "move,random", "--map-size", "32"]) == 0
    out = capsys.readouterr().out
    assert "move" in out and "random" in out
    with pytest.raises(SystemExit):
        main(["--level", "13"])
    with pytest.raises(SystemExit):
        main(["--agents", "oracle"])


@pytest.mark.slow
def test_random_policy_win_rate_falls_with_level() -> None:
    """Per-level difficulty is real: the random valid policy wins less on later blocks of levels."""
    rates = {level: evaluate("random", level, 20, map_size=32).win_rate for level in range(1, 13)}
    blocks = [np.mean([rates[k] for k in block]) for block in ((1, 2, 3), (4, 5, 6, 7, 8), (9, 10, 11, 12))]
    assert blocks[0] > 0 and blocks[0] >= blocks[1] >= blocks[2], rates
    assert blocks[2] <= 0.05, rates


def _play_alone(agent_cls: type, seed: int) -> tuple[list[str], bool]:
    """One level-3 episode (32x32) acted by the guide itself: its sentences and whether it won."""
    from relegsim_env.env import ReLeGSimEnv

    env = ReLeGSimEnv(level=3, map_size=32, guided_levels=())
    env.reset(seed=seed)
    assert env.sim is not None
    agent = agent_cls(env.language)
    agent.reset(env.sim)
    sentences, done, info = [], False, {}
    while not done:
        action = agent.act(env.sim)
        sentences.append(env.language.to_text(action))
        _, _, term, trunc, info = env.step(action)
        done = term or trunc
    return sentences, bool(info.get("is_success"))


@pytest.mark.parametrize("seed", [0, 5, 6, 9])  # two wins, two losses (one to the step limit)
def test_consistent_flanking_guide_acting_alone_plays_the_originals_episodes(seed: int) -> None:
    from rule_agents import ConsistentFlankingAttackAgent, FlankingAttackAgent

    original, consistent = _play_alone(FlankingAttackAgent, seed), _play_alone(ConsistentFlankingAttackAgent, seed)
    assert consistent == original  # the same sentence at every step, so the same episode and outcome
    first = original[0][0]
    assert "move left" in first and "move right" in first  # the flank order, at the first step


def test_an_ignored_consistent_guide_speaks_the_flank_order_again() -> None:
    from relegsim_env.env import ReLeGSimEnv
    from rule_agents import ConsistentFlankingAttackAgent, FlankingAttackAgent

    env = ReLeGSimEnv(level=3, map_size=32, guided_levels=())
    env.reset(seed=7)
    assert env.sim is not None
    original, consistent = FlankingAttackAgent(env.language), ConsistentFlankingAttackAgent(env.language)
    original.reset(env.sim)
    consistent.reset(env.sim)
    empty = env.language.encode([])
    for step in range(3):  # an actor that always says nothing: no unit ever takes its flank course
        said, said_again = env.language.to_text(original.act(env.sim)), env.language.to_text(consistent.act(env.sim))
        assert "move left" in said_again and "move right" in said_again, (step, said_again)
        assert said == ("" if step else said_again), (step, said)  # the original spoke once, at the first step
        env.step(empty)
    assert not original.attacking and not consistent.attacking  # still the flank phase


def test_consistent_flanking_guide_by_name_through_the_env() -> None:
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    from relegsim_env.env import ReLeGSimEnv
    from rule_agents import ConsistentFlankingAttackAgent

    env = ReLeGSimEnv(level=3, map_size=32, guides={3: "rule_agents:ConsistentFlankingAttackAgent"})
    _, info = env.reset(seed=7)
    assert isinstance(env._guide, ConsistentFlankingAttackAgent)
    empty = env.language.encode([])
    for _ in range(2):  # the agent ignores its guide; the guide's label names the flank again
        assert "move left" in env.language.to_text(info["guide_action"])
        _, _, _, _, info = env.step(empty)
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=False)


def test_the_consistent_compare_arms_are_their_originals_with_the_consistent_level_3_guide() -> None:
    from dataclasses import replace

    from relegsim_env.env import load_guide
    from relegsim_env.language import Language
    from rule_agents import ConsistentFlankingAttackAgent
    from sb3_iobc.app.compare.variants import VARIANTS

    pairs = (("iobc_consistent", "iobc"), ("adaptive_consistent", "adaptive_beta"), ("consistent_short", "decay_short"))
    for arm, like in pairs:
        guides = dict(VARIANTS[arm].env_kwargs)["guides"]
        assert set(guides) == {3}  # levels 1-2 keep their guides
        assert isinstance(load_guide(guides[3], Language(32, 16)), ConsistentFlankingAttackAgent)
        assert replace(VARIANTS[arm], name=like, paper="", env_kwargs=()) == replace(VARIANTS[like], paper="")
