mode: w3
seed: 0
timesteps: 6004736
wall_time_s: 851.1165514540007
