-- The same migration as 0003_tokens_sessions.sqlite.sql: named tokens and browser sessions,
-- as SHA-256 digests (hex), shared by every replica on the database.
CREATE TABLE IF NOT EXISTS tokens (
    name TEXT PRIMARY KEY, scope TEXT NOT NULL, token_sha256 TEXT NOT NULL,
    created_at DOUBLE PRECISION NOT NULL
);
CREATE TABLE IF NOT EXISTS sessions (
    id_sha256 TEXT PRIMARY KEY, name TEXT NOT NULL, expires_at DOUBLE PRECISION NOT NULL
);
