"""The station's route graph: where forklifts may drive, for traffic control (VDA 5050 master side).

The graph is the master control's, not the vehicle's: a forklift still plans each edge's trajectory
itself with its own kinematics; the graph says which node-to-node moves exist, in which direction,
how fast, with which motions (``forward``: forks first, ``reverse``: backing, ``pivot``: a turn on the
spot at its ends), and which places are exclusive (``groups``, e.g. a narrow aisle, a bay's apron, a
slot's entry). Traffic control (``server.fleet.traffic``) reserves nodes and edges through the
*resources* this module derives from them: every element is its own resource, every named group is
one, and two elements whose swept areas overlap share one.

``derive`` builds a graph from a map: a node at every station, docking edges between a station and
its ``_dock`` (or an ``X_entry`` and its slot ``X``: forward in, reverse out), and a square lattice of
aisle nodes over the free space (keep-out zones count as occupied), linked to their neighbours and to
the stations wherever a straight corridor of the forklift's width is clear. Pure: numpy/scipy and
networkx, no IO.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

import networkx as nx
import numpy as np
from scipy import ndimage

from robot.footprint import circumscribed_radius
from robot.grid import OccupancyGrid
from robot.mapfile import MapBundle
from robot.params import DEFAULT_PARAMS

FORMAT_VERSION = 1
KINEMATICS = ("forward", "reverse", "pivot")
NODE_KINDS = ("station", "dock", "aisle")
STOP_COST_S = 4.0  # *assumed*: what a stop at a node costs (the vehicle stops at every node)


class GraphError(ValueError):
    """A route graph that is not one; the message names the element and field."""


@dataclass(frozen=True)
class Node:
    id: str
    x: float
    y: float
    kind: str = "aisle"  # station | dock | aisle
    theta: float | None = None  # the heading to arrive with (stations, docks); None: any
    pivot: bool = False  # the forklift may turn on the spot here (room for its circumscribed circle)
    groups: tuple[str, ...] = ()  # exclusive areas this node belongs to


@dataclass(frozen=True)
class Edge:
    id: str
    start: str
    end: str
    max_speed_mps: float
    kinematics: tuple[str, ...] = ("forward", "reverse")  # motions allowed on it
    groups: tuple[str, ...] = ()
    length_m: float = 0.0  # filled from the nodes


@dataclass
class DeriveOptions:
    """Figures of the derivation (all *assumed* but the robot's footprint)."""

    spacing_m: float = 2.0  # aisle lattice pitch
    half_width_m: float = DEFAULT_PARAMS.chassis_y_m[1]  # the forklift's half width (0.31 m)
    corridor_margin_m: float = 0.12  # clear space beside the forklift on an aisle edge
    pivot_radius_m: float = circumscribed_radius(DEFAULT_PARAMS)  # 0.91 m: room to turn on the spot
    pivot_margin_m: float = 0.10
    link_reach_m: float = 4.5  # the longest edge
    max_speed_mps: float = DEFAULT_PARAMS.max_speed_mps
    narrow_m: float = 2 * DEFAULT_PARAMS.chassis_y_m[1] * 2 + 0.3  # free width below which two cannot pass


@dataclass
class RouteGraph:
    """Nodes and directed edges (a two-way connection is two edges). ``robot_radius_m`` sets how
    close two forklifts may come: elements closer than twice it conflict."""

    nodes: dict[str, Node] = field(default_factory=dict)
    edges: dict[str, Edge] = field(default_factory=dict)
    robot_radius_m: float = circumscribed_radius(DEFAULT_PARAMS) + 0.15
    derived: bool = False
    _resources: dict[str, frozenset[str]] | None = field(default=None, repr=False, compare=False)
    _nx: nx.DiGraph | None = field(default=None, repr=False, compare=False)

    # --- queries -----------------------------------------------------------------------
    def out_edges(self, node_id: str) -> list[Edge]:
        return [e for e in self.edges.values() if e.start == node_id]

    def edge_between(self, a: str, b: str) -> Edge | None:
        return next((e for e in self.edges.values() if e.start == a and e.end == b), None)

    def nearest_node(self, x: float, y: float, kinds: Iterable[str] = NODE_KINDS) -> tuple[Node, float]:
        kinds = tuple(kinds)
        best = min((n for n in self.nodes.values() if n.kind in kinds),
                   key=lambda n: math.hypot(n.x - x, n.y - y))
        return best, math.hypot(best.x - x, best.y - y)

    def digraph(self) -> nx.DiGraph:
        if self._nx is None:
            g = nx.DiGraph()
            g.add_nodes_from(self.nodes)
            for e in self.edges.values():
                g.add_edge(e.start, e.end, id=e.id, cost=e.length_m / e.max_speed_mps + STOP_COST_S)
            self._nx = g
        return self._nx

    def route(self, start: str, goal: str, avoid: frozenset[str] = frozenset()) -> list[str] | None:
        """The cheapest node sequence start..goal (time at each edge's speed plus a stop per node),
        never using an element that needs a resource in ``avoid``; None when there is none."""
        if start not in self.nodes or goal not in self.nodes:
            raise GraphError(f"no node {start if start not in self.nodes else goal!r} in the route graph")
        res = self.resources()

        def weight(a: str, b: str, d: dict[str, Any]) -> float | None:
            if avoid and (res[d["id"]] & avoid or res[b] & avoid):
                return None
            return d["cost"]

        try:
            return nx.dijkstra_path(self.digraph(), start, goal, weight=weight)
        except nx.NetworkXNoPath:
            return None

    # --- resources ---------------------------------------------------------------------
    def resources(self) -> dict[str, frozenset[str]]:
        """Element id (node or edge) -> the resources holding it needs. Two forklifts may hold two
        elements at once only when these sets are disjoint."""
        if self._resources is None:
            out: dict[str, set[str]] = {}
            shapes: list[tuple[str, np.ndarray, np.ndarray]] = []
            for n in self.nodes.values():
                out[n.id] = {f"node:{n.id}", *(f"group:{g}" for g in n.groups)}
                p = np.array([n.x, n.y])
                shapes.append((n.id, p, p))
            for e in self.edges.values():
                a, b = self.nodes[e.start], self.nodes[e.end]
                pair = "|".join(sorted((e.start, e.end)))
                out[e.id] = {f"edge:{pair}", *(f"group:{g}" for g in e.groups)}
                shapes.append((e.id, np.array([a.x, a.y]), np.array([b.x, b.y])))
            reach = 2.0 * self.robot_radius_m
            for (i, p0, p1), (j, q0, q1) in itertools.combinations(shapes, 2):
                if out[i] & out[j]:
                    continue
                if segment_distance(p0, p1, q0, q1) < reach:
                    tag = f"near:{min(i, j)}|{max(i, j)}"
                    out[i].add(tag)
                    out[j].add(tag)
            self._resources = {k: frozenset(v) for k, v in out.items()}
        return self._resources

    # --- (de)serialisation --------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        def clean(d: dict[str, Any]) -> dict[str, Any]:
            d = {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
            return {k: v for k, v in d.items() if v is not None}

        return {
            "format": FORMAT_VERSION,
            "robot_radius_m": self.robot_radius_m,
            "derived": self.derived,
            "nodes": [clean(asdict(n)) for n in self.nodes.values()],
            "edges": [clean({k: v for k, v in asdict(e).items() if k != "length_m"})
                      for e in self.edges.values()],
        }

    @classmethod
    def from_json(cls, data: Any) -> RouteGraph:
        """Parse and check a graph; ``GraphError`` names the first bad field."""
        if not isinstance(data, dict):
            raise GraphError("route graph: expected an object with 'nodes' and 'edges'")
        unknown = set(data) - {"format", "robot_radius_m", "derived", "nodes", "edges"}
        if unknown:
            raise GraphError(f"route graph: unknown field(s) {sorted(unknown)}")
        if data.get("format", FORMAT_VERSION) != FORMAT_VERSION:
            raise GraphError(f"format: only {FORMAT_VERSION} is known, got {data.get('format')!r}")
        radius = _num(data.get("robot_radius_m", cls().robot_radius_m), "robot_radius_m", 0.1, 5.0)
        g = cls(robot_radius_m=radius, derived=bool(data.get("derived", False)))
        nodes, edges = data.get("nodes"), data.get("edges")
        if not isinstance(nodes, list) or not nodes:
            raise GraphError("nodes: expected a non-empty list")
        if not isinstance(edges, list):
            raise GraphError("edges: expected a list")
        for i, n in enumerate(nodes):
            node = _node(n, f"nodes[{i}]")
            if node.id in g.nodes:
                raise GraphError(f"nodes[{i}].id: {node.id!r} is used twice")
            g.nodes[node.id] = node
        for i, e in enumerate(edges):
            edge = _edge(e, f"edges[{i}]", g.nodes)
            if edge.id in g.edges or edge.id in g.nodes:
                raise GraphError(f"edges[{i}].id: {edge.id!r} is used twice")
            if g.edge_between(edge.start, edge.end) is not None:
                raise GraphError(f"edges[{i}]: a second edge {edge.start!r} -> {edge.end!r}")
            g.edges[edge.id] = edge
        return g


def _num(v: Any, where: str, lo: float, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or not lo <= v <= hi:
        raise GraphError(f"{where}: expected a number in [{lo}, {hi}], got {v!r}")
    return float(v)


def _id(v: Any, where: str) -> str:
    if not isinstance(v, str) or not v or len(v) > 64 or any(c.isspace() for c in v):
        raise GraphError(f"{where}: expected a non-empty id without spaces (max 64), got {v!r}")
    return v


def _groups(v: Any, where: str) -> tuple[str, ...]:
    if v is None:
        return ()
    if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
        raise GraphError(f"{where}.groups: expected a list of names")
    return tuple(v)


def _node(n: Any, where: str) -> Node:
    if not isinstance(n, dict):
        raise GraphError(f"{where}: expected an object")
    unknown = set(n) - {"id", "x", "y", "kind", "theta", "pivot", "groups"}
    if unknown:
        raise GraphError(f"{where}: unknown field(s) {sorted(unknown)}")
    kind = n.get("kind", "aisle")
    if kind not in NODE_KINDS:
        raise GraphError(f"{where}.kind: one of {NODE_KINDS}, got {kind!r}")
    theta = n.get("theta")
    return Node(
        id=_id(n.get("id"), f"{where}.id"),
        x=_num(n.get("x"), f"{where}.x", -1e5, 1e5),
        y=_num(n.get("y"), f"{where}.y", -1e5, 1e5),
        kind=kind,
        theta=None if theta is None else _num(theta, f"{where}.theta", -math.pi - 1e-6, math.pi + 1e-6),
        pivot=bool(n.get("pivot", False)),
        groups=_groups(n.get("groups"), where),
    )


def _edge(e: Any, where: str, nodes: dict[str, Node]) -> Edge:
    if not isinstance(e, dict):
        raise GraphError(f"{where}: expected an object")
    unknown = set(e) - {"id", "start", "end", "max_speed_mps", "kinematics", "groups"}
    if unknown:
        raise GraphError(f"{where}: unknown field(s) {sorted(unknown)}")
    start, end = _id(e.get("start"), f"{where}.start"), _id(e.get("end"), f"{where}.end")
    for key, nid in (("start", start), ("end", end)):
        if nid not in nodes:
            raise GraphError(f"{where}.{key}: unknown node {nid!r}")
    if start == end:
        raise GraphError(f"{where}: start and end are the same node {start!r}")
    kin = e.get("kinematics", ["forward", "reverse"])
    if not isinstance(kin, list) or not kin or not all(isinstance(k, str) for k in kin) \
            or not set(kin) <= set(KINEMATICS):
        raise GraphError(f"{where}.kinematics: a non-empty list of {KINEMATICS}, got {kin!r}")
    if not set(kin) & {"forward", "reverse"}:
        raise GraphError(f"{where}.kinematics: needs 'forward' or 'reverse' to move along the edge")
    a, b = nodes[start], nodes[end]
    return Edge(
        id=_id(e.get("id", f"{start}--{end}"), f"{where}.id"),
        start=start,
        end=end,
        max_speed_mps=_num(e.get("max_speed_mps", DEFAULT_PARAMS.max_speed_mps), f"{where}.max_speed_mps",
                           0.05, DEFAULT_PARAMS.max_speed_mps),
        kinematics=tuple(kin),
        groups=_groups(e.get("groups"), where),
        length_m=math.hypot(b.x - a.x, b.y - a.y),
    )


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """Shortest distance between segments p0p1 and q0q1 (a point is a segment of length 0)."""
    def point_seg(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        ab = b - a
        den = float(ab @ ab)
        t = 0.0 if den == 0.0 else min(max(float((p - a) @ ab) / den, 0.0), 1.0)
        return float(np.hypot(*(a + t * ab - p)))

    d1, d2 = p1 - p0, q1 - q0
    cross = lambda u, v: float(u[0] * v[1] - u[1] * v[0])  # noqa: E731
    den = cross(d1, d2)
    if den != 0.0:
        t = cross(q0 - p0, d2) / den
        u = cross(q0 - p0, d1) / den
        if 0.0 <= t <= 1.0 and 0.0 <= u <= 1.0:
            return 0.0
    return min(point_seg(p0, q0, q1), point_seg(p1, q0, q1), point_seg(q0, p0, p1), point_seg(q1, p0, p1))


# --- derivation from a map -------------------------------------------------------------------
def clearance_map(bundle: MapBundle) -> np.ndarray:
    """Metres from each cell centre to the nearest occupied, unknown or keep-out cell."""
    grid: OccupancyGrid = bundle.grid.copy()
    for z in bundle.zones:
        if z.kind == "keepout":
            grid.fill_polygon(z.polygon, 100)
    blocked = grid.occupied_mask(unknown_is_occupied=True)
    return ndimage.distance_transform_edt(~blocked) * grid.resolution


class _Clearance:
    def __init__(self, bundle: MapBundle) -> None:
        self.grid = bundle.grid
        self.dist = clearance_map(bundle)

    def at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        col, row = self.grid.world_to_cell(x, y)
        ok = self.grid.in_bounds(col, row)
        out = np.zeros(np.shape(col), dtype=float)
        out[ok] = self.dist[row[ok], col[ok]]
        return out

    def along(self, ax: float, ay: float, bx: float, by: float, median: bool = False) -> float:
        """The least (or the median) clearance along the segment (sampled at a quarter cell)."""
        n = max(2, int(math.hypot(bx - ax, by - ay) / (self.grid.resolution / 4)) + 1)
        t = np.linspace(0.0, 1.0, n)
        c = self.at(ax + t * (bx - ax), ay + t * (by - ay))
        return float(np.median(c) if median else c.min())


def _speed_cap(bundle: MapBundle, ax: float, ay: float, bx: float, by: float, vmax: float) -> float:
    from robot.grid import points_in_polygon

    t = np.linspace(0.0, 1.0, 21)
    pts = np.column_stack([ax + t * (bx - ax), ay + t * (by - ay)])
    cap = vmax
    for z in bundle.zones:
        if z.kind == "speed" and z.max_speed_mps is not None and points_in_polygon(pts, z.polygon).any():
            cap = min(cap, float(z.max_speed_mps))
    return cap


def dock_pairs(stations: Iterable[str]) -> list[tuple[str, str]]:
    """(approach, dock) pairs by the map's naming: ``X`` and ``X_dock``; ``X_entry`` and slot ``X``."""
    names = set(stations)
    pairs = [(s, f"{s}_dock") for s in sorted(names) if f"{s}_dock" in names]
    pairs += [(s, s.removesuffix("_entry")) for s in sorted(names)
              if s.endswith("_entry") and s.removesuffix("_entry") in names]
    return pairs


def derive(bundle: MapBundle, opts: DeriveOptions | None = None) -> RouteGraph:
    """The default route graph of a map (see the module docstring)."""
    o = opts or DeriveOptions()
    clr = _Clearance(bundle)
    corridor = o.half_width_m + o.corridor_margin_m
    pivot_need = o.pivot_radius_m + o.pivot_margin_m
    g = RouteGraph(derived=True)
    pairs = dock_pairs(bundle.stations)
    docks = {d for _, d in pairs}
    approach_of = {d: a for a, d in pairs}

    def add_edge(a: str, b: str, kin: tuple[str, ...], groups: tuple[str, ...] = ()) -> None:
        na, nb = g.nodes[a], g.nodes[b]
        speed = _speed_cap(bundle, na.x, na.y, nb.x, nb.y, o.max_speed_mps)
        g.edges[f"{a}--{b}"] = Edge(f"{a}--{b}", a, b, round(speed, 3), kin, groups,
                                    math.hypot(nb.x - na.x, nb.y - na.y))

    # stations
    for name, p in sorted(bundle.stations.items()):
        c = float(clr.at(np.array([p.x]), np.array([p.y]))[0])
        if name in docks:
            slot = approach_of[name] if name.endswith("_dock") else name
            group = (f"apron:{slot}",) if name.endswith("_dock") else (f"slot:{slot}",)
            g.nodes[name] = Node(name, p.x, p.y, "dock", p.yaw, False, group)
        else:
            g.nodes[name] = Node(name, p.x, p.y, "station", p.yaw, c >= pivot_need)
    for a, d in pairs:
        group = g.nodes[d].groups
        g.nodes[a] = Node(a, g.nodes[a].x, g.nodes[a].y, "station", g.nodes[a].theta, g.nodes[a].pivot, group)
        add_edge(a, d, ("forward",), group)  # forks first into the dock
        add_edge(d, a, ("reverse",), group)  # backing out

    def link(a: str, b: str) -> None:
        """Both ways; turning on the spot allowed at the ends where both have room for it."""
        both = g.nodes[a].pivot and g.nodes[b].pivot
        kin = ("forward", "reverse", "pivot") if both else ("forward", "reverse")
        add_edge(a, b, kin)
        add_edge(b, a, kin)

    # aisle nodes over the free space: candidates on a fine grid, taken by falling clearance (the
    # middle of an aisle first) at least ``spacing_m`` from every node already there
    x0, y0 = bundle.grid.origin.x, bundle.grid.origin.y
    w, h = bundle.grid.size_m
    step = o.spacing_m / 8
    cx, cy = np.meshgrid(np.arange(x0 + step / 2, x0 + w, step), np.arange(y0 + step / 2, y0 + h, step))
    cx, cy = cx.ravel(), cy.ravel()
    cc = clr.at(cx, cy)
    keep = cc >= corridor + o.corridor_margin_m  # room to stand in line with an edge
    order = np.lexsort((cx[keep], cy[keep], -np.round(cc[keep], 2)))
    placed = [(n.x, n.y) for n in g.nodes.values()]
    aisle: list[str] = []
    for x, y, c in zip(cx[keep][order], cy[keep][order], cc[keep][order], strict=True):
        if placed and min(math.hypot(x - px, y - py) for px, py in placed) < o.spacing_m:
            continue
        nid = f"a{len(aisle) + 1}"
        aisle.append(nid)
        placed.append((float(x), float(y)))
        g.nodes[nid] = Node(nid, round(float(x), 3), round(float(y), 3), "aisle", None, bool(c >= pivot_need))
    # links: every pair of (non-dock) nodes within reach along a clear corridor, thinned to the
    # relative neighbourhood graph (a-b goes when some c is linked to both and nearer to each), which
    # keeps the candidate graph connected without long edges across the hall
    free = [n for n in g.nodes.values() if n.kind != "dock"]
    cand: dict[frozenset[str], float] = {}
    for a, b in itertools.combinations(free, 2):
        d = math.hypot(a.x - b.x, a.y - b.y)
        if d <= o.link_reach_m and clr.along(a.x, a.y, b.x, b.y) >= corridor:
            cand[frozenset((a.id, b.id))] = d
    nbrs: dict[str, set[str]] = {}
    for pair in cand:
        a, b = tuple(pair)
        nbrs.setdefault(a, set()).add(b)
        nbrs.setdefault(b, set()).add(a)
    for pair, d in sorted(cand.items(), key=lambda kv: sorted(kv[0])):
        a, b = sorted(pair)
        if not any(cand[frozenset((a, c))] < d and cand[frozenset((c, b))] < d for c in nbrs[a] & nbrs[b]):
            link(a, b)
    # aisle nodes cut off from the stations (a pocket between parked vans) are of no use
    comps = list(nx.strongly_connected_components(g.digraph()))
    g._nx = None
    main = max(comps, key=lambda c: (sum(g.nodes[n].kind != "aisle" for n in c), len(c)))
    for comp in comps:
        if comp is not main:
            for nid in comp:
                if g.nodes[nid].kind == "aisle":
                    del g.nodes[nid]
    g.edges = {k: e for k, e in g.edges.items() if e.start in g.nodes and e.end in g.nodes}
    _mark_narrow(g, clr, o)
    return g


def _mark_narrow(g: RouteGraph, clr: _Clearance, o: DeriveOptions) -> None:
    """Aisle and station edges too narrow for two forklifts side by side (for most of their length:
    passing a pillar is not an aisle): each connected run of them is one exclusive group
    ``aisle:<n>`` (a forklift holds the whole run or none of it)."""
    def width(e: Edge) -> float:
        a, b = g.nodes[e.start], g.nodes[e.end]
        return 2 * clr.along(a.x, a.y, b.x, b.y, median=True)

    narrow = [e for e in g.edges.values() if not e.groups and width(e) < o.narrow_m]
    if not narrow:
        return
    u = nx.Graph()
    for e in narrow:
        u.add_edge(e.start, e.end)
    for k, comp in enumerate(sorted(nx.connected_components(u), key=lambda c: sorted(c))):
        name = f"aisle:{k + 1}"
        for e in narrow:
            if e.start in comp:
                g.edges[e.id] = Edge(e.id, e.start, e.end, e.max_speed_mps, e.kinematics, (*e.groups, name),
                                     e.length_m)
