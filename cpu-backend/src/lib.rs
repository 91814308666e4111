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
//!
//! # CPU dispatch
//! The levels' passes over the references (binning, refinement binning, partition) are compiled
//! twice, for baseline x86-64 and for AVX2 with BMI, POPCNT and LZCNT, and the second runs where
//! the CPU has those (the `multiversion` crate checks once). They are the same source and the
//! same IEEE operations: the VEX encoding only drops register copies (about 13% of the build's
//! instructions on conference). Fused multiply-add is not among the features, so no product and
//! sum is ever contracted into one rounding, and the tree does not depend on the CPU. CI runs
//! this crate's tests and the scene snapshots on an emulated CPU without AVX as well.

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
