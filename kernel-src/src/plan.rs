//! The schedule: the breadth-first level planner and the loop that drives an executor.
//!
//! This is the one piece of host logic. Every level, ALL pending tasks (the nodes of one tree
//! level with more than `leaf_size` triangles) are processed together (the paper's breadth-first
//! scheme). The planner sorts them into tiers and produces, per tier, the per-work-group
//! assignments (task of each group, index of the group within its task) that every dispatch
//! receives. Both backends execute exactly these plans; they differ only in who runs a step.
//!
//! Only medium and large nodes (at least `small_below` triangles) are split level by level. A
//! child of fewer triangles (but more than a leaf's) becomes the root of a *small subtree*,
//! which one job (one work group on the GPU) builds to its leaves once the levels are done.
//!
//! Canonical node order falls out of the schedule: the root is node 0; the two children of
//! the level's task with ordinal `t` are nodes `child_node_base + 2t` (left) and `+ 2t + 1`
//! (right), so the shared top of the tree is numbered level by level, left before right. Then
//! every small subtree follows as one contiguous block (its root's descendants; the root itself
//! is a node of the top), blocks in the order of their roots' numbers. Inside a block, nodes
//! are numbered breadth-first too: the `k`-th inner node of the subtree in that order (its root
//! is the 0th) has its children at block positions `2k` and `2k + 1`. See
//! [`crate::layout::SmallSubtree`].

use crate::config::BuildConfig;
use crate::layout::{GroupAssignment, LevelTask};

/// The three kernel tiers of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum Tier {
    /// Fewer than `small_below` triangles: one work group builds the node's whole subtree
    /// on-chip, after the levels (see [`crate::layout::SmallSubtree`]).
    Small,
    /// `small_below..=large_above` triangles: several groups, one reduction pass.
    Medium,
    /// More than `large_above` triangles: several groups, partial plus final reduction.
    Large,
}

impl Tier {
    /// All tiers, smallest first.
    pub const ALL: [Tier; 3] = [Tier::Small, Tier::Medium, Tier::Large];

    /// The tier of a node of `count` triangles.
    pub fn of(count: u32, config: &BuildConfig) -> Tier {
        if count < config.small_below {
            Tier::Small
        } else if count > config.large_above {
            Tier::Large
        } else {
            Tier::Medium
        }
    }

    /// Lower-case name, as used in kernel file names.
    pub fn name(self) -> &'static str {
        match self {
            Tier::Small => "small",
            Tier::Medium => "medium",
            Tier::Large => "large",
        }
    }
}

/// A node waiting to be split: where its record is and how many triangles it has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PendingTask {
    /// Slot of its record among the previous level's child records (0 for the root).
    pub record: u32,
    /// Its triangle count (more than `leaf_size`).
    pub count: u32,
}

/// The work of one tier in one level.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TierPlan {
    /// One entry per work group of the binning and partition dispatches.
    pub groups: Vec<GroupAssignment>,
    /// Ordinals of the tier's tasks, for the per-task dispatches (reduction, split search).
    pub tasks: Vec<u32>,
}

/// Everything the executor needs to run one level.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LevelPlan {
    /// Depth of the level's nodes (the root's level is 0).
    pub level: u32,
    /// Node index of the left child of the task with ordinal 0.
    pub child_node_base: u32,
    /// Per task, by ordinal.
    pub tasks: Vec<LevelTask>,
    /// Triangle count per task, by ordinal (host-side only).
    pub counts: Vec<u32>,
    /// Tier per task, by ordinal (medium or large: small nodes are subtree roots, not tasks).
    pub tiers: Vec<Tier>,
    /// Medium tier.
    pub medium: TierPlan,
    /// Large tier.
    pub large: TierPlan,
    /// Large tier's partial reductions: `group_in_task` is the chunk index.
    pub large_partials: Vec<GroupAssignment>,
    /// Per-group bin storage the level needs (medium and large groups).
    pub total_groups: u32,
    /// Partial-reduction storage the level needs.
    pub total_partials: u32,
}

impl LevelPlan {
    /// The plan of a tier that has level tasks (medium or large).
    pub fn tier(&self, t: Tier) -> &TierPlan {
        match t {
            Tier::Small => panic!("small nodes are subtree roots, never level tasks"),
            Tier::Medium => &self.medium,
            Tier::Large => &self.large,
        }
    }

    /// Number of tasks in the level.
    pub fn task_count(&self) -> u32 {
        self.tasks.len() as u32
    }
}

/// Plans one level: tiers, group assignments and storage offsets, in task order. Every pending
/// task has at least `small_below` triangles (see [`next_level`]).
pub fn plan_level(
    level: u32,
    child_node_base: u32,
    pending: &[PendingTask],
    config: &BuildConfig,
) -> LevelPlan {
    let mut plan = LevelPlan {
        level,
        child_node_base,
        tasks: Vec::with_capacity(pending.len()),
        counts: Vec::with_capacity(pending.len()),
        tiers: Vec::with_capacity(pending.len()),
        medium: TierPlan::default(),
        large: TierPlan::default(),
        large_partials: Vec::new(),
        total_groups: 0,
        total_partials: 0,
    };
    for (ordinal, p) in pending.iter().enumerate() {
        let ordinal = ordinal as u32;
        let tier = Tier::of(p.count, config);
        assert!(
            tier != Tier::Small,
            "a node of {} triangles is a small subtree's root, not a level task",
            p.count
        );
        let group_count = p.count.div_ceil(config.triangles_per_group);
        let group_base = plan.total_groups;
        plan.total_groups += group_count;
        let mut partial_base = 0;
        if tier == Tier::Large {
            partial_base = plan.total_partials;
            let chunks = group_count.div_ceil(config.reduction_fan_in);
            plan.total_partials += chunks;
            plan.large_partials
                .extend((0..chunks).map(|c| GroupAssignment {
                    task: ordinal,
                    group_in_task: c,
                }));
        }
        let tp = if tier == Tier::Large {
            &mut plan.large
        } else {
            &mut plan.medium
        };
        tp.tasks.push(ordinal);
        tp.groups.extend((0..group_count).map(|g| GroupAssignment {
            task: ordinal,
            group_in_task: g,
        }));
        plan.tasks.push(LevelTask {
            record: p.record,
            group_base,
            group_count,
            partial_base,
        });
        plan.counts.push(p.count);
        plan.tiers.push(tier);
    }
    plan
}

/// What a level's children become: the next level's tasks (at least `small_below`
/// triangles) and the roots of small subtrees (more than `leaf_size`, fewer than
/// `small_below`), both as record slots `2 * ordinal + side`, in node order.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct NextLevel {
    /// The next level's tasks.
    pub pending: Vec<PendingTask>,
    /// Record slots of the children that root small subtrees.
    pub small_roots: Vec<u32>,
}

/// Sorts a level's children by their counts (per task ordinal `[left_count, right_count]`, the
/// level summary) into the next level's tasks and small subtree roots; leaves are neither.
pub fn next_level(summary: &[[u32; 2]], config: &BuildConfig) -> NextLevel {
    let mut next = NextLevel::default();
    for (t, counts) in summary.iter().enumerate() {
        for (side, &count) in counts.iter().enumerate() {
            let record = 2 * t as u32 + side as u32;
            if count >= config.small_below {
                next.pending.push(PendingTask { record, count });
            } else if count > config.leaf_size {
                next.small_roots.push(record);
            }
        }
    }
    next
}

/// A backend that executes the schedule's steps.
///
/// The driver [`run_schedule`] calls `begin` once, `run_level` for every level (with
/// `keep_small_roots` after a level whose children include small subtree roots, or before the
/// first level when the root itself is one), `build_small_subtrees` once the levels are done
/// (when any subtree was kept), then `finish`. Record slot 0 of the "previous level" before
/// the first level is the root's record.
pub trait LevelExecutor {
    /// The backend's error.
    type Error;
    /// Prepares references and the root record/node for `triangle_count` triangles.
    fn begin(&mut self, triangle_count: u32) -> Result<(), Self::Error>;
    /// Runs one level; returns per task ordinal `[left_count, right_count]` (the only data the
    /// host reads back per level).
    fn run_level(&mut self, plan: &LevelPlan) -> Result<Vec<[u32; 2]>, Self::Error>;
    /// Keeps the records at `slots` of the last level's children (the root's record, slot 0,
    /// before the first level) as small subtree roots, after those kept before, together with
    /// the reference buffer the last level wrote (see [`crate::layout::SmallSubtree`]).
    fn keep_small_roots(&mut self, slots: &[u32]) -> Result<(), Self::Error>;
    /// Builds every kept small subtree to its leaves and places the blocks after the
    /// `top_nodes` nodes of the levels, in the order the roots were kept; returns the number of
    /// nodes of the whole tree.
    fn build_small_subtrees(&mut self, top_nodes: u32) -> Result<u32, Self::Error>;
    /// Finishes the tree (canonical leaf order) once all levels ran; `node_count` nodes exist.
    fn finish(&mut self, node_count: u32) -> Result<(), Self::Error>;
}

/// What the schedule did, for reports.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ScheduleStats {
    /// Breadth-first levels executed (the small subtrees are not levels).
    pub levels: u32,
    /// Nodes created (including the root).
    pub nodes: u32,
    /// Tasks per tier over the whole build: small (one per small subtree), medium, large.
    pub tasks_per_tier: [u32; 3],
    /// Work groups per tier over the whole build: small (one per small subtree), medium, large.
    pub groups_per_tier: [u32; 3],
}

/// What a build's schedule cost its executor, counted where the executor records it (never
/// estimated), so that two schedules can be compared on any device, a software one included.
///
/// The CPU backend fills `levels` only (it has no dispatches, submissions or waits).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ScheduleCounters {
    /// Breadth-first iterations dispatched: with planning on the GPU, levels recorded into a
    /// submission count even when they turn out to have no work.
    pub levels: u32,
    /// Compute dispatches of the build's own kernels, direct and indirect (wgpu's internal
    /// indirect-argument validation passes are not ours and not counted).
    pub dispatches: u32,
    /// Queue submissions of the build.
    pub submits: u32,
    /// Times the host blocked on the GPU inside the build (mapping a read-back, polling the
    /// device); the final read-back of the tree is not part of the build and not counted.
    pub host_waits: u32,
}

/// A level whose split of a task left a side empty (or lost triangles): the schedule would
/// split that task again and again without end. The split rules never do this (a chosen plane
/// has triangles on both sides, the index-bit fallback separates two differing numbers); an
/// executor that does is wrong, and the build stops with this error instead of hanging.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error(
    "the build made no progress at level {level}: task {task} of {count} triangles was split \
     {left} / {right} (an executor bug; please report it with the scene)"
)]
pub struct NoProgress {
    /// The level.
    pub level: u32,
    /// The task's ordinal in the level.
    pub task: u32,
    /// Its triangle count.
    pub count: u32,
    /// Triangles the executor sent left.
    pub left: u32,
    /// Triangles the executor sent right.
    pub right: u32,
}

/// Drives an executor through the whole breadth-first schedule. Every level's split counts are
/// checked: a task split with an empty side, or counts that do not add up, is a [`NoProgress`]
/// error (which would otherwise repeat forever).
pub fn run_schedule<E: LevelExecutor>(
    exec: &mut E,
    triangle_count: u32,
    config: &BuildConfig,
) -> Result<ScheduleStats, E::Error>
where
    E::Error: From<NoProgress>,
{
    exec.begin(triangle_count)?;
    let mut stats = ScheduleStats {
        nodes: 1,
        ..Default::default()
    };
    let mut small_roots = 0u32;
    let mut pending = Vec::new();
    if triangle_count >= config.small_below {
        pending.push(PendingTask {
            record: 0,
            count: triangle_count,
        });
    } else if triangle_count > config.leaf_size {
        exec.keep_small_roots(&[0])?;
        small_roots = 1;
    }
    let mut level = 0;
    while !pending.is_empty() {
        let plan = plan_level(level, stats.nodes, &pending, config);
        for (i, t) in Tier::ALL.iter().enumerate().skip(1) {
            stats.tasks_per_tier[i] += plan.tier(*t).tasks.len() as u32;
            stats.groups_per_tier[i] += plan.tier(*t).groups.len() as u32;
        }
        let summary = exec.run_level(&plan)?;
        debug_assert_eq!(summary.len(), pending.len());
        for (t, (&[left, right], task)) in summary.iter().zip(&pending).enumerate() {
            if left == 0 || right == 0 || left.checked_add(right) != Some(task.count) {
                return Err(NoProgress {
                    level,
                    task: t as u32,
                    count: task.count,
                    left,
                    right,
                }
                .into());
            }
        }
        stats.nodes += 2 * plan.task_count();
        let next = next_level(&summary, config);
        if !next.small_roots.is_empty() {
            exec.keep_small_roots(&next.small_roots)?;
            small_roots += next.small_roots.len() as u32;
        }
        pending = next.pending;
        level += 1;
    }
    stats.levels = level;
    stats.tasks_per_tier[0] = small_roots;
    stats.groups_per_tier[0] = small_roots;
    if small_roots > 0 {
        stats.nodes = exec.build_small_subtrees(stats.nodes)?;
    }
    exec.finish(stats.nodes)?;
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plans_tiers_groups_and_offsets() {
        let c = BuildConfig::paper();
        let pending = [
            PendingTask {
                record: 0,
                count: 100_000,
            },
            PendingTask {
                record: 2,
                count: 256,
            },
            PendingTask {
                record: 3,
                count: 32_768,
            },
            PendingTask {
                record: 5,
                count: 32_769,
            },
        ];
        let p = plan_level(3, 17, &pending, &c);
        assert_eq!(
            p.tiers,
            vec![Tier::Large, Tier::Medium, Tier::Medium, Tier::Large]
        );
        assert_eq!(p.large.tasks, vec![0, 3]);
        assert_eq!(p.medium.tasks, vec![1, 2]);
        // ceil(100000/512) = 196 groups, then 1, 64, 65.
        assert_eq!(p.tasks[0].group_count, 196);
        assert_eq!(p.tasks[1].group_base, 196);
        assert_eq!(p.tasks[2].group_base, 197);
        assert_eq!(p.tasks[3].group_base, 261);
        assert_eq!(p.total_groups, 196 + 1 + 64 + 65);
        assert_eq!(p.large.groups.len(), 196 + 65);
        assert_eq!(
            p.large.groups[196],
            GroupAssignment {
                task: 3,
                group_in_task: 0
            }
        );
        // 196 groups -> 4 partials of 64; 65 -> 2.
        assert_eq!(p.total_partials, 6);
        assert_eq!(p.tasks[3].partial_base, 4);
        assert_eq!(p.tasks[1].group_count, 1);
    }

    #[test]
    #[should_panic(expected = "small subtree's root")]
    fn a_small_node_is_never_a_level_task() {
        let pending = [PendingTask {
            record: 0,
            count: 255,
        }];
        plan_level(0, 1, &pending, &BuildConfig::paper());
    }

    #[test]
    fn next_level_sorts_children_in_node_order() {
        let c = BuildConfig {
            leaf_size: 4,
            small_below: 8,
            ..BuildConfig::paper()
        };
        let next = next_level(&[[3, 9], [5, 8], [7, 4]], &c);
        assert_eq!(
            next.pending,
            vec![
                PendingTask {
                    record: 1,
                    count: 9
                },
                PendingTask {
                    record: 3,
                    count: 8
                }
            ]
        );
        assert_eq!(next.small_roots, vec![2, 4]);
    }

    /// An executor that splits every task by a fixed rule, to test the driver alone; a small
    /// subtree of `n` triangles counts as `2 * (n - 1)` nodes (leaves of one).
    #[derive(Default)]
    struct Splitter {
        rule: Option<fn(u32) -> [u32; 2]>,
        counts: Vec<u32>,
        kept: Vec<u32>,
    }

    impl Splitter {
        fn new(rule: fn(u32) -> [u32; 2]) -> Splitter {
            Splitter {
                rule: Some(rule),
                ..Default::default()
            }
        }
    }

    impl LevelExecutor for Splitter {
        type Error = NoProgress;
        fn begin(&mut self, n: u32) -> Result<(), NoProgress> {
            self.counts = vec![n];
            Ok(())
        }
        fn run_level(&mut self, plan: &LevelPlan) -> Result<Vec<[u32; 2]>, NoProgress> {
            let rule = self.rule.expect("a rule");
            let summary: Vec<[u32; 2]> = plan.counts.iter().map(|&c| rule(c)).collect();
            self.counts = summary.iter().flatten().copied().collect();
            Ok(summary)
        }
        fn keep_small_roots(&mut self, slots: &[u32]) -> Result<(), NoProgress> {
            self.kept
                .extend(slots.iter().map(|&s| self.counts[s as usize]));
            Ok(())
        }
        fn build_small_subtrees(&mut self, top_nodes: u32) -> Result<u32, NoProgress> {
            Ok(top_nodes + self.kept.iter().map(|n| 2 * (n - 1)).sum::<u32>())
        }
        fn finish(&mut self, _: u32) -> Result<(), NoProgress> {
            Ok(())
        }
    }

    #[test]
    fn a_split_with_an_empty_side_stops_the_build() {
        let c = BuildConfig::paper();
        // 100000 -> 8 levels of halving to 390/391 triangles, whose children (195) are small.
        let mut halves = Splitter::new(|n| [n / 2, n - n / 2]);
        let stats = run_schedule(&mut halves, 100_000, &c).unwrap();
        assert_eq!(stats.levels, 9);
        assert_eq!(stats.tasks_per_tier[0], 512);
        assert_eq!(stats.nodes, 1 + 2 * 511 + 2 * (100_000 - 512));
        // Peeling one triangle per level is slow but progresses.
        assert!(run_schedule(&mut Splitter::new(|n| [1, n - 1]), 1000, &c).is_ok());
        let stuck = run_schedule(&mut Splitter::new(|n| [0, n]), 1000, &c).unwrap_err();
        assert_eq!(
            stuck,
            NoProgress {
                level: 0,
                task: 0,
                count: 1000,
                left: 0,
                right: 1000
            }
        );
        assert!(stuck.to_string().contains("no progress at level 0"));
        let lossy = run_schedule(&mut Splitter::new(|n| [n / 2, n / 2 - 1]), 1000, &c).unwrap_err();
        assert_eq!((lossy.left, lossy.right), (500, 499));
    }

    #[test]
    fn a_small_root_is_a_subtree_without_levels() {
        let c = BuildConfig::paper();
        let mut s = Splitter::default();
        let stats = run_schedule(&mut s, 100, &c).unwrap();
        assert_eq!((stats.levels, stats.tasks_per_tier[0]), (0, 1));
        assert_eq!(stats.nodes, 1 + 2 * 99);
        assert_eq!(s.kept, vec![100]);
        let leaf = run_schedule(&mut Splitter::default(), 4, &c).unwrap();
        assert_eq!((leaf.levels, leaf.nodes, leaf.tasks_per_tier[0]), (0, 1, 0));
    }
}
