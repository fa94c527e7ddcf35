# RecurrentPPO (sb3-contrib; zoo calls it ppo_lstm, hence this file's name) in rl-baselines3-zoo's format,
# keyed by registered env id (see ppo.yml): the joints-only w3 task (PourRandom-v0, the measured observation)
# with memory, the LSTM's state standing in for the unmeasured slosh; ppo_measured.yml's recipe with ppo.yml's
# sloshing weight.
# normalize in zoo's string form (read, never evaluated: agents/algos.py).
PourRandom-v0:
  # 64 envs x 32 steps a rollout (2048 steps, a quarter of the PPO recipes' 8192): sb3-contrib trains the LSTM on
  # each env's sequence of a rollout, one sequential step per time step, so the sequence length sets the update's
  # cost. Over the first 16 k steps (`pour train --algo recurrent_ppo --timesteps 16384`, train.yml's wall time,
  # 2 cores shared with two other trainings) 32 envs x 256 steps trained at 81 env steps/s, this at 1,549; a whole
  # 3.39 M-step run of it averaged 730 (other jobs on the machine; 360 steps/s near its end with the machine idle,
  # not investigated). The LSTM still carries its state across rollouts, and 32 steps (1.6 s) cover four slosh
  # periods. That run (seed 0) was not shipped: on the default scenarios it beat the shipped memoryless agent
  # (success at the end 0.34 against 0.19, `pour compare`), over the ten families it lost (0.09 against 0.24).
  n_envs: 64
  n_timesteps: !!float 4e6
  policy: MlpLstmPolicy
  normalize: "dict(norm_obs=True, norm_reward=True)"
  n_steps: 32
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
