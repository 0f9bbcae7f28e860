"""Several forklifts in one world: the time-step bound, bodies (sensing, contact, wire form), their
exchange over a real MQTT broker, and the server's fleet set-up (serials, start poses)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from robot.geometry import Pose2D
from robot.grid import OccupancyGrid
from robot.params import DEFAULT_PARAMS
from robot.runtime.config import RuntimeConfig, WorldConfig
from robot.runtime.pacing import StepBound
from robot.runtime.world_link import WorldLink
from robot.sim.bodies import body_of, from_message, to_message
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import World
from server.fleet_world import fleet_configs, fleet_serials, fleet_starts
from server.mqtt_broker import EmbeddedBroker
from tests.server_support import FAKE_TARGET, fake_station_settings, free_port, wait_until

pytestmark = pytest.mark.integration

DT = 0.05


# --- the time-step bound --------------------------------------------------------------------
def test_lockstep_waits_for_every_peer_to_reach_now():
    b = StepBound(DT, expected=("FL-2", "FL-3"))
    assert b.waiting_for(0.0, DT) == ["FL-2", "FL-3"]  # not heard yet: the world starts together
    b.heard("FL-2", 0.0)
    b.heard("FL-3", 0.0)
    assert b.may_advance(0.0, DT)
    # FL-1 at 0.05: FL-2 still at 0.0 holds it; at 0.05 it may go on
    assert b.waiting_for(0.05, DT) == ["FL-2", "FL-3"]
    b.heard("FL-2", 0.05)
    assert b.waiting_for(0.05, DT) == ["FL-3"]
    b.heard("FL-3", 0.1)  # a peer ahead never holds anyone
    assert b.may_advance(0.05, DT)
    b.heard("FL-3", 0.02)  # an older body (late, reordered) does not set a peer back
    assert b.peers["FL-3"] == pytest.approx(0.1)


def test_float_sums_of_periods_count_as_equal_and_a_larger_bound_lets_run_ahead():
    t = sum([DT] * 7)  # 0.35000000000000003 in one process, 0.35 in another
    b = StepBound(DT, expected=("FL-2",))
    b.heard("FL-2", 0.35)
    assert b.may_advance(t, DT)
    loose = StepBound(0.2, expected=("FL-2",))
    loose.heard("FL-2", 1.0)
    assert loose.may_advance(1.15, DT)
    assert not loose.may_advance(1.2, DT)


def test_a_peer_gone_is_not_waited_for_and_counts_again_when_heard():
    b = StepBound(DT, expected=("FL-2",))
    b.gone("FL-2")
    assert b.may_advance(5.0, DT)
    b.heard("FL-2", 1.0)
    assert b.waiting_for(5.0, DT) == ["FL-2"]
    with pytest.raises(ValueError, match="bound_s"):
        StepBound(0.0)


# --- bodies: what the laser sees, what the judge counts -----------------------------------
def open_world() -> World:
    return World(OccupancyGrid.empty(12.0, 8.0, 0.05, origin=Pose2D(-2.0, -4.0, 0.0)))


def test_the_laser_sees_another_forklift_on_its_true_outline():
    world = open_world()
    sim = ForkliftSimulator(world, DEFAULT_PARAMS, seed=1, start_pose=Pose2D(0.0, 0.0, 0.0), depth=False,
                            laser_noise_std=0.0, laser_dropout_prob=0.0)
    other = body_of("FL-2", 0.0, Pose2D(4.0, 0.0, math.pi), DEFAULT_PARAMS)
    laser = sim.sensors["laser"]
    free = laser.true_ranges(sim.ground_truth())
    sim.set_bodies([other])
    seen = laser.true_ranges(sim.ground_truth())
    hit = np.isfinite(seen) & (seen < free - 0.5)
    assert hit.sum() >= 15, "the other forklift casts no shadow in the scan"
    sensor = sim.ground_truth().compose(laser.mount)
    ang = sensor.yaw + laser.beam_angles[hit]
    pts = np.column_stack([sensor.x + seen[hit] * np.cos(ang), sensor.y + seen[hit] * np.sin(ang)])
    # every such return lies on one of its parts' outlines (to within a millimetre)
    for p in pts:
        d = min(_distance_to_outline(p, part) for part in other.parts)
        assert d < 1e-3
    sim.set_bodies([])
    assert np.array_equal(laser.true_ranges(sim.ground_truth()), free)


def _distance_to_outline(p: np.ndarray, poly: np.ndarray) -> float:
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(((p - a) * ab).sum(axis=1) / (ab * ab).sum(axis=1), 0.0, 1.0)
    return float(np.min(np.hypot(*(a + t[:, None] * ab - p).T)))


def test_the_judge_pairs_equal_instants_and_counts_a_carried_pack():
    world = open_world()
    sim = ForkliftSimulator(world, DEFAULT_PARAMS, seed=1, start_pose=Pose2D(0.0, 0.0, 0.0), depth=False)
    judge = sim.judge
    me = sim.own_body("FL-1", 0.0)
    # FL-2 facing us, its tines' tips 5 cm from ours: no contact
    judge.own(0.0, me.solids())
    judge.peer(body_of("FL-2", 0.0, Pose2D(1.45, 0.0, math.pi), DEFAULT_PARAMS))
    assert judge.steps == 0 and sim.robot_contacts == []
    # FL-2 is a period ahead with a pack on its forks reaching over our tines' tips: judged only
    # once this forklift reaches that instant, then contact (the forklifts themselves do not touch)
    loaded = body_of("FL-2", 0.05, Pose2D(1.45, 0.0, math.pi), DEFAULT_PARAMS,
                     pack_pose=Pose2D(0.8, 0.0, 0.0), lift_height_m=0.10)
    assert not loaded.pack_seen  # carried above the scan plane: the laser does not see it
    judge.peer(loaded)
    assert judge.steps == 0
    judge.own(sum([0.01] * 5), me.solids())  # 0.05 as five sub-steps add it up
    assert judge.steps == 1 and sim.robot_contacts == ["FL-2"] and sim.ever_robot_collided
    judge.peer(loaded)  # the same instant again (a repeat): counted once
    assert judge.steps == 1
    # a forklift whose process died stands where it stopped: judged at every instant
    judge.own(0.10, me.solids(), still=[loaded])
    assert judge.steps == 2
    assert not sim.in_collision  # walls, obstacles, packs of this world: none touched


def test_a_body_goes_over_the_wire_whole_and_bad_ones_are_refused():
    b = body_of("FL-2", 12.35, Pose2D(1.0, 2.0, 0.3), DEFAULT_PARAMS, pack_pose=Pose2D(1.8, 2.2, 0.3))
    back = from_message(json.loads(json.dumps(to_message(b))))
    assert back.serial == "FL-2" and back.t == 12.35 and back.pack_seen
    for p, q in zip(b.solids(), back.solids(), strict=True):
        assert np.allclose(p, q, atol=1e-5)
    msg = to_message(b)
    for broken in ({**msg, "parts": []}, {**msg, "t": "soon"}, {**msg, "parts": [[[0, 0], [1, float("nan")],
                                                                                  [1, 1]]]}):
        with pytest.raises(ValueError, match="bad body"):
            from_message(broken)


# --- exchange over a real broker --------------------------------------------------------------
@pytest.fixture(scope="module")
def broker():
    b = EmbeddedBroker(free_port())
    b.start()
    yield b
    b.stop()


def link(broker, serial: str, world: str, peers=("FL-1", "FL-2"), lag: int = 1) -> WorldLink:
    w = WorldLink(WorldConfig(broker.url, serial=serial, peers=peers, world=world, lag_periods=lag), DT)
    w.start()
    w.join(5.0)
    return w


@pytest.mark.parametrize("lag", [0, 1])
def test_two_links_step_within_their_lag_and_see_each_others_bodies_of_that_instant(broker, lag):
    a, b = link(broker, "FL-1", f"w1-{lag}", lag=lag), link(broker, "FL-2", f"w1-{lag}", lag=lag)
    try:
        assert not a.may_advance(0.0, DT)  # FL-2 not heard
        for i in range(3):  # each publishes its body at world times 0, 0.05, 0.10
            a.publish(body_of("FL-1", i * DT, Pose2D(i * 0.1, 0.0, 0.0), DEFAULT_PARAMS))
            b.publish(body_of("FL-2", i * DT, Pose2D(5.0, i * 0.1, 0.0), DEFAULT_PARAMS))

        def heard(w, t):
            w.poll()
            return w.may_advance(t, DT)

        wait_until(lambda: heard(a, 2 * DT) and heard(b, 2 * DT), 10.0, what="bodies exchanged")
        # FL-2 is at 0.10: FL-1 may go on from 0.10 + lag periods, not further
        assert a.may_advance((2 + lag) * DT, DT) and not a.may_advance((3 + lag) * DT, DT)
        # the body FL-1 steps against at 0.10 is FL-2's of exactly lag periods before
        (seen,) = a.bodies_at(2 * DT)
        assert seen.serial == "FL-2" and seen.t == pytest.approx((2 - lag) * DT)
        assert seen.pose.y == pytest.approx((2 - lag) * 0.1)
    finally:
        a.close()
        b.close()


PEER = """
import sys, time
from robot.geometry import Pose2D
from robot.params import DEFAULT_PARAMS
from robot.runtime.config import WorldConfig
from robot.runtime.world_link import WorldLink
from robot.sim.bodies import body_of
w = WorldLink(WorldConfig(sys.argv[1], serial="FL-2", peers=("FL-1", "FL-2"), world="w2"), 0.05)
w.start()
w.join(5.0)
w.publish(body_of("FL-2", 7.0, Pose2D(4.0, 1.0, 0.0), DEFAULT_PARAMS))
print("up", flush=True)
time.sleep(60)
"""


def test_a_killed_peer_stays_where_it_stopped_a_clean_one_leaves_and_a_joiner_takes_world_time(broker):
    a = link(broker, "FL-1", "w2")
    peer = subprocess.Popen([sys.executable, "-c", PEER, broker.url], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    try:
        assert peer.stdout.readline().strip() == "up"
        a.publish(body_of("FL-1", 7.0, Pose2D(1.0, 1.0, 0.0), DEFAULT_PARAMS))
        wait_until(lambda: (a.poll(), a.may_advance(7.0, DT))[1], 10.0, what="FL-2's body")
        assert a.may_advance(7.05, DT) and not a.may_advance(7.1, DT)  # one period ahead at most
        peer.kill()  # kill -9: the broker sends its last will
        peer.wait(10)
        wait_until(lambda: (a.poll(), a.may_advance(50.0, DT))[1], 10.0, what="FL-2 no longer waited for")
        (body,) = a.bodies_at(50.0)
        assert body.pose.x == pytest.approx(4.0) and a.presence["FL-2"] == "crashed"  # where it stopped
        # FL-2 comes back: it continues from its body, at the world's time
        b2 = link(broker, "FL-2", "w2")
        assert b2.own_last is not None and b2.own_last.pose.x == pytest.approx(4.0)
        assert b2.offset == pytest.approx(7.0)
        b2.close()  # a clean stop: it leaves FL-1's world
        wait_until(lambda: (a.poll(), a.bodies_at(7.0) == [])[1], 10.0, what="FL-2 left")
    finally:
        peer.kill()
        a.close()


def test_a_broker_restart_stands_the_world_still_then_it_goes_on():
    port = free_port()
    br = EmbeddedBroker(port)
    br.start()
    a, b = link(br, "FL-1", "w3"), link(br, "FL-2", "w3")
    try:
        a.publish(body_of("FL-1", 0.0, Pose2D(0.0, 0.0, 0.0), DEFAULT_PARAMS))
        b.publish(body_of("FL-2", 0.0, Pose2D(4.0, 0.0, 0.0), DEFAULT_PARAMS))
        wait_until(lambda: (a.poll(), a.may_advance(0.0, DT))[1], 10.0, what="FL-2 heard")
        br.stop()
        wait_until(lambda: not a.connected.is_set(), 10.0, what="link lost")
        a.publish(body_of("FL-1", DT, Pose2D(0.0, 0.0, 0.0), DEFAULT_PARAMS))
        time.sleep(0.3)
        a.poll()
        assert not a.may_advance(2 * DT, DT)  # nobody's time can be heard: FL-1 stands a period on
        br = EmbeddedBroker(port)
        br.start()
        b.publish(body_of("FL-2", DT, Pose2D(4.0, 0.0, 0.0), DEFAULT_PARAMS))  # sent once reconnected
        wait_until(lambda: (b.wait(0.05), b.poll(), b.connected.is_set() and b._send() is None)[2], 15.0,
                   what="FL-2 reconnected")
        wait_until(lambda: (a.wait(0.05), a.poll(), a.may_advance(2 * DT, DT))[2], 15.0, what="FL-1 goes on")
        # FL-1's body came back too (republished at its reconnection)
        wait_until(lambda: (b.wait(0.05), b.poll(), b.may_advance(2 * DT, DT))[2], 15.0, what="FL-2 goes on")
    finally:
        a.close()
        b.close()
        br.stop()


# --- the server's fleet set-up ----------------------------------------------------------------
def test_serials_starts_and_configs_of_a_fleet():
    stations = {"start": Pose2D(3.0, 7.5, 0.0), "start_2": Pose2D(17.0, 7.5, math.pi),
                "bay_1": Pose2D(6, 7, 1)}
    assert fleet_serials(3) == ["FL-1", "FL-2", "FL-3"]
    with pytest.raises(ValueError, match="1 to 8"):
        fleet_serials(0)
    assert fleet_starts(2, stations) == [stations["start"], stations["start_2"]]
    assert fleet_starts(2, stations, "bay_1; 1,2,0.5") == [stations["bay_1"], Pose2D(1.0, 2.0, 0.5)]
    with pytest.raises(ValueError, match="no station 'start_3'"):
        fleet_starts(3, stations)
    with pytest.raises(ValueError, match="entry 2 must be a station"):
        fleet_starts(2, stations, "start;nowhere")
    base = RuntimeConfig("map.yaml", seed=4)
    with pytest.raises(ValueError, match="would start touching"):
        fleet_configs(base, ["FL-1", "FL-2"], [Pose2D(0, 0, 0), Pose2D(0.5, 0.2, 0)], "mqtt://127.0.0.1:1",
                      None)
    configs = fleet_configs(base, ["FL-1", "FL-2"], [Pose2D(0, 0, 0), Pose2D(5, 0, 0)], "mqtt://127.0.0.1:1",
                            None)
    assert [c.world.serial for c in configs] == ["FL-1", "FL-2"]
    assert configs[0].world.world == configs[1].world.world and configs[1].world.peers == ("FL-1", "FL-2")
    assert configs[0].can.channel != configs[1].can.channel and [c.seed for c in configs] == [4, 5]


def test_a_pack_another_forklift_carries_leaves_this_world_and_comes_back_where_it_was_set_down():
    from robot.payload import CARRY_HEIGHT_M
    from robot.sim.bodies import PackMirror

    world = open_world()
    sim = ForkliftSimulator(world, DEFAULT_PARAMS, seed=1, start_pose=Pose2D(0.0, 0.0, 0.0), depth=False)
    stand = Pose2D(6.0, 2.0, 0.0)
    sim.spawn_pack("P1", stand)
    mirror = PackMirror()
    fl2 = Pose2D(5.6, 2.0, 0.0)
    carried = body_of("FL-2", 1.0, fl2, DEFAULT_PARAMS, pack_pose=stand, lift_height_m=CARRY_HEIGHT_M,
                      pack_id="P1")
    assert from_message(to_message(carried)).pack_id == "P1"
    assert mirror.follow(carried, sim) == []
    assert sim.pack_states() == []  # on FL-2's forks now: seen and judged as part of FL-2's body
    moved = Pose2D(3.0, -1.0, 0.5)
    mirror.follow(body_of("FL-2", 2.0, Pose2D(2.6, -1.2, 0.5), DEFAULT_PARAMS, pack_pose=moved,
                          lift_height_m=CARRY_HEIGHT_M, pack_id="P1"), sim)
    assert mirror.follow(body_of("FL-2", 3.0, Pose2D(2.6, -1.2, 0.5), DEFAULT_PARAMS), sim) == []
    ((pid, pose, on_forks),) = sim.pack_states()
    assert pid == "P1" and not on_forks and pose.distance_to(moved) < 1e-9


def test_a_station_with_two_forklifts_runs_both_and_puts_its_packs_into_both_worlds(tmp_path, broker):
    """The server's side of ``--robots 2`` (robot processes: the test-only fake, which speaks the
    command/state queues but not MQTT): two supervised processes, FL-1 the station's own."""
    from server.settings import Settings
    from server.station import Station

    settings = Settings(**{**fake_station_settings(tmp_path), "robots": 2, "mqtt_url": broker.url,
                           "map": Path(__file__).resolve().parents[1] / "maps" / "service_station.yaml",
                           "station_seed_packs": 2})
    station = Station(settings, robot_target=FAKE_TARGET)
    try:
        station.start()
        fl1, fl2 = station.fleet.supervisors
        assert station.supervisor is fl1 and station.own_serial() == "FL-1"
        assert [c.world.serial for c in station.fleet.configs] == ["FL-1", "FL-2"]
        assert station.fleet.configs[1].start_pose.distance_to(Pose2D(17.0, 7.5, 0.0)) < 1e-9  # start_2
        assert fl1.lock_path is not None and fl2.lock_path is None
        wait_until(lambda: fl1.has_current_state and fl2.has_current_state, 60.0, what="both report")
        seeded = {b["id"] for b in station.inventory.in_station()}
        assert len(seeded) == 2
        def packs(sup):
            return {p.pack_id for p in (sup.latest().sim_packs or [])}

        wait_until(lambda: seeded <= packs(fl1) and seeded <= packs(fl2), 20.0, what="slot packs in both")
        van = station.swaps.van_arrived("B-FL 2", "bay_1", 30.0, "test", "operator")
        wait_until(lambda: van["battery_id"] in packs(fl1) and van["battery_id"] in packs(fl2), 20.0,
                   what="the van's pack in both worlds")
    finally:
        station.stop()
    assert not fl1.alive and not fl2.alive
