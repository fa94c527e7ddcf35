mode: w3
seed: 0
timesteps: 1007616
wall_time_s: 495.048951924
