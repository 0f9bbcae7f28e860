# Thesis 6.2.2.2 (fig. 6.9, 6.12 to 6.14; eq. 6.3): 6.2.2.1 with an obstacle added after the map
# was recorded, behind the turn where the robot cannot see it from the start; the plan must be
# changed when it comes into view.
name: tracked_room_obstacle
thesis: "6.2.2.2"
description: 6.2.2.1 plus a box in the return lane, hidden behind the partition at the start
map: ../test_room.yaml
sensor: laser
start: {station: start}
initial_estimate: {sigma_xy: 0.02, sigma_yaw: 0.02}
goals:
  - {station: room_goal, xy_tolerance: 0.05, yaw_tolerance: 0.035}
obstacles:
  - {type: box, x: 1.6, y: -2.1, yaw: 0.0, length: 0.5, width: 0.8}
time_limit_s: 150
