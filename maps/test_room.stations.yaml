name: test_room
stations:
  start: {x: 0.0, y: 0.0, yaw: 0.0}
  room_turn: {x: 2.9, y: 0.0, yaw: -1.570796}
  room_goal: {x: 0.2, y: -1.55, yaw: 3.141593}
  room_west: {x: -0.3, y: 1.2, yaw: 0.0}
zones:
- name: vicon_rack
  kind: keepout
  polygon:
  - [-1.3, -2.5]
  - [-0.9, -2.5]
  - [-0.9, -1.9]
  - [-1.3, -1.9]
