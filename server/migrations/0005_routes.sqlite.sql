-- Named routes: SMR-CL programs saved from the dashboard (a drawn route), each under a name
-- that is its own, with who saved it and when (Unix s). Runs keep their route's text, so a
-- route removed here changes no run.
CREATE TABLE IF NOT EXISTS routes (
    name TEXT PRIMARY KEY, program TEXT NOT NULL, saved_at REAL NOT NULL, saved_by TEXT NOT NULL
) WITHOUT ROWID;
