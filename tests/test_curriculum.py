"""CurriculumCallback: exact promotion rule, sampling weights, state on the model, every VecEnv."""

from __future__ import annotations

import numpy as np
import pytest
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor, VecNormalize

from sb3_iobc import CurriculumCallback, IOBCRecurrentPPO
from sb3_iobc.callbacks import level_weights
from tests.toy_envs import LevelWinEnv

SMALL = {"lstm_hidden_size": 8, "net_arch": [8]}


def _model(env=None):
    env = env or make_vec_env(LevelWinEnv, n_envs=2, seed=0)
    return RecurrentPPO("MlpLstmPolicy", env, n_steps=16, batch_size=32, n_epochs=1, policy_kwargs=SMALL, seed=0)


def _callback(model, **kwargs) -> CurriculumCallback:
    cb = CurriculumCallback(**{"num_levels": 5, "initial_levels": 1, "window": 10, "min_episodes": 10, **kwargs})
    cb.init_callback(model)
    return cb


def test_promotion_exactly_when_the_window_crosses_the_threshold() -> None:
    cb = _callback(_model())
    for won in [0, 0, 0, 0, 1, 1, 1, 1, 1, 1]:  # 60 %
        cb.record(1, bool(won))
        assert cb.max_level == 1
    cb.record(1, True)  # the window slides to [0, 0, 0, 1, ..., 1]: exactly 70 %
    assert cb.max_level == 2
    assert cb.state["reached_at"]["2"] == cb.num_timesteps
    assert len(cb.windows[1]) == 0  # cleared: stale wins cannot promote twice
    for _ in range(10):
        cb.record(1, True)  # lower levels never promote
    assert cb.max_level == 2
    for _ in range(9):
        cb.record(2, True)
    assert cb.max_level == 2  # min_episodes not reached yet
    cb.record(2, True)
    assert cb.max_level == 3
    cb.record(99, True)  # a level outside the table is ignored
    assert cb.performance_index() == pytest.approx((1.0 + 0.0 + 0.0) / 5)


def test_sampling_weights() -> None:
    assert np.allclose(level_weights(3, "linear", (1, 2, 3), None, 5), [1 / 6, 2 / 6, 3 / 6, 0, 0])
    assert np.allclose(level_weights(4, "uniform", (1, 2, 3), None, 5), [0.25, 0.25, 0.25, 0.25, 0])
    assert np.allclose(level_weights(4, "highest", (1, 2, 3), None, 5), [0, 0, 0, 1, 0])
    w = level_weights(5, "linear", (1, 2, 3), 0.5, 5)
    assert w[:3].sum() == pytest.approx(0.5) and w[3:].sum() == pytest.approx(0.5)
    assert w[1] / w[0] == pytest.approx(2.0)  # ratios inside the group are kept
    with pytest.raises(ValueError, match="sampling"):
        CurriculumCallback(sampling="random")
    with pytest.raises(ValueError, match="promotion_threshold"):
        CurriculumCallback(promotion_threshold=1.5)


@pytest.mark.parametrize("wrap", ["dummy", "subproc", "wrapped"])
def test_every_env_receives_the_distribution(wrap: str) -> None:
    if wrap == "subproc":
        env = make_vec_env(LevelWinEnv, n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    else:
        env = DummyVecEnv([LevelWinEnv, LevelWinEnv])
        if wrap == "wrapped":
            env = VecNormalize(VecMonitor(env), norm_obs=False)
    model = _model(env)
    cb = CurriculumCallback(num_levels=5, initial_levels=1, window=10, min_episodes=10)
    model.learn(400, callback=cb)
    assert cb.max_level >= 3  # wins 90 %: promoted along the way
    for probs in env.env_method("get_level_distribution"):
        assert np.allclose(probs, cb.probabilities())
    env.close()


def test_resume_continues_at_the_same_level_and_distribution(tmp_path) -> None:
    stuck_at_3 = {"win_probs": (0.9, 0.9, 0.0, 0.0, 0.0)}
    model = _model(make_vec_env(LevelWinEnv, n_envs=2, seed=0, env_kwargs=stuck_at_3))
    model.learn(400, callback=CurriculumCallback(num_levels=5, initial_levels=1, window=10, min_episodes=10))
    state = model.curriculum_state
    assert state["max_level"] == 3
    model.save(tmp_path / "m.zip")
    # A fresh env that, left alone, would play only level 5.
    env = make_vec_env(LevelWinEnv, n_envs=2, seed=5, env_kwargs={**stuck_at_3, "start_level": 5})
    loaded = RecurrentPPO.load(tmp_path / "m.zip", env=env)
    assert loaded.curriculum_state == state
    before = dict(state["episodes"])
    cb = CurriculumCallback(num_levels=5, initial_levels=1, window=10, min_episodes=10)
    loaded.learn(32, callback=cb, reset_num_timesteps=False)
    assert cb.max_level == 3 and cb.state["reached_at"] == state["reached_at"]
    assert np.allclose(env.env_method("get_level_distribution")[0], cb.probabilities())
    new = {int(k): v - before.get(k, 0) for k, v in cb.state["episodes"].items()}
    assert sum(new.values()) >= 32 and all(level <= 3 for level, n in new.items() if n > 0), new  # not one level-5 episode


def test_evaluation_episodes_do_not_promote() -> None:
    train_env = make_vec_env(LevelWinEnv, n_envs=2, seed=0, env_kwargs={"win_probs": (0.0,) * 5})
    eval_env = make_vec_env(LevelWinEnv, n_envs=1, seed=1, env_kwargs={"win_probs": (1.0,) * 5})
    model = _model(train_env)
    cb = CurriculumCallback(num_levels=5, initial_levels=1, window=10, min_episodes=10)
    model.learn(300, callback=[cb, EvalCallback(eval_env, eval_freq=20, n_eval_episodes=10, verbose=0)])
    assert cb.max_level == 1


@pytest.mark.slow
def test_relegsim_promotes_with_iobc_on_a_ci_budget() -> None:
    import relegsim_env  # noqa: F401

    env = make_vec_env("ReLeGSim-Small-v0", n_envs=4, seed=0)
    model = IOBCRecurrentPPO("AutoregressiveLstmPolicy", env, n_steps=64, batch_size=128, n_epochs=4, learning_rate=1e-3,
                             iobc_beta=2.0, seed=0, policy_kwargs={"lstm_hidden_size": 64, "net_arch": [64]})  # fmt: skip
    cb = CurriculumCallback(initial_levels=1, window=20, min_episodes=20)
    model.learn(3500, callback=cb)  # promoted at ~2000 steps when measured
    assert cb.max_level >= 2, cb.win_rates()
