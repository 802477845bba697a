-- SLURM jobs submitted for this campaign by `meander slurm submit`, `meander slurm
-- coordinator` and `meander slurm autoscale`, so that `meander status` can show them
-- and the autoscaler can count the active ones. Numbered 0100 to stay clear of the
-- farm's own migrations.

CREATE TABLE slurm_jobs (
    -- The id sbatch --parsable printed (for an array: the array job id).
    job_id       INTEGER PRIMARY KEY,
    kind         TEXT NOT NULL CHECK (kind IN ('worker', 'coordinator')),
    -- Array elements in this submission (1 for a plain job).
    array_size   INTEGER NOT NULL CHECK (array_size >= 1),
    -- Which command submitted it: 'submit', 'coordinator' or 'autoscale'.
    submitted_by TEXT NOT NULL,
    submitted_ms INTEGER NOT NULL,
    time_limit   TEXT NOT NULL,
    -- When sbatch printed `id;cluster`.
    cluster      TEXT,
    -- The script as submitted (for the record; small).
    script       TEXT NOT NULL
) STRICT;
