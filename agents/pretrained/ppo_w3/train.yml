mode: w3
seed: 0
timesteps: 4005888
wall_time_s: 326.76659166399986
