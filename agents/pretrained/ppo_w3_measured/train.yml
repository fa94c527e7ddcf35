mode: w3
seed: 0
timesteps: 4005888
wall_time_s: 463.7414253799998
