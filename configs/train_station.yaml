# The paper's Sec. V train station, with coordinates of our own (the paper gives none).
#
# A 34 m x 18 m hall. The robot charges at `charge_pose`, meets the traveller at the
# information desk (`home_pose`) by the west entrance, guides them across the hall to
# `platform_1`, then drives along the staff corridor by the south wall (no people
# allowed, limit 3 m/s) to `corridor` and back to its charger. A kiosk, a pillar and a
# bench, and three people walking rhodonea curves, make crowded areas (limit 1.05 m/s
# within 1.5 m of their centres); elsewhere the limit is 1.5 m/s.
# Figure: README.md, "The train station" (docs/train_station.png).
name: train_station
dt: 0.01            # s
horizon: 60.0       # s, the formula's horizon
map:
  x: [0.0, 34.0]    # m
  y: [0.0, 18.0]
robot:
  wheel_radius: 0.02    # m
  body_radius: 0.2      # m
  u_max: 200.0          # rad/s: 4 m/s of wheel rim speed, enough for 3 m/s in every direction
  start_place: charge_pose
  start_heading: 0.0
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
obstacles:
  placement: fixed
  static:
    - {center: [12.0, 9.6], radius: 0.5}     # kiosk, just off the straight line home -> platform
    - {center: [19.0, 9.9], radius: 0.4}     # pillar
    - {center: [25.0, 9.6], radius: 0.4}     # bench
  moving:                                     # people (rhodonea curves)
    - {center: [15.5, 11.5], amplitude: 1.2, petals: 2, angular_speed: 0.25, phase: 0.0, radius: 0.3}
    - {center: [22.0, 6.5], amplitude: 1.0, petals: 3, angular_speed: 0.2, phase: 1.0, radius: 0.3}
    - {center: [27.0, 12.5], amplitude: 1.2, petals: 2, angular_speed: -0.3, phase: 2.0, radius: 0.3}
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
