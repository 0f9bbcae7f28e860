-- forklift-station schema, step 3: the route graph of a map version (issue 15, master control).
-- One graph per map version: derived from the map the first time it is asked for (derived = 1),
-- replaced whole by an edit (derived = 0); deleting the row goes back to the derived graph.

CREATE TABLE route_graphs (
    map_version_id INTEGER PRIMARY KEY REFERENCES map_versions(id),
    graph_json TEXT NOT NULL,          -- server/fleet/graph.py RouteGraph.to_json()
    derived INTEGER NOT NULL CHECK (derived IN (0, 1)),
    updated_at TEXT NOT NULL,
    updated_by TEXT NOT NULL
);
