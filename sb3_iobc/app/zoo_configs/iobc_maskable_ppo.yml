# IOBC with sb3-contrib's MaskablePPO (sb3_iobc.IOBCMaskablePPO), rl-zoo format: one entry per env id.
# The guide's log-probability is taken under the step's action masks (a guide action they forbid is not used).
# CartPole-v1 has no illegal action: AllActionsAllowed gives MaskablePPO the all-true masks it asks for, so this is
# iobc_ppo.yml's run through the masked code path. Envs with real masks need only their own action_masks().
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
    - sb3_iobc.app.zoo_guides.AllActionsAllowed
  callback:
    - sb3_iobc.callbacks.BetaScheduleCallback:
        decay_steps: 25000
