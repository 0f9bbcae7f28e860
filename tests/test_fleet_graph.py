"""The route graph derived from a map (server/fleet/graph.py): pure, no server."""

from __future__ import annotations

import itertools
import math

import networkx as nx
import numpy as np
import pytest

from robot.grid import points_in_polygon
from robot.mapfile import load_map
from server.fleet.graph import GraphError, RouteGraph, derive, dock_pairs
from server.settings import REPO_ROOT
from tests.fleet_maps import twin_rooms


@pytest.fixture(scope="module")
def station_map():
    return load_map(str(REPO_ROOT / "maps" / "service_station.yaml"))


@pytest.fixture(scope="module")
def station_graph(station_map):
    from tests.fleet_maps import station_graph as shared

    return shared()


def test_every_station_is_a_node_and_reachable_from_every_other(station_map, station_graph):
    g = station_graph
    assert set(station_map.stations) <= set(g.nodes)
    assert nx.is_strongly_connected(g.digraph())
    assert any(n.kind == "aisle" for n in g.nodes.values())
    for name, p in station_map.stations.items():
        assert (g.nodes[name].x, g.nodes[name].y) == (p.x, p.y)


def test_docks_are_entered_forks_first_and_left_backing(station_map, station_graph):
    g = station_graph
    pairs = dock_pairs(station_map.stations)
    assert ("bay_1", "bay_1_dock") in pairs and ("rack_2_entry", "rack_2") in pairs
    assert len(pairs) == 3 + 4 + 3
    for a, d in pairs:
        assert g.edge_between(a, d).kinematics == ("forward",)
        assert g.edge_between(d, a).kinematics == ("reverse",)
        assert g.nodes[d].kind == "dock" and g.nodes[d].theta == station_map.stations[d].yaw
        # a dock is reached only from its own approach: no shortcut into a slot
        assert {e.start for e in g.edges.values() if e.end == d} == {a}
        assert g.nodes[d].groups and set(g.nodes[d].groups) == set(g.nodes[a].groups)


def test_aisle_edges_leave_room_for_the_forklift_and_respect_speed_zones(station_map, station_graph):
    """Judged on the grid itself: no occupied, unknown or keep-out cell within the forklift's half
    width (0.31 m) of any non-docking edge; edges through the bay apron capped at its 0.3 m/s."""
    g, grid = station_graph, station_map.grid.copy()
    for z in station_map.zones:
        if z.kind == "keepout":
            grid.fill_polygon(z.polygon, 100)
    blocked = grid.occupied_mask(unknown_is_occupied=True)
    apron = next(z for z in station_map.zones if z.name == "bay_apron")
    angles = np.linspace(0, 2 * math.pi, 16, endpoint=False)
    for e in g.edges.values():
        a, b = g.nodes[e.start], g.nodes[e.end]
        t = np.linspace(0, 1, max(2, int(e.length_m / 0.05)))
        px, py = a.x + t * (b.x - a.x), a.y + t * (b.y - a.y)
        if e.kinematics != ("forward",) and e.kinematics != ("reverse",):
            for r in (0.0, 0.15, 0.31):
                col, row = grid.world_to_cell((px[:, None] + r * np.cos(angles)).ravel(),
                                              (py[:, None] + r * np.sin(angles)).ravel())
                assert grid.in_bounds(col, row).all() and not blocked[row, col].any(), e.id
        if points_in_polygon(np.column_stack([px, py]), apron.polygon).any():
            assert e.max_speed_mps <= 0.3, e.id
        else:
            assert e.max_speed_mps == 1.0, e.id


def test_a_corridor_too_narrow_to_pass_is_one_aisle_group():
    narrow = derive(twin_rooms(1.3))
    through = narrow.route("west", "east")
    edges = [narrow.edge_between(a, b) for a, b in itertools.pairwise(through)]
    groups = {g for e in edges for g in e.groups}
    assert len(groups) == 1 and next(iter(groups)).startswith("aisle:")
    inside = [e for e in edges if e.groups]
    assert sum(e.length_m for e in inside) >= 6.0  # the whole corridor, not a piece
    wide = derive(twin_rooms(3.4))
    assert not any(g.startswith("aisle:") for e in wide.edges.values() for g in e.groups)


def test_resources_conflict_exactly_when_elements_come_close(station_graph):
    g = station_graph
    res = g.resources()
    reach = 2 * g.robot_radius_m
    nodes = list(g.nodes.values())
    for i, a in enumerate(nodes):
        for b in nodes[i + 1:]:
            d = math.hypot(a.x - b.x, a.y - b.y)
            if d < reach:
                assert res[a.id] & res[b.id], (a.id, b.id)
            elif not set(a.groups) & set(b.groups):
                assert not res[a.id] & res[b.id], (a.id, b.id)
    e = g.edge_between("bay_1", "bay_1_dock")
    assert res[e.id] & res[g.edge_between("bay_1_dock", "bay_1").id]  # both ways are one corridor


def test_json_round_trip_and_errors_name_the_field(station_graph):
    data = station_graph.to_json()
    back = RouteGraph.from_json(data)
    assert back.to_json() == data
    assert back.resources() == station_graph.resources()
    bad = dict(data, edges=[*data["edges"][:3], dict(data["edges"][3], end="nowhere")])
    with pytest.raises(GraphError, match=r"edges\[3\]\.end: unknown node 'nowhere'"):
        RouteGraph.from_json(bad)
    bad = dict(data, nodes=[dict(data["nodes"][0], x="east"), *data["nodes"][1:]])
    with pytest.raises(GraphError, match=r"nodes\[0\]\.x"):
        RouteGraph.from_json(bad)
    bad = dict(data, edges=[dict(data["edges"][0], kinematics=["sideways"])])
    with pytest.raises(GraphError, match=r"edges\[0\]\.kinematics"):
        RouteGraph.from_json(bad)
    with pytest.raises(GraphError, match="used twice"):
        RouteGraph.from_json(dict(data, nodes=data["nodes"] + data["nodes"][:1]))
