"""What differs between VDA 5050 3.0.0 and 2.0.0, the vehicle's settings, and the topic layout.

The two versions carry the same ideas under different names (``mobileRobotPosition`` and
``agvPosition``, ``powerSupply`` and ``batteryState``, ``CONNECTION_BROKEN`` and
``CONNECTIONBROKEN``, the 3.0 error types and the 2.0 ``validationError``/``orderError``/
``orderUpdateError``...). ``Dialect`` names them once per version so the rest of the package is
written once. Topics follow the standard's suggested levels
``interfaceName/majorVersion/manufacturer/serialNumber/topic`` (3.0's example
``vda5050/v3/KIT/0001/order``; 2.0 used ``uagv/v2/...``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any
from urllib.parse import unquote, urlsplit, urlunsplit

from robot.vda5050.schema import VERSIONS

SERIAL_RE = re.compile(r"^[A-Za-z0-9_.:\-]+$")  # the standard's permitted serial characters
DEFAULT_INTERFACE = {"3.0.0": "vda5050", "2.0.0": "uagv"}


@dataclass(frozen=True)
class VdaConfig:
    """The vehicle side's settings; picklable, handed to the robot process in ``RuntimeConfig``."""

    mqtt_url: str  # mqtt://[user:password@]host[:port] or mqtts://... (TLS)
    serial_number: str = "FL-1"
    manufacturer: str = "forklift-station"
    version: str = "3.0.0"  # or "2.0.0"
    interface_name: str = ""  # "": vda5050 for 3.0.0, uagv for 2.0.0
    map_id: str = ""  # "": the stem of the map file the robot runs on
    state_interval_s: float = 30.0  # longest gap between two state messages (the standard's 30 s)
    min_state_interval_s: float = 0.1  # shortest gap between two event-driven state messages
    visualization_interval_s: float = 0.1  # 10 Hz pose
    tls_ca_file: str = ""  # CA bundle for mqtts:// (""": the system's)
    tls_insecure: bool = False  # accept any broker certificate (testing only)
    keepalive_s: int = 15  # MQTT keep-alive: the broker declares the vehicle lost after 1.5x this

    def __post_init__(self) -> None:
        if self.version not in VERSIONS:
            raise ValueError(f"VDA 5050 version must be one of {VERSIONS}, got {self.version!r}")
        for name, value in (("serial_number", self.serial_number), ("manufacturer", self.manufacturer)):
            if not SERIAL_RE.match(value):
                raise ValueError(f"{name} {value!r} may only use A-Z a-z 0-9 _ . : - (VDA 5050 topic level)")
        if self.interface_name and not SERIAL_RE.match(self.interface_name):
            raise ValueError(f"interface_name {self.interface_name!r} may only use A-Z a-z 0-9 _ . : -")
        if not (self.state_interval_s > 0 and self.min_state_interval_s >= 0
                and self.visualization_interval_s > 0):
            raise ValueError("state and visualization intervals must be positive")
        parse_url(self.mqtt_url)  # ValueError naming what is wrong

    @property
    def dialect(self) -> Dialect:
        return DIALECTS[self.version]

    @property
    def topic_prefix(self) -> str:
        interface = self.interface_name or DEFAULT_INTERFACE[self.version]
        return f"{interface}/v{self.version.split('.')[0]}/{self.manufacturer}/{self.serial_number}"

    def topic(self, name: str) -> str:
        return f"{self.topic_prefix}/{name}"


def parse_url(url: str) -> dict[str, Any]:
    """host, port, username, password and tls of an MQTT URL; ``ValueError`` naming what is wrong."""
    u = urlsplit(url)
    if u.scheme not in ("mqtt", "mqtts", "tcp", "ssl"):
        raise ValueError(f"MQTT URL scheme must be mqtt or mqtts, got {url!r}")
    if not u.hostname:
        raise ValueError(f"MQTT URL has no host: {url!r}")
    tls = u.scheme in ("mqtts", "ssl")
    try:
        port = u.port or (8883 if tls else 1883)
    except ValueError as exc:
        raise ValueError(f"MQTT URL has a bad port: {url!r}") from exc
    return {"host": u.hostname, "port": port, "username": unquote(u.username) if u.username else None,
            "password": unquote(u.password) if u.password else None, "tls": tls}


def redact_url(url: str) -> str:
    """A URL with its password replaced by ``***`` (for logs)."""
    u = urlsplit(url)
    if u.password is None:
        return url
    netloc = f"{u.username}:***@{u.hostname}" + (f":{u.port}" if u.port else "")
    return urlunsplit((u.scheme, netloc, u.path, u.query, u.fragment))


@dataclass(frozen=True)
class Dialect:
    """The names one version of the standard uses for the same ideas."""

    version: str
    position: str  # the pose object in state and visualization
    position_ok: str  # its "localized" flag
    power: str  # the battery object
    charge: str  # its state of charge, percent
    estop_key: str  # safetyState's e-stop field
    connection_broken: str
    instant_states: str  # the state array that carries instant actions
    init_position: str  # the action that sets the pose
    levels: frozenset[str]  # the error levels the schema allows
    operating_modes: frozenset[str]
    # order rejection error types (6.1.4 in 3.0, 6.6.4 in 2.0)
    validation: str
    unsupported: str
    invalid_action: str
    outdated_update: str
    same_update: str  # "" : a resent update with other content is ignored (2.0)
    other_order: str
    start_out_of_range: str
    unknown_map: str
    update_after_cancel: str
    not_continuation: str
    no_order_to_cancel: str
    invalid_instant: str
    node_unreachable: str
    action_failed: str

    def level(self, level: str) -> str:
        """A 3.0 level in this version's vocabulary (2.0 knows only WARNING and FATAL)."""
        level = level.upper()
        if level in self.levels:
            return level
        return "FATAL" if level in ("CRITICAL", "FATAL") else "WARNING"

    @property
    def major(self) -> int:
        return int(self.version.split(".")[0])


DIALECTS = {
    "3.0.0": Dialect(
        version="3.0.0", position="mobileRobotPosition", position_ok="localized", power="powerSupply",
        charge="stateOfCharge", estop_key="activeEmergencyStop", connection_broken="CONNECTION_BROKEN",
        instant_states="instantActionStates", init_position="initializePosition",
        levels=frozenset({"WARNING", "URGENT", "CRITICAL", "FATAL"}),
        operating_modes=frozenset({"STARTUP", "AUTOMATIC", "SEMIAUTOMATIC", "INTERVENED", "MANUAL",
                                   "SERVICE", "TEACH_IN"}),
        validation="VALIDATION_FAILURE", unsupported="UNSUPPORTED_PARAMETER",
        invalid_action="INVALID_ORDER_ACTION", outdated_update="OUTDATED_ORDER_UPDATE",
        same_update="SAME_ORDER_UPDATE_ID", other_order="OTHER_ORDER_ACTIVE",
        start_out_of_range="START_NODE_OUT_OF_RANGE", unknown_map="UNKNOWN_MAP_ID",
        update_after_cancel="ORDER_UPDATE_FOLLOWING_CANCEL", not_continuation="VALIDATION_FAILURE",
        no_order_to_cancel="NO_ORDER_TO_CANCEL", invalid_instant="INVALID_INSTANT_ACTION",
        node_unreachable="NODE_UNREACHABLE", action_failed="ACTION_FAILED",
    ),
    "2.0.0": Dialect(
        version="2.0.0", position="agvPosition", position_ok="positionInitialized", power="batteryState",
        charge="batteryCharge", estop_key="eStop", connection_broken="CONNECTIONBROKEN",
        instant_states="actionStates", init_position="initPosition",
        levels=frozenset({"WARNING", "FATAL"}),
        operating_modes=frozenset({"AUTOMATIC", "SEMIAUTOMATIC", "MANUAL", "SERVICE", "TEACHIN"}),
        validation="validationError", unsupported="orderError", invalid_action="orderError",
        outdated_update="orderUpdateError", same_update="", other_order="orderError",
        start_out_of_range="orderError", unknown_map="orderError", update_after_cancel="orderUpdateError",
        not_continuation="orderUpdateError", no_order_to_cancel="noOrderToCancel",
        invalid_instant="instantActionError", node_unreachable="noRouteError", action_failed="actionError",
    ),
}

POSITION_ACTIONS = ("initializePosition", "initPosition")  # accepted in both versions


def timestamp(unix_s: float) -> str:
    """ISO 8601 UTC with milliseconds, as the header wants: 2017-04-15T11:40:03.123Z."""
    dt = datetime.fromtimestamp(unix_s, tz=UTC)
    return dt.strftime("%Y-%m-%dT%H:%M:%S.") + f"{dt.microsecond // 1000:03d}Z"
