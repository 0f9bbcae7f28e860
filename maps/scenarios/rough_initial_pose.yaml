# Pose refinement (issue 14): the operator's initial estimate is 0.5 m and 0.3 rad (17 deg) off the
# true start, plus a little random error. The robot must match its first scan against the map and
# correct the pose before it moves, then drive to the office room_a as in basic_movement; without
# the refinement AMCL starts around the wrong pose and the navigator stops with "localization lost".
name: rough_initial_pose
description: basic_movement from an initial estimate 0.5 m / 0.3 rad off the true start
map: ../institute_floor.yaml
sensor: laser
start: {station: start}
# true start (13.8, 1.3, pi): 0.3 m behind, 0.4 m to the side (0.5 m), heading 0.3 rad off
initial_estimate: {x: 14.1, y: 1.7, yaw: 2.841593, sigma_xy: 0.02, sigma_yaw: 0.02}
goals:
  - {station: room_a, xy_tolerance: 0.10, yaw_tolerance: 0.05}
time_limit_s: 180
