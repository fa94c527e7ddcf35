# PPO w3 agent that holds up under sensor noise (issue 14; agents/pretrained/ppo_w3_noise), in rl-baselines3-zoo's
# format. `pour train --env PourHard-v0 --config agents/hyperparams/ppo_noise.yml --seed 0`.
# Observed: the joints and the load cell (PourHard-v0's observation, "load_cell": no privileged liquid state).
# Trained on the default randomisation (env_kwargs override the id's hard level and its load-cell lag) through
# sensors 4x noisier than the comparison's sensor_noise family: 0.02 rad, rad/s on every angle and rate.
#
# Why 4x. The w3 agents trained on clean sensors over-pour under noise because VecNormalize divides each channel by
# its training spread: the arm channels (q1, q2 errors and rates) barely move, so 0.005 rad of noise becomes 3-6
# standard deviations and the action jitters by ~0.2 rad a step; the ratchet pours on every jitter past the largest
# tilt and the tank never settles (the settled window asks |dq_t| <= 0.02 rad/s: a 0.005 rad step of w3 alone gives
# 0.01 rad/s). Trained with noise, those channels are normalised by the noise itself, so the trained policy's
# jitter under the noise it trained on is what it shows; under noise 4x smaller it is 4x smaller (0.003 action units
# a step, linearised, at the family's noise) and the tank holds still. At the family's own noise (1x; ppo_w3's
# observation at 100 ms) PPO did not get there in 2.3 M steps (success 0.16 clean, 0.00 noisy); at 2x (this recipe
# without the flow tolerance, 1.9 M steps) it lost 22 points under noise.
#
# The training-only settings, each for a measured failure (design seeds 20000-20031):
# - frame_skip 10 (100 ms, as ppo_cycle): half as many noisy decisions a second; at 50 ms and 4x noise PPO stalled
#   (mass error 118 g at 1.3 M steps).
# - mass_tolerance 0.01 (a 10 g band, as ppo_cycle): without it the 4x-noise agent stalled at a 67 g mass error;
#   with it the agent learned to pour, then to tilt back ~0.025 rad once poured, out of reach of its own jitter.
# - flow_tolerance 0.0002 (0.2 g/s in the settled window instead of 1 g/s): at 1 g/s the agent crept on pouring
#   within the window for the rest of the horizon, and half its successes had left the 5 g band or were still
#   pouring at the end (task success 0.75, success at the end 0.44); at 0.2 g/s the two agree.
# - settle_time 2 and w_slosh 20: ppo.yml's.
PourHard-v0:
  n_envs: 32
  n_timesteps: !!float 6e6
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
    log_std_init: -4.0
  env_kwargs:
    randomize: default
    frame_skip: 10
    sensor_noise: {joint_angle: 0.02, joint_rate: 0.02, liquid_angle: 0.02, liquid_rate: 0.02}
    sensor_delay: 0
    settle_time: 2.0
    mass_tolerance: 0.01
    flow_tolerance: 0.0002
    w_slosh: 20.0
