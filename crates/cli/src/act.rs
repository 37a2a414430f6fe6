//! `pedigree act`: a checkpoint's policy on observations given in a file,
//! printed as JSON (μ, σ, value): the reference a port of the policy (the
//! Python package's `load_policy`) is checked against.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use pedigree_learn::checkpoint;
use tch::{Device, Kind, Tensor};

/// `pedigree act`'s arguments.
#[derive(clap::Args, Debug)]
pub struct ActArgs {
    /// A checkpoint manifest (`*.json`) or a folder holding `latest.json`.
    checkpoint: PathBuf,
    /// A JSON file of raw observations: an array of rows, each of the
    /// checkpoint's `spec.obs_dim` numbers.
    #[arg(long)]
    obs: PathBuf,
}

/// `pedigree act`: prints `{"mean": [[..]], "std": [[..]], "value": [..]}`.
pub fn act(args: &ActArgs) -> Result<()> {
    let loaded = checkpoint::load_as_written(&args.checkpoint, Device::Cpu)
        .with_context(|| format!("checkpoint {}", args.checkpoint.display()))?;
    let text = std::fs::read_to_string(&args.obs)
        .with_context(|| format!("reading --obs {}", args.obs.display()))?;
    let rows: Vec<Vec<f32>> = serde_json::from_str(&text).with_context(|| {
        format!(
            "--obs {}: not a JSON array of rows of numbers",
            args.obs.display()
        )
    })?;
    let d = loaded.manifest.spec.obs_dim;
    if rows.is_empty() {
        bail!("--obs {}: no observations", args.obs.display());
    }
    if let Some((i, row)) = rows.iter().enumerate().find(|(_, r)| r.len() != d) {
        bail!(
            "--obs {}: row {i} has {} values, the checkpoint's spec.obs_dim is {d}",
            args.obs.display(),
            row.len()
        );
    }
    let flat: Vec<f32> = rows.concat();
    let x = Tensor::from_slice(&flat).view([rows.len() as i64, d as i64]);
    let policy = &loaded.policy;
    let (mean, std, value) = tch::no_grad(|| {
        let dist = policy.infer(&x);
        let value = policy.value(&policy.normalize(&x));
        (dist.mean, dist.std, value)
    });
    let matrix = |t: &Tensor| -> Result<Vec<Vec<f32>>> {
        Ok(Vec::<Vec<f32>>::try_from(
            t.to_kind(Kind::Float).contiguous(),
        )?)
    };
    let value: Vec<f32> = Vec::try_from(value.to_kind(Kind::Float).contiguous())?;
    println!(
        "{}",
        serde_json::json!({
            "checkpoint": loaded.path,
            "mean": matrix(&mean)?,
            "std": matrix(&std)?,
            "value": value,
        })
    );
    Ok(())
}
