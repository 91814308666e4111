//! Argument groups that several subcommands share (flattened into each one's `Args`), so a
//! flag means the same everywhere it appears.

use sahbvh::render::CameraOverrides;
use sahbvh::BuildConfig;

/// The build parameters: `--config`, with `--bins` and `--leaf-size` on top.
#[derive(clap::Args, Debug, Clone)]
pub struct ConfigArgs {
    /// Bins per axis (overrides --config).
    #[arg(long)]
    pub bins: Option<u32>,
    /// Nodes of at most this many triangles are always leaves (overrides --config's
    /// `leaf`; like `leaf=N`, it keeps the config's leaf rule: see `max_leaf`).
    #[arg(long)]
    pub leaf_size: Option<u32>,
    /// Refinement rounds of the split search of nodes of at least `refine_from` triangles,
    /// 0..=3 (overrides --config; the default config has 2, the paper 0).
    #[arg(long)]
    pub refine: Option<u32>,
    /// Build parameters: a preset (default, paper, fast, quality, frame) and/or key=value pairs on top
    /// of the default, e.g. `bins=8,leaf=4,small=256,large=32768,refine=2` (the format
    /// `sahbvh tune` prints).
    #[arg(long, default_value = "default")]
    pub config: String,
}

impl ConfigArgs {
    /// The validated configuration these flags describe.
    pub fn resolve(&self) -> Result<BuildConfig, sahbvh::kernels::ConfigError> {
        let mut config = BuildConfig::parse(&self.config)?;
        if let Some(bins) = self.bins {
            config.bins = bins;
        }
        if let Some(refine) = self.refine {
            config.refine = refine;
        }
        if let Some(leaf) = self.leaf_size {
            config = config.with_leaf_size(leaf);
        }
        config.validate()?;
        Ok(config)
    }
}

/// The camera: `--eye`, `--target`, `--fov`, each framed from the scene when absent.
#[derive(clap::Args, Debug, Clone)]
pub struct CameraArgs {
    /// Camera position `x,y,z` (default: framed from the scene's bounds).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    pub eye: Option<[f32; 3]>,
    /// Point looked at, `x,y,z` (default: the scene's centre, or along the room).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    pub target: Option<[f32; 3]>,
    /// Vertical field of view in degrees.
    #[arg(long)]
    pub fov: Option<f32>,
}

impl CameraArgs {
    /// What the automatic camera must keep.
    pub fn overrides(&self) -> CameraOverrides {
        CameraOverrides {
            eye: self.eye,
            target: self.target,
            fov_deg: self.fov,
        }
    }
}

/// Parses `x,y,z`.
pub fn parse_vec3(s: &str) -> Result<[f32; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!(
            "`{s}`: expected three comma-separated numbers x,y,z"
        ));
    }
    let mut v = [0.0f32; 3];
    for (k, p) in parts.iter().enumerate() {
        v[k] = p
            .parse()
            .map_err(|_| format!("`{s}`: `{p}` is not a number"))?;
        if !v[k].is_finite() {
            return Err(format!("`{s}`: `{p}` is not finite"));
        }
    }
    Ok(v)
}

/// How a GPU build runs: `--timestamps`, `--indirect-validation`.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct GpuArgs {
    /// Time every GPU pass with timestamps and report the time per stage (off by default:
    /// the timestamps cost time of their own).
    #[arg(long)]
    pub timestamps: bool,
    /// Let wgpu validate every indirect dispatch (a hidden validation pass and two barriers
    /// before each; off by default, since the GPU planner clamps its own dispatch sizes).
    #[arg(long)]
    pub indirect_validation: bool,
}

impl GpuArgs {
    /// The GPU builder options these flags describe, with `planning`.
    pub fn options(&self, planning: sahbvh::gpu::Planning) -> sahbvh::gpu::GpuOptions {
        sahbvh::gpu::GpuOptions {
            timestamps: self.timestamps,
            indirect_validation: self.indirect_validation,
            planning,
        }
    }
}
