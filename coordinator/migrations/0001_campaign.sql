-- The campaign: its spec and its tasks. Only the coordinator (and `meander init`)
-- writes; `meander status` / `results` read.

CREATE TABLE meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
) STRICT;

-- One row per (density, radius) grid point.
CREATE TABLE points (
    point_id INTEGER PRIMARY KEY,
    density  REAL NOT NULL,
    -- "inf" or the number as Rust prints it (shortest round-trip form).
    radius   TEXT NOT NULL,
    UNIQUE (density, radius)
) STRICT;

-- One row per (point, disorder seed): a task. Its disorder seed is a pure function
-- of the spec's master seed, the point and the seed index
-- (schemas::task_disorder_seed), so it is not stored.
CREATE TABLE tasks (
    task_id          INTEGER PRIMARY KEY,
    point_id         INTEGER NOT NULL REFERENCES points (point_id),
    seed_index       INTEGER NOT NULL,
    state            TEXT NOT NULL DEFAULT 'queued'
                     CHECK (state IN ('queued', 'running', 'done', 'failed')),
    attempts         INTEGER NOT NULL DEFAULT 0,
    lease_id         TEXT,
    worker           TEXT,
    lease_expires_ms INTEGER,
    seq              INTEGER,
    reason           TEXT,
    -- Of the latest accepted snapshot.
    simulated_time   REAL NOT NULL DEFAULT 0,
    events           INTEGER NOT NULL DEFAULT 0,
    d_estimate       REAL,
    snapshot         TEXT,
    checkpoint       TEXT,
    updated_ms       INTEGER
) STRICT;
