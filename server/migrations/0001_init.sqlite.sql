-- convoy's tables (SQLite). The same migration as 0001_init.postgres.sql in SQLite's types;
-- IF NOT EXISTS so a database made before migrations were numbered takes it unchanged.
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value);
CREATE TABLE IF NOT EXISTS robots (
    id TEXT PRIMARY KEY, role TEXT, version TEXT, lidar TEXT, last_seen REAL, clock_offset_s REAL
);
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY, state TEXT NOT NULL, order_json TEXT NOT NULL, route TEXT NOT NULL,
    preset TEXT NOT NULL, created_at REAL NOT NULL, started_at REAL, finished_at REAL
);
CREATE TABLE IF NOT EXISTS param_versions (
    run_id TEXT NOT NULL, version INTEGER NOT NULL, robot TEXT, params TEXT NOT NULL,
    created_at REAL NOT NULL,
    PRIMARY KEY (run_id, version)
);
CREATE TABLE IF NOT EXISTS param_acks (
    run_id TEXT NOT NULL, version INTEGER NOT NULL, robot TEXT NOT NULL, acked_at REAL NOT NULL,
    PRIMARY KEY (run_id, version, robot)
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT, run_id TEXT, robot TEXT, t REAL NOT NULL,
    kind TEXT NOT NULL, detail TEXT NOT NULL, by_name TEXT
);
CREATE TABLE IF NOT EXISTS records (
    run_id TEXT NOT NULL, robot TEXT NOT NULL, stream TEXT NOT NULL, seq INTEGER NOT NULL,
    param_version INTEGER NOT NULL, body TEXT NOT NULL,
    PRIMARY KEY (run_id, robot, stream, seq)
) WITHOUT ROWID;
