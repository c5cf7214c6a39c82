-- Which run holds each robot (one row per robot of a run that is running), so a start that
-- needs a held robot is refused by the store itself, whichever server asks. Filled from the
-- runs running when the migration is applied; a run's rows go when it is over.
CREATE TABLE IF NOT EXISTS robot_holds (robot TEXT PRIMARY KEY, run_id TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS robot_holds_by_run ON robot_holds (run_id);
INSERT OR IGNORE INTO robot_holds (robot, run_id)
    SELECT j.value, runs.id FROM runs, json_each(runs.order_json) AS j
    WHERE runs.state = 'running';
