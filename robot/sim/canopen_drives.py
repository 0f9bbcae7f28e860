"""The simulated Ott AMI1060 controllers: CANopen slaves on the virtual bus around the drive models.

Each controller is a ``canopen.LocalNode`` (its SDO server and object dictionary) plus what the
library does not do for a slave: NMT states enforced (no PDO outside OPERATIONAL, SDO only in
PRE-OPERATIONAL/OPERATIONAL, a STOPPED node answers NMT only and keeps its heartbeat), boot-up on
reset, PDOs by the mapping the host configured in 0x1400../0x1600../0x1800../0x1A00.., the
DSP-402 power state machine, EMCY with error register 0x1001 and history 0x1003 on faults, and a
heartbeat consumer (0x1016) that quick-stops the drive into FAULT when the host falls silent.

Determinism: the controllers never run on their own timer. Messages from the bus are taken off
the virtual bus' queue under one lock, by a receive thread while the clock stands still (SDO
configuration) and synchronously before every simulation step, so everything the host sent
before sleeping is seen before simulated time moves. Drive dynamics, heartbeats and event PDOs
advance with the clock: as a ``SteppedClock`` listener (fast, deterministic), or in a thread of
their own against a real-time clock.
"""

from __future__ import annotations

import contextlib
import math
import struct
import threading
from dataclasses import dataclass, field
from typing import Any

import can
import canopen
import numpy as np
from canopen.sdo import SdoAbortedError

from robot.can import od as odx
from robot.can.ds402 import (
    CW_FAULT_RESET,
    STATE_BITS,
    SW_FOLLOWING_ERROR,
    SW_INTERNAL_LIMIT,
    SW_REMOTE,
    SW_TARGET_REACHED,
    State,
    command_name,
)
from robot.params import DEFAULT_PARAMS, RobotParams
from robot.runtime.clock import Clock
from robot.sim.drives import LiftDriveModel, SteeringDriveModel, TractionDriveModel

NMT_INITIALISING = 0
NMT_STOPPED = 4
NMT_OPERATIONAL = 5
NMT_PRE_OPERATIONAL = 127

FOLLOWING_ERROR_TIME_S = 0.5  # pushing against the stop in position mode this long -> fault
DEFAULT_NODE_IDS = {"traction": 1, "steering": 2, "lift": 3}


@dataclass
class _Pdo:
    cob_id: int
    valid: bool
    trans_type: int
    event_timer_s: float
    entries: list[tuple[int, int, int]]
    sync_count: int = 0
    last_data: bytes | None = None
    last_sent_t: float = -math.inf


@dataclass
class FaultRecord:
    code: int
    t: float
    description: str = ""


class SimulatedController:
    """One Ott controller: a LocalNode around a drive model. Driven only by ``SimulatedDrives``."""

    def __init__(self, kind: str, node_id: int, model: Any, network: canopen.Network, clock: Clock,
                 params: RobotParams = DEFAULT_PARAMS) -> None:
        if kind not in ("traction", "steering", "lift"):
            raise ValueError(f"unknown drive kind {kind!r}")
        self.kind = kind
        self.model = model
        self.clock = clock
        self.params = params
        self.node = canopen.LocalNode(node_id, odx.build_drive_od(node_id))
        network.add_node(self.node)
        # This class dispatches messages itself; drop the library's own NMT/heartbeat handling.
        self.node._write_callbacks.remove(self.node.nmt.on_write)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.network = network
        self.faults: list[FaultRecord] = []
        self._state = State.NOT_READY_TO_SWITCH_ON
        self._nmt = NMT_INITIALISING
        self._last_cw = 0
        self._error_code = 0
        self._error_register = 0
        self._history: list[int] = []
        self._host_hb_last: float | None = None
        self._host_hb_tripped = False
        self._hb_next: float = math.inf
        self._push_time = 0.0
        self._pdo_dirty = True
        self._rpdos: dict[int, _Pdo] = {}
        self._tpdos: list[_Pdo] = []
        self.frames_dropped_by_nmt = 0

    @property
    def node_id(self) -> int:
        return self.node.id

    # --- NMT -----------------------------------------------------------------------------
    @property
    def nmt_state(self) -> int:
        return self._nmt

    def _set_nmt(self, state: int) -> None:
        self._nmt = state
        self.node.nmt._state = state  # keep the library's view in step

    def boot(self, reset_application: bool = True) -> None:
        """Power-on / NMT reset: restore defaults, send the boot-up message, enter PRE-OPERATIONAL."""
        self.node.data_store.clear()
        self._pdo_dirty = True
        self._host_hb_last = None
        self._host_hb_tripped = False
        self._hb_next = math.inf
        if reset_application:
            self._error_code = 0
            self._error_register = 0
            self._history.clear()
            self._state = State.SWITCH_ON_DISABLED
            self._apply_state()
            if isinstance(self.model, SteeringDriveModel):
                self.model.rezero_encoder()  # a relative encoder forgets its zero on a restart
                self.model.mode = "position"
                self.model.set_target_increments(0)
            elif isinstance(self.model, LiftDriveModel):
                self.model.set_target_increments(self.model.position_increments)
            else:
                self.model.set_velocity_rpm(0.0)
        self._set_nmt(NMT_INITIALISING)
        self.network.send_message(0x700 + self.node_id, bytes([0]))
        self._set_nmt(NMT_PRE_OPERATIONAL)

    def _on_nmt(self, data: bytes) -> None:
        if len(data) < 2:
            return
        cmd, target = data[0], data[1]
        if target not in (0, self.node_id):
            return
        if cmd == 0x01:
            self._set_nmt(NMT_OPERATIONAL)
        elif cmd == 0x02:
            self._set_nmt(NMT_STOPPED)
        elif cmd == 0x80:
            self._set_nmt(NMT_PRE_OPERATIONAL)
        elif cmd == 0x81:
            self.boot(reset_application=True)
        elif cmd == 0x82:
            self.boot(reset_application=False)

    # --- message dispatch (called with the group lock held) ------------------------------
    def on_message(self, can_id: int, data: bytes, is_remote: bool = False) -> None:
        now = self.clock.now()
        if can_id == 0:
            self._on_nmt(data)
            return
        if can_id == self._host_hb_cob and len(data) >= 1:
            if self._nmt != NMT_INITIALISING:
                self._host_hb_last = now
                self._host_hb_tripped = False
            return
        if can_id == 0x600 + self.node_id:
            if self._nmt in (NMT_PRE_OPERATIONAL, NMT_OPERATIONAL):
                self.node.sdo.on_request(can_id, data, now)
            else:
                self.frames_dropped_by_nmt += 1
            return
        if self._pdo_dirty:
            self._load_pdo_config()
        if can_id == self._sync_cob:
            if self._nmt == NMT_OPERATIONAL:
                self._on_sync(now)
            return
        pdo = self._rpdos.get(can_id)
        if pdo is not None:
            if self._nmt != NMT_OPERATIONAL:
                self.frames_dropped_by_nmt += 1
                return
            self._apply_rpdo(pdo, data)

    @property
    def _host_hb_cob(self) -> int:
        host_id = (self._u32(odx.CONSUMER_HEARTBEAT, 1) >> 16) & 0x7F
        return 0x700 + host_id if host_id else -1

    @property
    def _host_hb_timeout_s(self) -> float:
        return (self._u32(odx.CONSUMER_HEARTBEAT, 1) & 0xFFFF) / 1000.0

    @property
    def _sync_cob(self) -> int:
        return self._u32(odx.COB_ID_SYNC, 0) & 0x7FF

    def _u32(self, index: int, sub: int) -> int:
        obj = self.node._find_object(index, sub)
        return int(obj.decode_raw(self.node.get_data(index, sub)))

    # --- PDOs ----------------------------------------------------------------------------
    def _read_pdo(self, comm: int, mapping: int) -> _Pdo:
        cob = self._u32(comm, 1)
        n = self._u32(mapping, 0)
        entries = []
        for sub in range(1, n + 1):
            v = self._u32(mapping, sub)
            entries.append((v >> 16, (v >> 8) & 0xFF, v & 0xFF))
        return _Pdo(cob_id=cob & 0x7FF, valid=not cob & 0x80000000 and n > 0,
                    trans_type=self._u32(comm, 2), event_timer_s=self._u32(comm, 5) / 1000.0, entries=entries)

    def _load_pdo_config(self) -> None:
        self._rpdos = {}
        for i in range(odx.N_PDO):
            p = self._read_pdo(odx.RPDO_COMM + i, odx.RPDO_MAP + i)
            if p.valid:
                self._rpdos[p.cob_id] = p
        old = {p.cob_id: p for p in self._tpdos}
        self._tpdos = []
        for i in range(odx.N_PDO):
            p = self._read_pdo(odx.TPDO_COMM + i, odx.TPDO_MAP + i)
            if p.valid:
                prev = old.get(p.cob_id)
                if prev is not None:
                    p.last_data, p.last_sent_t = prev.last_data, prev.last_sent_t
                self._tpdos.append(p)
        self._pdo_dirty = False

    def _apply_rpdo(self, pdo: _Pdo, data: bytes) -> None:
        offset = 0
        for index, sub, bits in pdo.entries:
            n = bits // 8
            chunk = bytes(data[offset:offset + n])
            offset += n
            if len(chunk) < n:
                return  # a short frame is ignored as a whole would be by the controller
            with contextlib.suppress(SdoAbortedError):
                self.node.set_data(index, sub, chunk)

    def _tpdo_data(self, pdo: _Pdo) -> bytes:
        out = b""
        for index, sub, _bits in pdo.entries:
            out += self.node.get_data(index, sub)
        return out

    def _send_tpdo(self, pdo: _Pdo, now: float) -> None:
        data = self._tpdo_data(pdo)
        self.network.send_message(pdo.cob_id, data)
        pdo.last_data = data
        pdo.last_sent_t = now

    def _on_sync(self, now: float) -> None:
        for pdo in self._tpdos:
            if 1 <= pdo.trans_type <= 240:
                pdo.sync_count += 1
                if pdo.sync_count >= pdo.trans_type:
                    pdo.sync_count = 0
                    self._send_tpdo(pdo, now)
            elif pdo.trans_type == 0 and self._tpdo_data(pdo) != pdo.last_data:
                self._send_tpdo(pdo, now)

    def _event_pdos(self, now: float) -> None:
        for pdo in self._tpdos:
            if pdo.trans_type < 254:
                continue
            timer_due = pdo.event_timer_s > 0 and now - pdo.last_sent_t >= pdo.event_timer_s - 1e-9
            if timer_due or self._tpdo_data(pdo) != pdo.last_data:
                self._send_tpdo(pdo, now)

    # --- object dictionary callbacks -----------------------------------------------------
    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        m = self.model
        if index == odx.STATUSWORD:
            return self.statusword
        if index == odx.POSITION_ACTUAL:
            return m.position_increments if hasattr(m, "position_increments") else 0
        if index == odx.MANUFACTURER_VELOCITY_MEASURED:
            if isinstance(m, TractionDriveModel):
                return int(m.measured_rpm)
            if isinstance(m, SteeringDriveModel):
                return round(m.rate_rad_s_true * self.params.steering_increments_per_rad * 60.0
                             / self.params.steering_increments_per_motor_rev)
            return 0
        if index == odx.DIGITAL_INPUTS:
            return m.digital_inputs if isinstance(m, (SteeringDriveModel, LiftDriveModel)) else 0
        if index == odx.CURRENT_ACTUAL:
            return round(m.current_a * 1000.0)
        if index == odx.MODES_OF_OPERATION_DISPLAY:
            return self._mode_number
        if index == odx.ERROR_REGISTER:
            return self._error_register
        if index == odx.ERROR_CODE:
            return self._error_code
        if index == odx.PREDEFINED_ERROR_FIELD:
            if subindex == 0:
                return len(self._history)
            return self._history[subindex - 1] if subindex <= len(self._history) else 0
        return None

    @property
    def _mode_number(self) -> int:
        if isinstance(self.model, TractionDriveModel):
            return odx.MODE_VELOCITY
        if isinstance(self.model, SteeringDriveModel):
            return odx.MODE_VELOCITY if self.model.mode == "velocity" else odx.MODE_POSITION
        return odx.MODE_POSITION

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        value = od.decode_raw(data)
        if index == odx.CONTROLWORD:
            self._on_controlword(int(value))
        elif index == odx.MODES_OF_OPERATION:
            self._on_mode(int(value))
        elif index == odx.MANUFACTURER_VELOCITY_SET:
            if isinstance(self.model, (TractionDriveModel, SteeringDriveModel)):
                self.model.set_velocity_rpm(float(value))
        elif index == odx.TARGET_POSITION:
            if isinstance(self.model, (SteeringDriveModel, LiftDriveModel)):
                self.model.set_target_increments(int(value))
        elif index == odx.PREDEFINED_ERROR_FIELD:
            if subindex != 0 or value != 0:
                raise SdoAbortedError(0x06090030)  # only "write 0 to clear" is allowed
            self._history.clear()
        elif index == odx.PRODUCER_HEARTBEAT:
            period = int(value) / 1000.0
            self._hb_next = self.clock.now() + period if period > 0 else math.inf
        elif index == odx.CONSUMER_HEARTBEAT:
            self._host_hb_last = None
            self._host_hb_tripped = False
        elif 0x1400 <= index <= 0x1BFF:
            self._pdo_dirty = True

    def _on_mode(self, mode: int) -> None:
        m = self.model
        allowed = {"traction": (odx.MODE_VELOCITY,), "steering": (odx.MODE_POSITION, odx.MODE_VELOCITY),
                   "lift": (odx.MODE_POSITION,)}[self.kind]
        if mode not in allowed:
            raise SdoAbortedError(0x06090030)  # value range of parameter exceeded
        if isinstance(m, SteeringDriveModel):
            new = "velocity" if mode == odx.MODE_VELOCITY else "position"
            if new != m.mode:
                m.set_velocity_rpm(0.0)
                m.set_target_increments(m.position_increments)  # no jump on the switch-over
                m.mode = new

    # --- DSP-402 -------------------------------------------------------------------------
    @property
    def state(self) -> State:
        return self._state

    @property
    def statusword(self) -> int:
        sw = STATE_BITS[self._state] | SW_REMOTE
        if self._state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
                           State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            sw |= 1 << 4  # voltage enabled
        m = self.model
        if m.current_a >= 0.95 * self.params.max_motor_current_a:
            sw |= SW_INTERNAL_LIMIT
        if self._target_reached():
            sw |= SW_TARGET_REACHED
        if self._error_code == odx.EMCY_FOLLOWING_ERROR:
            sw |= SW_FOLLOWING_ERROR
        return sw

    def _target_reached(self) -> bool:
        m = self.model
        if isinstance(m, TractionDriveModel):
            return abs(m.motor_rpm_true - m.set_point_rpm) < 5.0
        if isinstance(m, SteeringDriveModel) and m.mode == "velocity":
            return False
        return abs(m.position_increments - m.target_increments) <= 10

    def _apply_state(self) -> None:
        m = self.model
        if self._state == State.OPERATION_ENABLED:
            m.enabled = True
        elif self._state in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            m.quick_stop()
        else:
            m.enabled = False

    def _on_controlword(self, cw: int) -> None:
        rising_reset = bool(cw & CW_FAULT_RESET) and not self._last_cw & CW_FAULT_RESET
        self._last_cw = cw
        cmd = command_name(cw)
        s = self._state
        new = s
        if s == State.FAULT:
            if rising_reset:
                new = State.SWITCH_ON_DISABLED
                self._error_code = 0
                self._error_register = 0
                if self._nmt in (NMT_PRE_OPERATIONAL, NMT_OPERATIONAL):
                    self.node.emcy.reset()
        elif s == State.FAULT_REACTION_ACTIVE:
            pass
        elif cmd == "disable voltage":
            new = State.SWITCH_ON_DISABLED
        elif cmd == "quick stop":
            new = State.QUICK_STOP_ACTIVE if s in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE) \
                else State.SWITCH_ON_DISABLED
        elif cmd == "shutdown":
            if s in (State.SWITCH_ON_DISABLED, State.SWITCHED_ON, State.OPERATION_ENABLED):
                new = State.READY_TO_SWITCH_ON
        elif cmd == "switch on":
            if s == State.READY_TO_SWITCH_ON:
                new = State.SWITCHED_ON
            elif s == State.OPERATION_ENABLED:
                new = State.SWITCHED_ON  # disable operation
        elif cmd == "enable operation" and s in (State.SWITCHED_ON, State.QUICK_STOP_ACTIVE):
            new = State.OPERATION_ENABLED
        if new != s:
            if new == State.OPERATION_ENABLED:
                self._push_time = 0.0
                if isinstance(self.model, TractionDriveModel):
                    self.model.set_velocity_rpm(0.0)
            self._state = new
            self._apply_state()

    def raise_fault(self, code: int) -> None:
        """Enter FAULT REACTION (quick-stop ramp, then FAULT), log it in 0x1003/0x1001, send an EMCY."""
        now = self.clock.now()
        self._error_code = code
        self._error_register = odx.error_register_bits(code)
        self._history.insert(0, code)
        del self._history[odx.ERROR_HISTORY:]
        self.faults.append(FaultRecord(code, now, odx.describe_error(code)))
        if self._state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            self._state = State.FAULT_REACTION_ACTIVE
            self._apply_state()
        if self._nmt in (NMT_PRE_OPERATIONAL, NMT_OPERATIONAL):
            stamp_ms = struct.pack("<I", int(now * 1000) & 0xFFFFFFFF)
            self.node.emcy.send(code, self._error_register, stamp_ms)

    # --- time ----------------------------------------------------------------------------
    def step(self, t: float, dt: float, step_model: bool = True) -> None:
        m = self.model
        if step_model:
            m.step(dt)
        now = t + dt
        if self._state == State.FAULT_REACTION_ACTIVE:
            still = abs(m.motor_rpm_true) < 1.0 if isinstance(m, TractionDriveModel) else True
            if still:
                self._state = State.FAULT
                self._apply_state()
        if (isinstance(m, SteeringDriveModel) and self._state == State.OPERATION_ENABLED
                and m.mode == "position" and m.current_a >= self.params.max_motor_current_a):
            self._push_time += dt
            if self._push_time >= FOLLOWING_ERROR_TIME_S:
                self.raise_fault(odx.EMCY_FOLLOWING_ERROR)
        else:
            self._push_time = 0.0
        timeout = self._host_hb_timeout_s
        if (timeout > 0 and self._host_hb_last is not None and not self._host_hb_tripped
                and now - self._host_hb_last > timeout):
            self._host_hb_tripped = True
            self.raise_fault(odx.EMCY_HEARTBEAT)
        if now >= self._hb_next:
            period = self._u32(odx.PRODUCER_HEARTBEAT, 0) / 1000.0
            self.network.send_message(0x700 + self.node_id, bytes([self._nmt]))
            self._hb_next = self._hb_next + period if period > 0 else math.inf
            if self._hb_next <= now:
                self._hb_next = now + period
        if self._nmt == NMT_OPERATIONAL:
            if self._pdo_dirty:
                self._load_pdo_config()
            self._event_pdos(now)


@dataclass
class SimulatedDrives:
    """The three simulated controllers on one virtual bus channel, stepped from a clock.

    Create with ``start_simulated_drives``. ``traction``/``steering``/``lift`` are the drive
    models (ground truth for the physics: ``steering.angle_rad_true``, ``traction.wheel_speed_mps_true``);
    ``controllers`` maps kind -> ``SimulatedController``.
    """

    bus: can.BusABC
    network: canopen.Network
    clock: Clock
    traction: TractionDriveModel
    steering: SteeringDriveModel
    lift: LiftDriveModel
    controllers: dict[str, SimulatedController] = field(default_factory=dict)
    lock: threading.RLock = field(default_factory=threading.RLock)
    step_period_s: float = 0.005
    step_models: bool = True  # False: someone else (the forklift simulator) steps the drive models
    _running: bool = True
    _threads: list[threading.Thread] = field(default_factory=list)
    _last_t: float | None = None

    def __post_init__(self) -> None:
        self._queue = getattr(self.bus, "queue", None)

    # dispatch -----------------------------------------------------------------------------
    def _dispatch(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            return
        data = bytes(msg.data)
        for c in self.controllers.values():
            c.on_message(msg.arbitration_id, data, msg.is_remote_frame)

    def drain(self) -> int:
        """Process every frame already on the bus (caller may or may not hold the lock)."""
        n = 0
        with self.lock:
            while True:
                msg = self.bus.recv(timeout=0)
                if msg is None:
                    return n
                self._dispatch(msg)
                n += 1

    def _rx_loop(self) -> None:
        q = self._queue
        while self._running:
            if q is not None:
                with q.not_empty:
                    if not len(q.queue):
                        q.not_empty.wait(0.05)
                if len(q.queue):
                    self.drain()
            else:
                msg = self.bus.recv(timeout=0.05)
                if msg is not None:
                    with self.lock:
                        self._dispatch(msg)

    # time -----------------------------------------------------------------------------------
    def step(self, t: float, dt: float) -> None:
        """Advance all controllers by ``dt`` from time ``t`` (messages on the bus are taken first)."""
        with self.lock:
            if not self._running:
                return
            self.drain()
            for c in self.controllers.values():
                c.step(t, dt, self.step_models)

    def _take_messages(self, _t: float, _dt: float) -> None:
        """Stepped-clock listener ahead of the models' owner: what the host sent acts from this step on."""
        with self.lock:
            if self._running:
                self.drain()

    def _step_loop(self) -> None:
        while self._running:
            now = self.clock.now()
            if self._last_t is not None and now > self._last_t:
                self.step(self._last_t, now - self._last_t)
            self._last_t = now
            self.clock.sleep(self.step_period_s)

    def inject_fault(self, kind: str, code: int = odx.EMCY_OVER_CURRENT) -> None:
        """Raise a drive fault (test hook): FAULT REACTION, EMCY, 0x1001/0x1003 updated."""
        if kind not in self.controllers:
            raise ValueError(f"no simulated drive {kind!r}; have {sorted(self.controllers)}")
        with self.lock:
            self.controllers[kind].raise_fault(code)

    def power_on(self) -> None:
        with self.lock:
            for c in self.controllers.values():
                c.boot(reset_application=True)

    def stop(self) -> None:
        """Stop the threads and leave the bus."""
        self._running = False
        for th in self._threads:
            if th is not threading.current_thread():
                th.join(timeout=2.0)
        self.bus.shutdown()

    def __enter__(self) -> SimulatedDrives:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_simulated_drives(channel: str, clock: Clock, start_angle_rad: float = 0.0,
                           params: RobotParams = DEFAULT_PARAMS, seed: int = 0,
                           node_ids: dict[str, int] | None = None,
                           start_height_m: float = 0.0, step_period_s: float = 0.005) -> SimulatedDrives:
    """Power up traction, steering and lift controllers on virtual bus ``channel``.

    ``start_angle_rad`` is the steering wheel's true angle at power-up (its encoder counts 0
    there, so the host must home). With a clock that has ``add_listener`` (``SteppedClock``) the
    drives step whenever the clock is slept; otherwise a thread steps them every
    ``step_period_s`` of clock time. Each drive sends its boot-up message and waits in
    PRE-OPERATIONAL for the host.
    """
    rng = np.random.default_rng(seed)
    traction = TractionDriveModel(params, np.random.default_rng(rng.integers(2**32)))
    steering = SteeringDriveModel(params, np.random.default_rng(rng.integers(2**32)), start_angle_rad)
    lift = LiftDriveModel(params, np.random.default_rng(rng.integers(2**32)), start_height_m)
    return attach_simulated_drives(channel, clock, traction, steering, lift, params, step_models=True,
                                   node_ids=node_ids, step_period_s=step_period_s)


def attach_simulated_drives(channel: str, clock: Clock, traction: TractionDriveModel,
                            steering: SteeringDriveModel, lift: LiftDriveModel,
                            params: RobotParams = DEFAULT_PARAMS, step_models: bool = False,
                            node_ids: dict[str, int] | None = None,
                            step_period_s: float = 0.005) -> SimulatedDrives:
    """CANopen controllers around drive models that already exist (e.g. a ForkliftSimulator's).

    With ``step_models=False`` the owner of the models steps their dynamics; the controllers
    only run their protocol (heartbeats, fault reactions, event PDOs) on the clock.
    """
    ids = {**DEFAULT_NODE_IDS, **(node_ids or {})}
    bus = can.Bus(interface="virtual", channel=channel)
    network = canopen.Network(bus)
    sim = SimulatedDrives(bus, network, clock, traction, steering, lift, step_period_s=step_period_s,
                          step_models=step_models)
    for kind, model in (("traction", traction), ("steering", steering), ("lift", lift)):
        sim.controllers[kind] = SimulatedController(kind, ids[kind], model, network, clock, params)
    rx = threading.Thread(target=sim._rx_loop, name=f"sim-drives-rx-{channel}", daemon=True)
    sim._threads.append(rx)
    rx.start()
    sim.power_on()
    add_listener = getattr(clock, "add_listener", None)
    if add_listener is not None:
        if not step_models:
            # The models' owner (the forklift simulator) is an earlier listener and steps them
            # first: take the host's frames (set points) off the bus before it does, or whether a
            # set point sent just before the clock moved acts in this step or the next would
            # depend on how soon this host ran the receive thread.
            add_listener(sim._take_messages, first=True)
        add_listener(sim.step)
    else:
        th = threading.Thread(target=sim._step_loop, name=f"sim-drives-step-{channel}", daemon=True)
        sim._threads.append(th)
        th.start()
    return sim


def start_simulated_can_drivetrain(channel: str, clock: Clock, start_angle_rad: float = 0.0,
                                   params: RobotParams = DEFAULT_PARAMS, seed: int = 0, home: bool = True,
                                   background: bool | None = None, config: Any = None,
                                   ) -> tuple[Any, SimulatedDrives]:
    """Simulated drives plus a started (and homed) ``CanDriveTrain`` on one virtual channel.

    Returns ``(drivetrain, sim)``; close both with ``drivetrain.close(); sim.stop()``. The host
    heartbeat runs in a thread when ``background`` (default: when the clock cannot be stepped,
    i.e. real time); with a ``SteppedClock`` it is served by every drive-train call.
    """
    from robot.can.bus import CanBusConfig
    from robot.can.drivetrain import CanDriveTrain
    from robot.can.master import DriveMaster, MasterConfig

    if background is None:
        background = getattr(clock, "add_listener", None) is None
    cfg = config or MasterConfig(bus=CanBusConfig(channel=channel))
    if cfg.bus.channel != channel or not cfg.bus.is_virtual:
        raise ValueError("the master's bus must be the virtual channel the simulated drives are on")
    sim = start_simulated_drives(channel, clock, start_angle_rad, params, seed)
    master = DriveMaster(cfg, clock, params, background=background)
    try:
        master.start()
        dt = CanDriveTrain(master)
        if home:
            dt.home()
    except Exception:
        master.close()
        sim.stop()
        raise
    return dt, sim


def attach_can_drivetrain(simulator: Any, clock: Clock, channel: str = "forklift", home: bool = True,
                          background: bool | None = None, config: Any = None,
                          host_params: RobotParams | None = None) -> tuple[Any, SimulatedDrives]:
    """The CANopen backend for a simulator that owns (and steps) its drive models.

    ``simulator`` needs ``traction``, ``steering``, ``lift`` (``robot.sim.drives`` models) and
    ``params``, like ``robot.sim.simulator.ForkliftSimulator``. The controllers are put on the
    virtual ``channel`` around those very models, a ``DriveMaster`` is started on it (background
    heartbeat when ``background``, default: when the clock cannot be stepped; on a stepped clock
    that heartbeat is a clock listener, in simulated time) and, if ``home``,
    the steering is homed. ``host_params``: what the host is configured with (default: the
    simulator's true figures; e.g. a wrong wheel radius for the thesis' wall test). Returns
    ``(CanDriveTrain, SimulatedDrives)``; close with ``drivetrain.close(); drives.stop()``.
    In real time the simulator must already be stepping (``run_realtime``) before homing, and
    any numba JIT warm-up must be done first: a stall longer than the heartbeat timeout makes
    the drives fault, exactly as a real host stall would.
    """
    from robot.can.bus import CanBusConfig
    from robot.can.drivetrain import CanDriveTrain
    from robot.can.master import DriveMaster, MasterConfig

    if background is None:
        background = getattr(clock, "add_listener", None) is None
    cfg = config or MasterConfig(bus=CanBusConfig(channel=channel))
    if cfg.bus.channel != channel or not cfg.bus.is_virtual:
        raise ValueError("the master's bus must be the virtual channel the simulated drives are on")
    drives = attach_simulated_drives(channel, clock, simulator.traction, simulator.steering, simulator.lift,
                                     simulator.params, step_models=False)
    master = DriveMaster(cfg, clock, host_params or simulator.params, background=background)
    try:
        master.start()
        dt = CanDriveTrain(master)
        if home:
            dt.home()
    except Exception:
        master.close()
        drives.stop()
        raise
    return dt, drives
