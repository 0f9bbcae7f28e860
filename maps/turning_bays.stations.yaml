name: turning_bays
stations:
  start: {x: 1.5, y: 3.0, yaw: 0.0}
  round_aisle_in: {x: 5.85, y: 1.5, yaw: 0.0}
  round_aisle_out: {x: 4.2, y: 1.5, yaw: 3.141593}
  round_bay: {x: 7.5, y: 1.5, yaw: 3.141593}
  square_aisle_in: {x: 5.85, y: 4.5, yaw: 0.0}
  square_aisle_out: {x: 4.2, y: 4.5, yaw: 3.141593}
  square_bay: {x: 7.5, y: 4.5, yaw: 3.141593}
