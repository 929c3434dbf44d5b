"""The adaptive β schedule (performance matching): its rule on synthetic outcomes, bounds and monotonicity, the same β
from every rank's episodes, a real learn() where β falls only once the agent wins as often as its guide, resume, and
config values refused with their names."""

from __future__ import annotations

import itertools
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger

from sb3_iobc import IOBCPPO
from sb3_iobc import callbacks as callbacks_module
from sb3_iobc.app.compare.variants import VARIANTS
from sb3_iobc.app.zoo import ConfigError, check_hyperparams
from sb3_iobc.callbacks import BetaScheduleCallback, guide_match
from sb3_iobc.common.safe_load import safe_load

GUIDES = {1: 1.0, 2: 0.5}


# ---------------------------------------------------------------------------------------------- the rule
def test_guide_match_needs_every_played_guided_level_at_its_share_of_the_guide() -> None:
    wins = [1.0] * 18 + [0.0] * 2  # 90 % of level 1's guide (1.0)
    assert guide_match({1: wins}, GUIDES, 0.9, 20) == (True, {1: pytest.approx(0.9)})
    assert not guide_match({1: wins[1:]}, GUIDES, 0.9, 20)[0]  # 19 episodes: too few to judge
    assert not guide_match({1: [1.0] * 17 + [0.0] * 3}, GUIDES, 0.9, 20)[0]  # 85 % < 90 %
    # Level 2's guide wins half its games: the agent matches it at 45 %, and level 2 then blocks nothing.
    assert guide_match({1: wins, 2: [1.0] * 9 + [0.0] * 11}, GUIDES, 0.9, 20)[0]
    matched, ratios = guide_match({1: wins, 2: [1.0] * 8 + [0.0] * 12}, GUIDES, 0.9, 20)
    assert not matched and ratios[2] == pytest.approx(0.8)
    assert not guide_match({1: wins, 2: [1.0]}, GUIDES, 0.9, 20)[0]  # a level just reached holds β
    assert guide_match({1: wins, 5: [0.0] * 20}, GUIDES, 0.9, 20)[0]  # unguided levels are not watched
    assert guide_match({}, GUIDES, 0.9, 20) == (False, {})  # nothing played yet: nothing matched


class _FakeModel:
    """What the callback touches of a model: β, the step count, the env, the logger."""

    def __init__(self) -> None:
        self.iobc_beta = self.iobc_beta_initial = 2.0
        self.num_timesteps = 0
        self.logger = Logger(folder=None, output_formats=[])

    def get_env(self) -> None:
        return None


def _callback(model: Any = None, **kwargs: Any) -> BetaScheduleCallback:
    arguments = {"decay_steps": 1000, "final_beta": 0.25, "schedule": "adaptive", "guide_win_rates": GUIDES, **kwargs}
    cb = BetaScheduleCallback(**{"window": 20, "min_episodes": 10, **arguments})
    cb.init_callback(model or _FakeModel())
    cb.on_training_start(locals_={}, globals_={})
    return cb


def _rollout(cb: BetaScheduleCallback, outcomes: list[tuple[int, bool]], steps: int = 100) -> float:
    """One rollout that ends the given (level, won) episodes, one per step, then ``steps`` env steps in all."""
    for level, won in outcomes:
        cb.update_locals({"infos": [{"level": level, "is_success": won}], "dones": np.array([True])})
        cb.on_step()
    cb.model.num_timesteps += steps
    cb.on_rollout_end()
    return float(cb.model.iobc_beta)


def test_beta_holds_below_the_guide_falls_while_matched_and_stays_within_bounds() -> None:
    rng = np.random.default_rng(0)
    cb = _callback()
    assert cb.model.iobc_beta == 2.0
    betas, matched_rollouts = [], 0
    for rollout in range(40):
        skill = min(1.0, rollout / 20)  # the agent improves from never winning to always winning
        outcomes = [(int(rng.integers(1, 4)), bool(rng.random() < skill)) for _ in range(12)]
        before = cb.state["matched_steps"]
        betas.append(_rollout(cb, outcomes))
        matched, _ = guide_match(cb.windows(), GUIDES, 0.9, 10)
        assert (cb.state["matched_steps"] > before) == matched  # the clock runs exactly while matched
        matched_rollouts += matched
    assert betas[0] == 2.0  # a beginner still needs the guide
    assert all(b <= a for a, b in itertools.pairwise(betas))  # monotone non-increasing
    assert all(0.25 <= b <= 2.0 for b in betas)
    assert 10 <= matched_rollouts < 40  # held at first, then fell
    assert betas[-1] == 0.25  # 1 000 matched steps reached: final
    assert cb.state["matched_steps"] == 100 * matched_rollouts

    # A level the agent does worse on than its guide (level 2 at 30 % of a 50 % guide) holds β where it is.
    held = _callback()
    _rollout(held, [(1, True)] * 10)
    beta = _rollout(held, [(1, True)] * 10)
    assert beta == pytest.approx(2.0 - 1.75 * 200 / 1000)
    for _ in range(5):
        assert _rollout(held, [(2, i < 3) for i in range(10)]) == beta


def test_a_reversible_all_levels_clock_without_per_level() -> None:
    """Without ``per_level`` the one clock runs back while any watched level is observed below its guide."""
    cb = _callback(reversible=True, decay_steps=1000)
    for _ in range(3):
        _rollout(cb, [(1, True)] * 10)
    assert cb.state["matched_steps"] == 300 and cb.model.iobc_beta == pytest.approx(2.0 - 1.75 * 0.3)
    _rollout(cb, [(1, False)] * 10)  # 10 wins then 10 losses of 20: 50 % of a 100 % guide
    assert cb.state["matched_steps"] == 200 and cb.model.iobc_beta == pytest.approx(2.0 - 1.75 * 0.2)


def test_time_schedules_are_unchanged_and_adaptive_beta_is_the_linear_formula_of_the_matched_steps() -> None:
    assert callbacks_module.beta_at(500, 2.0, 0.0, 1000, "linear") == 1.0
    assert callbacks_module.beta_at(500, 2.0, 0.0, 1000, "adaptive") == 1.0
    assert callbacks_module.beta_at(5000, 2.0, 0.0, 1000, "constant") == 2.0
    with pytest.raises(ValueError, match="'adaptve'"):
        callbacks_module.beta_at(0, 2.0, 0.0, 1000, "adaptve")


def test_every_rank_gets_the_same_beta_from_all_ranks_episodes(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each rank ends 10 episodes of level 1, too few alone (min_episodes=20); together, 19 wins of 20 match the guide
    on both ranks, which record the episodes in the same order (by step, then rank) and so get the same β."""
    outcomes = {0: [True] * 10, 1: [True] * 9 + [False]}
    pending = {rank: [(step, 0, 1, won) for step, won in enumerate(outcomes[rank], start=1)] for rank in (0, 1)}
    results = []
    for rank in (0, 1):
        cb = _callback(min_episodes=20)

        def gather(mine: Any, rank: int = rank) -> list[Any]:
            assert mine == pending[rank]  # what this rank collected from its own envs
            return [mine if r == rank else pending[r] for r in (0, 1)]

        monkeypatch.setattr(callbacks_module.distributed, "gather_objects", gather)
        assert _rollout(cb, [(1, won) for won in outcomes[rank]]) == pytest.approx(2.0 - 1.75 * 100 / 1000)
        results.append((cb.windows(), cb.model.iobc_beta, cb.state["matched_steps"]))
    assert results[0] == results[1]
    assert results[0][0][1][-4:] == [1.0, 1.0, 1.0, 0.0]  # step 10: rank 0's win, then rank 1's loss


# ---------------------------------------------------------------------------------------------- in learn()
class MatchTheSymbolEnv(gym.Env):
    """One-step episodes of level 1: the observation shows a symbol, the episode is won by answering it, and the guide
    (in the reset info) always answers it. A random policy wins 1 in 4."""

    def __init__(self, n: int = 4) -> None:
        self.n = n
        self.observation_space = spaces.Box(0.0, 1.0, (n,), dtype=np.float32)
        self.action_space = spaces.Discrete(n)
        self.symbol = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.symbol = int(self.np_random.integers(self.n))
        return np.eye(self.n, dtype=np.float32)[self.symbol], {"level": 1, "guide_action": self.symbol}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        won = int(action) == self.symbol
        return np.zeros(self.n, dtype=np.float32), 0.0, True, False, {"level": 1, "is_success": won}


def _model() -> IOBCPPO:
    env = make_vec_env(MatchTheSymbolEnv, n_envs=8, seed=0)
    kwargs = {"n_steps": 8, "batch_size": 64, "n_epochs": 4, "learning_rate": 1e-2, "ent_coef": 0.0}
    return IOBCPPO("MlpPolicy", env, iobc_beta=2.0, policy_kwargs={"net_arch": [16]}, seed=0, **kwargs)


def _adaptive() -> BetaScheduleCallback:
    return BetaScheduleCallback(
        decay_steps=320, schedule="adaptive", guide_win_rates={1: 1.0}, match_ratio=0.8, window=40, min_episodes=40
    )


def test_in_learn_beta_falls_exactly_while_the_agent_wins_as_often_as_its_guide(tmp_path) -> None:
    model, cb = _model(), _adaptive()
    seen: list[tuple[float, float]] = []  # per rollout: the β train() will use, the agent's windowed win rate

    class Watch(callbacks_module.BaseCallback):
        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:  # runs after the schedule's (callbacks run in order)
            seen.append((self.model.iobc_beta, float(np.mean(cb.windows()[1]))))

    model.learn(960, callback=[cb, Watch()])  # 15 rollouts of 8 envs x 8 one-step episodes
    betas = [beta for beta, _ in seen]
    assert seen[0] == (2.0, pytest.approx(seen[0][1])) and seen[0][1] < 0.5  # a beginner (random: 25 %) holds β
    previous = 2.0
    for beta, rate in seen:
        if previous > 0.0:  # until β reaches final_beta, it falls at exactly the rollouts where the agent matched
            assert (beta < previous) == (rate >= 0.8)
        previous = beta
    assert all(0.0 <= b <= 2.0 for b in betas) and all(b <= a for a, b in itertools.pairwise(betas))
    assert betas[-1] < 2.0  # the agent learnt from the guide until it matched it, then β fell
    matched = cb.state["matched_steps"]
    assert matched % 64 == 0 and betas[-1] == pytest.approx(2.0 * (1 - min(matched / 320, 1.0)))

    # Saved with the model: a resumed run continues from the same matched steps and β (the safe loader keeps it).
    model.save(tmp_path / "m.zip")
    loaded = safe_load(tmp_path / "m.zip", env=model.get_env(), algorithm=IOBCPPO)
    assert loaded.iobc_beta_state == model.iobc_beta_state
    again = _adaptive()
    again.init_callback(loaded)
    again.on_training_start(locals_={}, globals_={})
    assert loaded.iobc_beta == pytest.approx(betas[-1])


# ---------------------------------------------------------------------------------------------- config
def _config(beta_kwargs: dict[str, Any]) -> dict[str, Any]:
    return {
        "policy": "MlpPolicy",
        "n_timesteps": 1000,
        "callback": [{"sb3_iobc.callbacks.BetaScheduleCallback": {"decay_steps": 500, **beta_kwargs}}],
    }


@pytest.mark.parametrize(
    ("beta_kwargs", "named"),
    [
        ({"schedule": "adaptve"}, "schedule must be one of .*'adaptve'"),
        ({"schedule": "adaptive"}, "schedule='adaptive' needs guide_win_rates"),
        ({"schedule": "adaptive", "guide_win_rates": {1: 1.5}}, r"guide_win_rates\[1\] must be a win rate in \(0, 1\]"),
        ({"schedule": "adaptive", "guide_win_rates": {"one": 1.0}}, "guide_win_rates: levels must be positive integers"),
        ({"schedule": "adaptive", "guide_win_rates": {1: 1.0}, "match_ratio": 0}, r"match_ratio must be in \(0, 1\]"),
        ({"schedule": "linear", "guide_win_rates": {1: 1.0}}, "guide_win_rates is used by schedule='adaptive' only"),
        ({"schedule": "adaptive", "guide_win_rates": {1: 1.0}, "window": 10}, "need window >= 1 and 1 <= min_episodes <= w"),
    ],
)
def test_a_wrong_schedule_value_in_a_config_is_refused_naming_it(beta_kwargs: dict[str, Any], named: str) -> None:
    with pytest.raises(ConfigError, match=rf"cfg\[CartPole-v1\]: callback sb3_iobc.callbacks.BetaScheduleCallback: {named}"):
        check_hyperparams(_config(beta_kwargs), "iobc_ppo", "cfg[CartPole-v1]")


def test_an_adaptive_config_and_the_compare_arm_are_accepted() -> None:
    yaml_like = {"schedule": "adaptive", "guide_win_rates": {"1": 1.0, 3: 0.52}, "match_ratio": 0.8}  # JSON-style keys too
    assert check_hyperparams(_config(yaml_like), "iobc_ppo", "cfg")["callback"][0]
    arm = VARIANTS["adaptive_beta"]
    assert arm.decay_fraction == VARIANTS["iobc"].decay_fraction and arm.algo == VARIANTS["iobc"].algo
    BetaScheduleCallback(decay_steps=1, **dict(arm.beta_schedule))  # valid arguments
