"""Low level: the CANopen host side (python-can bus, canopen master, DSP-402 drive profiles, homing).

- ``bus.CanBusConfig``: interface/channel/bitrate, from FORKLIFT_CAN_* (default: virtual).
- ``master.DriveMaster``: start-up (NMT, boot-up, SDO configuration, DSP-402), cyclic PDO exchange,
  host heartbeat, EMCY and fault recovery.
- ``homing.home_steering``: the end-switch homing of the thesis' fig. 5.10.
- ``drivetrain.CanDriveTrain``: ``robot.drivetrain.DriveTrain`` over the master.
Nothing here knows whether the drives on the bus are real or simulated.
"""
