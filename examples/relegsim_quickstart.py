"""The README's quick start as a script: IOBC with the curriculum on ReLeGSim, whose env fills the guide channel itself.

ReLeGSim computes its rule agents' sentences inside ``step`` (``info["guide_action"]`` on the guided levels 1-3),
so no :class:`~sb3_iobc.common.guides.GuideWrapper` is needed; tests/test_guides.py shows the same channel built
with one, for an env that has none. The README's run (50 k steps)::

    python examples/relegsim_quickstart.py
"""

from __future__ import annotations

import argparse

from stable_baselines3.common.env_util import make_vec_env

import relegsim_env  # noqa: F401  (registers ReLeGSim-v0 and its variants)
from sb3_iobc import BetaScheduleCallback, CurriculumCallback, IOBCRecurrentPPO


def main(
    total_timesteps: int = 50_000,
    decay_steps: int = 25_000,
    n_envs: int = 4,
    tensorboard_log: str | None = "runs",
    seed: int | None = None,
    n_steps: int = 128,
    batch_size: int = 128,
    n_epochs: int = 10,
) -> dict[str, float]:
    """Train the README's model: ``AutoregressiveLstmPolicy`` on ``ReLeGSim-Small-v0``, β = 2 decaying, levels from 1.

    :param total_timesteps: environment steps to train for (the README: 50 000)
    :param decay_steps: steps over which β decays linearly to 0 (the README: 25 000)
    :param n_envs: parallel envs
    :param tensorboard_log: TensorBoard folder (``None``: no TensorBoard)
    :param seed: seed of the model and the envs (``None``: unseeded, as in the README)
    :param n_steps: steps per env and rollout (RecurrentPPO's default 128, as in the README)
    :param batch_size: minibatch size (RecurrentPPO's default 128)
    :param n_epochs: passes over each rollout (RecurrentPPO's default 10)
    :return: the model's ``num_timesteps``, and the last update's ``beta``, ``guided_fraction`` and
        ``guide_agreement`` (NaN when no step was guided)
    """
    env = make_vec_env("ReLeGSim-Small-v0", n_envs=n_envs, seed=seed)  # info["guide_action"] on the guided levels 1-3
    model = IOBCRecurrentPPO(
        "AutoregressiveLstmPolicy",
        env,
        iobc_beta=2.0,
        tensorboard_log=tensorboard_log,
        n_steps=n_steps,
        batch_size=batch_size,
        n_epochs=n_epochs,
        seed=seed,
    )
    model.learn(
        total_timesteps, callback=[BetaScheduleCallback(decay_steps=decay_steps), CurriculumCallback(initial_levels=1)]
    )
    logged = dict(model.logger.name_to_value)  # the last update's records (learn ends before they are dumped)
    env.close()
    return {
        "num_timesteps": float(model.num_timesteps),
        "beta": float(logged.get("iobc/beta", model.iobc_beta)),
        "guided_fraction": float(logged.get("iobc/guided_fraction", 0.0)),
        "guide_agreement": float(logged.get("iobc/guide_agreement", float("nan"))),
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--tensorboard-log", default="runs")
    args = parser.parse_args()
    results = main(total_timesteps=args.timesteps, tensorboard_log=args.tensorboard_log)
    print(", ".join(f"{key} {value:.3g}" for key, value in results.items()))
