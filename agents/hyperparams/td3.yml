# TD3 (stable-baselines3) in rl-baselines3-zoo's format, keyed by registered env id (see ppo.yml): an untuned
# starting point for `pour train --algo td3`, the w3 task with the liquid observed and ppo.yml's training
# reward; zoo's noise_type / noise_std give the exploration noise (on the normalised action in [-1, 1]).
PourRandomFull-v0:
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  normalize: true
  learning_rate: !!float 1e-3
  buffer_size: 300000
  learning_starts: 10000
  batch_size: 256
  gamma: 0.99
  train_freq: 1
  gradient_steps: 2
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[400, 300])"
  env_kwargs:
    settle_time: 2.0
    w_slosh: 20.0
