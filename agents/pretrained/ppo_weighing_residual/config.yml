batch_size: 512
clip_range: 0.2
ent_coef: 0.0
env_kwargs:
  action_mode: w3
  frame_skip: 2
  observation: load_cell
  randomize: hard
  sensor_delay: robot
  sensor_noise: robot
  settle_time: 2.0
  w_slosh: 20.0
gae_lambda: 0.95
gamma: 0.995
learning_rate: lin_3e-4
max_grad_norm: 0.5
n_envs: 32
n_epochs: 10
n_steps: 256
n_timesteps: 1000000
normalize: true
policy: MlpPolicy
policy_kwargs:
  log_std_init: -4.0
  net_arch:
    pi:
    - 64
    - 64
    vf:
    - 64
    - 64
residual: lqg_weighing
sde_sample_freq: 8
use_sde: true
