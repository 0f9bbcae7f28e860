"""The robot: drives, simulation, odometry, localization, planning and control.

Layering (bottom up): base modules in this package (geometry, params, grid, messages, footprint)
-> ``robot.can`` and ``robot.sim`` -> executive (kinematics, odometry) -> ``robot.nav`` ->
``robot.runtime``. ``robot`` never imports ``server``.
"""
