# PPO for Pour-v0 in w3 mode with the measured observation (arm and tank joints only, as the paper's
# controller sees the plant): agents/pretrained/ppo_w3_measured. Same format as ppo.yml.
Pour-v0:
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
  policy_kwargs:
    net_arch: {pi: [64, 64], vf: [64, 64]}
    log_std_init: -2.0
  env_kwargs:
    action_mode: w3
    randomize: default
    frame_skip: 5
    max_episode_steps: 300  # 15 s at 5 x 10 ms: the env's own limit too (a larger value would not lengthen episodes)
