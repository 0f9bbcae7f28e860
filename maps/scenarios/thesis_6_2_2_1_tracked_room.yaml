# Thesis 6.2.2.1 (fig. 6.7, 6.8, 6.10, 6.11; eq. 6.1, 6.2): the Vicon-tracked room, map unchanged.
# From the Vicon origin out along the north lane, around the partition, back along the south
# lane; localization is compared with ground truth over the whole run.
name: tracked_room
thesis: "6.2.2.1"
description: tracked room, out along the north lane, around the partition, back along the south lane
map: ../test_room.yaml
sensor: laser
start: {station: start}
initial_estimate: {sigma_xy: 0.02, sigma_yaw: 0.02}
goals:
  - {station: room_goal, xy_tolerance: 0.05, yaw_tolerance: 0.035}
time_limit_s: 150
