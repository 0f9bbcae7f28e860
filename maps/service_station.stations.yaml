name: service_station
stations:
  start: {x: 3.0, y: 7.5, yaw: 0.0}
  charger: {x: 1.1, y: 7.5, yaw: 0.0}
  start_2: {x: 17.0, y: 7.5, yaw: 3.141593}
  start_3: {x: 17.5, y: 9.8, yaw: 3.141593}
  start_4: {x: 6.0, y: 5.0, yaw: 0.0}
  bay_1: {x: 6.0, y: 7.2, yaw: 1.570796}
  bay_1_dock: {x: 6.0, y: 9.0, yaw: 1.570796}
  bay_2: {x: 10.0, y: 7.2, yaw: 1.570796}
  bay_2_dock: {x: 10.0, y: 9.0, yaw: 1.570796}
  bay_3: {x: 14.0, y: 7.2, yaw: 1.570796}
  bay_3_dock: {x: 14.0, y: 9.0, yaw: 1.570796}
  rack_1_entry: {x: 4.5, y: 3.55, yaw: -1.570796}
  rack_1: {x: 4.5, y: 1.55, yaw: -1.570796}
  rack_2_entry: {x: 7.5, y: 3.55, yaw: -1.570796}
  rack_2: {x: 7.5, y: 1.55, yaw: -1.570796}
  rack_3_entry: {x: 10.5, y: 3.55, yaw: -1.570796}
  rack_3: {x: 10.5, y: 1.55, yaw: -1.570796}
  rack_4_entry: {x: 13.5, y: 3.55, yaw: -1.570796}
  rack_4: {x: 13.5, y: 1.55, yaw: -1.570796}
  shelf_1_entry: {x: 20.45, y: 4.5, yaw: 0.0}
  shelf_1: {x: 22.45, y: 4.5, yaw: 0.0}
  shelf_2_entry: {x: 20.45, y: 7.0, yaw: 0.0}
  shelf_2: {x: 22.45, y: 7.0, yaw: 0.0}
  shelf_3_entry: {x: 20.45, y: 9.5, yaw: 0.0}
  shelf_3: {x: 22.45, y: 9.5, yaw: 0.0}
zones:
- name: van_1
  kind: keepout
  polygon:
  - [4.8, 9.8]
  - [7.2, 9.8]
  - [7.2, 16.0]
  - [4.8, 16.0]
- name: van_2
  kind: keepout
  polygon:
  - [8.8, 9.8]
  - [11.2, 9.8]
  - [11.2, 16.0]
  - [8.8, 16.0]
- name: van_3
  kind: keepout
  polygon:
  - [12.8, 9.8]
  - [15.2, 9.8]
  - [15.2, 16.0]
  - [12.8, 16.0]
- name: bay_apron
  kind: speed
  max_speed_mps: 0.3
  polygon:
  - [3.0, 6.2]
  - [16.0, 6.2]
  - [16.0, 9.8]
  - [3.0, 9.8]
- name: pedestrian_door
  kind: keepout
  polygon:
  - [0.0, 12.0]
  - [2.5, 12.0]
  - [2.5, 16.0]
  - [0.0, 16.0]
