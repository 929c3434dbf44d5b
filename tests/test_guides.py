"""GuideWrapper (callable, model and agent guides), the one action-space check, and what IOBC does with the channel."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.vec_env import SubprocVecEnv

from sb3_iobc import IOBCRecurrentPPO
from sb3_iobc.common.guides import (
    GuideAgent,
    GuideStatsCallback,
    GuideWrapper,
    ModelGuide,
    as_action_space_element,
    load_model_guide,
)
from sb3_iobc.common.safe_load import CheckpointError
from tests.toy_envs import GuidedIdentityEnv

SMALL = {"lstm_hidden_size": 32, "net_arch": [32]}
BOX = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)


class _NoGuideEnv(GuidedIdentityEnv):
    """GuidedIdentityEnv without a guide channel: what GuideWrapper and the no-guide warning start from."""

    def _info(self) -> dict[str, Any]:
        return {}


# ---------------------------------------------------------------- the action-space check
@pytest.mark.parametrize(
    ("space", "action", "expected"),
    [
        (spaces.Discrete(4), 3, 3),
        (spaces.Discrete(4), np.int64(0), 0),
        (spaces.Discrete(4), 2.0, 2),  # a float model output that is an integer
        (spaces.Discrete(4), [1], 1),
        (spaces.Discrete(3, start=-1), -1, -1),
        (spaces.MultiDiscrete([4, 2]), [3, 1], [3, 1]),
        (spaces.MultiDiscrete([4, 2], start=[1, 0]), (4, 0), [4, 0]),
        (spaces.MultiBinary(3), [True, False, True], [1, 0, 1]),
        (BOX, [-1.0, 1.0], [-1.0, 1.0]),  # the bounds are inside
        (BOX, np.array([0.5, -0.25], dtype=np.float64), [0.5, -0.25]),
        (BOX, [[0.0], [0.1]], [0.0, 0.1]),  # the right number of entries, reshaped
    ],
)
def test_elements_of_the_action_space_come_back_in_its_dtype(space, action, expected) -> None:
    element = as_action_space_element(action, space)
    assert element is not None
    assert element.dtype == space.dtype and element.shape == space.shape
    assert space.contains(element[()] if element.ndim == 0 else element)
    np.testing.assert_allclose(element, expected, rtol=1e-6)


@pytest.mark.parametrize(
    ("space", "action"),
    [
        (spaces.Discrete(4), None),
        (spaces.Discrete(4), "1"),  # numeric strings and bytes convert to numbers but are not actions
        (spaces.Discrete(4), b"1"),
        (spaces.Discrete(4), np.str_("1")),
        (spaces.Discrete(4), ["1"]),
        (spaces.Discrete(4), 4),
        (spaces.Discrete(4), -1),
        (spaces.Discrete(4), 1.5),
        (spaces.Discrete(4), float("nan")),
        (spaces.Discrete(4), [1, 2]),
        (spaces.Discrete(4), 1 + 0j),
        (spaces.Discrete(4), object()),
        (spaces.Discrete(3, start=-1), 2),
        (spaces.MultiDiscrete([4, 2]), [3, 2]),
        (spaces.MultiDiscrete([4, 2]), [3]),
        (spaces.MultiDiscrete([4, 2]), [[1, 0], [0]]),  # ragged
        (spaces.MultiDiscrete([4, 2], start=[1, 0]), [0, 0]),
        (spaces.MultiBinary(3), [0, 2, 1]),
        (BOX, [1.5, 0.0]),  # outside the bounds
        (BOX, [0.0, -1.01]),
        (BOX, [0.0, float("inf")]),
        (BOX, [0.0]),
        (BOX, "0.5"),
        (spaces.Box(0, 10, (1,), dtype=np.int64), [2.5]),
    ],
)
def test_anything_else_is_not_an_element(space, action) -> None:
    assert as_action_space_element(action, space) is None


# ---------------------------------------------------------------- IOBCRecurrentPPO's check of what arrives in info
class _GuideValueEnv(GuidedIdentityEnv):
    """GuidedIdentityEnv whose every guide is one fixed value (set per subclass)."""

    guide_value: Any = None

    def _info(self) -> dict[str, Any]:
        return {"guide_action": self.guide_value}


class _BoxGuideOutsideBounds(_GuideValueEnv):
    guide_value = np.array([1.5, -3.0], dtype=np.float32)  # Box(-1, 1, (2,))


class _NumericStringGuide(_GuideValueEnv):
    guide_value = "1"


class _NumericBytesGuide(_GuideValueEnv):
    guide_value = b"1"


@pytest.mark.parametrize(
    ("env_cls", "kind"),
    [(_BoxGuideOutsideBounds, "box"), (_NumericStringGuide, "discrete"), (_NumericBytesGuide, "discrete")],
)
def test_invalid_guides_are_counted_and_skipped(env_cls, kind: str) -> None:
    env = make_vec_env(env_cls, n_envs=2, seed=0, env_kwargs={"kind": kind})
    model = IOBCRecurrentPPO("MlpLstmPolicy", env, iobc_beta=2.0, n_steps=16, batch_size=32, n_epochs=1, policy_kwargs=SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the no-guide warning: every guide of this env is invalid
        model.learn(32)
    logged = model.logger.name_to_value
    assert logged["iobc/guided_fraction"] == 0.0
    assert logged["iobc/invalid_guide_actions"] >= 32  # one per stored step (2 envs x 16 steps), reset guides included
    assert "iobc/bc_loss" not in logged


def test_check_guide_is_the_shared_check() -> None:
    model = IOBCRecurrentPPO("MlpLstmPolicy", make_vec_env(GuidedIdentityEnv, env_kwargs={"kind": "box"}), policy_kwargs=SMALL)
    assert model._check_guide([1.5, 0.0]) is None and model._check_guide("0.5") is None
    np.testing.assert_array_equal(model._check_guide([1.0, -1.0]), np.array([1.0, -1.0], dtype=np.float32))


# ---------------------------------------------------------------- the warning when no guide arrives
def _no_guide_model(beta: float, guide_key: str = "guide_action") -> IOBCRecurrentPPO:
    env = make_vec_env(_NoGuideEnv, n_envs=2, seed=0)
    return IOBCRecurrentPPO(
        "MlpLstmPolicy", env, iobc_beta=beta, guide_key=guide_key, n_steps=16, batch_size=32, n_epochs=1, policy_kwargs=SMALL
    )


def test_warns_once_when_no_guide_arrives() -> None:
    model = _no_guide_model(2.0, guide_key="teacher_action")
    with pytest.warns(UserWarning, match=r"info\['teacher_action'\].*plain RecurrentPPO") as record:
        model.learn(64)  # two rollouts, one warning
    assert len([w for w in record if "plain RecurrentPPO" in str(w.message)]) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.learn(32, reset_num_timesteps=False)  # the same model does not warn again


@pytest.mark.parametrize("guided", [False, True])
def test_no_warning_at_beta_zero_or_with_guides(guided: bool) -> None:
    if guided:
        env = make_vec_env(GuidedIdentityEnv, n_envs=2, seed=0)
        model = IOBCRecurrentPPO("MlpLstmPolicy", env, n_steps=16, batch_size=32, n_epochs=1, policy_kwargs=SMALL)
    else:
        model = _no_guide_model(0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        model.learn(32)


# ---------------------------------------------------------------- train/std, as RecurrentPPO records it
def test_box_records_the_same_train_keys_as_recurrent_ppo() -> None:
    kwargs = dict(n_steps=16, batch_size=32, n_epochs=1, seed=0, policy_kwargs=SMALL)
    stock = RecurrentPPO("MlpLstmPolicy", make_vec_env(GuidedIdentityEnv, n_envs=2, env_kwargs={"kind": "box"}), **kwargs)
    stock.learn(32)
    ours = IOBCRecurrentPPO("MlpLstmPolicy", make_vec_env(GuidedIdentityEnv, n_envs=2, env_kwargs={"kind": "box"}), **kwargs)
    ours.learn(32)

    def train_keys(model: RecurrentPPO) -> set[str]:
        return {k for k in model.logger.name_to_value if k.startswith("train/")}

    assert "train/std" in train_keys(stock)
    assert train_keys(ours) == train_keys(stock)
    assert ours.logger.name_to_value["train/std"] == pytest.approx(stock.logger.name_to_value["train/std"], rel=1e-3)


# ---------------------------------------------------------------- GuideWrapper
def _symbol(obs: np.ndarray) -> int:
    return int(np.argmax(obs))


def test_callable_guide_is_aligned_with_its_observation() -> None:
    """Over auto-resets, the wrapper's guide equals the env's own exact guide for the observation it comes with."""
    reference = GuidedIdentityEnv(episode_length=3)
    wrapped = GuideWrapper(_NoGuideEnv(episode_length=3), lambda obs, info: _symbol(obs))
    rng = np.random.default_rng(0)
    obs_r, info_r = reference.reset(seed=5)
    obs_w, info_w = wrapped.reset(seed=5)
    for _ in range(20):
        np.testing.assert_array_equal(obs_r, obs_w)
        assert ("guide_action" in info_r) == ("guide_action" in info_w)
        if "guide_action" in info_r:
            assert info_w["guide_action"] == info_r["guide_action"]
            assert isinstance(info_w["guide_action"], np.integer)
        action = int(rng.integers(4))
        obs_r, _, done, _, info_r = reference.step(action)
        obs_w, _, done_w, _, info_w = wrapped.step(action)
        assert done == done_w
        if done:
            assert "guide_action" not in info_w  # the last observation of an episode carries no guide
            obs_r, info_r = reference.reset()
            obs_w, info_w = wrapped.reset()


def test_none_invalid_and_inner_keys() -> None:
    answers = iter([None, 7, "2", [0.0, 1.0], 2])  # reset, then four steps
    seen: list[dict[str, Any]] = []

    def guide(obs: np.ndarray, info: dict[str, Any]) -> Any:
        seen.append(info)
        return next(answers)

    env = GuideWrapper(GuidedIdentityEnv(episode_length=10), guide)  # the inner env has a guide of its own
    _, info = env.reset(seed=0)
    assert "guide_action" not in info and "guide_invalid" not in info  # None: no guide; the inner one is replaced
    assert "guide_action" in seen[0]  # the callable saw the inner env's info
    for expected_invalid in (1, 2, 3):
        _, _, _, _, info = env.step(0)
        assert "guide_action" not in info and info["guide_invalid"] is True
        assert env.invalid_guide_actions == expected_invalid
    _, _, _, _, info = env.step(0)
    assert info["guide_action"] == 2 and "guide_invalid" not in info


def test_box_guides_outside_the_bounds_are_not_sent() -> None:
    guides = iter([[0.5, 0.5], [1.5, 0.5], [-1.0, 1.0]])
    env = GuideWrapper(_NoGuideEnv(kind="box"), lambda obs, info: next(guides))
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["guide_action"], np.array([0.5, 0.5], dtype=np.float32))
    assert info["guide_action"].dtype == np.float32
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert "guide_action" not in info and info["guide_invalid"] and env.invalid_guide_actions == 1
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    np.testing.assert_array_equal(info["guide_action"], [-1.0, 1.0])


def test_guide_key_and_kind_detection() -> None:
    env = GuideWrapper(_NoGuideEnv(), lambda obs, info: 1, guide_key="teacher")
    _, info = env.reset(seed=0)
    assert info["teacher"] == 1 and "guide_action" not in info
    assert env.guide_kind == "callable"
    with pytest.raises(TypeError, match="guide must be"):
        GuideWrapper(_NoGuideEnv(), 3)  # type: ignore[arg-type]


class _RecordingModel:
    """A stand-in for an SB3 model that records how predict is called; its state counts the calls of the episode."""

    def __init__(self) -> None:
        self.calls: list[tuple[Any, bool, bool]] = []

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        assert observation.shape[0] == 1  # a batch of one observation, as SB3's predict takes it
        self.calls.append((state, bool(episode_start[0]), deterministic))
        step = 0 if state is None else state[0] + 1
        return np.array([_symbol(observation[0])]), (step,)


def test_model_guide_carries_its_state_and_resets_it_at_episode_starts() -> None:
    model = _RecordingModel()
    env = GuideWrapper(_NoGuideEnv(episode_length=3), model, deterministic=False)
    assert env.guide_kind == "model"
    obs, info = env.reset(seed=0)
    assert info["guide_action"] == _symbol(obs)
    for _ in range(5):  # an episode of 3 steps: guides for the reset and the first two steps; then a new episode
        obs, _, done, _, info = env.step(0)
        if done:
            obs, info = env.reset()
    starts = [(None, True), ((0,), False), ((1,), False)]  # reset, step 1, step 2 (step 3 ends the episode)
    assert [(c[0], c[1]) for c in model.calls] == starts * 2
    assert all(c[2] is False for c in model.calls)


def test_trained_recurrent_model_as_guide_matches_its_own_predict_loop() -> None:
    teacher = RecurrentPPO("MlpLstmPolicy", make_vec_env(GuidedIdentityEnv, n_envs=1), n_steps=16, policy_kwargs=SMALL, seed=0)
    env = GuideWrapper(_NoGuideEnv(episode_length=4), teacher)
    obs, info = env.reset(seed=1)
    state, start = None, np.array([True])
    for _ in range(12):
        expected, state = teacher.predict(obs, state=state, episode_start=start, deterministic=True)
        assert info["guide_action"] == int(expected)
        obs, _, done, _, info = env.step(int(expected))
        start = np.array([False])
        if done:
            obs, info = env.reset()
            state, start = None, np.array([True])


class _CountingAgent:
    """A guide agent: answers the symbol it reads from the unwrapped env, and counts its lifecycle calls."""

    def __init__(self) -> None:
        self.resets = 0
        self.acts = 0

    def reset(self, source: Any) -> None:
        self.resets += 1

    def act(self, source: Any) -> int:
        self.acts += 1
        return source._symbol


def test_agent_guide_protocol() -> None:
    agent = _CountingAgent()
    assert isinstance(agent, GuideAgent)
    env = GuideWrapper(_NoGuideEnv(episode_length=2), agent)
    assert env.guide_kind == "agent"
    obs, info = env.reset(seed=0)
    assert info["guide_action"] == _symbol(obs) and env.last_action is None
    obs, _, _, _, info = env.step(3)
    assert info["guide_action"] == _symbol(obs) and env.last_action == 3
    env.step(0)  # ends the episode: no act
    env.reset()
    assert (agent.resets, agent.acts) == (2, 3)
    seen = []
    GuideWrapper(_NoGuideEnv(), _RecordingSourceAgent(seen), agent_source=lambda w: ("source", w.last_action)).reset(seed=0)
    assert seen == [("reset", ("source", None)), ("act", ("source", None))]


class _RecordingSourceAgent:
    def __init__(self, seen: list) -> None:
        self.seen = seen

    def reset(self, source: Any) -> None:
        self.seen.append(("reset", source))

    def act(self, source: Any) -> None:
        self.seen.append(("act", source))


def test_relegsim_rule_agent_through_the_wrapper_equals_the_envs_own_guide() -> None:
    """The adapter of the docs (agent_source reads the simulation) reproduces ReLeGSim's built-in guide channel."""
    import relegsim_env  # noqa: F401  (registers the envs)
    from rule_agents import MoveToPositionAgent

    builtin = gym.make("ReLeGSim-Small-Level1-v0")
    plain = gym.make("ReLeGSim-Small-Level1-v0", guided_levels=())
    wrapped = GuideWrapper(plain, MoveToPositionAgent(plain.unwrapped.language), agent_source=lambda w: w.unwrapped.sim)
    _, info_b = builtin.reset(seed=3)
    _, info_w = wrapped.reset(seed=3)
    guided = 0
    for _ in range(40):
        assert ("guide_action" in info_b) == ("guide_action" in info_w)
        if "guide_action" not in info_b:
            break
        np.testing.assert_array_equal(info_b["guide_action"], info_w["guide_action"])
        guided += 1
        _, _, done, trunc, info_b = builtin.step(info_b["guide_action"])
        _, _, done_w, trunc_w, info_w = wrapped.step(info_w["guide_action"])
        assert (done, trunc) == (done_w, trunc_w)
        if done or trunc:
            break
    assert guided >= 5 and wrapped.invalid_guide_actions == 0


def test_wrapper_in_subprocesses_feeds_iobc() -> None:
    """Through make_vec_env(wrapper_class=...) and SubprocVecEnv (the lambda is pickled): IOBC sees every guide."""
    env = make_vec_env(
        _NoGuideEnv,
        n_envs=2,
        seed=0,
        vec_env_cls=SubprocVecEnv,
        wrapper_class=GuideWrapper,
        wrapper_kwargs={"guide": lambda obs, info: int(np.argmax(obs))},
    )
    model = IOBCRecurrentPPO("MlpLstmPolicy", env, n_steps=16, batch_size=32, n_epochs=1, policy_kwargs=SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        model.learn(32)
    assert model.logger.name_to_value["iobc/guided_fraction"] == 1.0
    assert env.get_attr("invalid_guide_actions") == [0, 0]
    env.close()


# ---------------------------------------------------------------- ModelGuide and load_model_guide
def test_model_guide_is_deterministic_by_default_and_resets_its_state() -> None:
    model = _RecordingModel()
    guide = ModelGuide(model)
    assert guide.deterministic is True
    obs = np.eye(4, dtype=np.float32)[2]
    assert guide(obs) == 2 and guide(obs, {}) == 2
    guide.reset()
    guide(obs)
    assert [(c[0], c[1], c[2]) for c in model.calls] == [(None, True, True), ((0,), False, True), (None, True, True)]
    with pytest.raises(TypeError, match="predict"):
        ModelGuide(lambda obs: 0)  # type: ignore[arg-type]


def test_feed_forward_model_as_guide_equals_its_predict() -> None:
    from stable_baselines3 import PPO

    teacher = PPO(
        "MlpPolicy", make_vec_env(_NoGuideEnv, n_envs=1), n_steps=16, batch_size=16, policy_kwargs={"net_arch": [8]}, seed=0
    )
    env = GuideWrapper(_NoGuideEnv(episode_length=3), ModelGuide(teacher))
    obs, info = env.reset(seed=0)
    for _ in range(8):
        assert info["guide_action"] == int(teacher.predict(obs, deterministic=True)[0])
        obs, _, done, _, info = env.step(0)
        if done:
            obs, info = env.reset()


def test_saved_model_guide_goes_through_the_safe_loader(tmp_path) -> None:
    teacher = RecurrentPPO("MlpLstmPolicy", make_vec_env(_NoGuideEnv, n_envs=1), n_steps=16, policy_kwargs=SMALL, seed=0)
    teacher.save(tmp_path / "teacher.zip")
    guide = load_model_guide(tmp_path / "teacher.zip", _NoGuideEnv())
    obs = np.eye(4, dtype=np.float32)[1]
    state, expected = None, []
    for start in (True, False, False):
        action, state = teacher.predict(obs, state=state, episode_start=np.array([start]), deterministic=True)
        expected.append(int(action))
    assert [int(guide(obs)) for _ in range(3)] == expected
    with pytest.raises(CheckpointError, match="action_space"):
        load_model_guide(tmp_path / "teacher.zip", _NoGuideEnv(kind="box"))  # an expert of another action space
    with pytest.raises(TypeError, match="env= or both"):
        load_model_guide(tmp_path / "teacher.zip")


# ---------------------------------------------------------------- guide tables
class _LevelEnv(_NoGuideEnv):
    """_NoGuideEnv that plays the level given in reset's options (default 1) and reports it in info["level"]."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self.level = int((options or {}).get("level", 1))
        obs, info = super().reset(seed=seed)
        return obs, {**info, "level": self.level}

    def step(self, action: Any):
        obs, reward, done, trunc, info = super().step(action)
        return obs, reward, done, trunc, {**info, "level": self.level}


def test_guide_table_routes_each_episode_to_its_levels_guide() -> None:
    agent, model = _CountingAgent(), _RecordingModel()
    table = {1: lambda obs, info: 0, "2": agent, 3: model, 4: None}
    env = GuideWrapper(_LevelEnv(episode_length=3), table)
    assert env.guide_kind == "table" and env.guided_levels == (1, 2, 3)
    for level, expected in ((1, "zero"), (2, "symbol"), (3, "symbol"), (4, None), (7, None), (3, "symbol")):
        obs, info = env.reset(seed=level, options={"level": level})
        for _ in range(2):  # the reset's guide and one step's
            if expected is None:
                assert "guide_action" not in info
            else:
                assert info["guide_action"] == (0 if expected == "zero" else _symbol(obs))
            obs, _, _, _, info = env.step(0)
    assert (agent.resets, agent.acts) == (1, 3)  # only in its own episode: the reset and the two steps
    assert [c[1] for c in model.calls] == [True, False, False] * 2  # its state reset at each of its episodes
    assert env.invalid_guide_actions == 0


def test_guide_table_refuses_bad_tables_and_envs_without_levels() -> None:
    with pytest.raises(ValueError, match="named twice"):
        GuideWrapper(_LevelEnv(), {1: None, "1": None})
    for key in (-1, 1.5, True, "one"):
        with pytest.raises(ValueError, match="levels"):
            GuideWrapper(_LevelEnv(), {key: None})
    with pytest.raises(TypeError, match="guide table entry 2"):
        GuideWrapper(_LevelEnv(), {2: 3})
    with pytest.raises(KeyError, match="info\\['level'\\]"):
        GuideWrapper(_NoGuideEnv(), {1: lambda obs, info: 0}).reset(seed=0)
    with pytest.raises(AttributeError, match="not a guide table"):
        _ = GuideWrapper(_NoGuideEnv(), lambda obs, info: 0).guided_levels


def test_is_valid_refuses_answers_and_counts_them() -> None:
    env = GuideWrapper(_NoGuideEnv(), lambda obs, info: 1, is_valid=lambda obs, action: bool(obs[int(action)] == 0))
    obs, info = env.reset(seed=0)
    sent = "guide_action" in info
    assert sent == (obs[1] == 0) and info.get("guide_invalid", False) == (not sent)
    assert env.invalid_guide_actions == int(not sent)


def test_guide_stats_reach_the_logger() -> None:
    class Counted:
        stats = {"asked": 3}

        def __call__(self, obs: Any, info: dict[str, Any]) -> Any:
            return "bad"  # never an action: one invalid answer per guided observation

    wrapper = GuideWrapper(_NoGuideEnv(), Counted())
    assert wrapper.guide_stats() == {"invalid_guide_actions": 0, "asked": 3}
    env = make_vec_env(_NoGuideEnv, n_envs=2, seed=0, wrapper_class=GuideWrapper, wrapper_kwargs={"guide": Counted()})
    model = IOBCRecurrentPPO("MlpLstmPolicy", env, iobc_beta=0.0, n_steps=8, batch_size=16, n_epochs=1, policy_kwargs=SMALL)
    dumped: list[dict[str, Any]] = []

    class Capture(KVWriter):
        def write(self, key_values: dict[str, Any], key_excluded: Any, step: int = 0) -> None:
            dumped.append(dict(key_values))

    model.set_logger(Logger(folder=None, output_formats=[Capture()]))
    model.learn(16, callback=GuideStatsCallback())
    assert dumped[-1]["guide/asked"] == 6  # summed over the 2 envs, written with the rollout's update
    assert dumped[-1]["guide/invalid_guide_actions"] >= 16


# ---------------------------------------------------------------- ReLeGSim's guide table (the app's adapter)
def test_relegsim_table_uses_rule_agents_and_leaves_other_levels_unguided() -> None:
    import relegsim_env  # noqa: F401
    from sb3_iobc.app.zoo_guides import ReLeGSimGuideTable

    builtin = gym.make("ReLeGSim-Small-v0", level_distribution=[0.5, 0.5] + [0.0] * 10)
    env = ReLeGSimGuideTable(gym.make("ReLeGSim-Small-v0", level_distribution=[0.5, 0.5] + [0.0] * 10),
                             {"1": "move_to_position", 2: "none"})  # fmt: skip
    assert env.guided_levels == (1,) and env.unwrapped.guided_levels == ()  # the env's own guides are off
    levels = set()
    for seed in range(4):
        _, info_b = builtin.reset(seed=seed)
        _, info = env.reset(seed=seed)
        levels.add(info["level"])
        if info["level"] == 1:
            np.testing.assert_array_equal(info["guide_action"], info_b["guide_action"])
        else:
            assert "guide_action" not in info
    assert levels == {1, 2}
    for bad, match in (("teleport", "not a rule agent"), ("missing/expert.zip", "no such model file"), (3, "expected")):
        with pytest.raises(ValueError, match=match):
            ReLeGSimGuideTable(gym.make("ReLeGSim-Small-Level1-v0"), {1: bad})


def test_every_rule_guide_name_of_a_table_builds_its_agent() -> None:
    from relegsim_env.language import Language
    from rule_agents import ConsistentFlankingAttackAgent
    from rule_agents.evaluate import AGENTS
    from sb3_iobc.app.zoo_guides import RULE_GUIDES

    lang = Language(map_size=32, sentence_length=16)
    built = {name: AGENTS[short](lang, 0) for name, short in RULE_GUIDES.items()}
    assert isinstance(built["consistent_flanking"], ConsistentFlankingAttackAgent)


def test_relegsim_table_with_a_saved_expert(tmp_path) -> None:
    import relegsim_env  # noqa: F401
    from sb3_iobc.app.zoo_guides import ReLeGSimGuideTable

    venv = make_vec_env("ReLeGSim-Small-Level4-v0", n_envs=1, env_kwargs={"guided_levels": ()})
    expert = IOBCRecurrentPPO("AutoregressiveLstmPolicy", venv, n_steps=8, policy_kwargs={"lstm_hidden_size": 16,
                              "net_arch": [16]}, seed=0)  # fmt: skip
    expert.save(tmp_path / "expert4.zip")
    env = ReLeGSimGuideTable(gym.make("ReLeGSim-Small-Level4-v0"), {4: str(tmp_path / "expert4.zip")})
    obs, info = env.reset(seed=0)
    state, start = None, True
    for _ in range(3):
        batch = {k: v[None] for k, v in obs.items()}
        action, state = expert.predict(batch, state=state, episode_start=np.array([start]), deterministic=True)
        np.testing.assert_array_equal(info["guide_action"], action[0])
        obs, _, _, _, info = env.step(action[0])
        start = False
    assert env.invalid_guide_actions == 0


def test_a_zoo_config_names_the_table_as_plain_data() -> None:
    """The config checks accept the table (plain data: names and paths, no import strings to refuse) once the class
    is allowed; the entry point form goes through the same allow-list as every other import string."""
    from sb3_iobc.app import zoo

    entry = {
        "policy": "AutoregressiveLstmPolicy",
        "n_timesteps": 1000,
        "env_wrapper": [
            {"sb3_iobc.app.zoo_guides.ReLeGSimGuideTable": {"table": {1: "move_to_position", 4: "experts/level4.zip"}}}
        ],
    }
    zoo.check_hyperparams(entry, "iobc_ppo_lstm", "cfg")  # allow-listed: sb3_iobc.app.zoo.ALLOWED_NAMES
    entry["callback"] = ["sb3_iobc.common.guides.GuideStatsCallback"]
    zoo.check_hyperparams(entry, "iobc_ppo_lstm", "cfg")
    del entry["callback"]
    entry["env_wrapper"][0]["sb3_iobc.app.zoo_guides.ReLeGSimGuideTable"]["table"][3] = "evil.module:Guide"
    with pytest.raises(zoo.ConfigError, match=r"evil\.module:Guide"):
        zoo.check_hyperparams(entry, "iobc_ppo_lstm", "cfg")
