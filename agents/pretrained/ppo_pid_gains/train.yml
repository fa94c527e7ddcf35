mode: pid_gains
seed: 0
timesteps: 30208
wall_time_s: 216.48609895100003
