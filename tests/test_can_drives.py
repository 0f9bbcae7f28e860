"""The CANopen path end to end: real canopen + python-can virtual bus, simulated Ott controllers.

Each test gets its own virtual channel. Time is a SteppedClock, so every claim about timing is
in simulated seconds and deterministic.
"""

from __future__ import annotations

import math
import time
import uuid

import can
import pytest
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from robot.can import od as odx
from robot.can.bus import CanBusConfig
from robot.can.ds402 import State, decode_state, next_controlword
from robot.can.master import DriveMaster, MasterConfig
from robot.params import DEFAULT_PARAMS as P
from robot.runtime.clock import SteppedClock
from robot.sim.canopen_drives import (
    NMT_OPERATIONAL,
    NMT_PRE_OPERATIONAL,
    start_simulated_can_drivetrain,
    start_simulated_drives,
)

pytestmark = pytest.mark.integration

INC_PER_DEG = P.steering_increments_per_180deg / 180.0


class Sniffer:
    """A third node on the channel that records every frame (to tell PDO from SDO traffic)."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)

    def ids(self) -> list[int]:
        out = []
        while (msg := self.bus.recv(timeout=0)) is not None:
            out.append(msg.arbitration_id)
        return out

    def close(self) -> None:
        self.bus.shutdown()


@pytest.fixture
def rig():
    """Simulated drives and a started master on a fresh channel; yields (master, sim, clock, sniffer)."""
    channel = f"t-{uuid.uuid4().hex[:10]}"
    clock = SteppedClock(0.005)
    sim = start_simulated_drives(channel, clock, start_angle_rad=math.radians(12.0), seed=3)
    sniffer = Sniffer(channel)
    master = DriveMaster(MasterConfig(bus=CanBusConfig(channel=channel)), clock)
    master.start()
    yield master, sim, clock, sniffer
    master.close()
    sim.stop()
    sniffer.close()


def test_ds402_state_decoding_and_walk():
    assert decode_state(0x0040) == State.SWITCH_ON_DISABLED
    assert decode_state(0x0021) == State.READY_TO_SWITCH_ON
    assert decode_state(0x0637) == State.OPERATION_ENABLED
    assert decode_state(0x0008) == State.FAULT
    assert decode_state(0x0007) == State.QUICK_STOP_ACTIVE
    assert next_controlword(State.SWITCH_ON_DISABLED) == 0x06
    assert next_controlword(State.READY_TO_SWITCH_ON) == 0x07
    assert next_controlword(State.SWITCHED_ON) == 0x0F
    assert next_controlword(State.FAULT) == 0x80
    assert next_controlword(State.OPERATION_ENABLED) is None


def test_bus_config_from_env_and_validation():
    cfg = CanBusConfig.from_env({"FORKLIFT_CAN_INTERFACE": "socketcan", "FORKLIFT_CAN_CHANNEL": "can0",
                                 "FORKLIFT_CAN_BITRATE": "250000"})
    assert (cfg.interface, cfg.channel, cfg.bitrate) == ("socketcan", "can0", 250000)
    assert CanBusConfig.from_env({}).is_virtual
    with pytest.raises(ValueError, match="interface"):
        CanBusConfig(interface="nonsense")
    with pytest.raises(ValueError, match="BITRATE"):
        CanBusConfig.from_env({"FORKLIFT_CAN_BITRATE": "fast"})
    with pytest.raises(ValueError, match="bitrate"):
        CanBusConfig(bitrate=5)
    with pytest.raises(ValueError, match="distinct"):
        MasterConfig(node_ids={"traction": 1, "steering": 1, "lift": 3})


def test_startup_reaches_operation_enabled_with_modes(rig):
    master, sim, _clock, _ = rig
    for kind, ctrl in sim.controllers.items():
        assert ctrl.state == State.OPERATION_ENABLED, kind
        assert ctrl.nmt_state == NMT_OPERATIONAL, kind
        assert master.drives[kind].state == State.OPERATION_ENABLED
    assert sim.steering.mode == "position"
    assert master.traction.node.sdo[odx.MODES_OF_OPERATION_DISPLAY].raw == odx.MODE_VELOCITY
    assert master.steering.node.sdo[odx.MODES_OF_OPERATION_DISPLAY].raw == odx.MODE_POSITION
    # The drives were told to watch the host's heartbeat and to produce their own.
    assert master.traction.node.sdo[odx.CONSUMER_HEARTBEAT][1].raw == (0x7F << 16) | 100
    assert master.lift.node.sdo[odx.PRODUCER_HEARTBEAT].raw == 100


def test_set_points_arrive_and_feedback_returns_by_pdo(rig):
    master, sim, _clock, sniffer = rig
    sniffer.ids()
    master.traction.set_speed_mps(0.3)
    start = master.steering.position_increments
    master.steering.target_increments = start + 3000
    master.lift.set_height_m(0.05)
    for _ in range(150):
        master.exchange()
        master.sleep(0.01)
    master.exchange()
    assert sim.traction.set_point_rpm == round(P.wheel_speed_to_motor_rpm(0.3))
    assert sim.traction.wheel_speed_mps_true == pytest.approx(0.3, abs=2e-4)
    assert master.traction.speed_mps == pytest.approx(0.3, abs=0.003)  # measured, noisy rpm
    assert sim.steering.position_increments == start + 3000
    assert master.steering.position_increments == start + 3000
    assert master.lift.height_m == pytest.approx(0.05, abs=1e-5)
    assert sim.lift.height_m_true == pytest.approx(0.05, abs=1e-5)
    ids = set(sniffer.ids())
    assert {0x201, 0x202, 0x203, 0x80, 0x181, 0x182, 0x282, 0x183} <= ids  # RPDOs, SYNC, TPDOs
    assert 0x77F in ids  # host heartbeat
    assert not ids & {0x601, 0x602, 0x603, 0x581, 0x582, 0x583}  # no SDO in the cyclic exchange


def test_nmt_states_are_enforced():
    channel = f"t-{uuid.uuid4().hex[:10]}"
    clock = SteppedClock(0.005)
    sim = start_simulated_drives(channel, clock, seed=1)
    master = DriveMaster(MasterConfig(bus=CanBusConfig(channel=channel)), clock)
    try:
        master.connect()
        trac = master.traction
        ctrl = sim.controllers["traction"]
        assert ctrl.nmt_state == NMT_PRE_OPERATIONAL
        # SDO works in PRE-OPERATIONAL ...
        trac.configure_pdos(odx.PDO_LAYOUT["traction"])
        trac.enabled  # noqa: B018  (statusword decodes)
        for cw in (0x06, 0x07, 0x0F):
            trac.write_controlword(cw)
        assert ctrl.state == State.OPERATION_ENABLED
        # ... but an RPDO is ignored there.
        trac.set_rpm = 1500
        trac.send_rpdos()
        clock.sleep(0.2)
        assert sim.traction.set_point_rpm == 0
        assert ctrl.frames_dropped_by_nmt >= 1
        # OPERATIONAL: the same RPDO is applied.
        trac.node.nmt.state = "OPERATIONAL"
        trac.send_rpdos()
        clock.sleep(0.2)
        assert sim.traction.set_point_rpm == 1500
        # STOPPED: no SDO answer, no PDO; NMT still works.
        trac.node.nmt.state = "STOPPED"
        trac.node.sdo.RESPONSE_TIMEOUT = 0.1
        trac.node.sdo.MAX_RETRIES = 1
        with pytest.raises(SdoCommunicationError):
            trac.node.sdo[odx.STATUSWORD].raw  # noqa: B018
        trac.set_rpm = 0
        trac.send_rpdos()
        clock.sleep(0.05)
        assert sim.traction.set_point_rpm == 1500
        trac.node.nmt.state = "PRE-OPERATIONAL"
        assert int(trac.node.sdo[odx.STATUSWORD].raw) & 0x6F == 0x27
    finally:
        master.close()
        sim.stop()


def test_mode_change_velocity_and_back(rig):
    master, sim, _clock, _ = rig
    st = master.steering
    st.set_mode(odx.MODE_VELOCITY)
    assert sim.steering.mode == "velocity"
    rpm = 10.0 * INC_PER_DEG * 60.0 / P.steering_increments_per_motor_rev  # 10 deg/s
    st.set_velocity_rpm(rpm)
    a0 = sim.steering.angle_rad_true
    for _ in range(100):
        master.exchange()
        master.sleep(0.01)
    assert math.degrees(sim.steering.angle_rad_true - a0) == pytest.approx(10.0, abs=0.5)
    st.set_mode(odx.MODE_POSITION)
    master.exchange()  # RPDO1 still carries the old target; the switch-over itself must not jump
    held = sim.steering.angle_rad_true
    st.target_increments = sim.steering.position_increments
    for _ in range(20):
        master.exchange()
        master.sleep(0.01)
    assert abs(math.degrees(sim.steering.angle_rad_true - held)) < 0.5
    with pytest.raises(SdoAbortedError):
        master.traction.node.sdo[odx.MODES_OF_OPERATION].raw = odx.MODE_POSITION  # traction: velocity only


def test_fault_by_emcy_is_read_reset_and_recovered(rig):
    master, sim, _clock, _ = rig
    master.traction.set_speed_mps(0.4)
    for _ in range(100):
        master.exchange()
        master.sleep(0.01)
    assert sim.traction.wheel_speed_mps_true > 0.39
    sim.inject_fault("traction", odx.EMCY_OVER_CURRENT)
    for _ in range(30):
        master.exchange()
        master.sleep(0.01)
    assert sim.traction.wheel_speed_mps_true == 0.0  # fault reaction: quick-stop ramp
    assert master.traction.state == State.FAULT
    assert [e.code for e in master.emcy_log if e.drive == "traction"] == [odx.EMCY_OVER_CURRENT]
    assert "traction" in master.faulted()
    assert any("over-current" in f for f in master.active_faults())
    reports = master.recover()
    assert len(reports) == 1
    r = reports[0]
    assert (r.drive, r.code, r.recovered) == ("traction", odx.EMCY_OVER_CURRENT, True)
    assert r.error_register & odx.ERR_REG_CURRENT
    assert r.history[0] == odx.EMCY_OVER_CURRENT
    assert master.traction.state == State.OPERATION_ENABLED
    assert master.faulted() == []
    assert int(master.traction.node.sdo[odx.ERROR_REGISTER].raw) == 0
    assert master.emcy_log[-1].code == 0  # the drive announced the error reset
    master.traction.set_speed_mps(0.2)
    for _ in range(100):
        master.exchange()
        master.sleep(0.01)
    assert sim.traction.wheel_speed_mps_true == pytest.approx(0.2, abs=1e-3)


def test_host_heartbeat_lost_stops_traction_within_0_3_s(rig):
    master, sim, clock, _ = rig
    master.traction.set_speed_mps(P.nominal_speed_mps)
    for _ in range(150):
        master.exchange()
        master.sleep(0.01)
    assert sim.traction.wheel_speed_mps_true == pytest.approx(P.nominal_speed_mps, abs=1e-3)
    master.stop_heartbeat()
    silent_since = master.last_heartbeat_t
    assert silent_since is not None
    # The host keeps exchanging PDOs (it is alive but its heartbeat is gone).
    stopped_at = None
    while clock.now() - silent_since < 1.0:
        master.exchange()
        clock.sleep(0.005)
        if stopped_at is None and sim.traction.wheel_speed_mps_true == 0.0:
            stopped_at = clock.now()
    assert stopped_at is not None
    assert stopped_at - silent_since <= 0.3
    assert stopped_at - silent_since > master.config.heartbeat_timeout_s  # not before the timeout
    assert any(e.code == odx.EMCY_HEARTBEAT for e in master.emcy_log)
    assert sim.controllers["traction"].state == State.FAULT
    master.resume_heartbeat()
    reports = master.recover()
    assert {r.drive for r in reports} == {"traction", "steering", "lift"}
    assert all(r.code == odx.EMCY_HEARTBEAT and r.recovered for r in reports)
    master.sleep(0.5)
    master.exchange()
    assert master.faulted() == []


def test_can_drive_train_protocol_quick_stop_and_reset():
    channel = f"t-{uuid.uuid4().hex[:10]}"
    clock = SteppedClock(0.005)
    dt, sim = start_simulated_can_drivetrain(channel, clock, start_angle_rad=math.radians(-25.0), seed=5)
    try:
        assert dt.homing is not None and dt.homing.ok
        fb = dt.feedback()
        assert fb.ok and fb.homed and fb.faults == []
        assert fb.steering_angle_rad == pytest.approx(0.0, abs=math.radians(0.1))
        assert sim.steering.angle_rad_true == pytest.approx(0.0, abs=math.radians(0.1))
        for _ in range(250):
            dt.command(0.5, math.radians(20.0))
            dt.command_lift(0.1)
            fb = dt.feedback()
            clock.sleep(0.01)
        assert math.degrees(sim.steering.angle_rad_true) == pytest.approx(20.0, abs=0.1)
        assert math.degrees(fb.steering_angle_rad) == pytest.approx(20.0, abs=0.1)
        assert fb.wheel_speed_mps == pytest.approx(0.5, abs=0.005)
        assert fb.lift_height_m == pytest.approx(0.1, abs=1e-4)
        with pytest.raises(ValueError, match="working range"):
            dt.command(0.2, math.radians(100.0))
        with pytest.raises(ValueError, match="finite"):
            dt.command(float("nan"), 0.0)
        dt.quick_stop()
        for _ in range(40):
            dt.command(0.5, 0.0)  # ignored while stopped
            fb = dt.feedback()
            clock.sleep(0.01)
        assert sim.traction.wheel_speed_mps_true == 0.0
        assert not fb.ok and "quick stop active" in fb.faults
        dt.reset()
        for _ in range(150):
            dt.command(0.3, 0.0)
            fb = dt.feedback()
            clock.sleep(0.01)
        assert fb.ok
        assert sim.traction.wheel_speed_mps_true == pytest.approx(0.3, abs=1e-3)
    finally:
        dt.close()
        sim.stop()


def test_silent_drive_is_reported_and_reinitialised():
    """A drive that stops answering (NMT-stopped by another node) is a fault; reset re-initialises it."""
    channel = f"t-{uuid.uuid4().hex[:10]}"
    clock = SteppedClock(0.005)
    dt, sim = start_simulated_can_drivetrain(channel, clock, start_angle_rad=math.radians(5.0), seed=8)
    other = can.Bus(interface="virtual", channel=channel)
    try:
        offset = dt.master.steering.units.steering_offset_increments
        other.send(can.Message(arbitration_id=0, data=[0x02, 2], is_extended_id=False))  # NMT stop node 2
        clock.sleep(0.01)
        fb = dt.feedback()
        assert not fb.ok
        assert "steering: no feedback" in fb.faults
        dt.reset()
        reports = dt.master.fault_reports
        assert reports[-1].drive == "steering" and reports[-1].reinitialised
        assert sim.controllers["steering"].nmt_state == NMT_OPERATIONAL
        for _ in range(100):
            dt.command(0.0, math.radians(15.0))
            fb = dt.feedback()
            clock.sleep(0.01)
        assert fb.ok, fb.faults
        # Reset communication keeps the encoder, so the homed zero still holds.
        assert dt.master.steering.units.steering_offset_increments == offset
        assert math.degrees(sim.steering.angle_rad_true) == pytest.approx(15.0, abs=0.1)
    finally:
        other.shutdown()
        dt.close()
        sim.stop()


def test_steering_pushing_a_stop_in_position_mode_is_a_following_error(rig):
    master, sim, _clock, _ = rig
    master.steering.target_increments = master.steering.position_increments + round(150 * INC_PER_DEG)
    for _ in range(300):
        master.exchange()
        master.sleep(0.01)
        if master.steering.state == State.FAULT:
            break
    assert math.degrees(sim.steering.angle_rad_true) == pytest.approx(105.0)
    assert master.steering.state == State.FAULT
    assert any(e.drive == "steering" and e.code == odx.EMCY_FOLLOWING_ERROR for e in master.emcy_log)
    assert master.steering.statusword & 0x2000  # following error bit
    master.steering.target_increments = master.steering.position_increments
    reports = master.recover()
    assert [(r.drive, r.code) for r in reports] == [("steering", odx.EMCY_FOLLOWING_ERROR)]
    assert master.steering.state == State.OPERATION_ENABLED


def test_close_leaves_the_drives_disabled():
    channel = f"t-{uuid.uuid4().hex[:10]}"
    clock = SteppedClock(0.005)
    sim = start_simulated_drives(channel, clock, seed=2)
    master = DriveMaster(MasterConfig(bus=CanBusConfig(channel=channel)), clock)
    try:
        master.start()
        master.close()
        clock.sleep(0.01)
        assert {c.state for c in sim.controllers.values()} == {State.READY_TO_SWITCH_ON}
        clock.sleep(1.0)  # the host left on purpose: no heartbeat fault, nothing enabled
        assert all(c.state == State.READY_TO_SWITCH_ON for c in sim.controllers.values())
        assert not any(c.faults for c in sim.controllers.values())
        assert not any(m.enabled for m in (sim.traction, sim.steering, sim.lift))
    finally:
        sim.stop()


def test_event_driven_tpdo_configured_by_sdo(rig):
    """The slave honours a PDO layout written by SDO: steering TPDO2 made event-driven (type 255)."""
    master, sim, _clock, _ = rig
    st = master.steering
    st.node.nmt.state = "PRE-OPERATIONAL"
    tpdo2 = st.node.tpdo.map[2]
    tpdo2.trans_type = 255
    tpdo2.event_timer = 50  # ms
    tpdo2.save()
    st.node.nmt.state = "OPERATIONAL"
    arrivals = []
    tpdo2.add_callback(lambda pdo: arrivals.append(pdo.timestamp))
    master.sleep(1.0)  # no exchange, hence no SYNC: only the event timer sends it
    time.sleep(0.3)  # (wall time) let the host's notifier thread catch up with the fast clock
    assert 19 <= len(arrivals) <= 21  # every 50 ms of simulated time
    assert sim.controllers["steering"]._tpdos[1].trans_type == 255
