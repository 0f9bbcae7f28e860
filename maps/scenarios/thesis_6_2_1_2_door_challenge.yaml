# Thesis 6.2.1.2 (table 6.4, fig. 6.3): the door challenge. From the corridor into the laboratory
# through its 90 cm door, reached at an acute angle from the corridor.
name: door_challenge
thesis: "6.2.1.2"
description: corridor to the laboratory through the 90 cm door, entered at an acute angle
map: ../institute_floor.yaml
sensor: laser
start: {x: 8.5, y: 1.3, yaw: 3.141593}
initial_estimate: {sigma_xy: 0.05, sigma_yaw: 0.03}
goals:
  - {station: lab_goal, xy_tolerance: 0.10, yaw_tolerance: 0.05}
time_limit_s: 180
