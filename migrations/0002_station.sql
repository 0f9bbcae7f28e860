-- forklift-station schema, step 2: the battery-exchange station (issue 13).
-- Bays and slots come from the active map's stations; batteries have exactly one location (a slot,
-- a van, or the forks), which the schema enforces: one location column set, each slot, van and the
-- forks holding at most one battery. Swap jobs run as missions; their phases are kept here.

CREATE TABLE bays (
    name TEXT PRIMARY KEY,             -- bay_N: the approach pose in front of the van
    dock TEXT NOT NULL                 -- bay_N_dock: base_link when docked under the van's pack
);

CREATE TABLE slots (
    name TEXT PRIMARY KEY,             -- rack_N / shelf_N: base_link when docked under the pack
    entry TEXT NOT NULL,               -- rack_N_entry / shelf_N_entry: the pose to approach first
    kind TEXT NOT NULL                 -- rack | shelf
);

CREATE TABLE vans (
    id INTEGER PRIMARY KEY,
    plate TEXT NOT NULL,
    bay TEXT NOT NULL REFERENCES bays(name),
    arrived_at TEXT NOT NULL,
    departed_at TEXT,
    arrived_robot_t REAL,              -- station clock (robot time)
    departed_robot_t REAL
);
-- a plate and a bay are present at most once at a time
CREATE UNIQUE INDEX vans_present_plate ON vans(plate) WHERE departed_at IS NULL;
CREATE UNIQUE INDEX vans_present_bay ON vans(bay) WHERE departed_at IS NULL;

CREATE TABLE batteries (
    id TEXT PRIMARY KEY,
    serial TEXT NOT NULL UNIQUE,
    capacity_kwh REAL NOT NULL CHECK (capacity_kwh > 0),
    soc REAL NOT NULL CHECK (soc >= 0 AND soc <= 100),
    charge_cycles REAL NOT NULL DEFAULT 0 CHECK (charge_cycles >= 0),
    health REAL NOT NULL DEFAULT 100 CHECK (health >= 0 AND health <= 100),
    slot TEXT UNIQUE REFERENCES slots(name),
    van_id INTEGER UNIQUE REFERENCES vans(id),
    on_forks INTEGER CHECK (on_forks = 1),
    created_at TEXT NOT NULL,
    -- exactly one location
    CHECK ((slot IS NOT NULL) + (van_id IS NOT NULL) + (on_forks IS NOT NULL) = 1)
);
CREATE UNIQUE INDEX batteries_one_on_forks ON batteries(on_forks) WHERE on_forks IS NOT NULL;

CREATE TABLE soc_history (
    id INTEGER PRIMARY KEY,
    battery_id TEXT NOT NULL REFERENCES batteries(id),
    robot_t REAL NOT NULL,
    soc REAL NOT NULL
);
CREATE INDEX soc_history_battery ON soc_history(battery_id, robot_t);

CREATE TABLE swap_jobs (
    id INTEGER PRIMARY KEY,
    bay TEXT NOT NULL REFERENCES bays(name),
    van_id INTEGER NOT NULL REFERENCES vans(id),
    plate TEXT NOT NULL,
    status TEXT NOT NULL,              -- queued waiting_battery running succeeded failed canceled interrupted
    phase TEXT,                        -- the running (or, when interrupted, the last confirmed) phase
    confirmed_phase TEXT,              -- the last phase whose outcome the robot confirmed
    depleted_battery_id TEXT REFERENCES batteries(id),
    charged_battery_id TEXT REFERENCES batteries(id),
    depleted_slot TEXT REFERENCES slots(name),
    charged_slot TEXT REFERENCES slots(name),
    mode TEXT NOT NULL DEFAULT 'swap', -- swap | abort (set down what is on the forks, then end)
    abort_slot TEXT REFERENCES slots(name), -- where an abort sets the pack on the forks down
    abort_battery_id TEXT REFERENCES batteries(id), -- the pack that abort sets down
    mission_id INTEGER REFERENCES missions(id),
    reason TEXT NOT NULL DEFAULT '',
    eta_s REAL,
    created_at TEXT NOT NULL,
    created_by TEXT NOT NULL,
    started_at TEXT,
    ended_at TEXT,
    robot_t0 REAL,
    robot_t1 REAL
);
CREATE INDEX swap_jobs_status ON swap_jobs(status);
-- one swap per forklift at a time: at most one job running or interrupted
CREATE UNIQUE INDEX swap_jobs_one_active ON swap_jobs((1)) WHERE status IN ('running', 'interrupted');

CREATE TABLE swap_phases (
    id INTEGER PRIMARY KEY,
    job_id INTEGER NOT NULL REFERENCES swap_jobs(id),
    idx INTEGER NOT NULL,
    name TEXT NOT NULL,
    status TEXT NOT NULL,              -- pending running succeeded failed canceled
    started_at TEXT,
    ended_at TEXT,
    robot_t0 REAL,
    robot_t1 REAL,
    mission_id INTEGER REFERENCES missions(id),
    UNIQUE (job_id, idx)
);
