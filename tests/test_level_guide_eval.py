"""``LevelGuideEvalCallback``: a level's copy credited with its own measured win rate, and replaced by the policy once
the policy plays the level better (measured twice)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_iobc import IOBCRecurrentPPO, LevelGuideEvalCallback

SMALL = {"lstm_hidden_size": 8, "net_arch": []}


class ActionWinEnv(gym.Env):
    """One-step episodes on level 1 or 2 (drawn from the level distribution): action 1 wins, action 0 loses.

    :param obey: ``False``: the level distribution is ignored (levels half and half)
    """

    num_levels = 2

    def __init__(self, obey: bool = True) -> None:
        self.observation_space = spaces.Box(0.0, 1.0, (1,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self.level_probs, self.level, self.obey = np.array([0.5, 0.5]), 1, obey

    def set_level_distribution(self, probs: np.ndarray) -> None:
        if self.obey:
            self.level_probs = np.asarray(probs, dtype=np.float64) / np.sum(probs)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.level = int(self.np_random.choice(2, p=self.level_probs)) + 1
        return np.zeros(1, dtype=np.float32), {"level": self.level, "guide_action": 1}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        won = int(action) == 1
        return np.zeros(1, dtype=np.float32), float(won), True, False, {"level": self.level, "is_success": won}


def _model() -> IOBCRecurrentPPO:
    env = make_vec_env(ActionWinEnv, n_envs=2, seed=0)
    return IOBCRecurrentPPO("MlpLstmPolicy", env, n_steps=8, batch_size=16, n_epochs=1, learning_rate=0.0, seed=0,
                            policy_kwargs=SMALL)  # fmt: skip


def _always(policy: Any, action: int) -> None:
    """Make ``policy`` play ``action`` (whatever it observes: the action head's weights 0, its bias decides)."""
    with th.no_grad():
        policy.action_net.weight.zero_()
        policy.action_net.bias.copy_(th.tensor([10.0, -10.0] if action == 0 else [-10.0, 10.0]))


def _eval_env(**kwargs: Any) -> DummyVecEnv:
    env = DummyVecEnv([lambda: ActionWinEnv(**kwargs)])
    env.seed(1)
    return env


def test_a_copy_is_credited_with_the_rate_it_plays_its_level_at() -> None:
    """The hand-over's credit (0.99 here) is replaced by the copy's measured rate; a copy that never wins is credited
    with nothing (the env guide's rate then stays the target); the measurement plays the asked number of episodes."""
    model = _model()
    _always(model.policy, 1)
    model.set_level_guide(2, win_rate=0.99)
    _always(model.level_guide_policies["2"], 0)  # the copy: always the losing action
    model.set_level_guide(1, win_rate=0.2)
    _always(model.level_guide_policies["1"], 1)
    callback = LevelGuideEvalCallback(_eval_env(), eval_freq=10_000, n_eval_episodes=30)
    model.learn(16, callback=callback)
    assert model.level_guide_win_rates == {"1": 1.0, "2": None}
    record = model.level_guide_evaluations
    assert record["1"]["history"] == [[16, "copy", 30, 30]] and record["2"]["history"] == [[16, "copy", 0, 30]]
    assert record["1"]["win_rate"] == 1.0 and record["2"]["win_rate"] == 0.0 and record["2"]["refreshes"] == 0


def test_the_policy_replaces_a_weaker_copy_after_two_measurements() -> None:
    """Every ``eval_freq`` steps the policy is played on the level; ahead of the copy's credit twice, it becomes the
    copy (its weights, the second count as credit); a copy ahead of the policy stays, measured once."""
    model = _model()
    model.set_level_guide(2)
    _always(model.level_guide_policies["2"], 0)
    callback = LevelGuideEvalCallback(_eval_env(), levels=[2], eval_freq=16, n_eval_episodes=20)
    _always(model.policy, 1)
    model.learn(16, callback=callback)  # rollout 1: the copy measured (0 of 20)
    assert model.level_guide_evaluations["2"]["history"] == [[16, "copy", 0, 20]]
    model.learn(16, callback=callback, reset_num_timesteps=False)  # rollout 2: the policy (20 of 20, twice)
    record = model.level_guide_evaluations["2"]
    assert record["history"] == [[16, "copy", 0, 20], [32, "policy", 20, 20], [32, "confirm", 20, 20]]
    assert record["refreshes"] == 1 and record["win_rate"] == 1.0 and model.level_guide_win_rates["2"] == 1.0
    for name, value in model.level_guide_policies["2"].state_dict().items():
        th.testing.assert_close(value, model.policy.state_dict()[name])
    _always(model.policy, 0)  # now the policy is the weaker: it is measured once and the copy stays
    model.learn(16, callback=callback, reset_num_timesteps=False)
    record = model.level_guide_evaluations["2"]
    assert record["history"][-1] == [48, "policy", 0, 20] and record["refreshes"] == 1
    assert model.level_guide_policies["2"].action_net.bias[1] > 0  # still the winning copy


def test_a_lucky_first_count_is_not_enough() -> None:
    """A policy ahead of the credit on its first count and not on the fresh one does not replace the copy."""
    model = _model()
    model.set_level_guide(2)
    callback = LevelGuideEvalCallback(_eval_env(), levels=[2], eval_freq=16, n_eval_episodes=10)
    model.learn(16, callback=callback)
    counts = iter([(9, 10), (4, 10), (3, 10)])
    callback.measure = lambda policy, level: next(counts)  # type: ignore[method-assign]
    before = {k: v.clone() for k, v in model.level_guide_policies["2"].state_dict().items()}
    credit = model.level_guide_win_rates["2"]
    assert credit is not None and 0.4 < credit < 0.9  # an untrained policy, about half and half
    model.learn(16, callback=callback, reset_num_timesteps=False)
    record = model.level_guide_evaluations["2"]
    assert record["history"][-2:] == [[32, "policy", 9, 10], [32, "confirm", 4, 10]] and record["refreshes"] == 0
    assert model.level_guide_win_rates["2"] == credit
    for name, value in model.level_guide_policies["2"].state_dict().items():
        th.testing.assert_close(value, before[name])
    model.learn(16, callback=callback, reset_num_timesteps=False)  # behind the copy: measured once, not again
    record = model.level_guide_evaluations["2"]
    assert record["history"][-1] == [48, "policy", 3, 10] and record["history"][-2][1] == "confirm"


def test_the_measurements_are_saved_with_the_model(tmp_path: Any) -> None:
    """Loaded, the model keeps its measurements and credits: a resumed callback does not measure the copy again."""
    model = _model()
    model.set_level_guide(2)
    model.learn(16, callback=LevelGuideEvalCallback(_eval_env(), eval_freq=10_000, n_eval_episodes=10))
    model.save(tmp_path / "m.zip")
    loaded = IOBCRecurrentPPO.load(tmp_path / "m.zip", env=make_vec_env(ActionWinEnv, n_envs=2, seed=0))
    assert loaded.level_guide_evaluations == model.level_guide_evaluations
    assert loaded.level_guide_win_rates == model.level_guide_win_rates
    loaded.learn(16, callback=LevelGuideEvalCallback(_eval_env(), eval_freq=10_000, n_eval_episodes=10),
                 reset_num_timesteps=False)  # fmt: skip
    assert loaded.level_guide_evaluations["2"]["history"] == model.level_guide_evaluations["2"]["history"]


def test_an_eval_env_given_by_its_id_is_made_and_measured() -> None:
    gym.register("ActionWin-v0", entry_point=ActionWinEnv)
    try:
        model = _model()
        model.set_level_guide(1)
        _always(model.level_guide_policies["1"], 1)
        model.learn(16, callback=LevelGuideEvalCallback("ActionWin-v0", eval_freq=10_000, n_eval_episodes=5))
        assert model.level_guide_evaluations["1"]["history"] == [[16, "copy", 5, 5]]
    finally:
        gym.registry.pop("ActionWin-v0")


def test_an_eval_env_that_plays_other_levels_is_named() -> None:
    model = _model()
    model.set_level_guide(2)
    with pytest.raises(ValueError, match=r"info\['level'\] = 1 after set_level_distribution asked for level 2 only"):
        model.learn(16, callback=LevelGuideEvalCallback(_eval_env(obey=False), n_eval_episodes=20))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"eval_freq": 0}, "eval_freq must be an integer >= 1"),
        ({"n_eval_episodes": -1}, "n_eval_episodes must be an integer >= 1"),
        ({"levels": "3"}, "levels must be a list of levels"),
        ({"levels": [0]}, "levels must be a list of levels"),
        ({"env_kwargs": {"a": 1}}, "env_kwargs is for an eval_env given as a Gymnasium id"),
    ],
)
def test_bad_arguments_are_refused_by_name(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        LevelGuideEvalCallback(_eval_env(), **kwargs)


def test_what_it_cannot_measure_is_refused_at_the_start() -> None:
    plain = RecurrentPPO("MlpLstmPolicy", make_vec_env(ActionWinEnv, n_envs=2), n_steps=8, policy_kwargs=SMALL)
    with pytest.raises(TypeError, match="needs an IOBC model"):
        plain.learn(16, callback=LevelGuideEvalCallback(_eval_env()))
    with pytest.raises(ValueError, match="must hold one env, it holds 2"):
        _model().learn(16, callback=LevelGuideEvalCallback(make_vec_env(ActionWinEnv, n_envs=2)))
    with pytest.raises(TypeError, match="set_level_distribution"):
        _model().learn(16, callback=LevelGuideEvalCallback(gym.make("CartPole-v1")))
    model = _model()
    with pytest.raises(ValueError, match="no copy of the policy guides level 2"):
        model.set_level_guide_win_rate(2, 0.5)
    model.set_level_guide(2)
    with pytest.raises(ValueError, match=r"win_rate must be in \(0, 1\]"):
        model.set_level_guide_win_rate(2, 1.5)


class MaskedActionWinEnv(ActionWinEnv):
    """One-step episodes whose ``action_masks()`` allow one of three actions, drawn at random; only that one wins."""

    def __init__(self) -> None:
        super().__init__()
        self.action_space = spaces.Discrete(3)
        self.allowed = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        obs, info = super().reset(seed=seed, options=options)
        self.allowed = int(self.np_random.integers(3))
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        won = int(action) == self.allowed
        return np.zeros(1, dtype=np.float32), float(won), True, False, {"level": self.level, "is_success": won}

    def action_masks(self) -> np.ndarray:
        return np.arange(3) == self.allowed


def test_a_maskable_copy_is_measured_under_its_masks() -> None:
    """With one action allowed, and only it winning, a copy played under the masks wins every episode (unmasked, an
    untrained copy would win about a third)."""
    from sb3_iobc import IOBCMaskablePPO

    model = IOBCMaskablePPO("MlpPolicy", make_vec_env(MaskedActionWinEnv, n_envs=2, seed=0), n_steps=8, batch_size=16,
                            n_epochs=1, seed=0, policy_kwargs={"net_arch": [8]})  # fmt: skip
    model.set_level_guide(1)
    env = DummyVecEnv([MaskedActionWinEnv])
    model.learn(16, callback=LevelGuideEvalCallback(env, eval_freq=10_000, n_eval_episodes=30))
    assert model.level_guide_evaluations["1"]["history"] == [[16, "copy", 30, 30]]


def test_a_copy_handed_over_by_the_curriculum_is_measured_in_the_same_rollout() -> None:
    """After the CurriculumCallback, the copy it hands over at a rollout's end is measured at that end, before the
    next update; a copy made again by hand (set_level_guide) is measured anew."""
    from sb3_iobc import CurriculumCallback

    model = _model()
    _always(model.policy, 1)  # level 1 promotes on the first rollout's episodes
    curriculum = CurriculumCallback(num_levels=2, initial_levels=1, window=10, min_episodes=10, confidence=0.5,
                                    self_guide_levels=[1])  # fmt: skip
    callback = LevelGuideEvalCallback(_eval_env(), eval_freq=10_000, n_eval_episodes=10)
    model.learn(16, callback=[curriculum, callback])
    assert model.curriculum_state["passed_with"] == {"1": [10, 10]}
    assert model.level_guide_evaluations["1"]["history"] == [[16, "copy", 10, 10]]
    model.set_level_guide(1, win_rate=0.95)
    assert "1" not in model.level_guide_evaluations
    _always(model.level_guide_policies["1"], 0)
    model.learn(16, callback=[curriculum, callback], reset_num_timesteps=False)
    assert model.level_guide_evaluations["1"]["history"] == [[32, "copy", 0, 10]]
    assert model.level_guide_win_rates["1"] is None


def test_the_copies_own_way_of_acting_is_measured_unless_told_otherwise() -> None:
    """``deterministic=None`` plays as the copies answer (``level_guide_deterministic``): a copy whose most likely
    action wins while its samples mostly lose wins every episode played greedily."""
    model = _model()
    model.set_level_guide(2)
    with th.no_grad():  # most likely action 1 (p = 0.6): greedy always wins, sampled about 60 %
        model.level_guide_policies["2"].action_net.weight.zero_()
        model.level_guide_policies["2"].action_net.bias.copy_(th.tensor([0.0, 0.405]))
    model.level_guide_deterministic = True
    callback = LevelGuideEvalCallback(_eval_env(), n_eval_episodes=50)
    model.learn(16, callback=callback)
    assert model.level_guide_evaluations["2"]["history"][0][2] == 50
    sampled = LevelGuideEvalCallback(_eval_env(), n_eval_episodes=50, deterministic=False)
    sampled.init_callback(model)
    wins, n = sampled.measure(model.level_guide_policies["2"], 2)
    assert n == 50 and 15 < wins < 45


class SilentActionWinEnv(ActionWinEnv):
    """ActionWinEnv whose episodes report no outcome."""

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, done, truncated, info = super().step(action)
        return obs, reward, done, truncated, {"level": info["level"]}


def test_what_it_cannot_measure_in_training_is_named() -> None:
    model = _model()
    model.set_level_guide(2)
    with pytest.raises(RuntimeError, match=r"no episode of level 2 reported info\['is_success'\]"):
        model.learn(16, callback=LevelGuideEvalCallback(DummyVecEnv([SilentActionWinEnv])))
    model = _model()
    model.set_level_guide(3)  # a level the env does not have
    with pytest.raises(ValueError, match=r"level 3 is not one of the eval env's 1..2"):
        model.learn(16, callback=LevelGuideEvalCallback(_eval_env()))


def test_normalization_must_be_alike_on_both_envs() -> None:
    from stable_baselines3.common.vec_env import VecNormalize

    env = VecNormalize(make_vec_env(ActionWinEnv, n_envs=2, seed=0))
    model = IOBCRecurrentPPO("MlpLstmPolicy", env, n_steps=8, batch_size=16, policy_kwargs=SMALL)
    with pytest.raises(TypeError, match="the training env is behind a VecNormalize and the eval env is not"):
        model.learn(16, callback=LevelGuideEvalCallback(_eval_env()))
    model.set_level_guide(1)
    frozen = VecNormalize(_eval_env(), training=False, norm_reward=False)
    model.learn(16, callback=LevelGuideEvalCallback(frozen, n_eval_episodes=5))
    assert model.level_guide_evaluations["1"]["episodes"] == 5
    np.testing.assert_array_equal(frozen.obs_rms.mean, env.obs_rms.mean)  # synced from the training env's


def test_a_maskable_policys_eval_env_needs_masks() -> None:
    from sb3_iobc import IOBCMaskablePPO

    model = IOBCMaskablePPO("MlpPolicy", make_vec_env(MaskedActionWinEnv, n_envs=2, seed=0), n_steps=8, batch_size=16,
                            policy_kwargs={"net_arch": [8]})  # fmt: skip
    with pytest.raises(TypeError, match=r"has no action_masks\(\)"):
        model.learn(16, callback=LevelGuideEvalCallback(_eval_env()))
