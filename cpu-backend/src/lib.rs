//! # sahbvh-cpu: the CPU executor of the sahbvh schedule
//!
//! | module | what it is |
//! |---|---|
//! | [`binned`] | the paper's binned SAH builder, executing the shared level plans on rayon |
//! | [`sweep`] | full-sweep SAH reference builder (exact SAH over all object splits) |
//! | [`lbvh`] | LBVH (Morton codes, Karras 2012): the cheap, lower-quality end of the trade |
//! | [`hybrid`] | LBVH top levels, binned SAH below a cutoff |
//!
//! The binned builder produces the same canonical tree as the GPU backend, bit for bit.

mod bin;
pub mod binned;
mod binner;
mod emit;
pub mod hybrid;
mod lanes;
pub mod lbvh;
mod partition;
mod prepare;
mod reduce;
mod small;
mod split_simd;
pub mod sweep;

pub use binned::build;

/// Why a CPU build could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BuildError {
    /// The geometry is not buildable.
    #[error(transparent)]
    Mesh(#[from] sahbvh_kernels::MeshError),
    /// The parameters are not usable.
    #[error(transparent)]
    Config(#[from] sahbvh_kernels::ConfigError),
    /// The schedule stopped a build that made no progress (a bug, never bad input).
    #[error(transparent)]
    NoProgress(#[from] sahbvh_kernels::NoProgress),
}
