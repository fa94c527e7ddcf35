# PPO on the whole pour (PourCycleRandom-v0: from upright at rest, tilt, pour the target, return upright; the
# cycle's randomisation at 50 ms agent steps, the joints and the load cell observed, pour_env.VARIANTS), in
# rl-baselines3-zoo's format. The recipe is ppo_measured.yml's (gSDE, a 2 s settled window in training: the
# README's Agents section says why), over the cycle's longer episodes (20 s: 400 agent steps).
PourCycleRandom-v0:
  n_envs: 32
  n_timesteps: !!float 4e6
  policy: MlpPolicy
  normalize: true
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
    net_arch: {pi: [64, 64], vf: [64, 64]}
    log_std_init: -4.0
  env_kwargs:
    settle_time: 2.0
