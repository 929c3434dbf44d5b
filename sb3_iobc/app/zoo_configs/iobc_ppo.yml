# IOBC with feed-forward PPO (sb3_iobc.IOBCPPO), rl-zoo format: one entry per env id.
# CartPole-v1: rl-zoo's PPO hyperparameters (rl_zoo3/hyperparams/ppo.yml) plus the guide channel. The guide is the
# lean heuristic of examples/cartpole_heuristic_guide.py (sb3_iobc.app.zoo_guides.LeanCartPoleGuide); β = 2 decays
# to 0 over the first half of the run, so the policy ends on its own.
# Plain data only: class references are dotted names from sb3_iobc.app.zoo.ALLOWED_NAMES, never code to eval.

CartPole-v1:
  policy: MlpPolicy
  n_envs: 8
  n_timesteps: !!float 5e4
  n_steps: 32
  batch_size: 256
  gae_lambda: 0.8
  gamma: 0.98
  n_epochs: 20
  ent_coef: 0.0
  learning_rate: lin_0.001
  clip_range: lin_0.2
  iobc_beta: 2.0
  env_wrapper:
    - sb3_iobc.app.zoo_guides.LeanCartPoleGuide
  callback:
    - sb3_iobc.callbacks.BetaScheduleCallback:
        decay_steps: 25000
