# A sweep of the safety filter on the paper's train station (agents/sweep.py, stlcbf_gym/sweep.py).
#   python agents/sweep.py --config configs/sweep.yaml [--address ADDR]
# 12 trials (3 P_i x 2 b0 x 2 dt) of 20 nominal-controller episodes each. Keys: filter.P_i,
# filter.P_r, filter.b0, filter.eta, filter.k_alpha, dt; with controller: ppo also seed,
# total_timesteps and ppo.<hyper-parameter>. Values: {grid: [...]}, {choice: [...]},
# {uniform: [low, high]} or {loguniform: [low, high]}. Relative paths are relative to this file.
name: filter_sweep
scenario: train_station_random.yaml
controller: nominal        # nominal | ppo (trained per trial from ppo_config)
mode: adaptive
episodes: 20               # evaluation episodes per trial
seed_start: 100000         # the held-out seeds of the RL table
samples: 1                 # repeats of every grid point (ranges drawn afresh each time)
checkpoint_every: 5        # episodes between a trial's checkpoints
search:
  filter.P_i: {grid: [0.8, 0.9, 0.95]}
  filter.b0: {grid: [0.3, 0.5]}
  dt: {grid: [0.02, 0.05]}
# For PPO seeds and hyper-parameters (each trial trains its own model first):
# controller: ppo
# ppo_config: ppo.yaml
# search:
#   seed: {grid: [0, 1, 2, 3, 4]}
#   total_timesteps: {grid: [200000]}
#   ppo.learning_rate: {loguniform: [1.0e-4, 1.0e-3]}
#   filter.b0: {grid: [0.3, 0.5]}
