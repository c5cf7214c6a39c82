-- Named tokens and browser sessions, in the store rather than files in the data directory, so
-- replicas on several machines share them. Only SHA-256 digests (hex) are kept: a copy of the
-- database gives no one a token or a session. `scope` is the token's scope as JSON.
CREATE TABLE IF NOT EXISTS tokens (
    name TEXT PRIMARY KEY, scope TEXT NOT NULL, token_sha256 TEXT NOT NULL,
    created_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS sessions (
    id_sha256 TEXT PRIMARY KEY, name TEXT NOT NULL, expires_at REAL NOT NULL
);
