# PPO for Pour-v0 in w3 mode with the measured observation (arm and tank joints only, as the paper's
# controller sees the plant): agents/pretrained/ppo_w3_measured. Same format as ppo.yml.
# Its sloshing weight is the default (w_slosh 4), not ppo.yml's 20: trained with w_slosh 20 (seed 0, 4 M steps,
# pour-env 0.6), the joints-only agent sloshed no less and finished less often (pour evaluate, 64 default
# scenarios: max abs(q_l) 0.0187 rad, success at the end 0.06; this recipe's five seeds: README, Agents).
PourRandom-v0:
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
