batch_size: 128
clip_range: 0.2
ent_coef: 0.0
env_kwargs:
  action_mode: pid_gains
  randomize: default
gae_lambda: 1.0
gamma: 0.0
learning_rate: 0.001
n_envs: 16
n_epochs: 10
n_steps: 32
n_timesteps: 30000
normalize: true
policy: MlpPolicy
policy_kwargs:
  log_std_init: -0.5
  net_arch:
    pi:
    - 64
    - 64
    vf:
    - 64
    - 64
