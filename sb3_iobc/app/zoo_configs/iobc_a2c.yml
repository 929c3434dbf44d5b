# IOBC with A2C (sb3_iobc.IOBCA2C), rl-zoo format: one entry per env id.
# CartPole-v1: rl-zoo's A2C hyperparameters (rl_zoo3/hyperparams/a2c.yml: 8 envs, ent_coef 0, A2C's defaults
# otherwise) plus the lean heuristic guide of examples/cartpole_heuristic_guide.py; β = 2 decays to 0 over the
# first half of the run. The guide lets it balance long before rl-zoo's 5e5 steps.
# Plain data only: class references are dotted names from sb3_iobc.app.zoo.ALLOWED_NAMES, never code to eval.

CartPole-v1:
  policy: MlpPolicy
  n_envs: 8
  n_timesteps: !!float 1e5
  ent_coef: 0.0
  iobc_beta: 2.0
  env_wrapper:
    - sb3_iobc.app.zoo_guides.LeanCartPoleGuide
  callback:
    - sb3_iobc.callbacks.BetaScheduleCallback:
        decay_steps: 50000
