-- The tasks by state, so that counting them (`meander slurm autoscale` at each look,
-- `GET /v1/task-counts`, the coordinator's start-up) reads this small index instead
-- of every task row, whose MSD snapshot makes it up to a page on its own: at 200,000
-- finished tasks, 0.03 s instead of 3.5 s from a cold disk. A campaign made before
-- this migration gets the index the next time a writer opens it.

CREATE INDEX tasks_by_state ON tasks (state);
