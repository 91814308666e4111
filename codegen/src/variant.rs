//! Variant keys: which rendering of which template, and the limits a key must respect.

use crate::error::CodegenError;
use crate::stage::{serialize_tier, stages_of, Stage};
use sahbvh_kernels::rules::{self, MAX_BINS, MIN_BINS};
use sahbvh_kernels::Tier;
use serde::Serialize;
use std::fmt;

/// Largest `BuildConfig::leaf_size` (its validation range is `1..=32`): the emit kernel sorts a
/// leaf in a private array of this many entries.
pub const MAX_LEAF_SIZE: u32 = 32;
/// The largest `small` kernel capacity (its default): `BuildConfig::small_below` is at most 512,
/// so a small subtree has at most 511 references; a build uses the smallest power of two that
/// holds `small_below - 1`.
pub const SMALL_CAPACITY: u32 = 512;
/// The smallest `small` kernel capacity (for `small_below` of at most 33).
pub const MIN_SMALL_CAPACITY: u32 = 32;
/// Work-group sizes a variant may use.
pub const WORKGROUP_SIZES: [u32; 5] = [64, 128, 256, 512, 1024];
/// The work-group size the runtime uses.
pub const DEFAULT_WORKGROUP_SIZE: u32 = 256;
/// Entry point of every kernel.
pub const ENTRY_POINT: &str = "main";
/// Most owner teams a binning work group forms (bounds the team bins' workgroup memory).
pub(crate) const MAX_TEAMS: u32 = 8;

/// One rendering of one template.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub struct VariantKey {
    /// The stage (template).
    pub stage: Stage,
    /// The tier whose tasks it works on.
    #[serde(serialize_with = "serialize_tier")]
    pub tier: Tier,
    /// Bins per axis, `2..=64`.
    pub bins: u32,
    /// Invocations per work group, one of [`WORKGROUP_SIZES`].
    pub workgroup_size: u32,
    /// References the `small` stage stages in workgroup memory: a power of two in
    /// [`MIN_SMALL_CAPACITY`]`..=`[`SMALL_CAPACITY`]; its tasks must have fewer. Other stages
    /// ignore it and keep the default.
    pub small_capacity: u32,
    /// Round of the `bin` and `partition` stages of the medium and large tiers: for `bin`, the
    /// binning round, 0 or a refinement round `1..=MAX_REFINE` (`BuildConfig::refine`), which
    /// runs the previous round's split search and bins over the windows it leaves; for
    /// `partition`, the last round, whose split search it runs first. Other stages: 0.
    pub round: u32,
}

impl VariantKey {
    /// The variant with the default work-group size.
    pub fn new(stage: Stage, tier: Tier, bins: u32) -> VariantKey {
        VariantKey {
            stage,
            tier,
            bins,
            workgroup_size: DEFAULT_WORKGROUP_SIZE,
            small_capacity: SMALL_CAPACITY,
            round: 0,
        }
    }

    /// True when `stage` of `tier` has refinement-round variants.
    pub fn has_rounds(stage: Stage, tier: Tier) -> bool {
        matches!(stage, Stage::Bin | Stage::Partition) && tier == Tier::Medium
    }

    /// File name of the rendered kernel: `bin.medium.b16.wgsl`, with `.w<N>` before the
    /// extension when the work-group size is not the default, `.c<N>` when a small
    /// kernel's capacity is not, and `.r<N>` for refinement round `N`.
    pub fn file_name(&self) -> String {
        let wg = if self.workgroup_size == DEFAULT_WORKGROUP_SIZE {
            String::new()
        } else {
            format!(".w{}", self.workgroup_size)
        };
        format!(
            "{}.{}.b{}{wg}{}.wgsl",
            self.stage.name(),
            self.tier.name(),
            self.bins,
            self.capacity_suffix()
        )
    }

    /// `.c<N>` for a small kernel of non-default capacity, `.r<N>` for a refinement round,
    /// else empty.
    fn capacity_suffix(&self) -> String {
        let mut s = String::new();
        if self.small_capacity != SMALL_CAPACITY {
            s += &format!(".c{}", self.small_capacity);
        }
        if self.round != 0 {
            s += &format!(".r{}", self.round);
        }
        s
    }

    /// Checks bins, work-group size, and that the stage exists in the tier.
    pub fn check(&self) -> Result<(), CodegenError> {
        if !(MIN_BINS..=MAX_BINS).contains(&self.bins) {
            return Err(CodegenError::BinsOutOfRange { key: *self });
        }
        if !WORKGROUP_SIZES.contains(&self.workgroup_size) {
            return Err(CodegenError::WorkgroupSize { key: *self });
        }
        if !stages_of(self.tier).contains(&self.stage) {
            return Err(CodegenError::StageNotInTier { key: *self });
        }
        let capacity_ok = if self.stage == Stage::Small {
            self.small_capacity.is_power_of_two()
                && (MIN_SMALL_CAPACITY..=SMALL_CAPACITY).contains(&self.small_capacity)
        } else {
            self.small_capacity == SMALL_CAPACITY
        };
        if !capacity_ok {
            return Err(CodegenError::SmallCapacity { key: *self });
        }
        if self.round != 0
            && (!VariantKey::has_rounds(self.stage, self.tier)
                || self.round > rules::MAX_REFINE
                || !rules::refinable_bins(self.bins))
        {
            return Err(CodegenError::Round { key: *self });
        }
        Ok(())
    }
}

impl fmt::Display for VariantKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}.{}.b{}.w{}{}",
            self.stage.name(),
            self.tier.name(),
            self.bins,
            self.workgroup_size,
            self.capacity_suffix()
        )
    }
}

/// Every variant of the given bins, tiers and (when given) stages, in (bins, tier, stage) order.
/// Stages a tier does not have are left out.
pub fn variants(
    bins: &[u32],
    tiers: &[Tier],
    stages: Option<&[Stage]>,
    workgroup_size: u32,
) -> Vec<VariantKey> {
    let mut out = Vec::new();
    for &b in bins {
        for &tier in tiers {
            for stage in stages_of(tier) {
                if stages.is_none_or(|s| s.contains(&stage)) {
                    out.push(VariantKey {
                        workgroup_size,
                        ..VariantKey::new(stage, tier, b)
                    });
                }
            }
        }
    }
    out
}
