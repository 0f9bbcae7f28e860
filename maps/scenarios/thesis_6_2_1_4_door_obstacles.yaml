# Thesis 6.2.1.4 (table 6.6): 6.2.1.3 with obstacles that are not on the map: a bin in the
# laboratory on the way to the door and a box in the corridor on the direct line to the goal.
# The plan has to change when the laser sees them.
name: door_obstacles
thesis: "6.2.1.4"
description: 6.2.1.3 plus a bin in the laboratory and a box in the corridor, both unknown to the map
map: ../institute_floor.yaml
sensor: laser
start: {x: 2.2, y: 5.0, yaw: 0.0}
initial_estimate: {sigma_xy: 0.05, sigma_yaw: 0.03}
goals:
  - {x: 8.5, y: 1.3, yaw: 0.0, xy_tolerance: 0.10, yaw_tolerance: 0.05}
obstacles:
  - {type: circle, x: 3.5, y: 4.1, radius: 0.25}
  - {type: box, x: 6.6, y: 1.5, yaw: 0.3, length: 0.6, width: 0.4}
time_limit_s: 240
