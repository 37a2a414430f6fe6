-- Schema 2: scores became d* with a 95% interval (issue 14). Rows of
-- schema 1 hold the old median curriculum distance and no interval: they
-- read back as exact scores.
ALTER TABLE evaluations ADD COLUMN lo REAL;
ALTER TABLE evaluations ADD COLUMN hi REAL;
ALTER TABLE evaluations ADD COLUMN censored TEXT NOT NULL DEFAULT 'none'
    CHECK (censored IN ('none', 'below', 'above'));
ALTER TABLE evaluations ADD COLUMN sampled TEXT;
