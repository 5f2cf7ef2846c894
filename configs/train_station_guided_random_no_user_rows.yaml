# The randomised guided station without the view and band rows (issue 12's RL table):
# `train_station_guided_random.yaml` with `user.view_and_band_rows: false`. The user still
# walks and counts as an obstacle (personal space); the filter no longer keeps them in view
# or in the band, so this measures what those rows do.
name: train_station_guided_random_no_user_rows
dt: 0.05            # s
horizon: 40.0       # s, the formula's horizon
map:
  x: [0.0, 34.0]    # m
  y: [0.0, 18.0]
robot:
  wheel_radius: 0.02    # m
  body_radius: 0.2      # m
  u_max: 200.0          # rad/s
  start_place: home_pose
  start_heading: 3.141592653589793   # rad: facing west, at the traveller
  start_perturbation: 0.3   # m, half-width of the uniform box around home_pose
  twist_scale: [3.0, 3.0, 1.0]   # action [-1, 1]^3 -> (m/s, m/s, rad/s)
places:                 # m
  charge_pose: [11.0, 6.0]
  home_pose: [4.0, 10.0]
  platform_1: [29.0, 8.0]
  corridor: [20.0, 2.5]
formula: >-
  F[0,40](dist(platform_1) <= 0.2)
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
user:                   # the guided traveller (METHOD.md §11; model: stlcbf_gym/core/user.py)
  start: [1.5, 0.0]     # m, in the robot's start frame: 1.5 m ahead of the camera
  body_radius: 0.25     # m, the person's disc (kept off static obstacles and walls)
  personal_space: 0.4   # m, the robot keeps L + 0.4 + obstacle_margin from the centre
  speed_max: 1.3        # m/s
  comfort_distance: 1.5 # m, the user walks to the point this far from the robot
  gain: 1.0             # 1/s, desired speed per metre from that point
  reaction_time: 0.5    # s, first-order lag of the user's velocity
  hesitation: {rate: 0.0, duration: [2.0, 5.0]}   # stops per s (0: never), their length s
  fov_half_angle_deg: 60.0   # alpha, degrees
  k_fov: 1.0            # 1/s
  k_band: 1.0           # 1/s
  d_min: 0.8            # m (the authors' warning distances)
  d_max: 2.5            # m
  view_and_band_rows: false   # the filter ignores view and band (the comparison)
