"""Simulated time does not outrun the server's executor (issue 13's swap gap): the robot loop holds
the stepped clock at a bounded lead over the last state the server acknowledged, and a swap's next
phase goes out on the very state that ended the last one."""

from __future__ import annotations

import dataclasses
import queue
import threading
import time

import numpy as np
import pytest

from robot.geometry import Pose2D
from robot.runtime import interface as ri
from robot.runtime.config import RuntimeConfig
from robot.runtime.pacing import Lockstep
from robot.runtime.process import Shutdown, run_robot_process
from server.settings import REPO_ROOT, Settings
from server.supervisor import RobotSupervisor
from tests.server_support import ADMIN
from tests.test_stack import make_room

pytestmark = pytest.mark.integration


def test_lockstep_holds_at_its_lead_until_an_ack_and_lapses_for_a_silent_server():
    wall = [0.0]
    ls = Lockstep(0.25, start=10.0, hold_max_s=5.0, wall=lambda: wall[0])
    assert not ls.holds(10.25) and ls.holds(10.30)  # the lead is a maximum, inclusive
    ls.ack(10.2)
    assert not ls.holds(10.45) and ls.holds(10.5)
    ls.ack(10.1)  # an older ack (states are acknowledged in order, but never go back)
    assert ls.acked == 10.2
    wall[0] = 1.0
    assert ls.holds(10.5)  # held from here
    wall[0] = 5.9
    assert ls.holds(10.5)
    wall[0] = 6.1  # no ack for 5 s of wall time: the server is not in the loop, time runs again
    assert not ls.holds(10.5) and ls.lapsed and not ls.holds(99.0)
    ls.ack(20.0)  # it is back: lockstep again
    assert not ls.lapsed and ls.holds(20.3) and not ls.holds(20.25)
    off = Lockstep(None)
    assert not off.holds(1e9)
    with pytest.raises(ValueError):
        Lockstep(0.0)
    with pytest.raises(ValueError):
        RuntimeConfig("m.yaml", lockstep_s=-1.0)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    return make_room(tmp_path_factory.mktemp("lockstep_room"))


def _serve(cfg, server, cycles: int | None, stop_after_s: float | None = None) -> float:
    """``run_robot_process`` in this process (plain queues) for ``cycles`` control cycles (or
    ``stop_after_s`` of wall time from its first state), with ``server(state, commands)`` handling
    every published state in a thread of its own. Returns the wall time from the first state."""
    from robot.runtime.stack import RobotStack

    commands, states = queue.Queue(), queue.Queue()
    commands.put(ri.Teleop(0.4, 0.3, deadman_s=600.0))
    done = threading.Event()
    n = [0]
    step = RobotStack.step

    def counting_step(self):
        step(self)
        n[0] += 1
        if cycles is not None and n[0] == cycles:
            commands.put(Shutdown())

    first: list[float] = []

    def loop():
        while not done.is_set():
            try:
                s = states.get(timeout=0.05)
            except queue.Empty:
                s = None
            if s is not None:
                first.append(first[0] if first else time.monotonic())
                server(s, commands)
            if stop_after_s is not None and first and time.monotonic() - first[0] >= stop_after_s:
                commands.put(Shutdown())
                return

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    RobotStack.step = counting_step
    try:
        run_robot_process(cfg, commands, states)
    finally:
        RobotStack.step = step
        done.set()
        t.join(5.0)
    return time.monotonic() - first[0] if first else 0.0


# ~2 s in the suite; alone it also pays the first RobotStack's numba compilation (~25-40 s cold)
def test_the_world_never_leads_the_servers_last_ack_by_more_than_the_lockstep(room):
    """A server that needs 30 ms of wall time per state, against a world stepped as fast as the
    robot computes: no state ever comes more than the lead (plus the one control period it may
    step into) past the newest ack the server had sent, and time still runs while it acks."""
    lead = 0.25
    cfg = RuntimeConfig(str(room), sim=True, backend="direct", sim_speed=None, seed=3, lockstep_s=lead,
                        publish_particles=0, publish_scan_points=0)
    seen: list[tuple[float, float]] = []  # (stamp, newest ack sent before that state arrived)
    acked = [-1.0]

    def slow_server(s, commands):
        if acked[0] < 0:
            acked[0] = s.stamp  # the lead counts from the first state
        seen.append((s.stamp, acked[0]))
        threading.Event().wait(0.03)
        commands.put(ri.StateAck(s.stamp))
        acked[0] = max(acked[0], s.stamp)

    _serve(cfg, slow_server, cycles=100)
    stamps = [t for t, _ in seen]
    assert stamps[-1] - stamps[0] >= 1.0  # it did go on
    worst = max(t - a for t, a in seen)
    assert worst <= lead + 1e-9, worst


def test_without_acks_simulated_time_stops_at_the_lead(room):
    cfg = RuntimeConfig(str(room), sim=True, backend="direct", sim_speed=None, seed=3, lockstep_s=0.25,
                        publish_particles=0, publish_scan_points=0)
    seen: list[float] = []
    # a server that reads the states but never acknowledges one: stopped after 2 s of wall time
    wall = _serve(cfg, lambda s, _c: seen.append(s.stamp), cycles=None, stop_after_s=2.0)
    assert wall >= 2.0
    assert seen[-1] - seen[0] == pytest.approx(0.25, abs=1e-9)  # 5 periods, then it waited


def test_a_swaps_next_phase_goes_out_on_the_state_that_ended_the_last(tmp_path, monkeypatch):
    """States fed by hand as the supervisor's thread would: the state reporting the approach done
    is the one during whose handling the dock goal is sent (before it is acknowledged), and the
    first phase's goal goes out on the state that started the job."""
    from server.station import Station

    sent: list = []
    monkeypatch.setattr(RobotSupervisor, "send", lambda self, c: sent.append(c))
    st = Station(Settings(data_dir=tmp_path / "data", map=REPO_ROOT / "maps" / "service_station.yaml",
                          viser_port=0, admin_token=ADMIN, station_seed_packs=5))
    try:
        state = ri.RobotState(0.0, Pose2D(3.0, 7.5, 0.0), np.eye(3) * 1e-4, True, 0.99, 0.0, 0.0, 0.0, 0.0,
                              True, True, False, "idle", sim_packs=[])

        def feed(**kw) -> list:
            nonlocal state
            state = dataclasses.replace(state, stamp=state.stamp + 0.05, **kw)
            before = len(sent)
            for listener in st.supervisor.state_listeners:
                listener(state)
            return [c for c in sent[before:] if isinstance(c, ri.NavigateTo)]

        feed()
        st.swaps.van_arrived("G-AB 123", "bay_1", 20.0, "t", "operator")
        jid = st.swaps.create("bay_1", "G-AB 123", "t", "operator")["id"]
        (approach,) = feed()  # the job starts and its first goal goes out on this very state
        assert not approach.docking and st.swaps.get(jid)["phase"] == "approach_bay"
        assert feed(nav_state="following", goal=approach.goal, nav_command_id=approach.command_id) == []
        (dock,) = feed(nav_state="succeeded", goal=approach.goal, nav_command_id=approach.command_id)
        assert dock.docking and dock.command_id != approach.command_id
        j = st.swaps.get(jid)
        assert j["phase"] == "dock_bay" and [p["status"] for p in j["phases"][:2]] == ["succeeded", "running"]
        # no robot time between the two phases: the dock began when the approach was confirmed
        assert j["phases"][1]["robot_t0"] == j["phases"][0]["robot_t1"]
    finally:
        st.stop()
