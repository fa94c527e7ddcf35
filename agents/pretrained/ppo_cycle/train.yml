mode: w3
seed: 0
timesteps: 8003584
wall_time_s: 855.3968580569999
