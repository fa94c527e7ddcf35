# PPO correcting the scheduled LQG (agents/residual.py: its action shifts the LQG's tank reference by at most
# 0.1 rad; it observes the env's observation and the LQG's estimates of the slosh and the level), the joints-only
# agent with an observer (`ppo_lqg_residual`): PourRandom-v0 (observation "measured", the default randomisation,
# w3 every 50 ms). ppo.yml's recipe (sloshing weight, 2 s settled window), a quarter of its steps. `residual` is
# pour train's own key: rl-zoo3 does not know it and runs no LQG.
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
  # Smooth exploration (gSDE, noise resampled every 8 steps), as ppo.yml: a settled tank stays settled. Smaller
  # than ppo.yml's: over-pour is irreversible and the poured mass moves by grams per mrad of tilt, so the noise
  # must stay at a few mrad; with log_std -3 (about 10-25 mrad of reference) the agent's success in training
  # was 0 from its first rollout, where the LQG's alone is 0.9-1.
  use_sde: true
  sde_sample_freq: 8
  policy_kwargs:
    net_arch: {pi: [64, 64], vf: [64, 64]}
    log_std_init: -5.0
  env_kwargs:
    w_slosh: 20.0
    settle_time: 2.0  # trained to hold the settled window twice as long as a success needs (1 s)

# PPO correcting the LQG with the liquid measured (observation "full": level probes on the tank's walls, noise-free;
# the LQG then weighs the liquid's tilt as the tank's, baselines/lqg.py LIQUID_MEASURED_WEIGHTS): PourRandomFull-v0,
# w3 every 50 ms, the PourRandom-v0 entry's recipe for 65,536 steps of its 1 M; the quick policy of README's
# time-to-beat (Agents section). With noise on the liquid's sensors the LQG it corrects weighs the liquid loosely
# (WEIGHTS), not as it trained.
PourRandomFull-v0:
  residual: lqg
  n_envs: 32
  n_timesteps: !!float 65536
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
    log_std_init: -5.0
  env_kwargs:
    w_slosh: 20.0
    settle_time: 2.0

# PPO aiming the first move of the LQG that weighs with a load cell (baselines/weighing.py, `lqg_weighing`), the
# agent that holds up in every family (`ppo_weighing_residual`): PourHard-v0 (the tank width +-10 %, a robot's
# sensors, the load cell observed) at 20 ms; the weighing LQG keeps 32 / 30 / 17 of the sensor-noise family's 32
# design seeds at 10 / 20 / 50 ms (README's Agents section has the command). Besides the LQG's estimates the agent
# observes the width that the start tilt shows (agents/residual.py START_WIDTH), which the weighing LQG ignores.
# Its correction applies until the weighing's first decision (the end of its first weighing, or the pour's end),
# which takes it over: a correction that went on
# through the weighings made every trained seed pour slower or less surely than the weighing LQG alone (README).
PourHard-v0:
  residual: lqg_weighing
  n_envs: 32
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  normalize: true
  n_steps: 256
  batch_size: 512
  gamma: 0.995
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
    frame_skip: 2
    w_slosh: 20.0
    settle_time: 2.0
