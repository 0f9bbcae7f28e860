"""Object dictionary of the Ott I-CAN AMI1060-01 controllers as this project uses them.

Why in code and here: the host needs the dictionary (like the EDS file shipped with a device)
to address entries by index with the right size and sign, and the simulated controllers are
built from the very same definition so the two sides cannot drift apart.

DS301 communication entries (0x1000..0x1A01) plus the DSP-402 and manufacturer entries of the
thesis' table 5.3. Assumed where the thesis is silent: 0x6078 current actual in mA, modes
1 (position: 0x607A is followed at once) and 3 (velocity: motor rpm set point 0x3300).
"""

from __future__ import annotations

from canopen import objectdictionary as odm
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable

# Entries
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
PREDEFINED_ERROR_FIELD = 0x1003
COB_ID_SYNC = 0x1005
CONSUMER_HEARTBEAT = 0x1016
PRODUCER_HEARTBEAT = 0x1017
IDENTITY = 0x1018
RPDO_COMM = 0x1400
RPDO_MAP = 0x1600
TPDO_COMM = 0x1800
TPDO_MAP = 0x1A00
MANUFACTURER_VELOCITY_SET = 0x3300
MANUFACTURER_VELOCITY_MEASURED = 0x3A04
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
MODES_OF_OPERATION = 0x6060
MODES_OF_OPERATION_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6063
CURRENT_ACTUAL = 0x6078
TARGET_POSITION = 0x607A
DIGITAL_INPUTS = 0x60FD

N_PDO = 2  # two RPDOs and two TPDOs per controller
ERROR_HISTORY = 8

MODE_POSITION = 1
MODE_VELOCITY = 3

# EMCY / error codes (DS301 / DSP-402)
EMCY_OVER_CURRENT = 0x2310
EMCY_HEARTBEAT = 0x8130
EMCY_FOLLOWING_ERROR = 0x8611
EMCY_GENERIC = 0x1000
EMCY_DESCRIPTIONS = {
    EMCY_OVER_CURRENT: "over-current",
    EMCY_HEARTBEAT: "host heartbeat lost",
    EMCY_FOLLOWING_ERROR: "following error",
    EMCY_GENERIC: "generic error",
}

# Error register (0x1001) bits
ERR_REG_GENERIC = 0x01
ERR_REG_CURRENT = 0x02
ERR_REG_COMMUNICATION = 0x10
ERR_REG_PROFILE = 0x20


def error_register_bits(code: int) -> int:
    """Error register value for an error code (generic bit always set when any error is active)."""
    bits = ERR_REG_GENERIC
    if code & 0xF000 == 0x2000:
        bits |= ERR_REG_CURRENT
    if code & 0xFF00 == 0x8100:
        bits |= ERR_REG_COMMUNICATION
    if code & 0xFF00 == 0x8600:
        bits |= ERR_REG_PROFILE
    return bits


def describe_error(code: int) -> str:
    return EMCY_DESCRIPTIONS.get(code, f"error 0x{code:04X}")


def _var(name: str, index: int, subindex: int, data_type: int, access: str = "rw",
         default: int | None = 0) -> ODVariable:
    v = ODVariable(name, index, subindex)
    v.data_type = data_type
    v.access_type = access
    v.default = default
    return v


def _record(od: ObjectDictionary, name: str, index: int,
            members: list[tuple[str, int, int, str, int]]) -> None:
    rec = ODRecord(name, index)
    for sub_name, sub, dtype, access, default in members:
        rec.add_member(_var(sub_name, index, sub, dtype, access, default))
    od.add_object(rec)


def _array(od: ObjectDictionary, name: str, index: int, n: int, dtype: int, access: str,
           count_access: str = "ro", count: int | None = None) -> None:
    arr = ODArray(name, index)
    n_entries = n if count is None else count
    arr.add_member(_var("Number of entries", index, 0, odm.UNSIGNED8, count_access, n_entries))
    for sub in range(1, n + 1):
        arr.add_member(_var(f"{name} {sub}", index, sub, dtype, access, 0))
    od.add_object(arr)


def build_drive_od(node_id: int) -> ObjectDictionary:
    """The controller's dictionary with the default (factory) PDO layout of ``default_pdo_layout``."""
    if not 1 <= node_id <= 127:
        raise ValueError(f"CANopen node id must be 1..127, got {node_id}")
    od = ObjectDictionary()
    od.node_id = node_id
    od.add_object(_var("Device type", DEVICE_TYPE, 0, odm.UNSIGNED32, "ro", 0x00020192))
    od.add_object(_var("Error register", ERROR_REGISTER, 0, odm.UNSIGNED8, "ro", 0))
    _array(od, "Pre-defined error field", PREDEFINED_ERROR_FIELD, ERROR_HISTORY, odm.UNSIGNED32, "ro",
           count_access="rw", count=0)
    od.add_object(_var("COB-ID SYNC", COB_ID_SYNC, 0, odm.UNSIGNED32, "rw", 0x80))
    _array(od, "Consumer heartbeat time", CONSUMER_HEARTBEAT, 1, odm.UNSIGNED32, "rw")
    od.add_object(_var("Producer heartbeat time", PRODUCER_HEARTBEAT, 0, odm.UNSIGNED16, "rw", 0))
    _record(od, "Identity", IDENTITY, [
        ("Number of entries", 0, odm.UNSIGNED8, "ro", 2),
        ("Vendor-ID", 1, odm.UNSIGNED32, "ro", 0x000000A1),
        ("Product code", 2, odm.UNSIGNED32, "ro", 1060),
    ])
    for i in range(N_PDO):
        for comm, mapping, kind, base in ((RPDO_COMM, RPDO_MAP, "RPDO", 0x200),
                                          (TPDO_COMM, TPDO_MAP, "TPDO", 0x180)):
            members = [
                ("Highest sub-index supported", 0, odm.UNSIGNED8, "ro", 5),
                ("COB-ID", 1, odm.UNSIGNED32, "rw", base + 0x100 * i + node_id),
                ("Transmission type", 2, odm.UNSIGNED8, "rw", 255),
                ("Inhibit time", 3, odm.UNSIGNED16, "rw", 0),
                ("Event timer", 5, odm.UNSIGNED16, "rw", 0),
            ]
            _record(od, f"{kind}{i + 1} communication parameter", comm + i, members)
            # A RECORD, not an ARRAY: hosts (canopen's PdoMap.save) walk its members, not sub 0.
            _record(od, f"{kind}{i + 1} mapping parameter", mapping + i,
                    [("Number of mapped objects", 0, odm.UNSIGNED8, "rw", 0)]
                    + [(f"Mapped object {k}", k, odm.UNSIGNED32, "rw", 0) for k in range(1, 5)])
    od.add_object(_var("Manufacturer velocity set point", MANUFACTURER_VELOCITY_SET, 0, odm.INTEGER32))
    od.add_object(_var("Manufacturer measured velocity", MANUFACTURER_VELOCITY_MEASURED, 0, odm.INTEGER32,
                       "ro"))
    od.add_object(_var("Error code", ERROR_CODE, 0, odm.UNSIGNED16, "ro"))
    od.add_object(_var("Controlword", CONTROLWORD, 0, odm.UNSIGNED16))
    od.add_object(_var("Statusword", STATUSWORD, 0, odm.UNSIGNED16, "ro"))
    od.add_object(_var("Modes of operation", MODES_OF_OPERATION, 0, odm.INTEGER8, "rw", MODE_POSITION))
    od.add_object(_var("Modes of operation display", MODES_OF_OPERATION_DISPLAY, 0, odm.INTEGER8, "ro",
                       MODE_POSITION))
    od.add_object(_var("Position actual value", POSITION_ACTUAL, 0, odm.INTEGER32, "ro"))
    od.add_object(_var("Current actual value", CURRENT_ACTUAL, 0, odm.INTEGER16, "ro"))
    od.add_object(_var("Target position", TARGET_POSITION, 0, odm.INTEGER32))
    od.add_object(_var("Digital inputs", DIGITAL_INPUTS, 0, odm.UNSIGNED32, "ro"))
    return od


def mapping_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping parameter value (index << 16 | subindex << 8 | length in bits)."""
    return index << 16 | subindex << 8 | bits


# The cyclic layout the host configures (by SDO, in pre-operational) and the simulated drives use:
# RPDO1: controlword + the mode's set point; TPDO1: statusword + the mode's actual value;
# steering RPDO2 carries the velocity set point for homing, TPDO2 the switches and the current.
PDO_LAYOUT: dict[str, dict[str, list[list[tuple[int, int, int]]]]] = {
    "traction": {
        "rpdo": [[(CONTROLWORD, 0, 16), (MANUFACTURER_VELOCITY_SET, 0, 32)]],
        "tpdo": [[(STATUSWORD, 0, 16), (MANUFACTURER_VELOCITY_MEASURED, 0, 32)],
                 [(CURRENT_ACTUAL, 0, 16), (ERROR_CODE, 0, 16)]],
    },
    "steering": {
        "rpdo": [[(CONTROLWORD, 0, 16), (TARGET_POSITION, 0, 32)], [(MANUFACTURER_VELOCITY_SET, 0, 32)]],
        "tpdo": [[(STATUSWORD, 0, 16), (POSITION_ACTUAL, 0, 32)],
                 [(DIGITAL_INPUTS, 0, 32), (CURRENT_ACTUAL, 0, 16)]],
    },
    "lift": {  # the current tells the load on the forks (robot.load), so it comes every cycle
        "rpdo": [[(CONTROLWORD, 0, 16), (TARGET_POSITION, 0, 32)]],
        "tpdo": [[(STATUSWORD, 0, 16), (POSITION_ACTUAL, 0, 32), (CURRENT_ACTUAL, 0, 16)]],
    },
}
