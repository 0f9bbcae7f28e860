# The product: a battery exchange starts by docking at a van bay. From the robot's parking spot
# to the bay's approach pose, then the final approach (straight, slow, no overshoot) to the
# docking pose within 5 cm and 2 deg; the docking station tolerates at most 10 cm (thesis 6.2.2).
name: bay_docking
thesis: "product"
description: service station, drive to van bay 2 and dock within 5 cm and 2 deg
map: ../service_station.yaml
sensor: laser
start: {station: start}
initial_estimate: {sigma_xy: 0.03, sigma_yaw: 0.02}
goals:
  - {station: bay_2, xy_tolerance: 0.10, yaw_tolerance: 0.05}
  - {station: bay_2_dock, xy_tolerance: 0.05, yaw_tolerance: 0.035, docking: true}
time_limit_s: 180
