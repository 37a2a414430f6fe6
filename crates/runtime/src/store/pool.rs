//! The pedigree and the terrain pool: terrains, species, their edges and
//! evaluations.

use super::*;

impl Store {
    /// Adds a terrain; returns its id.
    pub fn insert_terrain(
        &mut self,
        genome: &TerrainGenome,
        parent: Option<TerrainId>,
        status: TerrainStatus,
        generation: u32,
    ) -> Result<TerrainId> {
        let tx = self.conn.transaction()?;
        let t = self.clock.now();
        let id = insert_terrain(&tx, genome, parent, status, generation, t)?;
        tx.commit()?;
        Ok(id)
    }

    /// All terrains by id.
    pub fn terrains(&self) -> Result<Vec<Terrain>> {
        let mut st = self.conn.prepare(
            "SELECT id, genome, parent, status, generation, novelty, admitted, mutated, created_at FROM terrains ORDER BY id",
        )?;
        let rows = st.query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, String>(1)?,
                r.get::<_, Option<i64>>(2)?,
                r.get::<_, String>(3)?,
                r.get::<_, u32>(4)?,
                r.get::<_, Option<f64>>(5)?,
                r.get::<_, bool>(6)?,
                r.get::<_, bool>(7)?,
                r.get::<_, f64>(8)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (id, genome, parent, status, generation, novelty, admitted, mutated, created_at) =
                row?;
            out.push(Terrain {
                id: TerrainId(id),
                genome: unjson(&genome, "terrain genome")?,
                parent: parent.map(TerrainId),
                status: TerrainStatus::parse(&status)?,
                generation,
                novelty,
                admitted,
                mutated,
                created_at,
            });
        }
        Ok(out)
    }

    /// Marks a terrain as mutated (its mutants were proposed).
    pub fn mark_mutated(&mut self, terrain: TerrainId) -> Result<()> {
        self.conn
            .execute("UPDATE terrains SET mutated = 1 WHERE id = ?1", [terrain.0])?;
        Ok(())
    }

    /// Settles a round of candidates in one transaction: `admit` becomes
    /// active (counted for ANNECS, with its novelty), the rest are rejected,
    /// and `archive` (the oldest active ones beyond the cap) are archived.
    pub fn settle_candidates(
        &mut self,
        candidates: &[TerrainId],
        admit: Option<(TerrainId, f64)>,
        archive: &[TerrainId],
    ) -> Result<()> {
        let tx = self.conn.transaction()?;
        for &c in candidates {
            let (status, novelty, admitted) = match admit {
                Some((a, n)) if a == c => ("active", Some(n), true),
                _ => ("rejected", None, false),
            };
            let n = tx.execute(
                "UPDATE terrains SET status = ?2, novelty = ?3, admitted = ?4 WHERE id = ?1 AND status = 'candidate'",
                params![c.0, status, novelty, admitted],
            )?;
            if n != 1 {
                bail!("terrain {c} is not a candidate");
            }
        }
        for &a in archive {
            tx.execute(
                "UPDATE terrains SET status = 'archived' WHERE id = ?1 AND status = 'active'",
                [a.0],
            )?;
        }
        tx.commit()?;
        Ok(())
    }

    // ---- species, edges, evaluations ------------------------------------

    /// All species by id.
    pub fn species(&self) -> Result<Vec<Species>> {
        self.species_after(SpeciesId(0))
    }

    /// The species with ids above `id`, by id (those added since a
    /// reader last saw `id`: species rows never change once inserted).
    pub fn species_after(&self, id: SpeciesId) -> Result<Vec<Species>> {
        let mut st = self.conn.prepare_cached(
            "SELECT id, name, generation, blob, niche, provenance, job, created_at FROM species WHERE id > ?1 ORDER BY id",
        )?;
        let rows = st.query_map([id.0], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, String>(1)?,
                r.get::<_, u32>(2)?,
                r.get::<_, String>(3)?,
                r.get::<_, String>(4)?,
                r.get::<_, String>(5)?,
                r.get::<_, i64>(6)?,
                r.get::<_, f64>(7)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (id, name, generation, blob, niche, provenance, job, created_at) = row?;
            out.push(Species {
                id: SpeciesId(id),
                name,
                generation,
                blob,
                niche: unjson(&niche, "species niche")?,
                provenance: unjson(&provenance, "species provenance")?,
                job: JobId(job),
                created_at,
            });
        }
        Ok(out)
    }

    /// All edges.
    pub fn edges(&self) -> Result<Vec<Edge>> {
        self.edges_to_species_after(SpeciesId(0))
    }

    /// The edges into species with ids above `id`.
    pub fn edges_to_species_after(&self, id: SpeciesId) -> Result<Vec<Edge>> {
        let mut st = self.conn.prepare_cached(
            "SELECT parent, child, schedule, terrains FROM edges WHERE child > ?1 ORDER BY child, parent",
        )?;
        let rows = st.query_map([id.0], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, String>(2)?,
                r.get::<_, String>(3)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (parent, child, schedule, terrains) = row?;
            out.push(Edge {
                parent: SpeciesId(parent),
                child: SpeciesId(child),
                schedule: unjson(&schedule, "edge schedule")?,
                terrains: unjson(&terrains, "edge terrains")?,
            });
        }
        Ok(out)
    }

    /// All evaluations.
    pub fn evaluations(&self) -> Result<Vec<Evaluation>> {
        self.evaluations_of_species_after(SpeciesId(0))
    }

    /// The evaluations of species with ids above `id`.
    pub fn evaluations_of_species_after(&self, id: SpeciesId) -> Result<Vec<Evaluation>> {
        let mut st = self.conn.prepare_cached(
            "SELECT species, terrain, score, treats_per_episode, episodes, lo, hi, censored, sampled
             FROM evaluations WHERE species > ?1 ORDER BY species, terrain",
        )?;
        let rows = st.query_map([id.0], |r| {
            let score: f64 = r.get(2)?;
            let censored: String = r.get(7)?;
            let sampled: Option<String> = r.get(8)?;
            Ok((
                Evaluation {
                    species: SpeciesId(r.get(0)?),
                    terrain: TerrainId(r.get(1)?),
                    score,
                    interval: ScoreInterval {
                        d_star: score,
                        lo: r.get::<_, Option<f64>>(5)?.unwrap_or(score),
                        hi: r.get::<_, Option<f64>>(6)?.unwrap_or(score),
                        censored: Censoring::None,
                    },
                    sampled: None,
                    treats_per_episode: r.get(3)?,
                    episodes: r.get::<_, i64>(4)? as u64,
                },
                censored,
                sampled,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (mut e, censored, sampled) = row?;
            e.interval.censored = Censoring::from_name(&censored).ok_or_else(|| {
                anyhow!("unknown censoring `{censored}` in the evaluations table")
            })?;
            if let Some(text) = sampled {
                e.sampled = Some(serde_json::from_str(&text).with_context(|| {
                    format!(
                        "evaluation of species {} on terrain {}: sampled score `{text}`",
                        e.species, e.terrain
                    )
                })?);
            }
            out.push(e);
        }
        Ok(out)
    }
}

pub(super) fn insert_terrain(
    tx: &Transaction,
    genome: &TerrainGenome,
    parent: Option<TerrainId>,
    status: TerrainStatus,
    generation: u32,
    t: f64,
) -> Result<TerrainId> {
    tx.execute(
        "INSERT INTO terrains (genome, label, parent, status, generation, created_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
        params![json(genome), genome.to_string(), parent.map(|p| p.0), status.as_str(), generation, t],
    )?;
    Ok(TerrainId(tx.last_insert_rowid()))
}

pub(super) fn insert_score(
    tx: &Transaction,
    species: SpeciesId,
    s: &Score,
    job: JobId,
    t: f64,
) -> Result<()> {
    let finite = |i: &ScoreInterval| {
        i.d_star.is_finite() && i.lo.is_finite() && i.hi.is_finite() && i.lo <= i.hi
    };
    if !finite(&s.score)
        || !s.sampled.as_ref().is_none_or(finite)
        || !s.treats_per_episode.is_finite()
    {
        bail!(
            "score of species {species} on terrain {} is not finite",
            s.terrain
        );
    }
    tx.execute(
        "INSERT INTO evaluations (species, terrain, score, treats_per_episode, episodes, job, created_at,
                                  lo, hi, censored, sampled)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)
         ON CONFLICT(species, terrain) DO UPDATE SET score = excluded.score,
           treats_per_episode = excluded.treats_per_episode, episodes = excluded.episodes,
           job = excluded.job, created_at = excluded.created_at, lo = excluded.lo,
           hi = excluded.hi, censored = excluded.censored, sampled = excluded.sampled",
        params![
            species.0,
            s.terrain.0,
            s.score.d_star,
            s.treats_per_episode,
            s.episodes as i64,
            job.0,
            t,
            s.score.lo,
            s.score.hi,
            s.score.censored.name(),
            s.sampled.as_ref().map(json),
        ],
    )
    .with_context(|| format!("score of species {species} on terrain {}", s.terrain))?;
    Ok(())
}

/// Inserts a species named `s<id>` made by `job`, with its parent edges.
pub(super) fn insert_species(
    tx: &rusqlite::Transaction<'_>,
    job: JobId,
    species: &NewSpecies,
    t: f64,
) -> Result<SpeciesId> {
    tx.execute(
        "INSERT INTO species (name, generation, blob, niche, provenance, job, created_at)
         VALUES ('pending', ?1, ?2, ?3, ?4, ?5, ?6)",
        params![
            species.generation,
            species.blob,
            json(&species.niche),
            json(&species.provenance),
            job.0,
            t
        ],
    )?;
    let id = tx.last_insert_rowid();
    tx.execute(
        "UPDATE species SET name = ?2 WHERE id = ?1",
        params![id, format!("s{id}")],
    )?;
    for (parent, terrains) in &species.parents {
        tx.execute(
            "INSERT INTO edges (parent, child, schedule, terrains) VALUES (?1, ?2, ?3, ?4)",
            params![
                parent.0,
                id,
                json(&species.provenance.schedule),
                json(terrains)
            ],
        )
        .with_context(|| format!("edge {parent} → {id}"))?;
    }
    Ok(SpeciesId(id))
}
