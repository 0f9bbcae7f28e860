"""Host-side drive profiles: one object per Ott controller, SI units in, drive units out.

``TractionDrive`` runs velocity mode (manufacturer set point 0x3300 / measured 0x3A04, motor rpm
through the 46:1 gearbox and the wheel), ``SteeringDrive`` position mode (0x607A / 0x6063 in
encoder increments about the homed zero; velocity mode for homing), ``LiftDrive`` position mode
(metres <-> increments). Each keeps the controlword and set point it sends in its RPDOs and the
statusword and actual values its TPDOs bring back; configuration goes by SDO.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import canopen

from robot.can import od as odx
from robot.can.ds402 import CW_ENABLE_OPERATION, SW_INTERNAL_LIMIT, SW_TARGET_REACHED, State, decode_state
from robot.can.units import DriveUnits
from robot.params import DEFAULT_PARAMS, RobotParams


@dataclass
class DriveFaultReport:
    """A fault seen on one drive: what it was, and whether recovery brought the drive back."""

    drive: str
    code: int
    description: str
    error_register: int = 0
    history: list[int] = field(default_factory=list)
    recovered: bool = False
    reinitialised: bool = False

    def __str__(self) -> str:
        return f"{self.drive}: {self.description} (0x{self.code:04X})"


class Drive:
    kind = "drive"
    default_mode = odx.MODE_POSITION

    def __init__(self, node: canopen.RemoteNode, params: RobotParams = DEFAULT_PARAMS) -> None:
        self.node = node
        self.params = params
        self.controlword = 0
        self.statusword = 0
        self.mode = self.default_mode
        self.tpdo_count = 0
        self._rpdo_vars: list[dict[int, canopen.pdo.PdoVariable]] = []
        self._tpdo_vars: list[dict[int, canopen.pdo.PdoVariable]] = []
        for i in range(odx.N_PDO):  # registered first, so values are stored before anyone is woken
            node.tpdo.map[i + 1].add_callback(self._on_tpdo)

    @property
    def node_id(self) -> int:
        return self.node.id

    @property
    def state(self) -> State:
        return decode_state(self.statusword)

    @property
    def enabled(self) -> bool:
        return self.state == State.OPERATION_ENABLED

    @property
    def target_reached(self) -> bool:
        return bool(self.statusword & SW_TARGET_REACHED)

    @property
    def internal_limit(self) -> bool:
        return bool(self.statusword & SW_INTERNAL_LIMIT)

    # --- configuration (SDO, pre-operational) ------------------------------------------
    def configure_pdos(self, layout: dict[str, list[list[tuple[int, int, int]]]], sync_type: int = 1) -> None:
        """Write the PDO mapping by SDO: RPDOs asynchronous (applied on arrival), TPDOs on every SYNC."""
        self._rpdo_vars = []
        self._tpdo_vars = []
        for kind, maps, store, base in (("rpdo", self.node.rpdo, self._rpdo_vars, 0x200),
                                        ("tpdo", self.node.tpdo, self._tpdo_vars, 0x180)):
            entries_per_pdo = layout.get(kind, [])
            for i in range(odx.N_PDO):
                pdo = maps.map[i + 1]
                pdo.clear()
                pdo.cob_id = base + 0x100 * i + self.node_id
                if i < len(entries_per_pdo):
                    vars_ = {}
                    for index, sub, bits in entries_per_pdo[i]:
                        vars_[index] = pdo.add_variable(index, sub, bits)
                    store.append(vars_)
                    pdo.enabled = True
                    pdo.trans_type = 255 if kind == "rpdo" else sync_type
                else:
                    pdo.enabled = False
                    pdo.trans_type = 255
                pdo.save()

    def _on_tpdo(self, pdo: canopen.pdo.PdoMap) -> None:
        i = pdo.cob_id // 0x100 - 1
        if not 0 <= i < len(self._tpdo_vars):
            return
        vars_ = self._tpdo_vars[i]
        for index, var in vars_.items():
            self.on_tpdo_value(index, int(var.raw))
        self.tpdo_count += 1

    @property
    def tpdo_per_cycle(self) -> int:
        return len(self._tpdo_vars)

    def on_tpdo_value(self, index: int, value: int) -> None:
        if index == odx.STATUSWORD:
            self.statusword = value

    def set_mode(self, mode: int) -> None:
        """Modes of operation by SDO; the drive confirms in 0x6061."""
        self.node.sdo[odx.MODES_OF_OPERATION].raw = mode
        shown = self.node.sdo[odx.MODES_OF_OPERATION_DISPLAY].raw
        if shown != mode:
            raise RuntimeError(f"{self.kind}: drive shows mode {shown} after setting {mode}")
        self.mode = mode

    def read_statusword(self) -> int:
        self.statusword = int(self.node.sdo[odx.STATUSWORD].raw)
        return self.statusword

    def write_controlword(self, cw: int) -> None:
        self.controlword = cw
        self.node.sdo[odx.CONTROLWORD].raw = cw

    # --- cyclic (PDO) -----------------------------------------------------------------
    def rpdo_values(self) -> list[dict[int, int]]:
        """Values for each configured RPDO, by OD index."""
        return [{odx.CONTROLWORD: self.controlword}]

    def send_rpdos(self) -> None:
        for i, values in enumerate(self.rpdo_values()):
            if i >= len(self._rpdo_vars):
                break
            vars_ = self._rpdo_vars[i]
            for index, var in vars_.items():
                if index in values:
                    var.raw = int(values[index])
            self.node.rpdo.map[i + 1].transmit()


class TractionDrive(Drive):
    kind = "traction"
    default_mode = odx.MODE_VELOCITY

    def __init__(self, node: canopen.RemoteNode, params: RobotParams = DEFAULT_PARAMS) -> None:
        super().__init__(node, params)
        self.units = DriveUnits(params)
        self.set_rpm = 0
        self.measured_rpm = 0
        self.current_a = 0.0
        self.error_code = 0

    def set_speed_mps(self, speed_mps: float) -> None:
        self.set_rpm = round(self.units.speed_to_rpm(speed_mps))

    @property
    def speed_mps(self) -> float:
        return self.units.rpm_to_speed(self.measured_rpm)

    def rpdo_values(self) -> list[dict[int, int]]:
        return [{odx.CONTROLWORD: self.controlword, odx.MANUFACTURER_VELOCITY_SET: self.set_rpm}]

    def on_tpdo_value(self, index: int, value: int) -> None:
        super().on_tpdo_value(index, value)
        if index == odx.MANUFACTURER_VELOCITY_MEASURED:
            self.measured_rpm = value
        elif index == odx.CURRENT_ACTUAL:
            self.current_a = value / 1000.0
        elif index == odx.ERROR_CODE:
            self.error_code = value


class SteeringDrive(Drive):
    kind = "steering"
    default_mode = odx.MODE_POSITION

    def __init__(self, node: canopen.RemoteNode, params: RobotParams = DEFAULT_PARAMS) -> None:
        super().__init__(node, params)
        self.units = DriveUnits(params)
        self.homed = False
        self.target_increments = 0
        self.velocity_rpm = 0
        self.position_increments = 0
        self.digital_inputs = 0
        self.current_a = 0.0

    def set_homing_result(self, offset_increments: int, increments_per_rad: float) -> None:
        self.units = DriveUnits(self.params, int(offset_increments), float(increments_per_rad))
        self.homed = True

    def set_angle_rad(self, angle_rad: float) -> None:
        self.target_increments = self.units.angle_to_increments(angle_rad)

    @property
    def angle_rad(self) -> float:
        return self.units.increments_to_angle(self.position_increments)

    def set_velocity_rpm(self, rpm: float) -> None:
        self.velocity_rpm = round(rpm)

    def rpdo_values(self) -> list[dict[int, int]]:
        return [{odx.CONTROLWORD: self.controlword, odx.TARGET_POSITION: self.target_increments},
                {odx.MANUFACTURER_VELOCITY_SET: self.velocity_rpm}]

    def on_tpdo_value(self, index: int, value: int) -> None:
        super().on_tpdo_value(index, value)
        if index == odx.POSITION_ACTUAL:
            self.position_increments = value
        elif index == odx.DIGITAL_INPUTS:
            self.digital_inputs = value
        elif index == odx.CURRENT_ACTUAL:
            self.current_a = value / 1000.0


class LiftDrive(Drive):
    """The lift in position mode. Its motor current (0x6078, in every TPDO1) is the load sensor:
    it rises with the weight on the forks (``robot.load.LoadDetector`` judges it)."""

    kind = "lift"
    default_mode = odx.MODE_POSITION

    def __init__(self, node: canopen.RemoteNode, params: RobotParams = DEFAULT_PARAMS) -> None:
        super().__init__(node, params)
        self.units = DriveUnits(params)
        self.target_increments = 0
        self.position_increments = 0
        self.current_a = 0.0
        self.homed = False
        self.offset_increments = 0  # encoder reading at the stroke's bottom, found by homing

    def set_homing_result(self, offset_increments: int) -> None:
        self.offset_increments = int(offset_increments)
        self.homed = True

    def read_digital_inputs(self) -> int:
        """0x60FD by SDO (bit 0: the lower end switch); only homing needs it."""
        return int(self.node.sdo[odx.DIGITAL_INPUTS].raw)

    def set_height_m(self, height_m: float) -> None:
        self.target_increments = self.units.height_to_increments(height_m) + self.offset_increments

    @property
    def height_m(self) -> float:
        return self.units.increments_to_height(self.position_increments - self.offset_increments)

    def rpdo_values(self) -> list[dict[int, int]]:
        return [{odx.CONTROLWORD: self.controlword, odx.TARGET_POSITION: self.target_increments}]

    def on_tpdo_value(self, index: int, value: int) -> None:
        super().on_tpdo_value(index, value)
        if index == odx.POSITION_ACTUAL:
            self.position_increments = value
        elif index == odx.CURRENT_ACTUAL:
            self.current_a = value / 1000.0


DRIVE_CLASSES: dict[str, type[Drive]] = {
    "traction": TractionDrive, "steering": SteeringDrive, "lift": LiftDrive,
}
ENABLED_CONTROLWORD = CW_ENABLE_OPERATION
