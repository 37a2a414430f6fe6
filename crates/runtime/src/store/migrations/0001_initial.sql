-- Schema 1: the run's tables.
CREATE TABLE meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE terrains (
    id          INTEGER PRIMARY KEY,
    genome      TEXT NOT NULL,
    label       TEXT NOT NULL,
    parent      INTEGER REFERENCES terrains(id),
    status      TEXT NOT NULL CHECK (status IN ('active', 'archived', 'candidate', 'rejected')),
    generation  INTEGER NOT NULL,
    novelty     REAL,
    admitted    INTEGER NOT NULL DEFAULT 0,
    mutated     INTEGER NOT NULL DEFAULT 0,
    created_at  REAL NOT NULL
);
CREATE TABLE jobs (
    id           INTEGER PRIMARY KEY,
    kind         TEXT NOT NULL CHECK (kind IN ('specialist', 'child', 'evaluate')),
    spec         TEXT NOT NULL,
    state        TEXT NOT NULL CHECK (state IN ('queued', 'leased', 'done', 'failed')),
    attempt      INTEGER NOT NULL DEFAULT 0,
    failures     TEXT NOT NULL DEFAULT '[]',
    done_attempt INTEGER,
    done_worker  TEXT,
    created_at   REAL NOT NULL,
    finished_at  REAL
);
CREATE TABLE species (
    id          INTEGER PRIMARY KEY,
    name        TEXT NOT NULL UNIQUE,
    generation  INTEGER NOT NULL,
    blob        TEXT NOT NULL,
    niche       TEXT NOT NULL,
    provenance  TEXT NOT NULL,
    job         INTEGER NOT NULL UNIQUE REFERENCES jobs(id),
    created_at  REAL NOT NULL
);
CREATE TABLE edges (
    parent    INTEGER NOT NULL REFERENCES species(id),
    child     INTEGER NOT NULL REFERENCES species(id),
    schedule  TEXT NOT NULL,
    terrains  TEXT NOT NULL,
    PRIMARY KEY (parent, child),
    CHECK (parent < child)
);
CREATE TABLE evaluations (
    species            INTEGER NOT NULL REFERENCES species(id),
    terrain            INTEGER NOT NULL REFERENCES terrains(id),
    score              REAL NOT NULL,
    treats_per_episode REAL NOT NULL,
    episodes           INTEGER NOT NULL,
    job                INTEGER NOT NULL REFERENCES jobs(id),
    created_at         REAL NOT NULL,
    PRIMARY KEY (species, terrain)
);
CREATE TABLE leases (
    job          INTEGER PRIMARY KEY REFERENCES jobs(id),
    attempt      INTEGER NOT NULL,
    worker       TEXT NOT NULL,
    granted_at   REAL NOT NULL,
    last_seen    REAL NOT NULL,
    progress     TEXT
);
CREATE TABLE events (
    id    INTEGER PRIMARY KEY,
    at    REAL NOT NULL,
    text  TEXT NOT NULL
);
