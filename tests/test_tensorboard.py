"""DashboardCallback and the curriculum's TensorBoard scalars: per-level evaluation, HParams, the custom-scalars layout."""

from __future__ import annotations

import glob
import re
from pathlib import Path

import gymnasium as gym
import pytest
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from sb3_iobc import BetaScheduleCallback, CurriculumCallback, IOBCRecurrentPPO
from sb3_iobc.tensorboard import LAYOUT, DashboardCallback

TOY_ID = "sb3_iobc_tests/LevelWin-v0"
if TOY_ID not in gym.registry:
    # Levels 1 and 3 always won, the others never: the evaluation's win rate per level is known exactly.
    gym.register(TOY_ID, entry_point="tests.toy_envs:LevelWinEnv", kwargs={"win_probs": (1.0, 0.0, 1.0, 0.0, 0.0)})


def _toy_dashboard(tmp_path: Path, **kwargs) -> tuple[RecurrentPPO, DashboardCallback]:
    env = make_vec_env(TOY_ID, n_envs=2, seed=0)
    model = RecurrentPPO("MlpLstmPolicy", env, n_steps=16, batch_size=32, policy_kwargs={"lstm_hidden_size": 8}, seed=0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    cb = DashboardCallback(**kwargs)
    cb.init_callback(model)
    return model, cb


# make_vec_env asks every env for render_mode="rgb_array", which the toy env does not list.
pytestmark = pytest.mark.filterwarnings("ignore:.*render_mode='rgb_array' that is not in the possible:UserWarning")


def test_evaluation_win_rate_of_each_unlocked_level(tmp_path: Path) -> None:
    model, cb = _toy_dashboard(tmp_path, level_eval_episodes=3)
    assert cb.unlocked_levels() == [1, 2, 3, 4, 5]  # no curriculum: the levels the training env samples
    model.curriculum_state = {"max_level": 3}
    assert cb.log_level_win_rates() == {1: 1.0, 2: 0.0, 3: 1.0}
    assert model.logger.name_to_value["eval/win_rate/level_2"] == 0.0
    assert len(cb._level_envs) == 9  # 3 episodes of 3 levels, played side by side
    _, off = _toy_dashboard(tmp_path, level_eval_episodes=0)
    off.num_timesteps = 0
    assert off._on_step() and off._level_envs == []


def _events(root: Path) -> list:
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    events = []
    for path in glob.glob(str(root / "**" / "events.out.tfevents*"), recursive=True):
        events += list(EventFileLoader(path).Load())
    return events


def test_a_tiny_relegsim_run_writes_the_dashboard(tmp_path: Path) -> None:
    from tensorboard.plugins.custom_scalar import layout_pb2
    from tensorboard.plugins.hparams import plugin_data_pb2

    import relegsim_env  # noqa: F401  (registers the ids; the library itself never imports it)

    env = make_vec_env("ReLeGSim-Small-v0", n_envs=2, seed=0)
    small = {"lstm_hidden_size": 16, "net_arch": [16]}
    model = IOBCRecurrentPPO("AutoregressiveLstmPolicy", env, n_steps=64, batch_size=128, n_epochs=1, seed=0,
                             tensorboard_log=str(tmp_path), policy_kwargs=small)  # fmt: skip
    callbacks = [
        BetaScheduleCallback(decay_steps=1000, final_beta=0.5),
        CurriculumCallback(initial_levels=1, window=50),
        DashboardCallback(eval_freq=10**6, max_episode_steps=16, level_eval_episodes=1),
    ]
    model.learn(256, callback=callbacks)  # two rollouts: level-1 episodes (at most 80 steps) end in the second

    tags, hparams, layout_tags = set(), {}, []
    for event in _events(tmp_path):
        for value in event.summary.value:
            tags.add(value.tag)
            plugin = value.metadata.plugin_data
            if plugin.plugin_name == "hparams":
                data = plugin_data_pb2.HParamsPluginData.FromString(plugin.content)
                if data.HasField("session_start_info"):
                    hparams = dict(data.session_start_info.hparams)
            if value.tag == "custom_scalars__config__":
                layout = layout_pb2.Layout.FromString(value.tensor.string_val[0])
                layout_tags = [t for cat in layout.category for chart in cat.chart for t in chart.multiline.tag]
    wanted = ["curriculum/level_probability/level_1", "curriculum/level_probability/level_12", "curriculum/episodes/level_1",
              "iobc/guide_agreement/level_1", "eval/win_rate/level_1"]  # fmt: skip
    for tag in wanted:
        assert tag in tags, (tag, sorted(tags))
        assert any(re.fullmatch(pattern, tag) for pattern in layout_tags), tag  # shown in Custom Scalars
    assert "curriculum/level_probability/level_13" not in tags  # 12 levels, from the env
    for key in ("learning_rate", "n_envs", "seed", "iobc_beta_initial", "iobc_beta_final", "iobc_beta_decay_steps",
                "iobc_beta_schedule", "curriculum_promotion_threshold", "curriculum_window", "curriculum_initial_levels",
                "curriculum_confidence", "curriculum_num_levels"):  # fmt: skip
        assert key in hparams, (key, sorted(hparams))
    assert hparams["n_envs"].number_value == 2 and hparams["curriculum_num_levels"].number_value == 12
    assert hparams["iobc_beta_decay_steps"].number_value == 1000 and hparams["iobc_beta_schedule"].string_value == "linear"


def test_hyperparameters_without_other_callbacks_come_from_the_model(tmp_path: Path) -> None:
    model, cb = _toy_dashboard(tmp_path)
    model.learning_rate = lambda progress: 1e-3 * progress  # a schedule: its value at the start
    model._setup_lr_schedule()
    cb.locals = {}
    hparams = cb.hyperparameters()
    assert hparams["learning_rate"] == pytest.approx(1e-3) and hparams["seed"] == 0 and hparams["n_envs"] == 2
    assert not any(k.startswith(("curriculum_", "iobc_beta")) for k in hparams)


def test_the_layout_has_the_new_charts() -> None:
    patterns = [t for group in LAYOUT.values() for _, tags in group.values() for t in tags]
    for tag in ("curriculum/level_probability/level_3", "curriculum/episodes/level_3", "iobc/guide_agreement/level_2",
                "eval/win_rate/level_7"):  # fmt: skip
        assert any(re.fullmatch(p, tag) for p in patterns), tag
