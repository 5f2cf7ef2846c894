# The paper's Example 1 (Fig. 1): reach x_G, 17 m away, within 10 s. The average speed
# this needs, 1.7 m/s, is allowed on the first 15.5 m (limit 2.5 m/s) but not on the
# last 1.5 m, a slower zone (grey in the paper, limit 1.5 m/s). Lindemann's fixed
# construction (t* = 10 s) cannot satisfy the task; the adaptive deadline can.
name: example1
dt: 0.01
horizon: 10.0
map:
  x: [0.0, 20.0]
  y: [0.0, 6.0]
robot:
  start_place: start
places:
  start: [1.5, 3.0]
  goal: [18.5, 3.0]
formula: F[0,10](dist(goal) <= 0.2)
zones:
  default_limit: 2.5
  regions:
    - name: slow_stretch          # the last 1.5 m before the goal
      polygon: [[17.0, 0.0], [20.0, 0.0], [20.0, 6.0], [17.0, 6.0]]
      limit: 1.5
