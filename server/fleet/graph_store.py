"""Route graphs in the database, one per map version (migration 0003).

A version without a stored graph gets the one ``derive`` builds from its stations and free space,
stored at once so it stays the same for that version; an edit replaces it whole (validated first:
nothing is stored when it is not a graph, or a node lies off the map); ``reset`` drops the edit.
"""

from __future__ import annotations

import json
from typing import Any

from server.db import Store, utcnow
from server.fleet.graph import GraphError, RouteGraph, derive
from server.maps import MapStore


class RouteGraphStore:
    def __init__(self, store: Store, maps: MapStore) -> None:
        self.store, self.maps = store, maps

    def get(self, name: str, version: int | None = None) -> tuple[dict[str, Any], RouteGraph]:
        """(map version row, its graph); derived and stored when there is none yet."""
        row = self.maps.version_row(name, version)
        return row, self.of_version(row["id"])

    def of_version(self, version_id: int) -> RouteGraph:
        rows = self.store.query("select graph_json from route_graphs where map_version_id = ?", [version_id])
        if rows:
            return RouteGraph.from_json(json.loads(rows[0]["graph_json"]))
        graph = derive(self.maps.bundle_of(version_id))
        with self.store.tx() as db:
            db.execute("insert or ignore into route_graphs values (?, ?, 1, ?, ?)",
                       [version_id, json.dumps(graph.to_json()), utcnow(), "derived"])
        return self.of_version(version_id)

    def put(self, name: str, version: int | None, data: Any, who: str) -> tuple[dict[str, Any], RouteGraph]:
        row = self.maps.version_row(name, version)
        graph = RouteGraph.from_json(data)
        graph.derived = False
        grid = self.maps.bundle_of(row["id"]).grid
        w, h = grid.size_m
        for n in graph.nodes.values():
            col, row_ = grid.world_to_cell(n.x, n.y)
            if not grid.in_bounds(col, row_):
                raise GraphError(f"node {n.id!r} at ({n.x}, {n.y}) is off the map ({w:.1f} m x {h:.1f} m)")
        with self.store.tx() as db:
            db.execute("insert or replace into route_graphs values (?, ?, 0, ?, ?)",
                       [row["id"], json.dumps(graph.to_json()), utcnow(), who])
        return row, graph

    def reset(self, name: str, version: int | None) -> tuple[dict[str, Any], RouteGraph]:
        row = self.maps.version_row(name, version)
        with self.store.tx() as db:
            db.execute("delete from route_graphs where map_version_id = ?", [row["id"]])
        return row, self.of_version(row["id"])
