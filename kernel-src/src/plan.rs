//! The schedule: the breadth-first level planner and the loop that drives an executor.
//!
//! This is the one piece of host logic. Every level, ALL pending tasks (the nodes of one tree
//! level with more than `leaf_size` triangles) are processed together (the paper's breadth-first
//! scheme). The planner sorts them into tiers and produces, per tier, the per-work-group
//! assignments (task of each group, index of the group within its task) that every dispatch
//! receives. Both backends execute exactly these plans; they differ only in who runs a step.
//!
//! Canonical node order falls out of the schedule: the root is node 0, and the two children of
//! the level's task with ordinal `t` are nodes `child_node_base + 2t` (left) and `+ 2t + 1`
//! (right), so nodes are numbered level by level, left before right, whatever the timing.

use crate::config::BuildConfig;
use crate::layout::{GroupAssignment, LevelTask};

/// The three kernel tiers of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum Tier {
    /// Fewer than `small_below` triangles: one work group does bin, split and partition on-chip.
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
    /// Tier per task, by ordinal.
    pub tiers: Vec<Tier>,
    /// Small tier.
    pub small: TierPlan,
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
    /// The plan of one tier.
    pub fn tier(&self, t: Tier) -> &TierPlan {
        match t {
            Tier::Small => &self.small,
            Tier::Medium => &self.medium,
            Tier::Large => &self.large,
        }
    }

    /// Number of tasks in the level.
    pub fn task_count(&self) -> u32 {
        self.tasks.len() as u32
    }
}

/// Plans one level: tiers, group assignments and storage offsets, in task order.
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
        small: TierPlan::default(),
        medium: TierPlan::default(),
        large: TierPlan::default(),
        large_partials: Vec::new(),
        total_groups: 0,
        total_partials: 0,
    };
    for (ordinal, p) in pending.iter().enumerate() {
        let ordinal = ordinal as u32;
        let tier = Tier::of(p.count, config);
        let (group_count, group_base, partial_base) = match tier {
            Tier::Small => (1, 0, 0),
            Tier::Medium | Tier::Large => {
                let g = p.count.div_ceil(config.triangles_per_group);
                let base = plan.total_groups;
                plan.total_groups += g;
                let mut pbase = 0;
                if tier == Tier::Large {
                    pbase = plan.total_partials;
                    let chunks = g.div_ceil(config.reduction_fan_in);
                    plan.total_partials += chunks;
                    plan.large_partials
                        .extend((0..chunks).map(|c| GroupAssignment {
                            task: ordinal,
                            group_in_task: c,
                        }));
                }
                (g, base, pbase)
            }
        };
        let tp = match tier {
            Tier::Small => &mut plan.small,
            Tier::Medium => &mut plan.medium,
            Tier::Large => &mut plan.large,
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

/// The next level's pending tasks from this level's split summary: per task ordinal
/// `[left_count, right_count]`. Children with more than `leaf_size` triangles become tasks,
/// in node order; their records sit at slot `2 * ordinal + side`.
pub fn next_pending(summary: &[[u32; 2]], leaf_size: u32) -> Vec<PendingTask> {
    let mut next = Vec::new();
    for (t, counts) in summary.iter().enumerate() {
        for (side, &count) in counts.iter().enumerate() {
            if count > leaf_size {
                next.push(PendingTask {
                    record: 2 * t as u32 + side as u32,
                    count,
                });
            }
        }
    }
    next
}

/// A backend that executes the schedule's steps.
///
/// The driver [`run_schedule`] calls `begin` once, `run_level` for every level, then `finish`.
/// Record slot 0 of the "previous level" before the first level is the root's record.
pub trait LevelExecutor {
    /// The backend's error.
    type Error;
    /// Prepares references and the root record/node for `triangle_count` triangles.
    fn begin(&mut self, triangle_count: u32) -> Result<(), Self::Error>;
    /// Runs one level; returns per task ordinal `[left_count, right_count]` (the only data the
    /// host reads back per level).
    fn run_level(&mut self, plan: &LevelPlan) -> Result<Vec<[u32; 2]>, Self::Error>;
    /// Finishes the tree (canonical leaf order) once all levels ran; `node_count` nodes exist.
    fn finish(&mut self, node_count: u32) -> Result<(), Self::Error>;
}

/// What the schedule did, for reports.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ScheduleStats {
    /// Levels executed.
    pub levels: u32,
    /// Nodes created (including the root).
    pub nodes: u32,
    /// Tasks per tier over the whole build: small, medium, large.
    pub tasks_per_tier: [u32; 3],
    /// Work groups per tier over the whole build: small, medium, large.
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
    let mut pending = if triangle_count > config.leaf_size {
        vec![PendingTask {
            record: 0,
            count: triangle_count,
        }]
    } else {
        Vec::new()
    };
    let mut level = 0;
    while !pending.is_empty() {
        let plan = plan_level(level, stats.nodes, &pending, config);
        for (i, t) in Tier::ALL.iter().enumerate() {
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
        pending = next_pending(&summary, config.leaf_size);
        level += 1;
    }
    stats.levels = level;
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
                record: 1,
                count: 255,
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
            vec![
                Tier::Large,
                Tier::Small,
                Tier::Medium,
                Tier::Medium,
                Tier::Large
            ]
        );
        assert_eq!(p.large.tasks, vec![0, 4]);
        assert_eq!(p.small.tasks, vec![1]);
        assert_eq!(p.medium.tasks, vec![2, 3]);
        // ceil(100000/512) = 196 groups, then 1, 64, 65.
        assert_eq!(p.tasks[0].group_count, 196);
        assert_eq!(p.tasks[2].group_base, 196);
        assert_eq!(p.tasks[3].group_base, 197);
        assert_eq!(p.tasks[4].group_base, 261);
        assert_eq!(p.total_groups, 196 + 1 + 64 + 65);
        assert_eq!(p.large.groups.len(), 196 + 65);
        assert_eq!(
            p.large.groups[196],
            GroupAssignment {
                task: 4,
                group_in_task: 0
            }
        );
        // 196 groups -> 4 partials of 64; 65 -> 2.
        assert_eq!(p.total_partials, 6);
        assert_eq!(p.tasks[4].partial_base, 4);
        assert_eq!(p.tasks[1].group_count, 1);
    }

    #[test]
    fn next_pending_keeps_node_order() {
        let next = next_pending(&[[3, 9], [5, 4]], 4);
        assert_eq!(
            next,
            vec![
                PendingTask {
                    record: 1,
                    count: 9
                },
                PendingTask {
                    record: 2,
                    count: 5
                }
            ]
        );
    }

    /// An executor that splits every task by a fixed rule, to test the driver alone.
    struct Splitter(fn(u32) -> [u32; 2]);

    impl LevelExecutor for Splitter {
        type Error = NoProgress;
        fn begin(&mut self, _: u32) -> Result<(), NoProgress> {
            Ok(())
        }
        fn run_level(&mut self, plan: &LevelPlan) -> Result<Vec<[u32; 2]>, NoProgress> {
            Ok(plan.counts.iter().map(|&c| (self.0)(c)).collect())
        }
        fn finish(&mut self, _: u32) -> Result<(), NoProgress> {
            Ok(())
        }
    }

    #[test]
    fn a_split_with_an_empty_side_stops_the_build() {
        let c = BuildConfig::paper();
        let halves = run_schedule(&mut Splitter(|n| [n / 2, n - n / 2]), 1000, &c).unwrap();
        assert_eq!(halves.levels, 8);
        // Peeling one triangle per level is slow but progresses.
        assert!(run_schedule(&mut Splitter(|n| [1, n - 1]), 100, &c).is_ok());
        let stuck = run_schedule(&mut Splitter(|n| [0, n]), 1000, &c).unwrap_err();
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
        let lossy = run_schedule(&mut Splitter(|n| [n / 2, n / 2 - 1]), 1000, &c).unwrap_err();
        assert_eq!((lossy.left, lossy.right), (500, 499));
    }
}
