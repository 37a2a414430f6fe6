-- Schema 3: a lease is bound to its holder's zenoh session and carries a
-- key only the holder was told (issue 17). Leases of schema 2 get none: a
-- resumed run's workers claim afresh.
ALTER TABLE leases ADD COLUMN session TEXT NOT NULL DEFAULT '';
ALTER TABLE leases ADD COLUMN lease_key INTEGER NOT NULL DEFAULT 0;
