# IOBC (sb3_iobc.IOBCRecurrentPPO), rl-zoo format: one entry per env id.
# The unguided baseline with the same policy and hyperparameters is ppo_lstm.yml.
# Plain data only: class references are dotted names from sb3_iobc.app.zoo.ALLOWED_NAMES, never code to eval.

# CPU-sized defaults: learn on 2 cores in minutes. The curriculum starts with 1 unlocked level (the paper: 3),
# so promotions show within a short run.
cpu: &cpu
  policy: AutoregressiveLstmPolicy
  n_envs: 4
  n_steps: 64
  batch_size: 128
  n_epochs: 4
  learning_rate: !!float 1e-3
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.01
  clip_range: 0.2
  max_grad_norm: 0.5
  policy_kwargs:
    lstm_hidden_size: 64
    net_arch: [64]
  iobc_beta: 2.0
  callback:
    - sb3_iobc.callbacks.BetaScheduleCallback:
        decay_steps: 25000
    - sb3_iobc.callbacks.CurriculumCallback:
        initial_levels: 1
        window: 50  # the promotion's confidence bound needs >= 50 episodes to tell 50 % from 70 % (docs/curriculum.md)
        min_episodes: 20
        verbose: 1
    - sb3_iobc.tensorboard.DashboardCallback:
        eval_freq: 10000

# Fixed levels: no curriculum.
fixed_level: &fixed
  <<: *cpu
  n_timesteps: !!float 2e4
  callback:
    - sb3_iobc.callbacks.BetaScheduleCallback:
        decay_steps: 20000

ReLeGSim-Small-v0:
  <<: *cpu
  n_timesteps: !!float 5e4  # with the spatial coordinate head, levels 4-5 within 40 k steps (docs/results.md)

# Full scale, the paper's settings (§3.8, §3.9): beta = 2 decayed linearly to 0 over 40 M steps, 3 of 12 levels
# unlocked at the start, promotion at 70 %. Needs a cluster, not a laptop.
ReLeGSim-v0:
  <<: *cpu
  n_envs: 32
  n_steps: 128
  batch_size: 1024
  learning_rate: !!float 3e-4
  n_timesteps: !!float 3e8
  policy_kwargs:
    lstm_hidden_size: 256
    net_arch: [256]
  callback:
    - sb3_iobc.callbacks.BetaScheduleCallback:
        decay_steps: !!float 4e7
    - sb3_iobc.callbacks.CurriculumCallback:
        initial_levels: 3
        window: 100
        min_episodes: 50
    - sb3_iobc.tensorboard.DashboardCallback:
        eval_freq: 1000000

ReLeGSim-Small-Level1-v0: *fixed
ReLeGSim-Small-Level2-v0: *fixed
ReLeGSim-Small-Level3-v0:
  <<: *fixed
  n_timesteps: !!float 5e4
# Level 3 with a task per episode in obs["task"] (occupy / destroy, 40 steps to do it; docs/tasks.md), and the
# specialists' envs of one objective each.
ReLeGSim-Small-Tasks-v0: *fixed
ReLeGSim-Small-Tasks-Occupy-v0: *fixed
ReLeGSim-Small-Tasks-Destroy-v0: *fixed
