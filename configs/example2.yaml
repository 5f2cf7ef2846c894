# The paper's Example 2 (Fig. 2): the same 17 m in 10 s (1.7 m/s on average), with an
# obstacle beside the last stretch of the path; within 1.5 m of it (yellow in the
# paper) the limit is 1 m/s < 1.7 m/s. The fixed construction cannot satisfy the task;
# the adaptive one can.
name: example2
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
  crowd: {radius: 1.5, limit: 1.0}
obstacles:
  static:
    - {center: [16.8, 4.2], radius: 0.4}
