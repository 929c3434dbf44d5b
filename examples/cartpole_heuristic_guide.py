"""IOBC on CartPole-v1 with a one-line heuristic guide, added through GuideWrapper: the smallest guided run.

The guide pushes the cart toward the pole's lean. It is not perfect, and β decays to 0 over the run, so the
policy starts by cloning it and ends on PPO alone::

    python examples/cartpole_heuristic_guide.py --timesteps 20000
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_iobc import BetaScheduleCallback, GuideWrapper, IOBCRecurrentPPO


def lean_guide(obs: np.ndarray, info: dict[str, Any]) -> int:
    """Push right (1) when the pole leans, or is falling, to the right; else left (0).

    :param obs: CartPole's observation ``[x, x_dot, angle, angular_velocity]``
    :param info: the env's info (unused: this guide needs only the observation)
    :return: the guide's action for ``obs``
    """
    angle, angular_velocity = float(obs[2]), float(obs[3])
    return int(angle + 0.5 * angular_velocity > 0)


def guide_return(episodes: int = 10, seed: int = 1000) -> float:
    """The guide's own mean return, as a yardstick for the learned policy.

    :param episodes: episodes to average over
    :param seed: seed of the first episode (the next ones follow it)
    """
    env = gym.make("CartPole-v1")
    returns = []
    for episode in range(episodes):
        obs, info = env.reset(seed=seed + episode)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(lean_guide(obs, info))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def with_lean_guide(env: gym.Env) -> GuideWrapper:
    """CartPole with :func:`lean_guide`'s action for every observation in ``info["guide_action"]``.

    :param env: a CartPole env
    """
    return GuideWrapper(env, guide=lean_guide)


def main(
    total_timesteps: int = 20_000,
    iobc_beta: float = 2.0,
    decay_steps: int | None = None,
    n_envs: int = 4,
    seed: int = 0,
    eval_episodes: int = 10,
    verbose: int = 0,
) -> dict[str, float]:
    """Train IOBCRecurrentPPO on CartPole-v1 guided by :func:`lean_guide`, then evaluate it without the guide.

    :param total_timesteps: environment steps to train for (summed over envs)
    :param iobc_beta: initial weight β of the behavior-cloning term
    :param decay_steps: steps over which β decays linearly to 0 (default: the whole run)
    :param n_envs: parallel envs
    :param seed: seed of the model and the training envs
    :param eval_episodes: deterministic evaluation episodes after training
    :param verbose: SB3 verbosity
    :return: ``mean_return`` / ``std_return`` of the evaluation, and the last update's ``guided_fraction``,
        ``guide_agreement`` and ``beta``
    """
    env = make_vec_env("CartPole-v1", n_envs=n_envs, seed=seed, wrapper_class=with_lean_guide)
    model = IOBCRecurrentPPO(
        "MlpLstmPolicy",
        env,
        iobc_beta=iobc_beta,
        n_steps=64,
        batch_size=128,
        n_epochs=10,  # many passes over each small rollout: cloning a dense guide is cheap supervised learning
        learning_rate=3e-3,
        policy_kwargs={"lstm_hidden_size": 32, "net_arch": [32]},
        seed=seed,
        verbose=verbose,
    )
    model.learn(total_timesteps, callback=BetaScheduleCallback(decay_steps=decay_steps or total_timesteps))
    logged = dict(model.logger.name_to_value)  # the last update's records (learn ends before they are dumped)
    eval_env = make_vec_env("CartPole-v1", n_envs=1, seed=seed + 1000)  # no guide: the policy on its own
    returns, _ = evaluate_policy(
        model, eval_env, n_eval_episodes=eval_episodes, deterministic=True, return_episode_rewards=True
    )
    env.close()
    return {
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "guided_fraction": float(logged.get("iobc/guided_fraction", 0.0)),
        "guide_agreement": float(logged.get("iobc/guide_agreement", float("nan"))),
        "beta": float(model.iobc_beta),
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--beta", type=float, default=2.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"the guide alone: mean return {guide_return():.1f}")
    results = main(total_timesteps=args.timesteps, iobc_beta=args.beta, seed=args.seed, verbose=1)
    print(", ".join(f"{key} {value:.3g}" for key, value in results.items()))
