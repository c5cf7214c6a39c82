-- convoy's tables (PostgreSQL). The same migration as 0001_init.sqlite.sql in PostgreSQL's
-- types: seconds since the Unix epoch as double precision, JSON bodies as text.
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE IF NOT EXISTS robots (
    id TEXT PRIMARY KEY, role TEXT, version TEXT, lidar TEXT, last_seen DOUBLE PRECISION,
    clock_offset_s DOUBLE PRECISION
);
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY, state TEXT NOT NULL, order_json TEXT NOT NULL, route TEXT NOT NULL,
    preset TEXT NOT NULL, created_at DOUBLE PRECISION NOT NULL, started_at DOUBLE PRECISION,
    finished_at DOUBLE PRECISION
);
CREATE TABLE IF NOT EXISTS param_versions (
    run_id TEXT NOT NULL, version BIGINT NOT NULL, robot TEXT, params TEXT NOT NULL,
    created_at DOUBLE PRECISION NOT NULL,
    PRIMARY KEY (run_id, version)
);
CREATE TABLE IF NOT EXISTS param_acks (
    run_id TEXT NOT NULL, version BIGINT NOT NULL, robot TEXT NOT NULL,
    acked_at DOUBLE PRECISION NOT NULL,
    PRIMARY KEY (run_id, version, robot)
);
CREATE TABLE IF NOT EXISTS events (
    id BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY, run_id TEXT, robot TEXT,
    t DOUBLE PRECISION NOT NULL, kind TEXT NOT NULL, detail TEXT NOT NULL, by_name TEXT
);
CREATE INDEX IF NOT EXISTS events_by_run ON events (run_id, id);
CREATE TABLE IF NOT EXISTS records (
    run_id TEXT NOT NULL, robot TEXT NOT NULL, stream TEXT NOT NULL, seq BIGINT NOT NULL,
    param_version BIGINT NOT NULL, body TEXT NOT NULL,
    PRIMARY KEY (run_id, robot, stream, seq)
);
