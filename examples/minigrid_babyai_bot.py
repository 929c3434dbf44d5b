"""IOBC on a BabyAI task with minigrid's BabyAI bot as the guide: a planner that reads the unwrapped env.

The bot (``minigrid.utils.baby_ai_bot.BabyAIBot``) plans on the true grid, so it is a :class:`GuideAgent` that
reads the unwrapped env; it replans from the action the agent actually took (``GuideWrapper.last_action``), as
in DAgger. It gives up on some states (it raises, e.g. after the agent opened a box): that step has no guide,
and a fresh bot plans from the next one. The policy sees only the 7x7 egocentric image (``ImgObsWrapper``);
the mission of ``BabyAI-GoToRedBallGrey-v0`` is always "go to the red ball". Needs ``pip install minigrid``::

    python examples/minigrid_babyai_bot.py --timesteps 50000
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym
import minigrid  # noqa: F401  (registers the MiniGrid and BabyAI envs)
import numpy as np
from minigrid.utils.baby_ai_bot import BabyAIBot
from minigrid.wrappers import ImgObsWrapper
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_iobc import BetaScheduleCallback, GuideWrapper, IOBCRecurrentPPO

ENV_ID = "BabyAI-GoToRedBallGrey-v0"


class BabyAIBotGuide:
    """A :class:`~sb3_iobc.common.guides.GuideAgent` around ``BabyAIBot``: one bot per episode, replanned every step.

    Its ``source`` is the :class:`GuideWrapper` itself (``agent_source=lambda wrapper: wrapper``): the bot needs the
    unwrapped env, and the action the agent took to replan after it.
    """

    def __init__(self) -> None:
        self.bot: BabyAIBot | None = None
        self.failures = 0
        """Steps on which the bot raised (they carry no guide)."""

    def reset(self, source: GuideWrapper) -> None:
        self.bot = BabyAIBot(source.unwrapped)  # the bot parses the new episode's instructions when it is built

    def act(self, source: GuideWrapper) -> int | None:
        action_taken = None if source.last_action is None else int(source.last_action)
        if self.bot is None:  # the last bot gave up: a fresh one plans from the current state
            self.bot, action_taken = BabyAIBot(source.unwrapped), None
        try:
            return int(self.bot.replan(action_taken))
        except Exception:  # the bot's asserts and DisappearedBoxError: no guide this step, rather than a crashed run
            self.failures += 1
            self.bot = None
            return None


def make_env(n_envs: int = 4, seed: int = 0, guided: bool = True) -> Any:
    """A VecEnv of ``ENV_ID`` with image observations and, with ``guided``, the bot's actions in ``info["guide_action"]``.

    :param n_envs: parallel envs
    :param seed: seed of the first env (the next ones follow it)
    :param guided: wrap each env in a :class:`GuideWrapper` with a :class:`BabyAIBotGuide`
    """

    def guide_wrapper(env: gym.Env) -> gym.Env:
        # The bot reads the env under the observation wrapper; GuideWrapper hands it the wrapper, whose .unwrapped
        # is the BabyAI env itself.
        return GuideWrapper(ImgObsWrapper(env), BabyAIBotGuide(), agent_source=lambda wrapper: wrapper)

    return make_vec_env(ENV_ID, n_envs=n_envs, seed=seed, wrapper_class=guide_wrapper if guided else ImgObsWrapper)


def main(
    total_timesteps: int = 50_000,
    iobc_beta: float = 2.0,
    decay_steps: int | None = None,
    n_envs: int = 4,
    seed: int = 0,
    eval_episodes: int = 20,
    verbose: int = 0,
) -> dict[str, float]:
    """Train IOBCRecurrentPPO on ``ENV_ID`` guided by the BabyAI bot, then evaluate it without the bot.

    :param total_timesteps: environment steps to train for (summed over envs)
    :param iobc_beta: initial weight β of the behavior-cloning term
    :param decay_steps: steps over which β decays linearly to 0 (default: the whole run)
    :param n_envs: parallel envs
    :param seed: seed of the model and the training envs
    :param eval_episodes: deterministic evaluation episodes after training (0: none)
    :param verbose: SB3 verbosity
    :return: ``mean_return`` and ``success_rate`` of the evaluation, the last update's ``guided_fraction`` and
        ``guide_agreement``, and ``bot_failures`` (steps on which the bot raised, so carried no guide)
    """
    env = make_env(n_envs, seed)
    model = IOBCRecurrentPPO(
        "MlpLstmPolicy",
        env,
        iobc_beta=iobc_beta,
        n_steps=64,
        batch_size=128,
        n_epochs=10,
        learning_rate=1e-3,
        # The image holds small integer codes (object, colour, state), not pixels: no division by 255.
        policy_kwargs={"lstm_hidden_size": 64, "net_arch": [64], "normalize_images": False},
        seed=seed,
        verbose=verbose,
    )
    model.learn(total_timesteps, callback=BetaScheduleCallback(decay_steps=decay_steps or total_timesteps))
    logged = dict(model.logger.name_to_value)  # the last update's records (learn ends before they are dumped)
    results = {
        "guided_fraction": float(logged.get("iobc/guided_fraction", 0.0)),
        "guide_agreement": float(logged.get("iobc/guide_agreement", float("nan"))),
        "bot_failures": float(sum(guide.failures for guide in env.get_attr("guide"))),
    }
    env.close()
    if eval_episodes > 0:
        eval_env = make_env(1, seed + 1000, guided=False)  # no bot: the policy on its own
        returns, _ = evaluate_policy(
            model, eval_env, n_eval_episodes=eval_episodes, deterministic=True, return_episode_rewards=True
        )
        results["mean_return"] = float(np.mean(returns))
        results["success_rate"] = float(np.mean(np.asarray(returns) > 0))  # BabyAI rewards only a success
    return results


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--beta", type=float, default=2.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    results = main(total_timesteps=args.timesteps, iobc_beta=args.beta, seed=args.seed, verbose=1)
    print(", ".join(f"{key} {value:.3g}" for key, value in results.items()))
