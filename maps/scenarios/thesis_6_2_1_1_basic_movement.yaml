# Thesis 6.2.1.1 (table 6.3, fig. 6.2): basic movement on the institute floor, the map unchanged.
# From the lower right end of the corridor to the office room_a through its 1.2 m door; the
# turn from the corridor into the door is the only obvious challenge.
name: basic_movement
thesis: "6.2.1.1"
description: corridor start to the office room_a through its 1.2 m door, no unknown obstacles
map: ../institute_floor.yaml
sensor: laser
start: {station: start}
initial_estimate: {sigma_xy: 0.05, sigma_yaw: 0.03}
goals:
  - {station: room_a, xy_tolerance: 0.10, yaw_tolerance: 0.05}
time_limit_s: 180
