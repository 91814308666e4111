//! The kernel interface beyond the contract structs: the resource each binding number names,
//! the per-level uniform, and the atomic view of `NodeRecord`. The host (runtime) and the
//! templates both take these from here, so a binding or a uniform field is named once.

use bytemuck::{Pod, Zeroable};
use sahbvh_kernels::layout::{WgslStruct, STRUCTS};
use serde::Serialize;

/// Every buffer a build kernel can bind, in binding-number order (all in bind group 0).
///
/// `*_in`/`*_out` pairs ping-pong between levels: level `L` reads `X[L % 2]` and writes
/// `X[(L + 1) % 2]`; `prepare` runs as "level -1" and writes `X[0]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// [`LevelParams`], the per-level uniform.
    Params,
    /// Vertex positions, three `f32` per vertex.
    Positions,
    /// Vertex indices, three `u32` per triangle.
    Indices,
    /// The references the level reads (`PrimRef`).
    RefsIn,
    /// The references the level writes (`PrimRef`).
    RefsOut,
    /// The records of the level's tasks (`NodeRecord`, the previous level's children).
    RecordsIn,
    /// The level's child records (`NodeRecord`, slot `2t + side`).
    RecordsOut,
    /// The tree (`GpuNode`).
    Nodes,
    /// The leaves' triangle numbers (`u32`).
    PrimIndices,
    /// Per task ordinal of the level (`LevelTask`).
    LevelTasks,
    /// GPU planning: per task ordinal of the next level (`LevelTask`), written by the planner
    /// while the level's own are still read (they ping-pong between levels).
    NextLevelTasks,
    /// Work-group assignments (`GroupAssignment`): the medium tier's groups, then the large
    /// tier's.
    Groups,
    /// Per binning round and task ordinal, the task's bins merged by its work groups with
    /// atomics, and its `SplitDecision` after that round (`u32` words; see the `task_sets`
    /// partial).
    TaskBins,
    /// Two `u32` per task ordinal: references taken on the left and the right; after the level,
    /// the child counts (the level summary the host reads back).
    Cursors,
    /// GPU planning: the next level's [`LevelParams`] (copied into `params` before it runs).
    NextParams,
    /// GPU planning: the next level's [`LevelDispatches`] (indirect dispatch arguments).
    DispatchArgs,
    /// GPU planning: the schedule's [`PlanStats`], summed over the levels.
    Stats,
    /// The small subtrees' roots (`SmallSubtree`), in the order of their node numbers.
    SmallRoots,
    /// Scratch for the small subtrees' blocks (`GpuNode`): the block of the root whose
    /// references start at `s` at `2 * s`, child indices relative to the block.
    SubtreeNodes,
    /// Per small subtree (`u32`): its block's size, then (in place) the block's first node.
    SubtreeSizes,
}

impl Role {
    /// Every role, in binding order.
    pub const ALL: [Role; 20] = [
        Role::Params,
        Role::Positions,
        Role::Indices,
        Role::RefsIn,
        Role::RefsOut,
        Role::RecordsIn,
        Role::RecordsOut,
        Role::Nodes,
        Role::PrimIndices,
        Role::LevelTasks,
        Role::NextLevelTasks,
        Role::Groups,
        Role::TaskBins,
        Role::Cursors,
        Role::NextParams,
        Role::DispatchArgs,
        Role::Stats,
        Role::SmallRoots,
        Role::SubtreeNodes,
        Role::SubtreeSizes,
    ];

    /// The binding number (in group 0).
    pub fn binding(self) -> u32 {
        Role::ALL.iter().position(|r| *r == self).expect("listed") as u32
    }

    /// The WGSL variable name every kernel uses for this resource.
    pub fn name(self) -> &'static str {
        match self {
            Role::Params => "params",
            Role::Positions => "positions",
            Role::Indices => "indices",
            Role::RefsIn => "refs_in",
            Role::RefsOut => "refs_out",
            Role::RecordsIn => "records_in",
            Role::RecordsOut => "records_out",
            Role::Nodes => "nodes",
            Role::PrimIndices => "prim_indices",
            Role::LevelTasks => "level_tasks",
            Role::NextLevelTasks => "next_level_tasks",
            Role::Groups => "groups",
            Role::TaskBins => "task_bins",
            Role::Cursors => "cursors",
            Role::NextParams => "next_params",

            Role::DispatchArgs => "dispatch_args",
            Role::Stats => "stats",
            Role::SmallRoots => "small_roots",
            Role::SubtreeNodes => "subtree_nodes",
            Role::SubtreeSizes => "subtree_sizes",
        }
    }

    /// The role of WGSL variable `name`.
    pub fn from_name(name: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.name() == name)
    }
}

/// One tier's share of a level's per-level arrays. 32 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct TierRange {
    /// First entry of the tier's work groups in [`Role::Groups`] (the large tier's follow the
    /// medium tier's: the level passes run both in one dispatch).
    pub group_offset: u32,
    /// Work groups of the tier.
    pub group_count: u32,
    /// Small tier: where the level's planner appends its subtree roots in
    /// [`Role::SmallRoots`]. Medium and large tiers: the tier's first task in the order
    /// `plan::plan_level` counts them (medium, then large; the task ordinals themselves follow
    /// the children's order).
    pub task_offset: u32,
    /// Tasks of the tier.
    pub task_count: u32,
    /// Large tier: the first of its partial reductions as `plan::plan_level` numbers them,
    /// which only the CPU executor runs (the GPU merges bins per task with atomics).
    pub partial_offset: u32,
    /// Large tier: its partial reductions (the CPU executor's).
    pub partial_count: u32,
    /// Padding (uniform arrays need a 16-byte stride).
    pub _pad: [u32; 2],
}
const _: () = assert!(std::mem::size_of::<TierRange>() == 32);

/// The per-level uniform every kernel reads. 160 bytes.
///
/// `tiers[0]` (the small tier) describes the small subtrees in [`Role::SmallRoots`]: its
/// `task_offset` is where the level's planner appends the roots among the level's children,
/// its `task_count` the roots kept so far (the subtree kernels' dispatch, which runs as the
/// level after the last one).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct LevelParams {
    /// Per tier, indexed small 0, medium 1, large 2 (the order of `Tier::ALL`).
    pub tiers: [TierRange; 3],
    /// Depth of the level (the root's is 0).
    pub level: u32,
    /// Node index of the left child of task ordinal 0.
    pub child_node_base: u32,
    /// Tasks in the level.
    pub task_count: u32,
    /// Triangles in the scene.
    pub triangle_count: u32,
    /// `BuildConfig::leaf_size`.
    pub leaf_size: u32,
    /// `BuildConfig::triangles_per_group`.
    pub triangles_per_group: u32,
    /// `BuildConfig::reduction_fan_in`.
    pub reduction_fan_in: u32,
    /// Always 0. The kernels XOR float bits with it so that the shader compiler, which cannot
    /// know its value, cannot rewrite float expressions across those points (see `opaque` in
    /// the common template).
    pub opaque_zero: u32,
    /// `BuildConfig::small_below` (GPU planning sorts tasks into tiers).
    pub small_below: u32,
    /// `BuildConfig::large_above`.
    pub large_above: u32,
    /// The device's `max_compute_workgroups_per_dimension` (GPU planning splits dispatches
    /// into x and y as the host does).
    pub max_workgroups_per_dimension: u32,
    /// Nodes of at least this many triangles get the refinement rounds
    /// (`BuildConfig::refine_from`; `u32::MAX` without rounds): by size, never by the tier a
    /// task runs in (the GPU may plan with `small_below` lowered).
    pub refine_from: u32,
    /// `BuildConfig::max_leaf` (the small kernel's leaf decision).
    pub max_leaf: u32,
    /// `K_T / K_I` as the leaf decision weighs it (`rules::traversal_weight`).
    pub traversal_weight: u32,
    /// `BuildConfig::refine_within` (which axes stay in the refinement rounds).
    pub refine_within: u32,
    /// Binning rounds of a level task, `1 + BuildConfig::refine`: the per-task bin sets the
    /// emission zeroes.
    pub rounds: u32,
}
const _: () = assert!(std::mem::size_of::<LevelParams>() == 160);

/// Work groups of one indirect dispatch (`dispatch_workgroups_indirect` arguments). 12 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct DispatchSize {
    /// Work groups along x (at most `max_workgroups_per_dimension`).
    pub x: u32,
    /// Work groups along y.
    pub y: u32,
    /// Always 1.
    pub z: u32,
}

/// The dispatch sizes of one level, written by the GPU planner of the level before. 36 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct LevelDispatches {
    /// The level passes (`bin` of every round, `partition`): one group per work group of the
    /// plan, the medium and the large tier's together.
    pub level_groups: DispatchSize,
    /// The small subtree kernels (`small`, `small_place`): one group per subtree once no
    /// level task is left, else none.
    pub small_subtrees: DispatchSize,
    /// The planner's pass over the level's children, one work group per block of them (it also
    /// emits them), and at least one: the planner of a level without tasks still writes the
    /// zero sizes of the level after it.
    pub plan_blocks: DispatchSize,
}
const _: () = assert!(std::mem::size_of::<LevelDispatches>() == 36);

/// What some of a level's children contribute to the next level (the planner's prefix sums
/// over the children). 32 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct PlanTotals {
    /// Children that become tasks (medium or large).
    pub tasks: u32,
    /// ... of them in the medium tier.
    pub medium: u32,
    /// ... in the large tier.
    pub large: u32,
    /// Work groups of the medium tasks.
    pub medium_groups: u32,
    /// Work groups of the large tasks.
    pub large_groups: u32,
    /// Partial reductions of the large tasks.
    pub large_partials: u32,
    /// Children that become small subtree roots.
    pub small: u32,
    /// Padding.
    pub _pad: u32,
}
const _: () = assert!(std::mem::size_of::<PlanTotals>() == 32);

/// What the GPU planner sums over a build: `ScheduleStats` plus the next level's size. 48 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct PlanStats {
    /// Levels that had tasks.
    pub levels: u32,
    /// Nodes created, the root included.
    pub nodes: u32,
    /// Tasks per tier (small, medium, large).
    pub tasks_per_tier: [u32; 3],
    /// Work groups per tier (small, medium, large).
    pub groups_per_tier: [u32; 3],
    /// Tasks of the level after the last planned one (0 once the tree is complete).
    pub next_tasks: u32,
    /// ... of them medium.
    pub next_medium: u32,
    /// ... of them large.
    pub next_large: u32,
    /// Small subtrees whose build stopped at a split with an empty side (an executor bug,
    /// reported as an error instead of a wrong tree).
    pub no_progress: u32,
}
const _: () = assert!(std::mem::size_of::<PlanStats>() == 48);

/// The kernel-interface structs in WGSL form, in declaration order.
pub const INTERFACE_STRUCTS: &[WgslStruct] = &[
    WgslStruct {
        name: "TierRange",
        fields: &[
            ("group_offset", "u32"),
            ("group_count", "u32"),
            ("task_offset", "u32"),
            ("task_count", "u32"),
            ("partial_offset", "u32"),
            ("partial_count", "u32"),
            ("pad0", "u32"),
            ("pad1", "u32"),
        ],
        rust_size: std::mem::size_of::<TierRange>(),
    },
    WgslStruct {
        name: "LevelParams",
        fields: &[
            ("tiers", "array<TierRange, 3>"),
            ("level", "u32"),
            ("child_node_base", "u32"),
            ("task_count", "u32"),
            ("triangle_count", "u32"),
            ("leaf_size", "u32"),
            ("triangles_per_group", "u32"),
            ("reduction_fan_in", "u32"),
            ("opaque_zero", "u32"),
            ("small_below", "u32"),
            ("large_above", "u32"),
            ("max_workgroups_per_dimension", "u32"),
            ("refine_from", "u32"),
            ("max_leaf", "u32"),
            ("traversal_weight", "u32"),
            ("refine_within", "u32"),
            ("rounds", "u32"),
        ],
        rust_size: std::mem::size_of::<LevelParams>(),
    },
    WgslStruct {
        name: "DispatchSize",
        fields: &[("x", "u32"), ("y", "u32"), ("z", "u32")],
        rust_size: std::mem::size_of::<DispatchSize>(),
    },
    WgslStruct {
        name: "LevelDispatches",
        fields: &[
            ("level_groups", "DispatchSize"),
            ("small_subtrees", "DispatchSize"),
            ("plan_blocks", "DispatchSize"),
        ],
        rust_size: std::mem::size_of::<LevelDispatches>(),
    },
    WgslStruct {
        name: "PlanTotals",
        fields: &[
            ("tasks", "u32"),
            ("medium", "u32"),
            ("large", "u32"),
            ("medium_groups", "u32"),
            ("large_groups", "u32"),
            ("large_partials", "u32"),
            ("small", "u32"),
            ("pad", "u32"),
        ],
        rust_size: std::mem::size_of::<PlanTotals>(),
    },
    WgslStruct {
        name: "PlanStats",
        fields: &[
            ("levels", "u32"),
            ("nodes", "u32"),
            ("tasks_per_tier", "array<u32, 3>"),
            ("groups_per_tier", "array<u32, 3>"),
            ("next_tasks", "u32"),
            ("next_medium", "u32"),
            ("next_large", "u32"),
            ("no_progress", "u32"),
        ],
        rust_size: std::mem::size_of::<PlanStats>(),
    },
];

/// Name of the atomic view of `NodeRecord`.
pub const NODE_RECORD_ATOMIC: &str = "NodeRecordAtomic";

fn declaration(name: &str, fields: &[(String, String)]) -> String {
    let body: String = fields
        .iter()
        .map(|(n, t)| format!("    {n}: {t},\n"))
        .collect();
    format!("struct {name} {{\n{body}}}\n")
}

/// WGSL declarations of [`INTERFACE_STRUCTS`] and of `NodeRecordAtomic`, the view of
/// `NodeRecord` that kernels merging bounds with global atomics bind: the same fields at the
/// same offsets, derived from the contract's field list (`vec3<u32>` becomes
/// `array<atomic<u32>, 3>`, which occupies the same 12 bytes; `u32` becomes `atomic<u32>`).
pub fn wgsl_interface_declarations() -> String {
    let mut out: Vec<String> = INTERFACE_STRUCTS
        .iter()
        .map(|s| {
            let fields: Vec<(String, String)> = s
                .fields
                .iter()
                .map(|(n, t)| (n.to_string(), t.to_string()))
                .collect();
            declaration(s.name, &fields)
        })
        .collect();
    let record = STRUCTS
        .iter()
        .find(|s| s.name == "NodeRecord")
        .expect("NodeRecord is a contract struct");
    let atomic_fields: Vec<(String, String)> = record
        .fields
        .iter()
        .map(|(n, t)| {
            let ty = match *t {
                "vec3<u32>" => "array<atomic<u32>, 3>",
                "u32" => "atomic<u32>",
                other => panic!("NodeRecord field {n}: no atomic view of {other}"),
            };
            (n.to_string(), ty.to_string())
        })
        .collect();
    out.push(declaration(NODE_RECORD_ATOMIC, &atomic_fields));
    out.join("\n")
}

/// Bytes of one task's bin set of one round (`task_bins`, the `task_sets` partial): per
/// `(axis, bin)` slot 8 `u32` (inverted low keys, count, high keys), then the index bits, three
/// unused words and a `SplitDecision` (12 words). Checked against the kernels' `SET_WORDS` of
/// every bin count in the tests.
pub fn task_set_size(bins: u32) -> u32 {
    4 * (task_set_decision_word(bins) + 12)
}

/// The `u32` word of a task's bin set (see [`task_set_size`]) where its `SplitDecision` starts
/// (the kernels' `DECISION_WORD`): after the slots' 8 words each, the index bits and three
/// unused words.
pub fn task_set_decision_word(bins: u32) -> u32 {
    3 * bins * 8 + 4
}
