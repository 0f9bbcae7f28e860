# Thesis 6.2.1.5 (table 6.7, fig. 6.5): a turning manoeuvre that needs reversing. The forklift
# stands forks first in the tracked room's 1.85 m return lane, its fork tips 0.5 m from the dead
# end and off the lane's centre, where a pivot (0.91 m swing radius) does not fit: it has to back
# out of the lane before it can turn north.
name: turning_manoeuvre
thesis: "6.2.1.5"
description: forks first in a dead-end lane too narrow to pivot; back out, then turn north
map: ../test_room.yaml
sensor: laser
start: {x: -0.1, y: -1.35, yaw: 3.141593}
initial_estimate: {sigma_xy: 0.03, sigma_yaw: 0.02}
goals:
  - {x: 2.9, y: 1.2, yaw: 1.570796, xy_tolerance: 0.10, yaw_tolerance: 0.05}
time_limit_s: 180
