# The cold start of a worker without a shared numba cache: two tiny trials, each compiling every kernel into an
# empty cache of its own (numba_cache: per_trial); compare their "cold start" with tiny.yml's (the shared cache).
#   pour sweep --config benchmarks/sweeps/cold_start.yml --out out/sweep-cold
mode: w3
seeds: [0, 1]
space:
  n_envs: 2
  n_steps: 32
  batch_size: 64
  n_epochs: 1
timesteps: 128
eval_freq: 64
eval_episodes: 2
checkpoint_freq: 64
episodes: 4
numba_cache: per_trial
