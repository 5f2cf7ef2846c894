# The randomised train station, for RL training and the held-out evaluation (issue 3).
#
# The same hall, places, mission, zones and filter as `train_station.yaml` (the paper's
# fixed layout, which stays available as that file), except:
#
# * obstacles are drawn afresh on every `reset(seed=...)` from the env's seeded
#   generator, so one seed always gives one layout (see `RandomPlacement` in
#   stlcbf_gym/scenario.py and `World._draw` in stlcbf_gym/world.py). Bounds:
#     - 3 static obstacles (kiosk, pillar, bench) and 3 people on rhodonea curves;
#     - centres uniform in x in [2, 32] m, y in [2, 16] m (at least 2 m off the walls);
#     - radius uniform in [0.3, 0.5] m (people and furniture alike);
#     - people: amplitude uniform in [0.8, 1.2] m, petals 2 or 3, angular speed
#       uniform in [0.15, 0.25] rad/s with a random sign, phase uniform in [0, 2 pi);
#       so a person's speed never exceeds |a w| max(1, k) = 1.2 * 0.25 * 3 = 0.9 m/s,
#       below the crowd limit 1.05 m/s: the robot can always keep away;
#     - a draw is rejected (and redrawn) when its whole sweep plus the body radius plus
#       0.5 m of clearance reaches a place, another obstacle's sweep, or (plus the crowd
#       radius) the staff corridor.
# * the start position is perturbed uniformly within +-0.3 m in x and y around
#   `charge_pose` (`robot.start_perturbation`), drawn from the same seeded generator.
# * dt = 0.05 s (the paper's file uses 0.01 s): five times fewer steps per episode for
#   RL. The filter stays safe at this step: with the zone look-ahead (3 m/s * dt) and the
#   obstacle margin, 0 collisions and 0 speed violations over the 200 held-out
#   episodes of every shielded row in the README's table (min clearance reported there).
#
# Seeds: the evaluation's held-out range is 100000-100199; training uses seeds below
# 100000 (agents/train_ppo.py refuses a training seed range that overlaps it).
name: train_station_random
dt: 0.05            # s
horizon: 60.0       # s, the formula's horizon
map:
  x: [0.0, 34.0]    # m
  y: [0.0, 18.0]
robot:
  wheel_radius: 0.02    # m
  body_radius: 0.2      # m
  u_max: 200.0          # rad/s
  start_place: charge_pose
  start_heading: 0.0
  start_perturbation: 0.3   # m, half-width of the uniform box around charge_pose
  twist_scale: [3.0, 3.0, 1.0]   # action [-1, 1]^3 -> (m/s, m/s, rad/s)
places:                 # m
  charge_pose: [11.0, 6.0]
  home_pose: [4.0, 10.0]
  platform_1: [29.0, 8.0]
  corridor: [20.0, 2.5]
formula: >-
  F[0,10](dist(home_pose) <= 0.2) & F[10,40](dist(platform_1) <= 0.2) &
  F[40,50](dist(corridor) <= 0.2) & F[50,60](dist(charge_pose) <= 0.2)
zones:
  default_limit: 1.5          # m/s, standard
  crowd: {radius: 1.5, limit: 1.05}   # m, m/s: crowded area around every obstacle
  regions:
    - name: corridor          # staff corridor along the south wall, no people
      polygon: [[8.0, 1.0], [32.0, 1.0], [32.0, 4.0], [8.0, 4.0]]
      limit: 3.0
      obstacle_free: true
obstacles:
  placement: random
  random:
    region: {x: [2.0, 32.0], y: [2.0, 16.0]}   # m, where centres are drawn
    n_static: 3
    n_moving: 3
    radius: [0.3, 0.5]          # m
    amplitude: [0.8, 1.2]       # m
    petals: [2.0, 3.0]
    angular_speed: [0.15, 0.25] # rad/s (the sign is drawn too)
    clearance: 0.5              # m
filter:
  k_alpha: 1.0        # 1/s
  eta: 20.0           # 1/m
  b0: 0.5             # m
  P_i: 0.9
  P_r: 0.025
  P_c_floor: 0.5
  polygon_sides: 32
  k_obstacle: 2.0     # 1/s
  obstacle_margin: 0.05   # m
observation:
  k_nearest: 3
