# RecurrentPPO (sb3-contrib; zoo calls it ppo_lstm, hence this file's name) in rl-baselines3-zoo's format,
# keyed by registered env id (see ppo.yml): the joints-only w3 task (PourRandom-v0, the measured observation)
# with memory, the LSTM's state standing in for the unmeasured slosh; ppo_measured.yml's recipe with ppo.yml's
# sloshing weight.
# normalize in zoo's string form (read, never evaluated: agents/algos.py).
PourRandom-v0:
  n_envs: 32
  n_timesteps: !!float 4e6
  policy: MlpLstmPolicy
  normalize: "dict(norm_obs=True, norm_reward=True)"
  n_steps: 256
  batch_size: 512
  gamma: 0.99
  gae_lambda: 0.95
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: lin_3e-4
  clip_range: 0.2
  max_grad_norm: 0.5
  use_sde: true
  sde_sample_freq: 8
  policy_kwargs:
    net_arch: {pi: [64], vf: [64]}
    lstm_hidden_size: 64
    enable_critic_lstm: true
    log_std_init: -4.0
  env_kwargs:
    settle_time: 2.0
    w_slosh: 20.0
