"""The CANopen master: start-up, cyclic PDO exchange, host heartbeat, EMCY and fault recovery.

Start-up follows the thesis (sec. 5.2.1): an NMT broadcast (reset node), waiting for every
drive's boot-up, then configuration by SDO in PRE-OPERATIONAL (heartbeats, PDO mapping, modes of
operation), NMT start, and the DSP-402 state machine walked to Operation Enabled. Beyond the
thesis, set points and feedback then travel in PDOs: one ``exchange()`` sends every drive's RPDOs
and a SYNC and waits for the TPDOs the SYNC triggers, so a control cycle always sees feedback
produced after its own set points. The master produces the host heartbeat the drives consume
(they quick-stop into FAULT when it stops), listens for EMCY, and ``recover()`` reads the error
(0x603F, 0x1001, 0x1003), resets the fault, re-initialises a drive that does not come back, and
reports what happened.

Time: heartbeats are due in ``clock`` time. With ``background=True`` they are kept going
independently of the control loop: by a thread in real time, or, on a stepped (simulated)
clock, as a listener of that clock, i.e. every 40 ms of simulated time whatever the loop does,
as the robot's thread would (a stalled host stalls that clock too, so the simulated drives
never see a stall as heartbeat loss). Without ``background`` every ``exchange``/``sleep`` call
services them, so a host that stops calling (a hung control loop) really does fall silent.
The waits for an answer (boot-up, SDO, a SYNC's TPDOs) are in wall time, as on the bus.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from dataclasses import dataclass, field

import canopen
from canopen.emcy import EmcyError
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from robot.can import od as odx
from robot.can.bus import CanBusConfig
from robot.can.drives import Drive, DriveFaultReport, LiftDrive, SteeringDrive, TractionDrive
from robot.can.ds402 import CW_FAULT_RESET, State, next_controlword
from robot.params import DEFAULT_PARAMS, RobotParams
from robot.runtime.clock import Clock

log = logging.getLogger(__name__)


class DriveError(RuntimeError):
    """A drive did not do what the master asked (no boot-up, no feedback, stuck state)."""



@dataclass(frozen=True)
class MasterConfig:
    bus: CanBusConfig = field(default_factory=CanBusConfig)
    node_ids: dict[str, int] = field(default_factory=lambda: {"traction": 1, "steering": 2, "lift": 3})
    host_node_id: int = 0x7F
    heartbeat_period_s: float = 0.04  # host producer
    heartbeat_timeout_s: float = 0.10  # what the drives are told to tolerate
    drive_heartbeat_period_s: float = 0.10  # drives' producer
    boot_timeout_s: float = 3.0  # wall time
    feedback_timeout_s: float = 0.25  # wall time to wait for the TPDOs of one SYNC
    sdo_timeout_s: float = 0.5  # wall time to wait for one SDO answer

    def __post_init__(self) -> None:
        ids = [*self.node_ids.values(), self.host_node_id]
        if any(not 1 <= i <= 127 for i in ids) or len(set(ids)) != len(ids):
            raise ValueError(f"node ids must be distinct and within 1..127, got {self.node_ids} "
                             f"and host {self.host_node_id}")
        if set(self.node_ids) != {"traction", "steering", "lift"}:
            raise ValueError(f"node_ids must name traction, steering and lift, got {sorted(self.node_ids)}")
        if not 0 < self.heartbeat_period_s < self.heartbeat_timeout_s:
            raise ValueError("heartbeat period must be positive and shorter than the heartbeat timeout")


@dataclass
class EmcyEvent:
    drive: str
    code: int
    register: int
    t: float

    @property
    def description(self) -> str:
        return odx.describe_error(self.code)


class DriveMaster:
    """Owns the host's canopen.Network and the three drive profiles.

    ``DriveMaster(config, clock).start()`` connects and brings every drive to Operation Enabled;
    ``exchange()`` is one control cycle; ``close()`` leaves the bus.
    """

    def __init__(self, config: MasterConfig | None = None, clock: Clock | None = None,
                 params: RobotParams = DEFAULT_PARAMS, background: bool = False) -> None:
        if clock is None:
            raise ValueError("DriveMaster needs a clock (robot.runtime.clock.RealTimeClock for real time)")
        self.config = config or MasterConfig()
        self.clock = clock
        self.params = params
        self.background = background
        self.network: canopen.Network | None = None
        self.traction: TractionDrive | None = None
        self.steering: SteeringDrive | None = None
        self.lift: LiftDrive | None = None
        self.emcy_log: list[EmcyEvent] = []
        self.fault_reports: list[DriveFaultReport] = []
        self._pending_emcy: dict[str, EmcyEvent] = {}
        self.silent: set[str] = set()  # drives whose TPDOs did not come in the last exchange
        self._boot_events: dict[int, threading.Event] = {}
        self._hb_next = 0.0
        self._hb_enabled = False
        self.last_heartbeat_t: float | None = None  # clock time of the last host heartbeat sent
        self._cond = threading.Condition()
        self._lock = threading.RLock()  # one cyclic exchange at a time
        self._thread: threading.Thread | None = None
        self._running = False
        self.cycles = 0

    # --- connection and start-up --------------------------------------------------------
    @property
    def drives(self) -> dict[str, Drive]:
        return {d.kind: d for d in (self.traction, self.steering, self.lift) if d is not None}

    def connect(self) -> None:
        if self.network is not None:
            return
        network = canopen.Network(self.config.bus.open())
        network.NOTIFIER_CYCLE = 0.1  # a prompt shutdown; reception itself is event driven
        network.connect()
        self.network = network
        classes = {"traction": TractionDrive, "steering": SteeringDrive, "lift": LiftDrive}
        for kind, node_id in self.config.node_ids.items():
            node = canopen.RemoteNode(node_id, odx.build_drive_od(node_id))
            node.sdo.RESPONSE_TIMEOUT = self.config.sdo_timeout_s
            network.add_node(node)
            drive = classes[kind](node, self.params)
            setattr(self, kind, drive)
            node.emcy.add_callback(lambda e, k=kind: self._on_emcy(k, e))
            ev = threading.Event()
            self._boot_events[node_id] = ev
            node.nmt.add_heartbeat_callback(lambda state, ev=ev: ev.set() if state == 0 else None)
            for i in range(odx.N_PDO):  # TPDO arrivals wake exchange()
                node.tpdo.map[i + 1].add_callback(self._on_tpdo)

    def _on_tpdo(self, _pdo: object) -> None:
        with self._cond:
            self._cond.notify_all()

    def _on_emcy(self, kind: str, e: EmcyError) -> None:
        ev = EmcyEvent(kind, e.code, e.register, self.clock.now())
        self.emcy_log.append(ev)
        if e.code & 0xFF00:  # 0x00xx: error reset
            self._pending_emcy[kind] = ev
        log.warning("EMCY from %s: %s", kind, ev.description)

    def start(self) -> None:
        """NMT reset broadcast, boot-up, SDO configuration, NMT start, DSP-402 to Operation Enabled."""
        self.connect()
        assert self.network is not None
        for ev in self._boot_events.values():
            ev.clear()
        self.network.nmt.send_command(0x81)  # reset node, broadcast
        self._wait_boot(list(self.drives.values()))
        for drive in self.drives.values():
            self._configure(drive)
        for drive in self.drives.values():
            drive.node.nmt.state = "OPERATIONAL"  # NMT start, node by node (keeps the host's view)
        self._start_heartbeat()
        for drive in self.drives.values():
            self.enable(drive)
        self._initial_set_points()
        if self.background and not self._running:
            self._running = True
            add_listener = getattr(self.clock, "add_listener", None)
            if add_listener is not None:
                add_listener(self._on_tick)
            else:
                self._thread = threading.Thread(target=self._background_loop, name="can-master-heartbeat",
                                                daemon=True)
                self._thread.start()
        self.exchange()

    def _wait_boot(self, drives: list[Drive]) -> None:
        deadline = time.monotonic() + self.config.boot_timeout_s
        for d in drives:
            if not self._boot_events[d.node_id].wait(max(0.0, deadline - time.monotonic())):
                raise DriveError(f"{d.kind} (node {d.node_id}) sent no boot-up within "
                                 f"{self.config.boot_timeout_s} s")
            d.node.nmt._state = 127

    def _configure(self, drive: Drive) -> None:
        sdo = drive.node.sdo
        sdo[odx.PRODUCER_HEARTBEAT].raw = round(self.config.drive_heartbeat_period_s * 1000)
        sdo[odx.CONSUMER_HEARTBEAT][1].raw = (self.config.host_node_id << 16) | round(
            self.config.heartbeat_timeout_s * 1000)
        drive.configure_pdos(odx.PDO_LAYOUT[drive.kind])
        drive.set_mode(drive.default_mode)

    def enable(self, drive: Drive, timeout_steps: int = 12) -> None:
        """Walk the DSP-402 state machine to Operation Enabled by SDO (fault reset included)."""
        for _ in range(timeout_steps):
            drive.read_statusword()
            state = drive.state
            cw = next_controlword(state)
            if cw is None:
                drive.controlword = 0x0F
                return
            if cw == CW_FAULT_RESET and drive.controlword & CW_FAULT_RESET:
                drive.write_controlword(0x00)  # a reset needs a rising edge of bit 7
            drive.write_controlword(cw)
            if state == State.FAULT_REACTION_ACTIVE:
                self.sleep(0.05)
        raise DriveError(f"{drive.kind} did not reach OPERATION ENABLED (stuck in {drive.state})")

    def _initial_set_points(self) -> None:
        assert self.traction and self.steering and self.lift
        self.traction.set_rpm = 0
        for d in (self.steering, self.lift):
            d.position_increments = int(d.node.sdo[odx.POSITION_ACTUAL].raw)
            d.target_increments = d.position_increments
        self.steering.velocity_rpm = 0

    def _start_heartbeat(self) -> None:
        self._hb_enabled = True
        self._hb_next = self.clock.now()
        self.service()

    # --- time and heartbeat ---------------------------------------------------------------
    def service(self) -> None:
        """Send the host heartbeat if it is due (clock time)."""
        if not self._hb_enabled or self.network is None:
            return
        now = self.clock.now()
        if now + 1e-9 >= self._hb_next:
            # canopen's send_message is thread-safe; no lock, so a slow exchange cannot delay it
            self.network.send_message(0x700 + self.config.host_node_id, bytes([5]))
            self.last_heartbeat_t = now
            self._hb_next = max(self._hb_next + self.config.heartbeat_period_s, now)

    def stop_heartbeat(self) -> None:
        """Stop producing the host heartbeat (what a crashed host looks like to the drives)."""
        self._hb_enabled = False

    def resume_heartbeat(self) -> None:
        self._start_heartbeat()

    def sleep(self, dt: float) -> None:
        """Sleep on the clock in slices short enough to keep the heartbeat going."""
        remaining = dt
        step = self.config.heartbeat_period_s / 2
        while remaining > 1e-12:
            self.service()
            s = min(step, remaining)
            self.clock.sleep(s)
            remaining -= s
        self.service()

    def _on_tick(self, _t: float, _dt: float) -> None:
        """Stepped-clock listener: the background heartbeat in simulated time."""
        if self._running:
            self.service()

    def _background_loop(self) -> None:
        while self._running:
            self.service()
            self.clock.sleep(self.config.heartbeat_period_s / 4)

    # --- cyclic exchange -------------------------------------------------------------------
    def exchange(self) -> None:
        """One control cycle on the bus: all RPDOs out, SYNC, wait for all TPDOs of that SYNC."""
        assert self.network is not None
        self.service()
        with self._lock:
            drives = list(self.drives.values())
            with self._cond:
                before = {d.kind: d.tpdo_count for d in drives}
            for d in drives:
                d.send_rpdos()
            self.network.sync.transmit()
            deadline = time.monotonic() + self.config.feedback_timeout_s
            with self._cond:
                while True:
                    missing = [d.kind for d in drives if d.tpdo_count - before[d.kind] < d.tpdo_per_cycle]
                    if not missing:
                        break
                    left = deadline - time.monotonic()
                    if left <= 0:
                        self.silent = set(missing)
                        raise DriveError(f"no PDO feedback from {', '.join(missing)} within "
                                         f"{self.config.feedback_timeout_s} s")
                    self._cond.wait(left)
        self.silent = set()
        self.cycles += 1

    # --- faults ----------------------------------------------------------------------------
    def faulted(self) -> list[str]:
        """Drives that are not in Operation Enabled or have an unanswered EMCY."""
        return [k for k, d in self.drives.items()
                if d.state != State.OPERATION_ENABLED or k in self._pending_emcy or k in self.silent]

    def active_faults(self) -> list[str]:
        out = []
        for kind, d in self.drives.items():
            if kind in self.silent:
                out.append(f"{kind}: no feedback")
            elif kind in self._pending_emcy:
                out.append(f"{kind}: {self._pending_emcy[kind].description}")
            elif d.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                out.append(f"{kind}: fault")
            elif d.state != State.OPERATION_ENABLED:
                out.append(f"{kind}: {d.state.value.lower()}")
        return out

    def read_error(self, drive: Drive) -> DriveFaultReport:
        sdo = drive.node.sdo
        code = int(sdo[odx.ERROR_CODE].raw)
        register = int(sdo[odx.ERROR_REGISTER].raw)
        n = int(sdo[odx.PREDEFINED_ERROR_FIELD][0].raw)
        history = [int(sdo[odx.PREDEFINED_ERROR_FIELD][i].raw) for i in range(1, n + 1)]
        if code == 0 and drive.kind in self._pending_emcy:
            code = self._pending_emcy[drive.kind].code
        return DriveFaultReport(drive.kind, code, odx.describe_error(code), register, history)

    def recover(self) -> list[DriveFaultReport]:
        """Read each faulted drive's error, reset the fault, re-enable; re-initialise if that fails."""
        reports = []
        for kind in self.faulted():
            drive = self.drives[kind]
            try:
                if kind in self.silent:
                    raise DriveError("no PDO feedback")
                report = self.read_error(drive)
                self.enable(drive)
                report.recovered = True
            except (SdoCommunicationError, SdoAbortedError, DriveError) as exc:
                log.warning("%s: fault reset failed (%s); re-initialising", kind, exc)
                report = DriveFaultReport(kind, 0, f"no answer ({exc})")
                self.reinitialise(drive)
                report.recovered = True
                report.reinitialised = True
            self._pending_emcy.pop(kind, None)
            self.silent.discard(kind)
            if kind == "traction":
                self.traction.set_rpm = 0
            elif kind in ("steering", "lift"):
                d = self.drives[kind]
                d.position_increments = int(d.node.sdo[odx.POSITION_ACTUAL].raw)
                d.target_increments = d.position_increments
            reports.append(report)
        self.fault_reports.extend(reports)
        if reports:
            self.exchange()
        return reports

    def reinitialise(self, drive: Drive) -> None:
        """NMT reset communication of one drive, reconfigure, start and enable it."""
        assert self.network is not None
        ev = self._boot_events[drive.node_id]
        ev.clear()
        drive.node.nmt.send_command(0x82)
        self._wait_boot([drive])
        self._configure(drive)
        drive.node.nmt.state = "OPERATIONAL"
        self.enable(drive)

    def quick_stop(self) -> None:
        """DSP-402 quick stop on every drive (controlword 0x02, sent by PDO in the next exchange)."""
        for d in self.drives.values():
            d.controlword = 0x02
        if isinstance(self.traction, TractionDrive):
            self.traction.set_rpm = 0

    def release_quick_stop(self) -> None:
        for d in self.drives.values():
            if d.state == State.QUICK_STOP_ACTIVE or d.controlword == 0x02:
                d.controlword = 0x0F

    # --- shutdown ---------------------------------------------------------------------------
    def close(self) -> None:
        self._running = False
        remove_listener = getattr(self.clock, "remove_listener", None)
        if remove_listener is not None:
            remove_listener(self._on_tick)
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self.network is not None:
            try:
                # Best effort: leave the drives disabled (shutdown), not running without a host.
                if self._hb_enabled:
                    for d in self.drives.values():
                        d.controlword = 0x06
                        with contextlib.suppress(Exception):
                            d.send_rpdos()
                            # A host leaving on purpose ends the heartbeat watch (no spurious fault).
                            d.node.sdo[odx.CONSUMER_HEARTBEAT][1].raw = 0
                self.network.disconnect()
            finally:
                self.network = None

    def __enter__(self) -> DriveMaster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
