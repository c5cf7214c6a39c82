-- How many records (seqs 0..produced) each robot's agent gave out in each stream of a run, from
-- its AgentMsg::RecordEnds: a run's record is whole once every robot's are stored. A robot with
-- a row has reported; only ever raised.
CREATE TABLE IF NOT EXISTS record_ends (
    run_id TEXT NOT NULL, robot TEXT NOT NULL, stream TEXT NOT NULL, produced INTEGER NOT NULL,
    PRIMARY KEY (run_id, robot, stream)
) WITHOUT ROWID;
