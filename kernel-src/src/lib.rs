//! # sahbvh-kernels: the contract between the host and the build kernels
//!
//! One place for everything both backends must agree on, so that the CPU (rayon) backend and
//! the GPU (wgpu/WGSL) backend build the same tree bit for bit:
//!
//! | module | what it holds |
//! |---|---|
//! | [`layout`] | GPU-visible `#[repr(C)]` structs (node, primitive reference, bin, group assignment, ...) and their WGSL twins |
//! | [`config`] | [`BuildConfig`]: bins, leaf size, tier thresholds, triangles per group, K_T/K_I, presets |
//! | [`rules`] | the exact binning, SAH-comparison and partition rules (immune to FMA contraction) |
//! | [`plan`] | the breadth-first level planner and the schedule driver, [`LevelExecutor`] |
//! | [`mesh`] | the input triangles and their checks |
//! | [`bvh`] | the canonical output tree, its invariants, statistics, digest and JSON dump |
//! | [`rng`] | [`SeededRng`](rng::SeededRng), the one seeded generator of scenes, tests and benchmarks |
//! | [`templates`] | the WGSL tera templates (`kernel-src/templates/`), embedded at compile time |
//!
//! The algorithm is the GPU binned-SAH builder restated in `shared/design/paper.md`: 16 bins on
//! all three axes, breadth-first levels, `ceil(N/512)` work groups per node, three tiers, one
//! atomic per work group instead of a global prefix sum, leaves of at most 4 triangles.

pub mod bvh;
pub mod config;
pub mod layout;
pub mod mesh;
pub mod plan;
pub mod rng;
pub mod rules;
pub mod templates;

pub use bvh::{Bvh, InvalidTree, TreeStats};
pub use config::{BuildConfig, ConfigError};
pub use layout::{
    Aabb, Bin, GpuNode, GroupAssignment, LevelTask, NodeRecord, PrimRef, SmallSubtree,
    SplitDecision,
};
pub use mesh::{MeshError, TriangleMesh};
pub use plan::{
    next_level, plan_level, run_schedule, LevelExecutor, LevelPlan, NextLevel, NoProgress,
    PendingTask, ScheduleCounters, ScheduleStats, Tier,
};
