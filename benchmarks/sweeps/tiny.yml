# A small sweep (minutes on 2 CPUs): the shipped w3 recipe (agents/hyperparams/ppo.yml) at a smaller batch,
# two sloshing weights x two seeds, 4 trials of 8192 steps.  pour sweep --config benchmarks/sweeps/tiny.yml
mode: w3
seeds: [0, 1]
space:
  env_kwargs.w_slosh: {grid: [10.0, 20.0]}
  n_envs: 8
  n_steps: 128
  batch_size: 256
  n_epochs: 2
timesteps: 8192
eval_freq: 4096
eval_episodes: 8
checkpoint_freq: 4096
episodes: 16
cpus_per_trial: 1
