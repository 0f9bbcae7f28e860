"""VDA 5050 (3.0.0 and 2.0.0) for the forklift: the vehicle side of the fleet interface over MQTT.

``schema`` loads the standard's official JSON schemas; ``protocol`` holds what differs between the
versions and the topic layout; ``messages`` builds state, visualization, connection and factsheet
messages as plain dicts from a ``RobotState``; ``order`` is the order book (accept, reject, stitch,
track the base, choose the next node); ``actions`` runs instant and node actions; ``vehicle``
ties them together into commands for the stack and messages to publish; ``link`` is the MQTT
transport (paho-mqtt) that the robot process runs when an MQTT URL is configured. Everything but
``link`` is pure: no threads, no I/O, time passed in.
"""
