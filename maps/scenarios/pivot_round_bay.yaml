# Pivot-aware planning (issue 16): a dead-end 0.9 m aisle ending in a round turning bay whose
# radius (0.955 m to the wall cells' faces) is only 5 cm more than the footprint's sweep about
# base_link (0.905 m). The forklift stands forks first in the aisle and must come back out of it
# facing the other way: drive into the bay, pivot on the one spot where the turn fits, drive out.
name: pivot_round_bay
thesis: "product"
description: 0.9 m aisle, round turning bay 5 cm larger than the pivot circle; turn round in it
map: ../turning_bays.yaml
sensor: laser
start: {station: round_aisle_in}
initial_estimate: {sigma_xy: 0.03, sigma_yaw: 0.02}
goals:
  - {station: round_aisle_out, xy_tolerance: 0.10, yaw_tolerance: 0.05}
time_limit_s: 180
