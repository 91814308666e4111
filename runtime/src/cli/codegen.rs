//! `sahbvh codegen`: writes the WGSL kernel variants and their manifest.

use sahbvh_codegen::{
    stages_of, tier_from_name, variants, Stage, VariantKey, DEFAULT_WORKGROUP_SIZE,
};
use sahbvh_kernels::Tier;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `sahbvh codegen`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Bin counts to render, comma-separated (each in 2..=64).
    #[arg(long, value_delimiter = ',', default_value = "16")]
    pub bins: Vec<u32>,
    /// Tiers to render (small, medium, large), comma-separated; all by default.
    #[arg(long, value_delimiter = ',')]
    pub tiers: Vec<String>,
    /// Stages to render (prepare, bin, reduce, split, partition, emit, small, small_offsets, small_place),
    /// comma-separated; every stage of each tier by default.
    #[arg(long, value_delimiter = ',')]
    pub stages: Vec<String>,
    /// Also render the refinement-round variants (`.r1` ..) of the level stages (`bin` of each
    /// round, `partition` after the last) for this many rounds (0..=3; the default config uses
    /// 2). Bin counts that cannot be refined (not a power of two >= 4) get none.
    #[arg(long, default_value_t = 2)]
    pub refine: u32,
    /// Invocations per work group (64, 128, 256, 512 or 1024).
    #[arg(long, default_value_t = DEFAULT_WORKGROUP_SIZE)]
    pub workgroup_size: u32,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `sahbvh codegen`.
pub fn run(a: Args) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let tiers: Vec<Tier> = if a.tiers.is_empty() {
        Tier::ALL.to_vec()
    } else {
        a.tiers
            .iter()
            .map(|t| {
                tier_from_name(t)
                    .ok_or_else(|| format!("unknown tier `{t}` (known: small, medium, large)"))
            })
            .collect::<Result<_, _>>()?
    };
    let stages: Option<Vec<Stage>> = if a.stages.is_empty() {
        None
    } else {
        let known = || {
            Stage::ALL
                .iter()
                .map(|s| s.name())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let parsed = a
            .stages
            .iter()
            .map(|s| {
                Stage::from_name(s)
                    .ok_or_else(|| format!("unknown stage `{s}` (known: {})", known()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        for s in &parsed {
            if !tiers.iter().any(|t| stages_of(*t).contains(s)) {
                let names: Vec<_> = tiers.iter().map(|t| t.name()).collect();
                return Err(format!(
                    "stage `{s}` exists in none of the tiers {}",
                    names.join(", ")
                )
                .into());
            }
        }
        Some(parsed)
    };
    if a.refine > sahbvh_kernels::rules::MAX_REFINE {
        return Err(format!(
            "--refine {} is above the most rounds a build may use ({})",
            a.refine,
            sahbvh_kernels::rules::MAX_REFINE
        )
        .into());
    }
    let mut keys = Vec::new();
    for key in variants(&a.bins, &tiers, stages.as_deref(), a.workgroup_size) {
        keys.push(key);
        if VariantKey::has_rounds(key.stage, key.tier)
            && sahbvh_kernels::rules::refinable_bins(key.bins)
        {
            keys.extend((1..=a.refine).map(|round| VariantKey { round, ..key }));
        }
    }
    let manifest = sahbvh_codegen::write_variants(&a.out, &keys)?;
    println!(
        "wrote {} kernel variants and manifest.json to {}",
        manifest.variants.len(),
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
