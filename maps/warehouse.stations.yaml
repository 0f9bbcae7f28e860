name: warehouse
stations:
  start: {x: 1.5, y: 2.0, yaw: 0.0}
  dock_out: {x: 22.0, y: 2.5, yaw: 0.0}
  aisle_0_south: {x: 1.5, y: 6.5, yaw: 1.570796}
  aisle_0_north: {x: 1.5, y: 43.5, yaw: 1.570796}
  aisle_1_south: {x: 6.9, y: 6.5, yaw: 1.570796}
  aisle_1_north: {x: 6.9, y: 43.5, yaw: 1.570796}
  aisle_2_south: {x: 12.3, y: 6.5, yaw: 1.570796}
  aisle_2_north: {x: 12.3, y: 43.5, yaw: 1.570796}
  aisle_3_south: {x: 17.7, y: 6.5, yaw: 1.570796}
  aisle_3_north: {x: 17.7, y: 43.5, yaw: 1.570796}
  aisle_4_south: {x: 23.1, y: 6.5, yaw: 1.570796}
  aisle_4_north: {x: 23.1, y: 43.5, yaw: 1.570796}
  narrow_south: {x: 27.6, y: 3.5, yaw: 1.570796}
  narrow_north: {x: 27.6, y: 46.5, yaw: 1.570796}
  cross_middle: {x: 15.0, y: 25.0, yaw: 0.0}
  goal_far: {x: 27.0, y: 48.0, yaw: 3.141593}
