-- The same migration as 0002_robot_holds.sqlite.sql: which run holds each robot, so two
-- replicas starting runs for one robot at the same moment cannot both succeed (the robot is
-- the primary key; the second insert waits for the first to commit and then finds it).
CREATE TABLE IF NOT EXISTS robot_holds (robot TEXT PRIMARY KEY, run_id TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS robot_holds_by_run ON robot_holds (run_id);
INSERT INTO robot_holds (robot, run_id)
    SELECT json_array_elements_text(order_json::json), id FROM runs WHERE state = 'running'
    ON CONFLICT DO NOTHING;
