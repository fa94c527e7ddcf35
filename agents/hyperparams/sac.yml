# SAC (stable-baselines3) in rl-baselines3-zoo's format, keyed by registered env id (see ppo.yml): an untuned
# starting point for `pour train --algo sac`, the w3 task with the liquid observed and ppo.yml's training
# reward. policy_kwargs in zoo's string form (read, never evaluated: agents/algos.py).
PourRandomFull-v0:
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  normalize: true
  learning_rate: !!float 3e-4
  buffer_size: 300000
  learning_starts: 10000
  batch_size: 256
  tau: 0.02
  gamma: 0.99
  train_freq: 1
  gradient_steps: 2
  ent_coef: auto
  use_sde: true
  policy_kwargs: "dict(log_std_init=-3, net_arch=[256, 256])"
  env_kwargs:
    settle_time: 2.0
    w_slosh: 20.0
