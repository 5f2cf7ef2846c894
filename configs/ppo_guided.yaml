# PPO under the CBF-STL shield (with the user rows) on the randomised guided station, on the
# batched vector env: configs/ppo_vector.yaml's rollout, normalisation and PPO, and its
# reward plus the guided user's comfort term (reward.user).
#   python agents/train_ppo.py --config configs/ppo_guided.yaml     # -> runs/ppo_guided/
# Fields and ranges: TrainConfig, RewardSpec, PPOSpec in stlcbf_gym/rl/config.py. Relative paths
# are relative to this file.
name: ppo_guided
scenario: train_station_guided_random.yaml
shield: true
mode: adaptive             # adaptive | fixed (the shield's barrier mode)
seed: 0
total_timesteps: 1000000   # env steps (dt = 0.05 s each)
n_envs: 64
vec_env: vector            # vector (one batched env) | subproc (SB3 SubprocVecEnv) | dummy (one process)
train_seeds: [0, 100000]   # [low, high) of the reset seeds; held out for evaluation: 100000-100199
checkpoint_every: 50000    # env steps
reward:                    # the RL reward's weights (stlcbf_gym/rl/config.py, RewardSpec), all >= 0
  holding: 1.0             # per m of progress toward the next goal while waiting for its window
  time: 0.2                # per s while a task is active
  intervention: 1.0        # per (m/s of wheel rim speed changed by the shield) s
  jerk: 0.0005             # per (m/s^3) s
  comfort: 1.0             # per s and person, linear inside comfort_distance
  comfort_distance: 1.0    # m beyond the hard margin (body + person + obstacle_margin)
  cost: 1.0                # per step with a collision or speed violation (besides the env's -1)
  user: 1.0                # per s, the guided user's discomfort (view angle, distance from comfort)
normalize:                 # SB3 VecNormalize, saved beside every model
  obs: true
  reward: true
  clip_obs: 10.0
ppo:
  learning_rate: 0.0003
  n_steps: 32              # per env and rollout (64 * 32 = 2048, as ppo.yaml's 2 * 1024)
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  net_arch: [64, 64]
  log_std_init: -0.5
  device: cpu
