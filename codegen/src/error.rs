//! Why a variant could not be produced.

use crate::stage::stage_list;
use crate::variant::{VariantKey, MIN_SMALL_CAPACITY, SMALL_CAPACITY, WORKGROUP_SIZES};
use sahbvh_kernels::rules::{self, MAX_BINS, MIN_BINS};

/// Why a variant could not be produced. Every message names the variant.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodegenError {
    /// Bins outside `2..=64`.
    #[error("variant {key}: bins = {} is outside {MIN_BINS}..={MAX_BINS}", key.bins)]
    BinsOutOfRange {
        /// The variant.
        key: VariantKey,
    },
    /// A work-group size not in [`WORKGROUP_SIZES`].
    #[error("variant {key}: work-group size {} is not one of {WORKGROUP_SIZES:?}", key.workgroup_size)]
    WorkgroupSize {
        /// The variant.
        key: VariantKey,
    },
    /// A small-kernel capacity that is not a power of two in range (or one given to another
    /// stage).
    #[error(
        "variant {key}: small capacity {} must be a power of two in \
         {MIN_SMALL_CAPACITY}..={SMALL_CAPACITY}, and only the small stage takes one",
        key.small_capacity
    )]
    SmallCapacity {
        /// The variant.
        key: VariantKey,
    },
    /// A refinement round for a stage without rounds, above `MAX_REFINE`, or with a bin count
    /// that cannot be refined.
    #[error(
        "variant {key}: refinement round {} needs the bin or split stage of the medium or \
         large tier, a round <= {}, and a power-of-two bin count >= 4",
        key.round, rules::MAX_REFINE
    )]
    Round {
        /// The variant.
        key: VariantKey,
    },
    /// A stage the tier does not have.
    #[error("variant {key}: the {} tier has no `{}` stage (its stages: {})", key.tier.name(), key.stage, stage_list(key.tier))]
    StageNotInTier {
        /// The variant.
        key: VariantKey,
    },
    /// Tera could not render the template.
    #[error("variant {key}: rendering template `{template}` failed: {message}")]
    Render {
        /// The variant.
        key: VariantKey,
        /// Template name.
        template: String,
        /// Tera's message, with its causes.
        message: String,
    },
    /// The rendered WGSL does not parse.
    #[error("variant {key}: WGSL parse error at line {line}: {message}\n{diagnostic}")]
    Parse {
        /// The variant.
        key: VariantKey,
        /// 1-based line in the rendered source (0 when naga gives none).
        line: u32,
        /// naga's message.
        message: String,
        /// naga's diagnostic with the source line.
        diagnostic: String,
    },
    /// The rendered WGSL parses but does not validate.
    #[error("variant {key}: WGSL validation error at line {line}: {message}\n{diagnostic}")]
    Validate {
        /// The variant.
        key: VariantKey,
        /// 1-based line in the rendered source (0 when naga gives none).
        line: u32,
        /// naga's message.
        message: String,
        /// naga's diagnostic with the source line.
        diagnostic: String,
    },
    /// A resource binding the host does not know.
    #[error(
        "variant {key}: binding `{name}` at @binding({binding}) is not a known role at that number"
    )]
    UnknownBinding {
        /// The variant.
        key: VariantKey,
        /// WGSL variable name.
        name: String,
        /// Its binding number.
        binding: u32,
    },
}
