# PPO for the hard level, PourHard-v0 (the tank width +-10 % in the randomisation, a real robot's sensors: noise
# on every channel and the load cell's lag; observed: the joints and the load cell, whose poured mass shows the
# width through the outflow), w3 at 50 ms; ppo.yml's recipe (sloshing weight, 2 s settled window). Same format,
# two w3 entries: `pour train --config agents/hyperparams/ppo_robust.yml --env ID` names one.
PourHard-v0:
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
    w_slosh: 20.0
    settle_time: 2.0  # trained to hold the settled window twice as long as a success needs (1 s), so that
                      # its successes last: trained on the 1 s window, 35 % of a pilot's successes went on pouring

# PourRandomFull-v0 (`--env PourRandomFull-v0`): ppo_w3's task (liquid and load cell observed) trained on the
# comparison's sensor-noise family's noise (0.005 rad, rad/s on every angle and rate) and the tank width +-10 %.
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
    randomize: hard  # the tank width +-10 % too
    sensor_noise: {joint_angle: 0.005, joint_rate: 0.005, liquid_angle: 0.005, liquid_rate: 0.005}
    w_slosh: 20.0
    settle_time: 2.0  # trained to hold the settled window twice as long as a success needs (1 s), so that
                      # its successes last: trained on the 1 s window, 35 % of a pilot's successes went on pouring
