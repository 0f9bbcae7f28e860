"""Traffic control by reservation (server/fleet/traffic.py): pure, no server, no robots.

The forklifts are moved by the test (one node per tick when their base allows it); the claims are
the invariant (no two ever hold a common resource), that everyone arrives, and the waits and
deadlock resolutions the API shows."""

from __future__ import annotations

import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from server.fleet.graph import derive
from server.fleet.traffic import Traffic, TrafficError
from tests.fleet_maps import station_graph, twin_rooms

STATION_GRAPH = station_graph()
TWIN_GRAPH = derive(twin_rooms(1.3))


def disjoint(t: Traffic) -> None:
    held = {v: t.held(v) for v in t.vehicles()}
    names = sorted(held)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert not held[a] & held[b], f"{a} and {b} both hold {sorted(held[a] & held[b])}"


def drive(t: Traffic, rng: random.Random, ticks: int = 300, log: list | None = None) -> int:
    """Step and move until nobody has a plan; each planned forklift moves one node with chance 0.7."""
    for k in range(ticks):
        r = t.step()
        disjoint(t)
        if log is not None:
            log.append((r, {v: t.held(v) for v in t.vehicles()}))
        for v in sorted(t.plans):
            p = t.plans[v]
            if p.released > p.at and rng.random() < 0.7:
                t.reached(v, p.at + 1)
                disjoint(t)
        if not t.plans:
            return k
    return -1


def test_head_on_in_a_narrow_aisle_one_waits_both_arrive():
    t = Traffic(TWIN_GRAPH)
    t.place("FL-1", "west")
    t.place("FL-2", "east")
    t.plan("FL-1", "east")
    t.plan("FL-2", "west")
    aisle = {g for e in TWIN_GRAPH.edges.values() for g in e.groups}
    assert len(aisle) == 1
    log: list = []
    assert drive(t, random.Random(1), log=log) >= 0
    assert t.parked == {"FL-1": "east", "FL-2": "west"}
    group = f"group:{aisle.pop()}"
    # one stood waiting while the other held the aisle
    assert any(w.vehicle != v and group in held[v] for r, held in log for w in r.waits.values() for v in held)
    assert not any(r.unresolved for r, _ in log)
    assert any(r.resolved for r, _ in log)  # each stands on the other's goal: one had to give way


def test_aisle_is_taken_whole_never_half():
    """A forklift entering the corridor holds it to its far end before it moves in."""
    t = Traffic(TWIN_GRAPH)
    t.place("FL-1", "west")
    p = t.plan("FL-1", "east")
    t.step()
    aisle_edges = [i for i, e in enumerate(p.edges) if TWIN_GRAPH.edges[e].groups]
    assert p.released > aisle_edges[-1]  # the released base runs past the last aisle edge


def test_place_and_reached_refuse_what_is_not_theirs():
    t = Traffic(TWIN_GRAPH)
    t.place("FL-1", "west")
    with pytest.raises(TrafficError, match="held by"):
        t.place("FL-2", "west")
    with pytest.raises(TrafficError, match="no node"):
        t.place("FL-2", "nowhere")
    p = t.plan("FL-1", "east")
    with pytest.raises(TrafficError, match="outside its base"):
        t.reached("FL-1", len(p.nodes) - 1)  # nothing released yet


def test_blocked_by_a_parked_forklift_is_reported():
    t = Traffic(TWIN_GRAPH)
    t.place("FL-1", "west")
    t.place("FL-2", "east")
    t.plan("FL-1", "east")
    r = None
    for _ in range(40):
        r = t.step()
        p = t.plans["FL-1"]
        if p.released > p.at:
            t.reached("FL-1", p.at + 1)
        if r.blocked_by_parked:
            break
    assert r.blocked_by_parked == {"FL-1": "FL-2"}
    assert "FL-2" in r.waits["FL-1"].reason


STOPS = sorted(n for n, node in STATION_GRAPH.nodes.items() if node.kind != "aisle")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(STOPS), st.sampled_from(STOPS)), min_size=2, max_size=3,
                unique_by=(lambda x: x[0], lambda x: x[1])),
       st.integers(0, 2**16))
def test_random_orders_never_give_two_forklifts_conflicting_resources(trips, seed):
    t = Traffic(STATION_GRAPH)
    res = STATION_GRAPH.resources()
    starts = [a for a, _ in trips]
    for i, a in enumerate(starts):  # starts that do not touch each other
        if any(res[a] & res[b] for b in starts[:i]):
            return
    for i, (a, _) in enumerate(trips):
        t.place(f"FL-{i + 1}", a)
    for i, (_, b) in enumerate(trips):
        if b in t.parked.values() and t.parked[f"FL-{i + 1}"] != b:
            continue
        t.plan(f"FL-{i + 1}", b)
    ticks = drive(t, random.Random(seed))
    assert ticks >= 0, f"not everyone arrived: {t.deadlocks_unresolved} unresolved deadlock(s)"
    assert t.deadlocks_unresolved == 0
