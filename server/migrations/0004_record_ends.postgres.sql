-- The same migration as 0004_record_ends.sqlite.sql: how many records each robot's agent gave
-- out in each stream of a run; a run's record is whole once every robot's are stored. A robot
-- with a row has reported; only ever raised.
CREATE TABLE IF NOT EXISTS record_ends (
    run_id TEXT NOT NULL, robot TEXT NOT NULL, stream TEXT NOT NULL, produced BIGINT NOT NULL,
    PRIMARY KEY (run_id, robot, stream)
);
