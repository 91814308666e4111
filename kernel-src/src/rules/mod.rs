//! The exact decision rules of the build: how a centroid is binned, how a split is scored, how
//! a reference is sent left or right. Both backends implement exactly these definitions (the
//! CPU backend calls these functions; the WGSL templates mirror them line by line), which is
//! why the two produce bit-identical trees.
//!
//! # Why these rules are immune to GPU float behaviour
//! GPU compilers may contract `a * b + c` into one fused multiply-add, and may use approximate
//! division; Rust does neither. So every float value that steers a decision is computed by a
//! single correctly rounded operation (one `+`, `-` or `*`, which IEEE 754 and the Vulkan
//! precision rules both require to be correctly rounded) whose result feeds a comparison, never
//! an addition:
//! - the quarter-space centroid `min * 0.25 + max * 0.25`: both products are exact (scaling by a
//!   power of two, while the result is a normal float: see the known limit below), so a fused
//!   and an unfused evaluation round the same exact sum once;
//! - bin thresholds `extent * F[k]` with `F[k] = fl(k / B)` computed on the host (Rust division
//!   is correctly rounded) and baked into the kernels as constants;
//! - the offset of a centroid `c - origin`, compared against a threshold;
//! - SAH costs are integers: bin boxes are quantized to a 2^15 grid over the node's box by
//!   comparisons against `extent * (j / 2^15)` (one isotropic grid per node) (again one exact-input product), then areas and
//!   `area * count` are computed in `u32`/`u64`, where arithmetic is exact.
//!
//! Single rounding is necessary but not sufficient on real GPU compilers: Mesa's compiler was
//! seen rewriting `(min * 0.25 + max * 0.25) - origin` into `fma(min, 0.25, max * 0.25 - origin)`,
//! i.e. reassociating ACROSS operations, which moved one bunny triangle to the next bin. The
//! kernels therefore pass each decision operand through `opaque()` (an XOR with a uniform that is
//! always zero), which no compiler can see through, so every value is computed exactly as here.
//!
//! Approximations are used only to *guess* a bin or grid index, which is then corrected with
//! the exact comparisons above, so the guess never changes the result.
//!
//! Known limit: for coordinates below `4 * f32::MIN_POSITIVE` (about 4.7e-38) the products by
//! 0.25 (centroid) and 0.5 ([`Quantizer`]) are subnormal and round, so they are no longer exact:
//! a GPU that fuses `min * 0.25 + max * 0.25` into one FMA, or that flushes subnormals to zero,
//! can compute a different centroid or grid cell there, and so a different tree (about 9% of
//! pairs of the 2000 smallest positive floats give a different fused centroid). A GPU that
//! neither fuses nor flushes gives the identical tree. Bounds themselves are merged as integer
//! keys and are never affected.

use crate::layout::{Aabb, Bin, SplitDecision};

mod axis_binning;
mod leaf;
mod quantizer;
mod refine;
mod sides;
mod split_search;
#[cfg(test)]
mod tests;

pub use axis_binning::*;
pub use leaf::*;
pub use quantizer::*;
pub use refine::*;
pub use sides::*;
pub use split_search::*;

/// Fewest bins per axis a build may use.
pub const MIN_BINS: u32 = 2;
/// Most bins per axis a build may use.
pub const MAX_BINS: u32 = 64;
