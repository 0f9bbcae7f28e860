name: institute_floor
stations:
  start: {x: 13.8, y: 1.3, yaw: 3.141593}
  corridor_east: {x: 13.8, y: 1.3, yaw: 3.141593}
  corridor_west: {x: 2.6, y: 1.3, yaw: 0.0}
  corridor_corner: {x: 13.8, y: 3.4, yaw: 1.570796}
  corridor_north: {x: 13.8, y: 8.4, yaw: 1.570796}
  door_south: {x: 4.5, y: 1.275, yaw: 1.570796}
  door_north: {x: 4.5, y: 3.975, yaw: 1.570796}
  lab_start: {x: 4.5, y: 6.2, yaw: -1.570796}
  lab_goal: {x: 2.2, y: 5.0, yaw: 3.141593}
  lab_center: {x: 3.6, y: 5.6, yaw: 0.0}
  room_a: {x: 9.6, y: 4.4, yaw: 0.0}
  room_b: {x: 10.0, y: 8.8, yaw: 3.141593}
