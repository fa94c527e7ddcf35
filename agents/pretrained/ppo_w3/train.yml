mode: w3
seed: 0
timesteps: 4005888
wall_time_s: 461.51210748799986
