"""The agent's own policy as a level's guide: ``set_level_guide``, ``CurriculumCallback(self_guide_levels=)`` and the
adaptive β's target for such a level."""

from __future__ import annotations

import zipfile
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_iobc import BetaScheduleCallback, CurriculumCallback, IOBCRecurrentPPO
from sb3_iobc.common.safe_load import safe_load
from tests.toy_envs import LevelWinEnv

SMALL = {"lstm_hidden_size": 8, "net_arch": [8]}


class TwoLevelMemoryEnv(gym.Env):
    """Episodes of 4 steps on level 1 or 2 (half each), random observations; level 1's come with the guide action 0,
    level 2's with none. Every info names the level."""

    length = 4

    def __init__(self) -> None:
        self.observation_space = spaces.Box(0.0, 1.0, (2,), dtype=np.float32)
        self.action_space = spaces.Discrete(3)
        self.level, self._t = 1, 0
        self.num_levels = 2

    def set_level_distribution(self, probs: np.ndarray) -> None:  # the curriculum's protocol; levels stay half-half
        pass

    def _info(self) -> dict[str, Any]:
        return {"level": self.level, "guide_action": 0} if self.level == 1 else {"level": self.level}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.level, self._t = int(self.np_random.integers(1, 3)), 0
        return self.np_random.random(2).astype(np.float32), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        self._t += 1
        done = self._t >= self.length
        info = {"level": self.level, "is_success": bool(action == 1)} if done else self._info()
        return self.np_random.random(2).astype(np.float32), float(action == 1), done, False, info


class _Rollout(BaseCallback):
    """Keeps a copy of the rollout buffer's arrays ``names`` at the rollout's end, before ``train()`` flattens them."""

    def __init__(
        self, names: tuple[str, ...] = ("observations", "actions", "episode_starts", "guide_actions", "has_guide")
    ) -> None:
        super().__init__()
        self.names = (*names, "guide_levels")

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        b = self.model.rollout_buffer
        self.seen = {name: np.array(getattr(b, name), copy=True) for name in self.names}


def _model(env_class: type = TwoLevelMemoryEnv, **kwargs: Any) -> IOBCRecurrentPPO:
    env = make_vec_env(env_class, n_envs=2, seed=0)
    kwargs = {"policy_kwargs": SMALL, **kwargs}
    return IOBCRecurrentPPO("MlpLstmPolicy", env, n_steps=32, batch_size=64, n_epochs=1, seed=0, **kwargs)


def _replayed_guide_actions(
    copy: Any, seen: dict[str, np.ndarray], level: int, carry: bool = True, initial: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """The copy's most likely actions replayed env by env over the rollout (its state carried through each episode on
    ``level``, from ``initial`` (h, c) of every env or zeros; ``carry=False``: from a zero state at every step), beside
    the stored guide actions of those steps."""
    replayed, stored = [], []
    for i in range(seen["observations"].shape[1]):
        state = None if initial is None else (initial[0][:, i : i + 1], initial[1][:, i : i + 1])
        for t in range(seen["observations"].shape[0]):
            if seen["guide_levels"][t, i] != level:
                continue
            start = np.array([seen["episode_starts"][t, i] or not carry], dtype=bool)
            action, state = copy.predict(seen["observations"][t, i][None], state, start, deterministic=True)
            replayed.append(int(action[0]))
            stored.append(int(seen["guide_actions"][t, i, 0]))
    return np.array(replayed), np.array(stored)


def test_a_level_guide_answers_the_copys_actions_on_its_level_only() -> None:
    """Level 2 has no guide of the env's; guided by the copy, each of its observations carries the copy's most likely
    action, its LSTM state carried along the episode; level 1 keeps the env's guide (always 0)."""
    model = _model(level_guide_deterministic=True, policy_kwargs={"lstm_hidden_size": 8, "net_arch": []})
    model.set_level_guide(2, win_rate=0.5)
    copy, generator = model.level_guide_policies["2"], th.Generator().manual_seed(0)
    with th.no_grad():  # an untrained policy's most likely action is one action everywhere: give the copy a will
        copy.lstm_actor.weight_ih_l0.normal_(0.0, 3.0, generator=generator)
        copy.lstm_actor.weight_hh_l0.normal_(0.0, 1.0, generator=generator)
        copy.action_net.weight.normal_(0.0, 10.0, generator=generator)
    rollout = _Rollout()
    model.learn(64, callback=rollout)
    seen = rollout.seen
    on = {level: seen["guide_levels"] == level for level in (1, 2)}
    assert on[1].any() and on[2].any() and (on[1] | on[2]).all()
    assert (seen["has_guide"][on[2]] == 1).all() and (seen["has_guide"][on[1]] == 1).all()
    assert (seen["guide_actions"][on[1]] == 0).all()
    replayed, stored = _replayed_guide_actions(model.level_guide_policies["2"], seen, level=2)
    assert len(replayed) == int(on[2].sum())
    np.testing.assert_array_equal(stored, replayed)
    assert len(set(stored)) > 1  # not a constant: the copy's answers depend on what it observes and remembers
    forgetful, _ = _replayed_guide_actions(model.level_guide_policies["2"], seen, level=2, carry=False)
    assert (forgetful != stored).any()  # ...and on the state it carried through the episode


def test_a_copy_taken_mid_episode_goes_on_from_the_agents_state() -> None:
    """Handed over between rollouts, the episodes already running on the level go on with the agent's LSTM state of
    that moment (the state the agent itself would act on next), then each new episode from zeros."""

    class FiveSteps(TwoLevelMemoryEnv):
        length = 5

    model = _model(FiveSteps, level_guide_deterministic=True, policy_kwargs={"lstm_hidden_size": 8, "net_arch": []})
    model.set_level_guide(1)  # another level's copy first: the copies' states are kept for level 1's rows only
    model.learn(64)  # 32 steps per env: every env is 2 steps into its 7th episode
    starts = np.asarray(model._last_episode_starts)
    assert not starts.any()
    model.set_level_guide(2)
    copy, generator = model.level_guide_policies["2"], th.Generator().manual_seed(1)
    with th.no_grad():
        copy.lstm_actor.weight_ih_l0.normal_(0.0, 3.0, generator=generator)
        copy.action_net.weight.normal_(0.0, 10.0, generator=generator)
    agent = tuple(t.cpu().numpy().copy() for t in model._last_lstm_states.pi)
    on_2 = model._last_guide[2] == 2
    assert on_2.any() and np.abs(agent[0][:, on_2]).max() > 0  # a running level-2 episode, a state to go on from
    np.testing.assert_array_equal(model._level_guide_states[0][:, on_2], agent[0][:, on_2])
    np.testing.assert_array_equal(model._level_guide_states[1][:, on_2], agent[1][:, on_2])
    rollout = _Rollout()
    model.learn(64, callback=rollout, reset_num_timesteps=False)
    replayed, stored = _replayed_guide_actions(copy, rollout.seen, level=2, initial=agent)
    np.testing.assert_array_equal(stored, replayed)


class MaskedTwoLevelEnv(TwoLevelMemoryEnv):
    """TwoLevelMemoryEnv whose ``action_masks()`` allow one action per step, drawn at random."""

    def _draw(self) -> np.ndarray:
        self.allowed = int(self.np_random.integers(3))
        return self.np_random.random(2).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        _, info = super().reset(seed=seed, options=options)
        return self._draw(), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        _, reward, done, truncated, info = super().step(action)
        return self._draw(), reward, done, truncated, info

    def action_masks(self) -> np.ndarray:
        return np.arange(3) == self.allowed


def test_a_maskable_copy_acts_under_the_agents_masks() -> None:
    """IOBCMaskablePPO's copy answers under the masks of the observation it answers for: with one action allowed per
    step, every guide action on its level is that one (unmasked, a sampling copy would answer others)."""
    from sb3_iobc import IOBCMaskablePPO

    model = IOBCMaskablePPO("MlpPolicy", make_vec_env(MaskedTwoLevelEnv, n_envs=2, seed=0), n_steps=32, batch_size=64,
                            n_epochs=1, seed=0, policy_kwargs={"net_arch": [8]})  # fmt: skip
    model.set_level_guide(2)

    masks = _Rollout(("action_masks", "guide_actions", "has_guide"))
    model.learn(64, callback=masks)
    seen = masks.seen
    on = seen["guide_levels"] == 2
    assert on.sum() > 10 and (seen["has_guide"][on] == 1).all()
    allowed = seen["action_masks"].reshape(*on.shape, 3).argmax(-1)
    np.testing.assert_array_equal(seen["guide_actions"][on][:, 0], allowed[on])


def test_the_copy_is_frozen_while_the_policy_trains() -> None:
    model = _model()
    model.set_level_guide(2)
    copy = model.level_guide_policies["2"]
    before = {k: v.clone() for k, v in copy.state_dict().items()}
    assert not any(p.requires_grad for p in copy.parameters())
    model.learn(128)
    after = copy.state_dict()
    assert all(th.equal(before[k], after[k]) for k in before)
    assert any(not th.equal(before[k], v) for k, v in model.policy.state_dict().items())
    assert model.level_guide_win_rates == {"2": None}


def test_guide_agreement_counts_the_level_guides_actions() -> None:
    """The curriculum's per-level agreement compares each action with the guide the buffer stores for it, the copy's
    on a level it guides (computed once per observation)."""

    class Recording(CurriculumCallback):
        def _log_guide_agreement(self) -> None:
            self.seen = {level: agreed / guided for level, (agreed, guided) in self._agreement.items()}
            super()._log_guide_agreement()

    model = _model()
    model.set_level_guide(2)
    rollout, agreement = _Rollout(), Recording(num_levels=2, initial_levels=2)
    model.learn(64, callback=[rollout, agreement])
    seen = rollout.seen
    for level in (1, 2):
        rows = seen["guide_levels"] == level
        expected = float(np.mean(seen["actions"][rows][:, 0] == seen["guide_actions"][rows][:, 0]))
        assert agreement.seen[level] == pytest.approx(expected)


@pytest.mark.parametrize("loader", ["sb3", "safe"])
def test_level_guides_are_saved_and_loaded_with_the_model(tmp_path, loader: str) -> None:
    model = _model(level_guide_deterministic=True)
    model.learn(64)
    model.set_level_guide(2, win_rate=0.75)
    path = tmp_path / "model.zip"
    model.save(path)
    with zipfile.ZipFile(path) as archive:
        assert "level_guides.pth" not in archive.namelist() and "level_guide_policies.pth" in archive.namelist()
    env = model.get_env()
    loaded = IOBCRecurrentPPO.load(path, env=env) if loader == "sb3" else safe_load(path, env=env)
    assert loaded.level_guide_win_rates == {"2": 0.75} and loaded.level_guide_deterministic
    saved, back = model.level_guide_policies["2"].state_dict(), loaded.level_guide_policies["2"].state_dict()
    assert saved.keys() == back.keys() and all(th.equal(saved[k], back[k]) for k in saved)
    rollout = _Rollout()
    loaded.learn(64, callback=rollout, reset_num_timesteps=False)
    replayed, stored = _replayed_guide_actions(loaded.level_guide_policies["2"], rollout.seen, level=2)
    np.testing.assert_array_equal(stored, replayed)


def test_a_model_without_level_guides_saves_no_member_for_them(tmp_path) -> None:
    model = _model()
    model.save(tmp_path / "model.zip")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        assert not any("level_guide" in name for name in archive.namelist())
    assert safe_load(tmp_path / "model.zip", env=model.get_env()).level_guide_win_rates == {}


@pytest.mark.parametrize(
    ("level", "win_rate", "message"),
    [(0, None, "level must be an integer >= 1"), (True, None, "level must be"), ("2", None, "level must be"),
     (2, 1.5, r"win_rate must be in \(0, 1\]"), (2, float("nan"), "win_rate"), (2, 0.0, "win_rate")],
)  # fmt: skip
def test_set_level_guide_refuses_bad_arguments(level: Any, win_rate: Any, message: str) -> None:
    model = _model()
    with pytest.raises(ValueError, match=message):
        model.set_level_guide(level, win_rate=win_rate)
    assert model.level_guide_win_rates == {} and not len(model.level_guide_policies)


def test_level_guide_deterministic_must_be_a_bool() -> None:
    with pytest.raises(TypeError, match="level_guide_deterministic must be True or False"):
        _model(level_guide_deterministic="false")


class SureLevels(LevelWinEnv):
    """Always won, 3 levels: the curriculum promotes as soon as a window is full."""

    def __init__(self) -> None:
        super().__init__(win_probs=(1.0, 1.0, 1.0), start_level=1)
        self.num_levels = 3
        self.guided_levels = (1, 2)


def _curriculum_model() -> IOBCRecurrentPPO:
    env = make_vec_env(SureLevels, n_envs=2, seed=0)
    return IOBCRecurrentPPO("MlpLstmPolicy", env, n_steps=16, batch_size=32, n_epochs=1, policy_kwargs=SMALL, seed=0)


def test_the_curriculum_hands_a_level_over_when_it_promotes_past_it() -> None:
    """Level 1 promotes after its 10-episode window: the policy of that rollout becomes level 1's guide, with the
    window's win rate; level 2 (not listed) keeps the env's guide however often it is passed."""
    model = _curriculum_model()
    cb = CurriculumCallback(initial_levels=1, window=10, min_episodes=10, self_guide_levels=[1])
    model.learn(32, callback=cb)  # one rollout: 32 one-step episodes
    assert cb.max_level >= 2 and cb.state["passed_with"]["1"] == [10, 10]
    assert model.level_guide_win_rates == {"1": 1.0}
    taken = {k: v.clone() for k, v in model.level_guide_policies["1"].state_dict().items()}
    model.learn(96, callback=cb, reset_num_timesteps=False)
    assert cb.max_level == 3 and "2" in cb.state["passed_with"]
    assert model.level_guide_win_rates == {"1": 1.0}  # handed over once, never replaced
    assert all(th.equal(taken[k], v) for k, v in model.level_guide_policies["1"].state_dict().items())


def test_the_starts_highest_level_is_handed_over_when_it_promotes() -> None:
    model = _curriculum_model()
    cb = CurriculumCallback(initial_levels=2, window=10, min_episodes=10, self_guide_levels=[2])
    model.learn(64, callback=cb)
    assert cb.max_level == 3 and set(cb.state["passed_with"]) == {"2"}
    assert set(model.level_guide_win_rates) == {"2"}


@pytest.mark.parametrize(
    ("levels", "message"),
    [("1", "must be a list of levels"), ([0], "distinct levels"), ([1, 1], "distinct levels"), ([True], "distinct")],
)
def test_self_guide_levels_are_checked(levels: Any, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        CurriculumCallback(self_guide_levels=levels)


def test_self_guide_levels_need_a_level_that_can_be_passed_and_an_iobc_model() -> None:
    with pytest.raises(ValueError, match=r"self_guide_levels \[3\].*level 3 is the last"):
        _curriculum_model().learn(16, callback=CurriculumCallback(initial_levels=1, self_guide_levels=[3]))
    with pytest.raises(ValueError, match=r"self_guide_levels \[1\].*from level initial_levels=2 to level 2"):
        _curriculum_model().learn(16, callback=CurriculumCallback(initial_levels=2, self_guide_levels=[1, 2]))
    plain = RecurrentPPO("MlpLstmPolicy", make_vec_env(SureLevels, n_envs=2, seed=0), n_steps=16, batch_size=32,
                         policy_kwargs=SMALL)  # fmt: skip
    with pytest.raises(TypeError, match="needs an IOBC model"):
        plain.learn(16, callback=CurriculumCallback(initial_levels=1, self_guide_levels=[1]))


def test_the_adaptive_beta_measures_a_self_guided_level_against_the_copy() -> None:
    model = _model()
    cb = BetaScheduleCallback(decay_steps=100, schedule="adaptive", guide_win_rates={1: 1.0, 2: 0.5})
    cb.init_callback(model)
    assert cb.target_win_rates() == {1: 1.0, 2: 0.5}
    model.set_level_guide(2, win_rate=0.9)
    model.set_level_guide(1)  # no rate known: the env guide's stays the target
    assert cb.target_win_rates() == {1: 1.0, 2: 0.9}
