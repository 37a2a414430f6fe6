//! A job file that names a base file (`base = "../recipes/pup-ppo.toml"`)
//! says only what differs from it: the base is read first (and its own
//! base before it), and the file's tables are laid over it key by key. A
//! value the file gives replaces the base's; tables merge; arrays, arrays
//! of tables (`[[env.terrains]]`) among them, are replaced whole. The
//! `base` path is taken from the folder of the file that names it; every
//! other relative path of the merged job (URDF, checkpoints) from the job
//! file's folder, as without a base.

use std::path::{Path, PathBuf};

use crate::error::{parse_toml, read_config_text, resolve_beside, ConfigError};

/// The key that names a base file.
pub const BASE_KEY: &str = "base";

/// How many bases one job may stack (a guard against a runaway chain).
const MAX_DEPTH: usize = 8;

/// `text` (from `origin`) as a TOML table with its base chain merged
/// under it, or `None` when it names no base (the caller then parses the
/// text itself, keeping toml's line numbers in its errors).
pub(crate) fn merged_with_bases(
    text: &str,
    origin: &Path,
) -> Result<Option<toml::Table>, ConfigError> {
    let table: toml::Table = parse_toml(text, origin)?;
    if !table.contains_key(BASE_KEY) {
        return Ok(None);
    }
    let mut chain = vec![origin.to_path_buf()];
    merge_chain(table, origin, &mut chain).map(Some)
}

/// `table` (read from `file`) over its base, recursively.
fn merge_chain(
    mut table: toml::Table,
    file: &Path,
    chain: &mut Vec<PathBuf>,
) -> Result<toml::Table, ConfigError> {
    let Some(value) = table.remove(BASE_KEY) else {
        return Ok(table);
    };
    let invalid = |message: String| ConfigError::Invalid {
        file: file.to_path_buf(),
        field: BASE_KEY.into(),
        message,
    };
    let toml::Value::String(name) = value else {
        return Err(invalid(format!(
            "must be the path of a TOML file (a string), not {}",
            value.type_str()
        )));
    };
    let mut base = PathBuf::from(name);
    resolve_beside(file, &mut base);
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    };
    if chain.iter().any(|seen| same(seen, &base)) {
        let names: Vec<String> = chain
            .iter()
            .chain(std::iter::once(&base))
            .map(|p| p.display().to_string())
            .collect();
        return Err(invalid(format!("the bases loop: {}", names.join(" → "))));
    }
    if chain.len() > MAX_DEPTH {
        return Err(invalid(format!(
            "more than {MAX_DEPTH} bases stacked (a base names a base …)"
        )));
    }
    let text = read_config_text(&base)?;
    let under: toml::Table = parse_toml(&text, &base)?;
    chain.push(base.clone());
    let mut merged = merge_chain(under, &base, chain)?;
    lay_over(&mut merged, table);
    Ok(merged)
}

/// Lays `top` over `under`: tables merge key by key, anything else in
/// `top` replaces what `under` had.
fn lay_over(under: &mut toml::Table, top: toml::Table) {
    for (key, value) in top {
        match (under.get_mut(&key), value) {
            (Some(toml::Value::Table(u)), toml::Value::Table(t)) => lay_over(u, t),
            (_, value) => {
                under.insert(key, value);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let path = dir.join(name);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn a_file_lays_its_keys_over_its_base_chain() {
        let dir = tempfile::tempdir().unwrap();
        write(
            dir.path(),
            "recipes/root.toml",
            "seed = 1\n[ppo]\nsteps_per_env = 24\nlearning_rate = 1e-4\n",
        );
        write(
            dir.path(),
            "recipes/pup.toml",
            "base = \"root.toml\"\n[ppo]\nentropy_coef = 0.0\n[[env.terrains]]\nkind = \"flat\"\n",
        );
        let job = "base = \"recipes/pup.toml\"\nname = \"j\"\n[ppo]\nlearning_rate = 3e-4\n\
                   [[env.terrains]]\nkind = \"rough\"\n";
        let merged = merged_with_bases(job, &dir.path().join("job.toml"))
            .unwrap()
            .unwrap();
        let expected: toml::Table = toml::from_str(
            "seed = 1\nname = \"j\"\n[ppo]\nsteps_per_env = 24\nlearning_rate = 3e-4\n\
             entropy_coef = 0.0\n[[env.terrains]]\nkind = \"rough\"\n",
        )
        .unwrap();
        assert_eq!(merged, expected);
        assert!(merged_with_bases("name = \"j\"\n", Path::new("x.toml"))
            .unwrap()
            .is_none());
    }

    #[test]
    fn a_bad_base_is_named_with_its_file() {
        let dir = tempfile::tempdir().unwrap();
        let job = dir.path().join("job.toml");
        let err = |text: &str| merged_with_bases(text, &job).unwrap_err().to_string();
        let missing = err("base = \"nowhere.toml\"\n");
        assert!(
            missing.contains("nowhere.toml") && missing.contains("cannot read"),
            "{missing}"
        );
        let typed = err("base = 3\n");
        assert!(
            typed.contains("job.toml") && typed.contains("`base`") && typed.contains("string"),
            "{typed}"
        );
        write(dir.path(), "a.toml", "base = \"b.toml\"\n");
        write(dir.path(), "b.toml", "base = \"a.toml\"\n");
        let looped = err("base = \"a.toml\"\n");
        assert!(looped.contains("loop"), "{looped}");
        write(dir.path(), "broken.toml", "[ppo\n");
        let parse = err("base = \"broken.toml\"\n");
        assert!(parse.contains("broken.toml"), "{parse}");
    }
}
