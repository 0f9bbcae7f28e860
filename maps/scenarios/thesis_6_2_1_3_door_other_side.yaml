# Thesis 6.2.1.3 (table 6.5, fig. 6.4): the door challenge from the other side, start and goal
# exchanged: out of the laboratory through the 90 cm door into the corridor.
name: door_other_side
thesis: "6.2.1.3"
description: laboratory to the corridor through the 90 cm door (6.2.1.2 reversed)
map: ../institute_floor.yaml
sensor: laser
start: {x: 2.2, y: 5.0, yaw: 0.0}
initial_estimate: {sigma_xy: 0.05, sigma_yaw: 0.03}
goals:
  - {x: 8.5, y: 1.3, yaw: 0.0, xy_tolerance: 0.10, yaw_tolerance: 0.05}
time_limit_s: 180
