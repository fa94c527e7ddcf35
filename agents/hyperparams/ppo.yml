# PPO hyperparameters in rl-baselines3-zoo's format, keyed by registered env id: each id carries its own
# env arguments (pour_env.VARIANTS), so zoo's evaluation env (built without the config's env_kwargs)
# observes what the training env does; env_kwargs hold the training-only settings (reward weights, the
# settled window). PourRandomFull-v0: w3 at 50 ms agent steps on the default distribution, liquid observed;
# PourGains-v0: action_mode="pid_gains" (one decision per episode).
# The w3 agent observes the liquid ("full": poured mass, surface tilt, its rate, level) and
# trains with a heavier sloshing weight than the env's default: with the measured joints alone
# PPO cannot damp the liquid's initial free sloshing (README, Agents; ppo_measured.yml is that agent).
PourRandomFull-v0:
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
  # Smooth exploration (gSDE, noise resampled every 8 steps, small): with per-step Gaussian noise the tank
  # never holds still for the settled window of a success (pour-env 0.3), and PPO learned none in 3.6 M
  # steps; with gSDE the noise is a function of the state between resamples, so a settled state stays settled.
  use_sde: true
  sde_sample_freq: 8
  policy_kwargs:
    net_arch: {pi: [64, 64], vf: [64, 64]}
    log_std_init: -4.0
  env_kwargs:
    settle_time: 2.0  # trained to hold the settled window twice as long as a success needs (1 s), so that
                      # its successes last: trained on the 1 s window, 35 % of a pilot's successes went on pouring
    w_slosh: 20.0

PourGains-v0:
  n_envs: 16
  n_timesteps: !!float 3e4
  policy: MlpPolicy
  normalize: true
  n_steps: 32
  batch_size: 128
  gamma: 0.0
  gae_lambda: 1.0
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: !!float 1e-3
  clip_range: 0.2
  policy_kwargs:
    net_arch: {pi: [64, 64], vf: [64, 64]}
    log_std_init: -0.5
  env_kwargs:
    randomize: default
