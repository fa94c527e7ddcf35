# PPO on the whole pour (PourCycleRandom-v0: from upright at rest, tilt, pour the target, return upright; the
# cycle's randomisation at 100 ms agent steps, the joints and the load cell observed, pour_env.VARIANTS), in
# rl-baselines3-zoo's format. The recipe is ppo_measured.yml's (gSDE, a 2 s settled window in training: the
# README's Agents section says why) with wider exploration and the training-only settings below; the README's
# "The whole pour" section gives what each change did.
PourCycleRandom-v0:
  n_envs: 32
  n_timesteps: !!float 8e6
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
    log_std_init: -2.0  # -4 (the pour agents'): the policy tilted every tank to one average angle
  env_kwargs:
    settle_time: 2.0
    w_return: 4.0          # the return weighs 4x the env's: at 1x the agent poured and stayed tilted
    mass_tolerance: 0.01   # a 10 g band in training (the protocol scores 5 g), so the band's credit and the
                           # return term start before the pour is exact (a choice, not ablated)
