# PPO correcting the scheduled LQG (agents/residual.py: its action shifts the LQG's tank reference by at most
# 0.1 rad; it observes the env's observation and the LQG's estimates of the slosh and the level). For the hard
# level, PourHard-v0: the tank width +-10 % in the randomisation, a real robot's sensors (noise on every channel,
# the load cell's lag); observed: the joints and the load cell. ppo.yml's recipe (sloshing weight, 2 s settled
# window), a quarter of its steps. `residual` is pour train's own key (rl-zoo3 does not know it).
PourHard-v0:
  residual: lqg
  n_envs: 32
  n_timesteps: !!float 1e6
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
  # Smooth exploration (gSDE, noise resampled every 8 steps), as ppo.yml: a settled tank stays settled. Small: a
  # success needs the tank's angle within about 2 mrad (over-pour is irreversible), and with the LQG alone on
  # the default randomisation (16 envs, 600 steps) per-step noise of 0.01 / 0.03 / 0.1 on the action (1 / 3 /
  # 10 mrad) left success at 1.0 / 0.87 / 0.01; with log_std -3 the joints-only agent's success was 0 from the
  # first rollout, with -4 the hard level's stayed at 0-8 % for 260 k steps.
  use_sde: true
  sde_sample_freq: 8
  policy_kwargs:
    net_arch: {pi: [64, 64], vf: [64, 64]}
    log_std_init: -5.0
  env_kwargs:
    w_slosh: 20.0
    settle_time: 2.0  # trained to hold the settled window twice as long as a success needs (1 s)

# PourRandom-v0 (`--env PourRandom-v0`): the joints-only residual agent (observation "measured", the default
# randomisation): the LQG's Kalman estimate of the slosh is its memory of what the joints show.
PourRandom-v0:
  residual: lqg
  n_envs: 32
  n_timesteps: !!float 1e6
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
    log_std_init: -5.0  # as above
  env_kwargs:
    w_slosh: 20.0
    settle_time: 2.0
