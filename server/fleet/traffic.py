"""Traffic control by reservation: which part of its route each forklift may drive now.

Every forklift holds the resources (``RouteGraph.resources``) of the nodes and edges from where it
is to the end of its *released base*; the rest of its route is the *horizon*, announced but not
driven. No two forklifts ever hold a common resource: that is the invariant everything here keeps,
and what the tests check with random routes. A parked forklift holds its node.

The base grows (``step``) node by node while the next edge and node are free, at most
``lookahead`` nodes ahead, and it only ends where a forklift may stop: never inside a narrow aisle
(an edge group ``aisle:*``), so a run through an aisle is taken whole or not at all, and a forklift
waiting before an aisle never holds part of it. What is passed (``reached``) is released at once.

A forklift that cannot extend *waits*; ``waits`` says for what and for whom. When the waits form
a cycle (A waits for B, B for A) that is a deadlock: one of them (the lowest priority: the later
plan) is re-routed around what the others hold, or if no such route exists, sent to the nearest
free stopping node out of the way and then on to its goal; only when neither exists the deadlock
stays, reported as unresolved. A forklift blocked by a parked one is reported (``blocked_by_parked``)
so the master can move the parked one. Pure: no threads, no clocks.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import networkx as nx

from server.fleet.graph import RouteGraph

MAX_REROUTES = 50  # a plan changed this often is left alone (its deadlock is reported unresolved)


class TrafficError(ValueError):
    """A request traffic control refuses (unknown vehicle or node, a route not on the graph...)."""


@dataclass
class Plan:
    """One forklift's route: ``nodes[i]`` to ``nodes[i+1]`` by ``edges[i]``; it has reached
    ``nodes[at]`` and may drive up to ``nodes[released]``."""

    vehicle: str
    nodes: list[str]
    edges: list[str]
    priority: int  # lower goes first in a deadlock
    at: int = 0
    released: int = 0
    reroutes: int = 0
    yield_to: set[str] = field(default_factory=set)  # it gave way to these: it lets them pass first
    yield_at: int = 0  # ... once it stands at nodes[yield_at], the place it gave way at

    @property
    def goal(self) -> str:
        return self.nodes[-1]

    @property
    def done(self) -> bool:
        return self.at == len(self.nodes) - 1


@dataclass
class Wait:
    vehicle: str
    reason: str
    blockers: tuple[str, ...]
    element: str  # the edge or node it cannot take


@dataclass
class StepResult:
    extended: dict[str, int] = field(default_factory=dict)  # vehicle -> new released index
    waits: dict[str, Wait] = field(default_factory=dict)
    deadlocks: list[tuple[str, ...]] = field(default_factory=list)  # wait cycles this step
    resolved: list[tuple[str, str]] = field(default_factory=list)  # (vehicle, how) re-routed
    unresolved: list[tuple[str, ...]] = field(default_factory=list)
    blocked_by_parked: dict[str, str] = field(default_factory=dict)  # waiting vehicle -> parked one


class Traffic:
    def __init__(self, graph: RouteGraph, lookahead: int = 3) -> None:
        self.graph = graph
        self.res = graph.resources()
        self.lookahead = lookahead
        self.plans: dict[str, Plan] = {}
        self.parked: dict[str, str] = {}  # vehicle -> node it stands at (no plan)
        self.waits: dict[str, Wait] = {}
        self.deadlocks_found = 0
        self.deadlocks_unresolved = 0
        self.pinned: set[str] = set()  # parked forklifts that must not be moved (busy, offline)
        self._prio = 0
        self._stop_ok = self._stop_nodes()
        self._held: dict[str, frozenset[str]] = {}  # cache, cleared on every change
        self._stuck: set[frozenset[str]] = set()  # deadlocks left unresolved in the last step

    # --- what is held ---------------------------------------------------------------------
    def held(self, vehicle: str) -> frozenset[str]:
        got = self._held.get(vehicle)
        if got is None:
            got = self._held[vehicle] = self._compute_held(vehicle)
        return got

    def _compute_held(self, vehicle: str) -> frozenset[str]:
        p = self.plans.get(vehicle)
        if p is None:
            node = self.parked.get(vehicle)
            return self.res[node] if node is not None else frozenset()
        out: set[str] = set()
        for n in p.nodes[p.at:p.released + 1]:
            out |= self.res[n]
        for e in p.edges[p.at:p.released]:
            out |= self.res[e]
        return frozenset(out)

    def held_elements(self, vehicle: str) -> list[str]:
        """Node and edge ids held, in driving order (for drawing)."""
        p = self.plans.get(vehicle)
        if p is None:
            node = self.parked.get(vehicle)
            return [node] if node else []
        out = [p.nodes[p.at]]
        for i in range(p.at, p.released):
            out += [p.edges[i], p.nodes[i + 1]]
        return out

    def holders(self, resources: frozenset[str], but: str) -> set[str]:
        return {v for v in self.vehicles() if v != but and self.held(v) & resources}

    def vehicles(self) -> set[str]:
        return set(self.plans) | set(self.parked)

    # --- vehicles come, plan, move, go -------------------------------------------------------
    def place(self, vehicle: str, node: str) -> None:
        """The forklift stands at ``node`` (no plan). Refused if another holds any of it."""
        self._held.clear()
        if node not in self.graph.nodes:
            raise TrafficError(f"no node {node!r} in the route graph")
        others = self.holders(self.res[node], vehicle)
        if others:
            raise TrafficError(f"{vehicle} cannot stand at {node}: held by {sorted(others)}")
        self.plans.pop(vehicle, None)
        self.parked[vehicle] = node

    def remove(self, vehicle: str) -> None:
        """Forget the forklift and release all it holds: only once it is known to stand still."""
        self._held.clear()
        self.plans.pop(vehicle, None)
        self.parked.pop(vehicle, None)
        self.waits.pop(vehicle, None)

    def where(self, vehicle: str) -> str | None:
        p = self.plans.get(vehicle)
        return p.nodes[p.at] if p is not None else self.parked.get(vehicle)

    def plan(self, vehicle: str, goal: str) -> Plan:
        """Route the (parked) forklift from its node to ``goal``; nothing is released yet."""
        start = self.where(vehicle)
        if start is None:
            raise TrafficError(f"{vehicle} is not placed on the route graph")
        if self.plans.get(vehicle) is not None and not self.plans[vehicle].done:
            raise TrafficError(f"{vehicle} still drives to {self.plans[vehicle].goal}")
        nodes = self.graph.route(start, goal)
        if nodes is None:
            raise TrafficError(f"no route from {start} to {goal}")
        p = self._set_plan(vehicle, nodes)
        if p.done:  # already there
            self.reached(vehicle, 0)
        return p

    def _set_plan(self, vehicle: str, nodes: list[str], priority: int | None = None) -> Plan:
        edges = []
        for a, b in itertools.pairwise(nodes):
            e = self.graph.edge_between(a, b)
            if e is None:
                raise TrafficError(f"route {nodes}: no edge {a} -> {b}")
            edges.append(e.id)
        if priority is None:
            self._prio += 1
            priority = self._prio
        p = Plan(vehicle, nodes, edges, priority)
        self._held.clear()
        self.parked.pop(vehicle, None)
        self.plans[vehicle] = p
        return p

    def reached(self, vehicle: str, index: int) -> None:
        """The forklift reached ``nodes[index]`` of its plan: what lies behind is released; at the
        goal the forklift is parked there."""
        self._held.clear()
        p = self.plans.get(vehicle)
        if p is None:
            raise TrafficError(f"{vehicle} has no plan")
        if not p.at <= index <= p.released:
            raise TrafficError(f"{vehicle}: node index {index} is outside its base {p.at}..{p.released}")
        p.at = index
        if p.done:
            self.parked[vehicle] = p.goal
            del self.plans[vehicle]

    def cancel(self, vehicle: str, stopped_at: int | None = None) -> None:
        """Drop the plan: the forklift is parked at ``nodes[stopped_at]`` (default: the last node it
        reached). Call it once it stands still."""
        self._held.clear()
        p = self.plans.pop(vehicle, None)
        if p is not None:
            self.parked[vehicle] = p.nodes[p.at if stopped_at is None else stopped_at]

    # --- the base grows ----------------------------------------------------------------------
    def _stop_nodes(self) -> set[str]:
        """Nodes where a forklift may stop: not inside a narrow aisle (a node whose every edge
        belongs to one aisle group is inside it)."""
        inside = set()
        for nid in self.graph.nodes:
            es = [e for e in self.graph.edges.values() if nid in (e.start, e.end)]
            groups = [frozenset(g for g in e.groups if g.startswith("aisle:")) for e in es]
            if groups and all(groups) and frozenset.intersection(*groups):
                inside.add(nid)
        return set(self.graph.nodes) - inside

    def _try_extend(self, p: Plan) -> Wait | None:
        """Extend ``p``'s base by as many whole stretches (to a stopping node) as are free."""
        while p.released < len(p.nodes) - 1 and p.released - p.at < self.lookahead:
            need: set[str] = set()
            j = p.released
            while True:  # to the next node where it may stop
                need |= self.res[p.edges[j]] | self.res[p.nodes[j + 1]]
                j += 1
                if j == len(p.nodes) - 1 or p.nodes[j] in self._stop_ok:
                    break
            others = self.holders(frozenset(need), p.vehicle)
            for o in sorted(p.yield_to if p.released >= p.yield_at else ()):
                # after giving way, not back onto their way till they passed
                q = self.plans.get(o)
                if q is None or not need & self._ahead(q):
                    p.yield_to.discard(o)
                else:
                    others.add(o)
            if others:
                what = p.edges[p.released]
                clash = sorted((r for r in need if any(r in self.held(o) for o in others)),
                               key=lambda r: (not r.startswith("group:"), r))  # named areas first
                return Wait(p.vehicle, f"waits for {', '.join(sorted(others))} on the way to {p.nodes[j]}: "
                                       f"{', '.join(clash[:4])}{' ...' if len(clash) > 4 else ''}",
                            tuple(sorted(others)), what)
            p.released = j
            self._held.clear()
        return None

    def _ahead(self, q: Plan) -> set[str]:
        """The resources of what is left of a plan's route."""
        out: set[str] = set()
        for x in q.nodes[q.at:] + q.edges[q.at:]:
            out |= self.res[x]
        return out

    def step(self) -> StepResult:
        """Extend every plan as far as it may (by priority), then find and resolve deadlocks."""
        out = StepResult()
        self.waits = {}
        for p in sorted(self.plans.values(), key=lambda q: q.priority):
            before = p.released
            w = self._try_extend(p)
            if p.released != before:
                out.extended[p.vehicle] = p.released
            if w is not None and p.released == p.at:  # only a forklift that must stand waits
                self.waits[p.vehicle] = w
        out.waits = dict(self.waits)
        for v, w in list(self.waits.items()):
            parked = [b for b in w.blockers if b in self.parked]
            if parked:
                out.blocked_by_parked[v] = parked[0]
                how = self._evade(parked[0], v)
                if how is not None:
                    out.resolved.append(how)
        wf = nx.DiGraph()
        for v, w in self.waits.items():
            for b in w.blockers:
                wf.add_edge(v, b)
        stuck: set[frozenset[str]] = set()
        for cycle in nx.simple_cycles(wf):
            cyc = tuple(cycle)
            if any(v not in self.waits for v in cyc):
                continue  # already resolved in this step
            out.deadlocks.append(cyc)
            known = frozenset(cyc) in self._stuck  # the same deadlock as in the last step
            self.deadlocks_found += not known
            how = self._resolve(cyc)
            if how is None:
                out.unresolved.append(cyc)
                stuck.add(frozenset(cyc))
                self.deadlocks_unresolved += not known
            else:
                out.resolved.append(how)
                for v in cyc:
                    self.waits.pop(v, None)
        self._stuck = stuck
        return out

    def _resolve(self, cycle: tuple[str, ...]) -> tuple[str, str] | None:
        """Re-route the cycle's lowest-priority forklift around what the others hold, else send it
        out of the way to the nearest free stopping node first."""
        for v in sorted(cycle, key=lambda x: -self.plans[x].priority):
            p = self.plans[v]
            others = frozenset().union(*(self.held(o) for o in self.vehicles() if o != v))
            here = p.nodes[p.released]
            mine = self.held(v)
            if p.reroutes >= MAX_REROUTES:
                continue
            alt = self.graph.route(here, p.goal, avoid=others - mine)
            if alt is not None and alt != p.nodes[p.released:]:
                self._replace(p, p.nodes[: p.released] + alt)
                via = alt[1] if len(alt) > 1 else alt[0]
                return v, f"re-routed around {', '.join(sorted(set(cycle) - {v}))} via {via}"
            # out of the way: the nearest node it may stop at, clear of the others' remaining routes,
            # reachable without the others' resources
            way: set[str] = set()
            for o in cycle:
                if o != v:
                    q = self.plans[o]
                    for x in q.nodes[q.at:] + q.edges[q.at:]:
                        way |= self.res[x]
            g = self.graph.digraph()

            def w(a: str, b: str, d: dict, banned: frozenset[str] = others - mine) -> float | None:
                return None if (self.res[d["id"]] | self.res[b]) & banned else d["cost"]

            paths = nx.single_source_dijkstra_path(g, here, weight=w)
            lengths = nx.single_source_dijkstra_path_length(g, here, weight=w)
            for node in sorted(paths, key=lambda n: (lengths[n], n)):
                if node == here or node not in self._stop_ok or self.graph.nodes[node].kind == "dock" \
                        or self.res[node] & way:
                    continue  # never into a dock: a slot or a van may be there
                onward = self.graph.route(node, p.goal)
                if onward is None:
                    continue
                self._replace(p, p.nodes[: p.released] + paths[node] + onward[1:], yield_=True)
                self.plans[v].yield_to = set(cycle) - {v}
                self.plans[v].yield_at = p.released + len(paths[node]) - 1
                for o in set(cycle) - {v}:  # never two giving way to each other
                    self.plans[o].yield_to.discard(v)
                return v, f"gives way to {', '.join(sorted(set(cycle) - {v}))} at {node}"
        return None

    def _evade(self, parked: str, waiting: str) -> tuple[str, str] | None:
        """Send an idle parked forklift out of a waiting one's way: to the nearest stopping node
        clear of the rest of the waiting one's route and of everyone else."""
        if parked in self.pinned or parked in self.plans:
            return None
        p = self.plans[waiting]
        way: set[str] = set()
        for x in p.nodes[p.at:] + p.edges[p.at:]:
            way |= self.res[x]
        others = frozenset().union(*(self.held(o) for o in self.vehicles() if o not in (parked, waiting)))
        here = self.parked[parked]
        banned = others - self.held(parked)

        def w(a: str, b: str, d: dict) -> float | None:
            return None if (self.res[d["id"]] | self.res[b]) & banned else d["cost"]

        paths = nx.single_source_dijkstra_path(self.graph.digraph(), here, weight=w)
        lengths = nx.single_source_dijkstra_path_length(self.graph.digraph(), here, weight=w)
        for node in sorted(paths, key=lambda n: (lengths[n], n)):
            if node == here or node not in self._stop_ok or self.graph.nodes[node].kind == "dock" \
                    or self.res[node] & (way | others):
                continue
            self._set_plan(parked, paths[node])  # a new plan: it goes after the waiting one
            return parked, f"moves out of {waiting}'s way to {node}"
        return None

    def _replace(self, p: Plan, nodes: list[str], yield_: bool = False) -> None:
        """A new route from the same base; one that gives way goes last from now on (the others
        take what it left before it comes back)."""
        kept_at, kept_rel = p.at, p.released
        if yield_:
            self._prio += 1
        q = self._set_plan(p.vehicle, nodes, priority=self._prio if yield_ else p.priority)
        q.at, q.released, q.reroutes = kept_at, kept_rel, p.reroutes + 1
        q.yield_to, q.yield_at = p.yield_to, p.yield_at
