-- The last lease of each task that ended by completing it or by a release, while
-- it is remembered (lease_core::ENDED_MEMORY_MS after it ended), so that a replay
-- of that last call (its answer lost) is answered as the first copy was also by a
-- coordinator restarted meanwhile: before this table only its memory knew them, and
-- a restarted one answered 409. A table of its own, not columns of `tasks`: columns
-- added to `tasks` would sit after its large snapshot and checkpoint in every row,
-- so that reading them at start-up would read every stored snapshot. Rows are
-- deleted when the lease is forgotten; a campaign made before this migration starts
-- with none (its earlier completions are not recognised, as before).

CREATE TABLE ended_leases (
    task_id      INTEGER PRIMARY KEY REFERENCES tasks (task_id),
    lease_id     TEXT NOT NULL,
    -- The seq of the completing report, or of the release.
    seq          INTEGER NOT NULL,
    -- The simulated time of the report that completed the task; NULL: released.
    completed_at REAL,
    -- When it ended, ms since the Unix epoch (the coordinator's clock).
    ended_ms     INTEGER NOT NULL
) STRICT;
