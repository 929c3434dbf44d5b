"""Per-level β: each guided step's β from the level it was played on (``iobc_level_beta``), the per-level clocks of the
adaptive schedule (``BetaScheduleCallback(per_level=True)``), the levels the guide channel records, the exact loss
of the feed-forward hook and of IOBCRecurrentPPO, bad tables refused by name, and save/load."""

from __future__ import annotations

import copy
import itertools
from collections import defaultdict
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env

from sb3_iobc import IOBCA2C, IOBCPPO, BetaScheduleCallback, IOBCMaskablePPO, IOBCRecurrentPPO
from sb3_iobc.callbacks import level_match
from sb3_iobc.common.guides import GuideWrapper
from sb3_iobc.common.iobc import check_level_beta, info_level
from sb3_iobc.common.safe_load import safe_load
from tests.test_adaptive_beta import _FakeModel, _rollout
from tests.test_iobc_algorithms import NoGuideEnv, _collect, _env, _gradients_of_train, _kwargs
from tests.toy_envs import GuidedIdentityEnv

GUIDES = {1: 1.0, 2: 0.5}


class _FakeLevelModel(_FakeModel):
    def __init__(self) -> None:
        super().__init__()
        self.iobc_level_beta: dict[int, float] | None = None


def _per_level(**kwargs: Any) -> BetaScheduleCallback:
    arguments = {"decay_steps": 1000, "final_beta": 0.0, "schedule": "adaptive", "guide_win_rates": GUIDES, **kwargs}
    cb = BetaScheduleCallback(window=20, min_episodes=10, per_level=True, **arguments)
    cb.init_callback(_FakeLevelModel())
    cb.on_training_start(locals_={}, globals_={})
    return cb


# ---------------------------------------------------------------------------------------------- the per-level clocks
def test_each_level_hands_over_on_its_own_clock() -> None:
    """Level 1 matched, level 2 not: level 1's β falls, level 2's and the all-levels β hold; once level 2 matches
    too, its β falls from where it was held, and each level's β is the linear formula of its own matched steps."""
    cb = _per_level()
    assert cb.model.iobc_level_beta == {1: 2.0, 2: 2.0} and cb.model.iobc_beta == 2.0
    for _ in range(4):  # level 1 always won (its guide: 1.0), level 2 at 20 % (its guide: 50 %, 0.4 of it)
        _rollout(cb, [(1, True)] * 10 + [(2, i < 2) for i in range(10)])
    assert cb.state["level_matched_steps"] == {"1": 400, "2": 0}
    assert cb.model.iobc_level_beta == {1: pytest.approx(2.0 * (1 - 400 / 1000)), 2: 2.0}
    assert cb.model.iobc_beta == 2.0 and cb.state["matched_steps"] == 0  # level 2 holds the all-levels rule
    betas = []
    for _ in range(12):  # now level 2 at 50 %: both match
        _rollout(cb, [(1, True)] * 10 + [(2, i < 5) for i in range(10)])
        betas.append(dict(cb.model.iobc_level_beta))
    assert all(b[k] <= a[k] for a, b in itertools.pairwise(betas) for k in (1, 2))  # never rises
    assert betas[-1] == {1: 0.0, 2: 0.0} and cb.model.iobc_beta < 2.0
    steps = cb.state["level_matched_steps"]
    assert steps["1"] == 1600 and 0 < steps["2"] < steps["1"]


def test_level_match_needs_enough_episodes_at_the_levels_share_of_its_guide() -> None:
    wins = [1.0] * 9 + [0.0]
    assert level_match({1: wins, 2: [1.0] * 4 + [0.0] * 6}, GUIDES, 0.9, 10) == {1: True, 2: False}
    assert level_match({1: wins[:9]}, GUIDES, 0.9, 10) == {1: False, 2: False}  # too few; level 2 never played


def test_per_level_is_refused_where_it_cannot_work() -> None:
    with pytest.raises(ValueError, match="per_level=True needs schedule='adaptive'"):
        BetaScheduleCallback(decay_steps=100, per_level=True)
    cb = BetaScheduleCallback(decay_steps=100, schedule="adaptive", guide_win_rates=GUIDES, per_level=True)
    with pytest.raises(TypeError, match="iobc_level_beta"):
        cb.init_callback(_FakeModel())


@pytest.mark.parametrize(
    ("table", "named"),
    [({"one": 1.0}, "'one'"), ({1: -1.0}, "iobc_level_beta\\[1\\]"), ({1: float("nan")}, "iobc_level_beta\\[1\\]"),
     ({True: 1.0}, "True"), ({1.5: 1.0}, "1.5"), ([1, 2], "mapping"), ({0: 1.0}, "integers >= 1, got 0"),
     ({4: 0.5, "4": 1.0}, "level 4 is named twice")],
)  # fmt: skip
def test_a_bad_level_table_is_refused_naming_the_entry(table: Any, named: str) -> None:
    with pytest.raises(ValueError, match=named):
        IOBCPPO("MlpPolicy", _env(IOBCPPO), iobc_level_beta=table, **_kwargs(IOBCPPO))


def test_levels_are_read_as_the_callbacks_read_them() -> None:
    assert check_level_beta({np.int64(2): np.float32(0.5), "3": 1}) == {2: 0.5, 3: 1.0}
    for value, level in ((3, 3), (np.int32(3), 3), (3.0, 3), ("3", 3), (3.5, 0), (None, 0), (True, 0), (0, 0), ("x", 0)):
        assert info_level(value) == level, value


# ---------------------------------------------------------------------------------------------- the channel's levels
class LevelledSymbolEnv(GuidedIdentityEnv):
    """GuidedIdentityEnv on a random level 1-3 per episode: the observation's last three entries show it, and every
    info (the reset info after an auto-reset too) names it beside the guide."""

    def __init__(self) -> None:
        super().__init__(episode_length=3)
        self.observation_space = spaces.Box(0.0, 1.0, (self.n + 3,), dtype=np.float32)
        self.level = 1

    def _obs(self) -> np.ndarray:
        return np.concatenate([super()._obs(), np.arange(1, 4) == self.level]).astype(np.float32)

    def _info(self) -> dict[str, Any]:
        return {**super()._info(), "level": self.level}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        gym.Env.reset(self, seed=seed)
        self.level = int(self.np_random.integers(1, 4))
        return super().reset(options=options)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, done, truncated, info = super().step(action)
        if done:  # every episode won: the adaptive clocks of the levels played run
            info = {"level": self.level, "is_success": True}
        return obs, reward, done, truncated, info


class LevelAtResetEnv(LevelledSymbolEnv):
    """Names its level in the reset info only (what a guide table needs); its step infos carry no guide either."""

    def _info(self) -> dict[str, Any]:
        return {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        obs, _ = super().reset(seed=seed, options=options)
        return obs, {"level": self.level}


def test_each_stored_step_has_the_level_of_its_own_observation() -> None:
    model = IOBCPPO("MlpPolicy", make_vec_env(LevelledSymbolEnv, n_envs=3, seed=1), iobc_beta=1.0,
                    **_kwargs(IOBCPPO))  # fmt: skip
    _collect(model)
    buffer = model.rollout_buffer
    shown = buffer.observations[..., -3:].argmax(-1) + 1
    assert np.array_equal(buffer.guide_levels, shown) and len(np.unique(shown)) == 3
    model.iobc_level_beta = {2: 0.25, 3: 0.0}
    model._prepare_guide_betas()
    assert np.array_equal(buffer.guide_betas, np.select([shown == 2, shown == 3], [0.25, 0.0], 1.0).astype(np.float32))


def test_a_guide_tables_level_reaches_every_guided_step() -> None:
    """GuideWrapper with a table writes the episode's level beside each guide, so an env that names its level at
    reset only (enough for a table) gets per-level β on every step; without a level the model warns once."""
    table = {1: lambda obs, info: 0, 2: lambda obs, info: 1, 3: lambda obs, info: 2}
    env = make_vec_env(LevelAtResetEnv, n_envs=3, seed=2, wrapper_class=GuideWrapper, wrapper_kwargs={"guide": table})
    model = IOBCPPO("MlpPolicy", env, iobc_level_beta={1: 0.0}, **_kwargs(IOBCPPO))
    _collect(model)
    buffer = model.rollout_buffer
    shown = buffer.observations[..., -3:].argmax(-1) + 1
    assert buffer.has_guide.all() and np.array_equal(buffer.guide_levels, shown)
    assert np.array_equal(buffer.guide_actions[..., 0], shown - 1)  # each step guided by its own level's entry

    bare = IOBCPPO("MlpPolicy", make_vec_env(GuidedIdentityEnv, n_envs=2, seed=0), iobc_level_beta={1: 0.0},
                   **_kwargs(IOBCPPO))  # fmt: skip
    with pytest.warns(UserWarning, match="without a level in info\\['level'\\].*so they take iobc_beta\\. "):
        bare.learn(64)
    balanced = IOBCPPO("MlpPolicy", make_vec_env(GuidedIdentityEnv, n_envs=2, seed=0), iobc_level_balance=True,
                       **_kwargs(IOBCPPO))  # fmt: skip
    with pytest.warns(UserWarning, match=r"iobc_level_balance is set, .*so they count as one level in the balance\. "):
        balanced.learn(64)


def test_the_no_guide_warning_names_the_table_that_asked_for_guides() -> None:
    """β = 0 with a positive table: the first rollout without a guide warns, naming the table (not only iobc_beta=0)."""
    model = IOBCPPO("MlpPolicy", make_vec_env(NoGuideEnv, n_envs=2, seed=0), iobc_beta=0.0,
                    iobc_level_beta={2: 0.5}, **_kwargs(IOBCPPO))  # fmt: skip
    with pytest.warns(UserWarning, match=r"iobc_beta=0, iobc_level_beta=\{2: 0\.5\} but no observation"):
        model.learn(64)


# ---------------------------------------------------------------------------------------------- the loss
def _balance(levels: np.ndarray, guided: np.ndarray) -> np.ndarray:
    """``iobc_level_balance``'s weight of each row, written out: G / (L · g_l) on guided rows, 0 elsewhere."""
    played = sorted(set(levels[guided].tolist()))
    weights = np.zeros(levels.shape)
    for level in played:
        rows = guided & (levels == level)
        weights[rows] = guided.sum() / (len(played) * rows.sum())
    return weights


@pytest.mark.parametrize("balance", [False, True], ids=["mean", "balanced"])
@pytest.mark.parametrize("cls", [IOBCPPO, IOBCMaskablePPO, IOBCA2C], ids=lambda c: c.__name__)
def test_feed_forward_gradient_is_the_parents_plus_each_steps_beta_times_its_own(cls: type, balance: bool) -> None:
    """Per minibatch: the parent's gradient plus ∇ mean_i(β_i · -log π(a_guide_i|s_i)) over the guided rows, β_i from
    the row's level (levels 1-2 at 0.7 and 0.2, level 3 not in the table: ``iobc_beta``); for MaskablePPO under the
    step's masks, a guide the masks forbid left out of the mean as at one scalar β. With ``iobc_level_balance`` each
    β_i times G / (L · g_l), counted over the rollout's guided rows."""
    model = cls("MlpPolicy", _env(cls, episode_length=5), iobc_beta=0.9, seed=0, max_grad_norm=1e9,
                **_kwargs(cls, n_epochs=1, batch_size=32))  # fmt: skip
    _collect(model)
    buffer = model.rollout_buffer
    rng = np.random.default_rng(0)
    buffer.guide_levels[:] = rng.choice([1, 2, 3], buffer.guide_levels.shape, p=[0.6, 0.3, 0.1])  # unequal shares
    buffer.has_guide[rng.random(buffer.has_guide.shape) < 0.25] = 0.0
    masked = cls is IOBCMaskablePPO
    if masked:  # a third of the guides the action the step's masks forbid
        forbidden = (buffer.observations.argmax(-1) + 1) % 4
        swap = rng.random(forbidden.shape) < 0.3
        buffer.guide_actions[..., 0] = np.where(swap, forbidden, buffer.guide_actions[..., 0])
    table = {1: 0.7, 2: 0.2}
    model.iobc_beta, model.iobc_level_beta = 0.0, {1: 0.0, 2: 0.0}
    g0, _ = _gradients_of_train(model, buffer, seed=5)
    model.iobc_beta, model.iobc_level_beta, model.iobc_level_balance = 0.9, table, balance
    gb, logs = _gradients_of_train(model, buffer, seed=5)
    flat = model.rollout_buffer
    total = flat.buffer_size * flat.n_envs
    np.random.seed(5)
    order = np.random.permutation(total)
    batch = total if cls is IOBCA2C else model.batch_size
    levels = flat.guide_levels.swapaxes(0, 1).reshape(-1)  # the buffer's (env, step) order
    betas_np = np.select([levels == 1, levels == 2], [0.7, 0.2], 0.9)
    if balance:  # level 1 (the most frequent, drawn above) loses weight, level 3 (the rarest) gains it
        betas_np = betas_np * _balance(levels, flat.has_guide.reshape(-1) > 0)
    betas = th.as_tensor(betas_np, dtype=th.float32)
    assert len(gb) == total // batch >= 1
    for k in range(len(gb)):
        rows = order[k * batch : (k + 1) * batch]
        model.policy.optimizer.zero_grad()
        obs = th.as_tensor(flat.observations[rows])
        dist = model.policy.get_distribution(obs, action_masks=flat.action_masks[rows]) if masked else (
            model.policy.get_distribution(obs))  # fmt: skip
        log_prob = dist.log_prob(th.as_tensor(flat.guide_actions[rows]).long().flatten())
        usable = th.as_tensor(flat.has_guide[rows] > 0) & (log_prob > -1e6)
        if masked:
            assert (th.as_tensor(flat.has_guide[rows] > 0) & ~usable).any()  # forbidden guides were there
        (-(betas[rows][usable] * log_prob[usable]).mean()).backward()
        for p, a, b in zip(model.policy.parameters(), g0[k], gb[k], strict=True):
            direct = th.zeros_like(p) if p.grad is None else p.grad
            assert th.allclose(b, a + direct, atol=1e-6, rtol=1e-5), (k, (b - a - direct).abs().max())
    assert logs["iobc/beta_level_1"] == 0.7 and logs["iobc/beta_level_2"] == 0.2


def _recurrent() -> IOBCRecurrentPPO:
    env = make_vec_env(GuidedIdentityEnv, n_envs=2, seed=0, env_kwargs={"episode_length": 5})
    return IOBCRecurrentPPO("MlpLstmPolicy", env, iobc_beta=0.9, n_steps=32, batch_size=32, n_epochs=1, seed=0,
                            policy_kwargs={"lstm_hidden_size": 16, "net_arch": [16]})  # fmt: skip


def test_recurrent_loss_adds_each_steps_beta_times_its_guide_nll() -> None:
    """IOBCRecurrentPPO, one padded minibatch: the loss with a level table minus the loss at β = 0 is
    mean_i(β_i · -log π(a_guide_i|s_i)) over the guided, non-padded rows; a table of one β everywhere gives the
    scalar path's loss."""
    model = _recurrent()
    _collect(model)
    buffer = model.rollout_buffer
    rng = np.random.default_rng(1)
    buffer.guide_levels[:] = rng.integers(1, 3, buffer.guide_levels.shape)
    buffer.has_guide[rng.random(buffer.has_guide.shape) < 0.3] = 0.0
    unflattened = copy.deepcopy(buffer)
    model.iobc_level_beta = {1: 1.5, 2: 0.1}
    model._prepare_guide_betas()
    data = next(iter(buffer.get(32)))
    clip = model.clip_range(1.0)

    def loss(beta: float, table: dict[int, float] | None) -> float:
        model.iobc_beta, model.iobc_level_beta = beta, table
        with th.no_grad():
            return float(model._minibatch_loss(data, clip, None, defaultdict(list))[0])

    valid = data.mask > 1e-8
    guided = (data.has_guide > 0) & valid
    with th.no_grad():
        _, guide_lp, _ = model.policy.evaluate_actions(
            data.observations, data.guide_actions.long().flatten(), data.lstm_states, data.episode_starts
        )
    betas = data.guide_betas
    assert sorted({round(b, 4) for b in betas[guided].tolist()}) == [0.1, 1.5]
    expected = float(-(betas[guided] * guide_lp[guided]).mean())
    assert loss(0.9, {1: 1.5, 2: 0.1}) - loss(0.0, None) == pytest.approx(expected, rel=1e-4, abs=1e-6)
    with pytest.raises(RuntimeError, match="after get"):
        model._prepare_guide_betas()  # the buffer is flattened: its levels no longer line up with its guides
    model.rollout_buffer = unflattened
    model.iobc_level_beta = {1: 0.9, 2: 0.9}
    model._prepare_guide_betas()
    np.random.seed(0)
    data = next(iter(unflattened.get(32)))
    assert loss(0.9, {1: 0.9, 2: 0.9}) == pytest.approx(loss(0.9, None), rel=1e-5)


def test_balanced_recurrent_loss_is_the_mean_over_levels_of_each_levels_mean() -> None:
    """IOBCRecurrentPPO, ``iobc_level_balance``, one minibatch of the whole rollout: the BC term is
    (1/L) Σ_l β_l · mean_{i on l}(-log π(a_guide_i|s_i)) exactly, whatever the levels' shares (90 % / 10 % here), and
    differs from the plain mean over steps; the weights average 1 over the guided steps."""
    model = _recurrent()
    _collect(model)
    buffer = model.rollout_buffer
    rng = np.random.default_rng(2)
    buffer.guide_levels[:] = np.where(rng.random(buffer.guide_levels.shape) < 0.9, 1, 2)
    buffer.has_guide[rng.random(buffer.has_guide.shape) < 0.2] = 0.0
    guided_steps = buffer.has_guide > 0
    assert {1, 2} <= set(buffer.guide_levels[guided_steps].tolist())
    plain, only_balance = copy.deepcopy(buffer), copy.deepcopy(buffer)
    table = {1: 0.9, 2: 0.3}
    model.iobc_beta, model.iobc_level_beta, model.iobc_level_balance = 0.0, table, True
    model._prepare_guide_betas()
    for level, beta in table.items():  # each level's weights sum to β_l · G / L
        on_level = guided_steps & (buffer.guide_levels == level)
        assert buffer.guide_betas[on_level].sum() == pytest.approx(beta * guided_steps.sum() / 2, rel=1e-5)
    total = buffer.buffer_size * buffer.n_envs
    np.random.seed(0)
    data = next(iter(buffer.get(total)))
    model.rollout_buffer, model.iobc_level_balance = plain, False  # the same rows without the balance: β_l itself
    model._prepare_guide_betas()
    np.random.seed(0)
    unbalanced = next(iter(plain.get(total)))
    clip = model.clip_range(1.0)

    def loss(beta: float, level_beta: dict[int, float] | None, balance: bool, batch: Any) -> float:
        model.iobc_beta, model.iobc_level_beta, model.iobc_level_balance = beta, level_beta, balance
        with th.no_grad():
            return float(model._minibatch_loss(batch, clip, None, defaultdict(list))[0])

    guided = (data.has_guide > 0) & (data.mask > 1e-8)
    assert int(guided.sum()) == int(guided_steps.sum())  # the whole rollout, padding left out
    with th.no_grad():
        _, guide_lp, _ = model.policy.evaluate_actions(
            data.observations, data.guide_actions.long().flatten(), data.lstm_states, data.episode_starts
        )
    row_beta = unbalanced.guide_betas  # 0.9 on level 1's rows, 0.3 on level 2's: each row's level
    per_level = [b * -(guide_lp[guided & th.isclose(row_beta, th.tensor(b))]).mean() for b in table.values()]
    expected = float(sum(per_level) / 2)
    at_zero = loss(0.0, None, False, data)
    assert loss(0.0, table, True, data) - at_zero == pytest.approx(expected, rel=1e-4, abs=1e-6)
    steps_mean = float(-(row_beta[guided] * guide_lp[guided]).mean())  # the mean over steps, level 1 at 90 % of it
    assert loss(0.0, table, False, unbalanced) - at_zero == pytest.approx(steps_mean, rel=1e-4, abs=1e-6)
    assert abs(steps_mean - expected) > 0.05 * abs(expected)
    model.rollout_buffer, model.iobc_beta, model.iobc_level_beta = only_balance, 0.9, None  # no table: one β, balanced
    model.iobc_level_balance = True
    model._prepare_guide_betas()
    np.random.seed(0)
    balanced_only = next(iter(only_balance.get(total)))
    level_means = [-(guide_lp[guided & th.isclose(row_beta, th.tensor(b))]).mean() for b in table.values()]
    assert loss(0.9, None, True, balanced_only) - at_zero == pytest.approx(float(0.9 * sum(level_means) / 2), rel=1e-4)


def test_the_level_balance_is_a_bool_saved_with_the_model(tmp_path) -> None:
    env = make_vec_env(LevelledSymbolEnv, n_envs=2, seed=0)
    with pytest.raises(TypeError, match="iobc_level_balance must be True or False, got 'false'"):
        IOBCPPO("MlpPolicy", env, iobc_level_balance="false", **_kwargs(IOBCPPO))
    recurrent = IOBCRecurrentPPO("MlpLstmPolicy", env, iobc_level_balance=True, n_steps=32, batch_size=32,
                                 policy_kwargs={"lstm_hidden_size": 16, "net_arch": [16]})  # fmt: skip
    model = IOBCPPO("MlpPolicy", env, iobc_level_balance=True, **_kwargs(IOBCPPO))
    for trained in (recurrent, model):  # train() writes the balanced β of every guided step (they average β)
        trained.learn(64)
        buffer = trained.rollout_buffer
        betas = buffer.guide_betas.reshape(-1)[buffer.has_guide.reshape(-1) > 0]
        assert betas.mean() == pytest.approx(2.0, rel=1e-5) and betas.std() > 0
    model.save(tmp_path / "m.zip")
    for loaded in (safe_load(tmp_path / "m.zip", env=env, algorithm=IOBCPPO), IOBCPPO.load(tmp_path / "m.zip", env=env)):
        assert loaded.iobc_level_balance is True and loaded._per_step_betas()
    with pytest.raises(TypeError, match="iobc_level_balance must be True or False, got 'no'"):
        IOBCPPO.load(tmp_path / "m.zip", env=env, iobc_level_balance="no")  # load's kwargs skip __init__


# ---------------------------------------------------------------------------------------------- save / load
def test_the_level_table_and_the_clocks_are_saved_with_the_model(tmp_path) -> None:
    env = make_vec_env(LevelledSymbolEnv, n_envs=2, seed=0)
    model = IOBCPPO("MlpPolicy", env, iobc_level_beta={1: 0.5, "2": 1.0}, **_kwargs(IOBCPPO))
    assert model._level_beta() == {1: 0.5, 2: 1.0}
    cb = BetaScheduleCallback(decay_steps=500, schedule="adaptive", guide_win_rates={1: 1.0, 2: 1.0, 3: 1.0},
                              per_level=True, window=10, min_episodes=5)  # fmt: skip
    model.learn(512, callback=cb)
    assert set(model.iobc_level_beta) == {1, 2, 3}
    state = model.iobc_beta_state
    assert set(state["level_matched_steps"]) == {"1", "2", "3"} and min(state["level_matched_steps"].values()) > 0
    assert max(model.iobc_level_beta.values()) < 2.0  # every episode won: every level's β fell
    model.save(tmp_path / "m.zip")
    for loaded in (safe_load(tmp_path / "m.zip", env=env, algorithm=IOBCPPO), IOBCPPO.load(tmp_path / "m.zip", env=env)):
        assert loaded._level_beta() == model._level_beta()
        assert loaded.iobc_beta_state == state
        again = BetaScheduleCallback(decay_steps=500, schedule="adaptive", guide_win_rates={1: 1.0, 2: 1.0, 3: 1.0},
                                     per_level=True, window=10, min_episodes=5)  # fmt: skip
        again.init_callback(loaded)
        again.on_training_start(locals_={}, globals_={})
        assert loaded.iobc_level_beta == model.iobc_level_beta


def test_a_resumed_run_keeps_its_beta_and_the_models_other_levels() -> None:
    """A state saved without per-level clocks (an all-levels adaptive run) seeds each level's clock with the
    all-levels one, so β does not jump back up; levels the callback does not watch keep the model's table."""
    model = _FakeLevelModel()
    model.iobc_level_beta = {9: 0.5}
    model.iobc_beta_state = {"matched_steps": 300, "checked_at": 0, "windows": {}}  # type: ignore[attr-defined]
    cb = BetaScheduleCallback(decay_steps=1000, schedule="adaptive", guide_win_rates=GUIDES, per_level=True)
    cb.init_callback(model)
    cb.on_training_start(locals_={}, globals_={})
    assert model.iobc_beta_state["level_matched_steps"] == {"1": 300, "2": 300}  # type: ignore[attr-defined]
    assert model.iobc_level_beta == {9: 0.5, 1: pytest.approx(1.4), 2: pytest.approx(1.4)}
    assert model.iobc_beta == pytest.approx(1.4)


def test_recurrent_train_uses_the_table() -> None:
    """IOBCRecurrentPPO.learn with iobc_beta = 0 and every level at 2 in the table updates like iobc_beta = 2 without a
    table (the same parameters, to float tolerance), and not like β = 0."""
    params = {}
    for name, beta, table in (("table", 0.0, {1: 2.0, 2: 2.0, 3: 2.0}), ("scalar", 2.0, None), ("zero", 0.0, None)):
        model = IOBCRecurrentPPO("MlpLstmPolicy", make_vec_env(LevelledSymbolEnv, n_envs=2, seed=0), iobc_beta=beta,
                                 iobc_level_beta=table, n_steps=32, batch_size=32, n_epochs=2, seed=0,
                                 policy_kwargs={"lstm_hidden_size": 16, "net_arch": [16]})  # fmt: skip
        model.learn(128)
        params[name] = th.cat([p.detach().flatten() for p in model.policy.parameters()])
    assert th.allclose(params["table"], params["scalar"], atol=1e-5)
    assert not th.allclose(params["table"], params["zero"], atol=1e-3)


def test_a_reversible_clock_stops_at_the_decay_so_a_level_lost_after_a_long_hand_over_gets_its_beta_back() -> None:
    """A reversible clock is held at ``decay_steps`` once β is at its final value: after matching for far longer than
    the decay, the first rollout observed below a guide raises β (an uncapped clock would first have to run back
    through every matched step past the decay); a clock saved past it is capped when it runs back. Without
    ``reversible`` the matched steps keep counting (β is the same: it is at its final value either way)."""
    cb, plain = _per_level(reversible=True), _per_level()
    both = [(1, True)] * 10 + [(2, i < 5) for i in range(10)]  # both levels at their guides
    for clock in (cb, plain):
        for _ in range(15):  # 1 500 matched steps against a decay of 1 000
            _rollout(clock, both)
    assert cb.state["level_matched_steps"] == {"1": 1000, "2": 1000} and cb.state["matched_steps"] == 1000
    assert plain.state["level_matched_steps"] == {"1": 1500, "2": 1500} and plain.state["matched_steps"] == 1500
    assert cb.model.iobc_level_beta == plain.model.iobc_level_beta == {1: 0.0, 2: 0.0}
    lost = [(1, True)] * 10 + [(2, False)] * 20  # level 2 forgotten
    _rollout(cb, lost)
    assert cb.state["level_matched_steps"] == {"1": 1000, "2": 900}
    assert cb.model.iobc_level_beta == {1: 0.0, 2: pytest.approx(0.2)} and cb.model.iobc_beta == pytest.approx(0.2)

    cb.state["level_matched_steps"]["2"] = 5000  # a state saved by the uncapped clock
    _rollout(cb, lost)
    assert cb.state["level_matched_steps"]["2"] == 900 and cb.model.iobc_level_beta[2] == pytest.approx(0.2)


def test_each_level_decays_to_its_own_floor() -> None:
    """``level_final_beta``: a watched level's β ends at its floor (the others at ``final_beta``), never above the
    initial β; floors for levels that are not watched, or without per_level, are refused by name."""
    cb = _per_level(guide_win_rates={1: 1.0, 2: 0.5, 3: 0.5}, decay_steps=200, level_final_beta={1: 0.25, "2": 0.5})
    for _ in range(5):
        _rollout(cb, [(1, True)] * 10 + [(2, True)] * 10 + [(3, True)] * 10)
    assert cb.model.iobc_level_beta == {1: 0.25, 2: 0.5, 3: 0.0} and cb.model.iobc_beta == 0.0
    with pytest.raises(ValueError, match="level 7 is not one of the watched levels"):
        _per_level(level_final_beta={7: 0.1})
    with pytest.raises(ValueError, match="per_level is False"):
        BetaScheduleCallback(decay_steps=100, schedule="adaptive", guide_win_rates=GUIDES, level_final_beta={1: 0.1})
    with pytest.raises(ValueError, match=r"level_final_beta\[1\]=3.0 must not exceed initial_beta=2.0"):
        _per_level(level_final_beta={1: 3.0}, initial_beta=2.0)
    with pytest.raises(ValueError, match=r"level_final_beta\[1\] must be a finite number"):
        _per_level(level_final_beta={1: -1})


def test_a_reversible_clock_runs_back_while_a_level_is_observed_below_its_guide() -> None:
    """``reversible``: a level that had handed over and is then lost gets its β back at the rate it fell (each
    level's clock and the all-levels clock), never above the initial β; a level with too few outcomes to judge holds
    its clock, and without ``reversible`` a lost level holds it too."""
    cb, plain = _per_level(reversible=True), _per_level()
    both = [(1, True)] * 10 + [(2, i < 5) for i in range(10)]  # both levels at their guides
    for clock in (cb, plain):
        for _ in range(5):
            _rollout(clock, both)
    assert cb.state["level_matched_steps"] == plain.state["level_matched_steps"] == {"1": 500, "2": 500}
    assert cb.model.iobc_level_beta == plain.model.iobc_level_beta == {1: 1.0, 2: 1.0}
    lost = [(1, True)] * 10 + [(2, False)] * 20  # level 2 forgotten: 0 of its window's last 20
    for clock in (cb, plain):
        _rollout(clock, lost)
    assert cb.state["level_matched_steps"] == {"1": 600, "2": 400} and cb.state["matched_steps"] == 400
    assert cb.model.iobc_level_beta == {1: pytest.approx(0.8), 2: pytest.approx(1.2)}
    assert cb.model.iobc_beta == pytest.approx(1.2)
    assert plain.state["level_matched_steps"] == {"1": 600, "2": 500} and plain.model.iobc_level_beta[2] == 1.0
    for _ in range(6):  # the clocks stop at 0: β at most the initial 2
        _rollout(cb, lost)
    assert cb.state["level_matched_steps"]["2"] == 0 and cb.state["matched_steps"] == 0
    assert cb.model.iobc_level_beta[2] == 2.0 and cb.model.iobc_beta == 2.0
    for _ in range(2):  # and runs forward again once level 2 is back at its guide
        _rollout(cb, [(2, True)] * 20)
    assert cb.state["level_matched_steps"]["2"] == 200

    # A level with too few outcomes to judge holds its clock, and holds the all-levels clock:
    unjudged = _per_level(guide_win_rates={1: 1.0, 2: 0.5, 3: 0.5}, reversible=True)
    for _ in range(3):
        _rollout(unjudged, [(1, True)] * 10 + [(2, True)] * 10 + [(3, True)] * 10)
    unjudged.state["windows"]["3"] = []  # emptied: its next 5 outcomes are too few to judge
    _rollout(unjudged, [(1, True)] * 10 + [(2, True)] * 10 + [(3, False)] * 5)  # 5 < min_episodes: not judged
    assert unjudged.state["level_matched_steps"] == {"1": 400, "2": 400, "3": 300}  # level 3 holds its clock
    assert unjudged.state["matched_steps"] == 300  # and the all-levels one: unjudged, not below
    _rollout(unjudged, [(1, False)] * 10)  # level 1 observed below while level 3 is still unjudged: runs back
    assert unjudged.state["matched_steps"] == 200 and unjudged.state["level_matched_steps"] == {"1": 300, "2": 500, "3": 300}
    for bad in ({"reversible": "false"}, {"per_level": 1}):  # a quoted YAML "false" would be truthy
        with pytest.raises(ValueError, match=f"{next(iter(bad))} must be true or false"):
            BetaScheduleCallback(decay_steps=100, schedule="adaptive", guide_win_rates=GUIDES, **bad)
    with pytest.raises(ValueError, match="reversible=True runs the adaptive clocks backwards"):
        BetaScheduleCallback(decay_steps=100, reversible=True)
