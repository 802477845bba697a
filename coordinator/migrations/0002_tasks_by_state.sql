-- The tasks by state, so that counting them (`meander slurm autoscale` at each look,
-- `GET /v1/task-counts`) reads this small index instead of every task row, which a
-- finished task's MSD snapshot makes large (BENCHMARKS.md has the figures), and so
-- that the coordinator's start-up finds its running and failed tasks without a scan.
-- A campaign made before this migration gets the index the next time a command that
-- writes to it opens it.

CREATE INDEX tasks_by_state ON tasks (state);
