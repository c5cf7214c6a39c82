-- The same migration as 0005_routes.sqlite.sql: named routes, SMR-CL programs saved from the
-- dashboard, with who saved them and when (Unix s).
CREATE TABLE IF NOT EXISTS routes (
    name TEXT PRIMARY KEY, program TEXT NOT NULL, saved_at DOUBLE PRECISION NOT NULL,
    saved_by TEXT NOT NULL
);
