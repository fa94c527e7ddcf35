# PPO for Pour-v0 in w3 mode, joints only, with memory by frame stacking (issue 14): ppo_measured.yml's recipe with
# rl-zoo3's frame_stack (VecFrameStack over VecNormalize: the agent sees its last 8 normalised observations, 0.4 s at
# 50 ms steps; the slosh is observable from the joint rates' history, not from one sample). Not shipped: three
# seeds did not beat the memoryless agent (README, Agents: pour evaluate, 64 default scenarios, success at the end
# 0.66 / 0.16 / 0.22 against ppo_measured.yml's five seeds' 0.463 [0.303, 0.6]); 16 frames (seed 0) reached 0.06.
PourRandom-v0:
  frame_stack: 8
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
