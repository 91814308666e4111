//! The wgpu executor of the schedule (work in progress: see issue "GPU runtime").

use crate::backend::{build_cpu, BuildReport, Error};
use sahbvh_kernels::{BuildConfig, TriangleMesh};

/// A GPU problem.
#[derive(Debug, Clone, thiserror::Error)]
pub enum GpuError {
    /// No adapter could be found.
    #[error("no GPU adapter found")]
    NoAdapter,
}

/// Builds on a GPU; with `fallback`, on the CPU when no adapter exists.
pub fn build_with_fallback(
    mesh: &TriangleMesh,
    config: &BuildConfig,
    fallback: bool,
) -> Result<BuildReport, Error> {
    if fallback {
        return build_cpu(mesh, config);
    }
    Err(GpuError::NoAdapter.into())
}
