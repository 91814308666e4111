//! The build stages (one template each) and which run per tier and level.

use sahbvh_kernels::Tier;
use serde::Serialize;
use std::fmt;

/// A build stage: one kernel template.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// PrimRefs from positions and indices; the root record's bounds.
    Prepare,
    /// Per-work-group bins merged into the task's set with atomics (medium and large tiers);
    /// round 0 initialises the child records and cursors, a refinement round first runs the
    /// previous round's split search in every work group.
    Bin,
    /// The last round's split search in every work group, then the partition with one atomic
    /// per group per side; child bounds.
    Partition,
    /// A whole small subtree on-chip, one work group each: every node binned, split and
    /// partitioned, the block written to scratch.
    Small,
    /// Inner nodes, leaves and their sorted prim indices, all tasks of a level (host planning;
    /// `plan` does it with GPU planning).
    Emit,
    /// GPU planning, one pass per level: emits the level's children and writes the next
    /// level's LevelTasks, task lists, group assignments, uniform, dispatch sizes and schedule
    /// statistics, and the small subtree roots among the level's children.
    Plan,
    /// One work group: the small subtrees' blocks' first nodes (a prefix sum of their sizes).
    SmallOffsets,
    /// The small subtrees' blocks copied into place, and their roots' nodes.
    SmallPlace,
}

impl Stage {
    /// Every stage.
    pub const ALL: [Stage; 8] = [
        Stage::Prepare,
        Stage::Bin,
        Stage::Partition,
        Stage::Small,
        Stage::Emit,
        Stage::Plan,
        Stage::SmallOffsets,
        Stage::SmallPlace,
    ];

    /// Lower-case name, as used in template and file names.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Prepare => "prepare",
            Stage::Bin => "bin",
            Stage::Partition => "partition",
            Stage::Small => "small",
            Stage::Emit => "emit",
            Stage::Plan => "plan",
            Stage::SmallOffsets => "small_offsets",
            Stage::SmallPlace => "small_place",
        }
    }

    /// The stage called `name`.
    pub fn from_name(name: &str) -> Option<Stage> {
        Stage::ALL.into_iter().find(|s| s.name() == name)
    }

    pub(crate) fn template(self) -> String {
        format!("{}.wgsl.tera", self.name())
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The stages one level runs for the tasks of `tier`, in dispatch order. The medium tier's
/// kernels run the large tier's tasks too, in the same dispatches (the planner lists the large
/// tier's work groups right after the medium tier's; every task, whatever its size, has one work
/// group per `triangles_per_group` references and merges its bins with atomics), so the large
/// tier has no variants of its own; the small tier has none either: its nodes are subtree
/// roots, built by the [`SMALL_STAGES`] after the levels.
pub fn level_stages(tier: Tier) -> &'static [Stage] {
    match tier {
        Tier::Small | Tier::Large => &[],
        Tier::Medium => &[Stage::Bin, Stage::Partition],
    }
}

/// The passes of one level with `refine` refinement rounds, in dispatch order, as
/// `(stage, round)`, for the medium and the large tier's tasks at once (the [`level_stages`]
/// of the medium tier): `bin` once per binning round (`0..=refine`; round `r > 0` first runs
/// round `r - 1`'s split search), then `partition` after the last round (it runs that round's
/// search first).
pub fn level_passes(refine: u32) -> Vec<(Stage, u32)> {
    let mut out: Vec<(Stage, u32)> = (0..=refine).map(|r| (Stage::Bin, r)).collect();
    out.push((Stage::Partition, refine));
    out
}

/// The GPU planner's stages, in dispatch order (after a level's tier stages).
pub const PLAN_STAGES: [Stage; 1] = [Stage::Plan];

/// The small subtrees' stages, in dispatch order, once after the levels: build every subtree
/// (one work group each), place the blocks (one work group), copy them into place.
pub const SMALL_STAGES: [Stage; 3] = [Stage::Small, Stage::SmallOffsets, Stage::SmallPlace];

/// Every stage that has a variant in `tier`: `prepare`, the tier's [`level_stages`] (for the
/// small tier the [`SMALL_STAGES`]), `emit` (medium and large) and the [`PLAN_STAGES`].
/// `prepare`, `emit` and the planner do not depend on the tier; a build compiles them in the
/// variant of its root's tier.
pub fn stages_of(tier: Tier) -> Vec<Stage> {
    let mut v = vec![Stage::Prepare];
    v.extend_from_slice(level_stages(tier));
    if tier != Tier::Small {
        v.push(Stage::Emit);
    }
    if tier == Tier::Small {
        v.extend_from_slice(&SMALL_STAGES);
    }
    v.extend_from_slice(&PLAN_STAGES);
    v
}

/// The tier called `name` (`small`, `medium`, `large`).
pub fn tier_from_name(name: &str) -> Option<Tier> {
    Tier::ALL.into_iter().find(|t| t.name() == name)
}

pub(crate) fn serialize_tier<S: serde::Serializer>(tier: &Tier, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(tier.name())
}

pub(crate) fn stage_list(tier: Tier) -> String {
    stages_of(tier)
        .iter()
        .map(|s| s.name())
        .collect::<Vec<_>>()
        .join(", ")
}
