-- forklift-station schema, step 1: maps, missions, runs, access control.
-- Applied by server/db.py through sqlite-utils' migrations (one transaction per file).

CREATE TABLE maps (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    head_version_id INTEGER,           -- the newest version (edits build on it)
    created_at TEXT NOT NULL,
    created_by TEXT NOT NULL
);

CREATE TABLE map_versions (
    id INTEGER PRIMARY KEY,
    map_id INTEGER NOT NULL REFERENCES maps(id),
    version INTEGER NOT NULL,          -- 1, 2, 3 ... per map
    parent_version_id INTEGER REFERENCES map_versions(id),
    yaml_text TEXT NOT NULL,           -- the ROS map_server YAML as stored
    image_name TEXT NOT NULL,          -- file name the YAML refers to (e.g. station.pgm)
    image BLOB NOT NULL,               -- the image bytes (PGM or PNG)
    stations_json TEXT NOT NULL,       -- {"name": {"x":..,"y":..,"yaw":..}}
    zones_json TEXT NOT NULL,          -- [{"name":..,"kind":"keep_out"|"speed","polygon":[[x,y]..],..}]
    note TEXT NOT NULL DEFAULT '',
    created_at TEXT NOT NULL,
    created_by TEXT NOT NULL,
    UNIQUE (map_id, version)
);

CREATE TABLE missions (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL DEFAULT '',
    status TEXT NOT NULL,              -- queued running paused succeeded failed canceled
    current_step INTEGER,              -- index into mission_steps while running
    reason TEXT NOT NULL DEFAULT '',
    run_id INTEGER,
    created_at TEXT NOT NULL,
    created_by TEXT NOT NULL,
    started_at TEXT,
    ended_at TEXT
);
CREATE INDEX missions_status ON missions(status);

CREATE TABLE mission_steps (
    id INTEGER PRIMARY KEY,
    mission_id INTEGER NOT NULL REFERENCES missions(id),
    idx INTEGER NOT NULL,
    type TEXT NOT NULL,                -- navigate dock lift wait
    params_json TEXT NOT NULL,
    status TEXT NOT NULL,              -- pending running succeeded failed canceled
    reason TEXT NOT NULL DEFAULT '',
    started_at TEXT,
    ended_at TEXT,
    UNIQUE (mission_id, idx)
);

CREATE TABLE runs (
    id INTEGER PRIMARY KEY,
    mission_id INTEGER REFERENCES missions(id),
    map_version_id INTEGER REFERENCES map_versions(id),
    started_at TEXT NOT NULL,
    ended_at TEXT,
    robot_t0 REAL,                     -- robot clock at the start (sim time in simulation)
    robot_t1 REAL,
    outcome TEXT,                      -- succeeded failed canceled (NULL while running)
    reason TEXT NOT NULL DEFAULT '',
    distance_m REAL NOT NULL DEFAULT 0,
    final_error_m REAL,                -- estimate vs ground truth at the end (simulation only)
    max_error_m REAL
);

CREATE TABLE run_events (
    id INTEGER PRIMARY KEY,
    run_id INTEGER NOT NULL REFERENCES runs(id),
    at TEXT NOT NULL,
    robot_t REAL,
    kind TEXT NOT NULL,
    message TEXT NOT NULL,
    data_json TEXT NOT NULL DEFAULT '{}'
);
CREATE INDEX run_events_run ON run_events(run_id);

CREATE TABLE trajectory (
    id INTEGER PRIMARY KEY,
    run_id INTEGER NOT NULL REFERENCES runs(id),
    t REAL NOT NULL,                   -- robot clock
    x REAL NOT NULL, y REAL NOT NULL, yaw REAL NOT NULL,          -- estimate (map frame)
    true_x REAL, true_y REAL, true_yaw REAL                       -- simulator ground truth
);
CREATE INDEX trajectory_run ON trajectory(run_id);

CREATE TABLE tokens (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL,
    role TEXT NOT NULL,                -- viewer operator admin
    token_hash TEXT NOT NULL UNIQUE,   -- sha256 hex of the token; the token itself is never stored
    created_at TEXT NOT NULL,
    created_by TEXT NOT NULL,
    revoked_at TEXT
);

CREATE TABLE audit (
    id INTEGER PRIMARY KEY,
    at TEXT NOT NULL,
    who TEXT NOT NULL,
    role TEXT NOT NULL,
    action TEXT NOT NULL,
    target TEXT NOT NULL DEFAULT '',
    detail_json TEXT NOT NULL DEFAULT '{}'
);

CREATE TABLE kv (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
