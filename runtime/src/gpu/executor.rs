//! The wgpu executor of the level schedule, in two modes:
//!
//! - host planning ([`LevelExecutor`], driven by the same `run_schedule` as the CPU): per level
//!   the host uploads the plan (LevelTasks, group assignments, the uniform), records the
//!   level's dispatches into one command buffer, and reads back only the cursors
//!   (two `u32` per task: the children's counts);
//! - GPU planning ([`GpuExecutor::run_gpu_planned`]): after each level one more kernel writes
//!   the next level's plan, uniform and dispatch sizes on the GPU, so the host records many
//!   levels of indirect dispatches per submission ([`batch_levels`]) and reads back only the
//!   schedule statistics after each.
//!
//! Both produce the same plans, hence the same tree; everything but those read-backs stays on
//! the GPU.

use super::buffers::{
    BuildBuffers, MAX_PASSES_PER_LEVEL, ROOT_OFFSET, TIMED_LEVELS, TIMESTAMP_BYTES_PER_LEVEL,
};
use super::context::GpuContext;
use super::kernels::KernelCache;
use super::timing::{StageTimings, TimedStage, TimingSource};
use super::GpuError;
use sahbvh_codegen::interface::{
    task_set_decision_word, LevelDispatches, LevelParams, PlanStats, TierRange,
};
use sahbvh_codegen::{level_passes, Stage, VariantKey, SMALL_CAPACITY, SMALL_STAGES};
use sahbvh_kernels::layout::{GpuNode, GroupAssignment, NodeRecord, SmallSubtree, SplitDecision};
use sahbvh_kernels::plan::{plan_level, LevelExecutor, LevelPlan, PendingTask};
use sahbvh_kernels::rules::traversal_weight;
use sahbvh_kernels::{BuildConfig, ScheduleCounters, ScheduleStats, Tier};
use std::mem::offset_of;
use std::time::Instant;

/// The levels a submission records under GPU planning the first time the estimate of
/// [`batch_end`] is passed (doubling every further time, up to [`MAX_LEVELS_PER_SUBMISSION`]).
/// Levels past the last one run empty (indirect dispatches of zero work groups) until the
/// host sees that no task is left.
pub(crate) const LEVELS_PER_SUBMISSION: u32 = 2;
/// The most levels one submission records past the estimate.
pub(crate) const MAX_LEVELS_PER_SUBMISSION: u32 = 64;

/// Levels that certainly have work in a build of `triangles` triangles with leaves of at most
/// `leaf_size`: a split leaves at least half of a node's triangles on one side, so after `l`
/// levels some task still has `ceil(n / 2^l)` triangles, more than a leaf while
/// `2^l * leaf_size < n`.
pub(crate) fn certain_levels(triangles: u32, leaf_size: u32) -> u32 {
    let mut levels = 0;
    while (leaf_size as u64) << levels < triangles as u64 {
        levels += 1;
    }
    levels
}

/// The level at which a GPU-planned submission that starts at `level` stops recording: where
/// the level tasks are expected to be gone.
///
/// The level passes are the same for every tier (the large tier's tasks run in the medium
/// tier's dispatches), so a batch need not stop where one tier ends. The estimate is 1.6 times
/// the levels a balanced split needs to bring `n` triangles below `small_below` (SAH trees of
/// the shared scenes are 1.1 to 1.6 times as deep as balanced ones); once it is passed, batches
/// of at least `min_batch` levels follow (the caller doubles it every time), so a degenerate
/// tree (a long line of triangles, one peeled off per level) takes a few more batches, never
/// one per level and never a hang.
pub(crate) fn batch_end(level: u32, n: u32, config: &BuildConfig, min_batch: u32) -> u32 {
    // Level tasks are medium or large: the levels end where no node has small_below.
    let below = config.small_below - 1;
    let balanced = certain_levels(n, below.max(1));
    let expected = balanced + (3 * balanced).div_ceil(5);
    expected.max(level + min_batch)
}

/// One build's run of the schedule on the GPU.
pub(crate) struct GpuExecutor<'b> {
    ctx: &'b GpuContext,
    kernels: &'b mut KernelCache,
    buffers: &'b BuildBuffers,
    /// The configuration.
    config: BuildConfig,
    workgroup_size: u32,
    /// References the small kernel stages in workgroup memory.
    small_capacity: u32,
    /// Nodes of at least this many triangles get refinement rounds (`BuildConfig::refine_from`);
    /// `u32::MAX` without rounds.
    refine_from: u32,
    triangle_count: u32,
    /// The prepare pass is recorded by `begin` and submitted with level 0 (or by `finish`).
    prepare_pending: bool,
    /// The task bin sets are cleared at the start of the build's first submission: every
    /// level's emission zeroes the sets it used, but a build that stopped with an error may
    /// have left some behind.
    clear_task_bins: bool,
    /// When the host last took over from the GPU (for host planning time).
    host_since: Instant,
    /// What was measured.
    pub timings: StageTimings,
    /// Levels, dispatches, submissions and host waits, counted as they are recorded.
    pub counters: ScheduleCounters,
    /// Positions to copy from a caller's buffer into ours, GPU to GPU, at the start of the
    /// first submission: the buffer and its bytes.
    pub positions_from: Option<(&'b wgpu::Buffer, u64)>,
    /// The root node as the last batch's read-back brought it (GPU planning).
    pub root: Option<GpuNode>,
    /// When set (host planning only), every level's split decisions are read back:
    /// `(node, decision)`.
    pub decisions: Option<Vec<(u32, SplitDecision)>>,
    /// `child_node_base` of the previous level (its children are this level's tasks).
    previous_child_base: u32,
    /// The decisions read back by the last submission (when recording).
    last_decisions: Vec<SplitDecision>,
    /// Per timed level, the stage of each pass (their timestamps are resolved on the GPU and
    /// read back once, by `finish`).
    timed: Vec<Vec<TimedStage>>,
    /// Levels run so far (host planning): the last one wrote `refs[levels_run % 2]`.
    levels_run: u32,
    /// Small subtree roots kept so far (host planning).
    small_kept: u32,
    /// Host planning: records to copy into `small_roots` at the start of the next submission
    /// (before the next level overwrites them): `(records buffer, byte offset, small root)`.
    root_copies: Vec<(usize, u64, u32)>,
}

/// How many work groups a pass dispatches.
#[derive(Clone, Copy, Debug)]
enum Dispatch {
    /// Known to the host.
    Direct(u32),
    /// Written by the GPU planner: byte offset of the [`DispatchSize`] in `dispatch_args[parity]`.
    ///
    /// [`DispatchSize`]: sahbvh_codegen::interface::DispatchSize
    Indirect(u64),
}

/// A pass of the command buffer being recorded.
struct Pass {
    key: VariantKey,
    stage: TimedStage,
    parity: usize,
    dispatch: Dispatch,
}

fn timed(stage: Stage) -> TimedStage {
    match stage {
        Stage::Prepare => TimedStage::Prepare,
        Stage::Bin => TimedStage::Binning,
        Stage::Partition => TimedStage::Partition,
        Stage::Small | Stage::SmallOffsets | Stage::SmallPlace => TimedStage::SmallTier,
        Stage::Emit => TimedStage::Emission,
        Stage::Plan => TimedStage::Planning,
    }
}

fn tier_index(tier: Tier) -> usize {
    Tier::ALL.iter().position(|t| *t == tier).expect("listed")
}

impl<'b> GpuExecutor<'b> {
    /// An executor over `buffers` (with room for the scene) for `triangle_count` triangles, with
    /// `config`; the small kernel holds `small_capacity` (at least `small_below - 1`) references.
    pub fn new(
        ctx: &'b GpuContext,
        kernels: &'b mut KernelCache,
        buffers: &'b BuildBuffers,
        config: &BuildConfig,
        workgroup_size: u32,
        small_capacity: u32,
        triangle_count: u32,
    ) -> Self {
        let source = if buffers.timestamps.is_some() {
            TimingSource::GpuTimestamps
        } else {
            TimingSource::HostWall
        };
        GpuExecutor {
            ctx,
            kernels,
            buffers,
            config: *config,
            workgroup_size,
            small_capacity,
            // Refinement by node size (none without rounds).
            refine_from: if config.refine > 0 {
                config.refine_from
            } else {
                u32::MAX
            },
            triangle_count,
            prepare_pending: false,
            clear_task_bins: true,
            host_since: Instant::now(),
            timings: StageTimings::new(source),
            counters: ScheduleCounters::default(),
            positions_from: None,
            root: None,
            decisions: None,
            previous_child_base: 0,
            last_decisions: Vec::new(),
            timed: Vec::new(),
            levels_run: 0,
            small_kept: 0,
            root_copies: Vec::new(),
        }
    }

    fn key(&self, stage: Stage, tier: Tier) -> VariantKey {
        self.round_key(stage, tier, 0)
    }

    /// The variant of `stage` of `tier` for binning round `round` (0 outside refinement).
    fn round_key(&self, stage: Stage, tier: Tier, round: u32) -> VariantKey {
        VariantKey {
            stage,
            tier,
            bins: self.config.bins,
            workgroup_size: self.workgroup_size,
            small_capacity: if stage == Stage::Small {
                self.small_capacity
            } else {
                SMALL_CAPACITY
            },
            round,
        }
    }

    /// The tier whose variants of the tier-independent kernels (prepare, planner) this build
    /// compiles: the root's.
    fn root_tier(&self) -> Tier {
        Tier::of(self.triangle_count, &self.config)
    }

    fn params(
        &self,
        level: u32,
        child_node_base: u32,
        task_count: u32,
        tiers: [TierRange; 3],
    ) -> LevelParams {
        LevelParams {
            tiers,
            level,
            child_node_base,
            task_count,
            triangle_count: self.triangle_count,
            leaf_size: self.config.leaf_size,
            triangles_per_group: self.config.triangles_per_group,
            reduction_fan_in: self.config.reduction_fan_in,
            opaque_zero: 0,
            small_below: self.config.small_below,
            large_above: self.config.large_above,
            max_workgroups_per_dimension: self
                .ctx
                .device()
                .limits()
                .max_compute_workgroups_per_dimension,
            refine_from: self.refine_from,
            max_leaf: self.config.max_leaf,
            traversal_weight: traversal_weight(self.config.k_t, self.config.k_i),
            refine_within: self.config.refine_within,
            rounds: 1 + self.config.refine,
        }
    }

    fn prepare_pass(&self) -> Pass {
        Pass {
            key: self.key(Stage::Prepare, self.root_tier()),
            stage: TimedStage::Prepare,
            // "Level -1": its outputs are level 0's inputs, refs[0] and records[0].
            parity: 1,
            dispatch: Dispatch::Direct(self.triangle_count.div_ceil(self.workgroup_size)),
        }
    }

    /// Uploads a host-made level plan and its uniform; returns the tiers' ranges.
    fn upload_plan(&self, plan: &LevelPlan) -> Result<[TierRange; 3], GpuError> {
        let cap = &self.buffers.capacity;
        let (m, l) = (
            plan.medium.tasks.len() as u32,
            plan.large.tasks.len() as u32,
        );
        let (mg, lg, lp) = (
            plan.medium.groups.len() as u32,
            plan.large.groups.len() as u32,
            plan.large_partials.len() as u32,
        );
        let within = plan.task_count() as u64 <= cap.tasks
            && (m + l) as u64 <= cap.multi_group_tasks
            && (mg + lg) as u64 <= cap.groups;
        if !within {
            return Err(GpuError::Internal(format!(
                "level {} needs more room than its bounds allow: {} tasks ({} medium/large), {} groups; \
                 capacity {} tasks ({} medium/large), {} groups",
                plan.level,
                plan.task_count(),
                m + l,
                mg + lg,
                cap.tasks,
                cap.multi_group_tasks,
                cap.groups,
            )));
        }
        // Groups: the medium tier's, then the large tier's (the level kernels run both in one
        // dispatch). The large tier's partial reductions are the CPU's: the GPU merges bins
        // per task with atomics.
        let groups: Vec<GroupAssignment> = plan
            .medium
            .groups
            .iter()
            .chain(&plan.large.groups)
            .copied()
            .collect();
        let mut tiers = [TierRange::default(); 3];
        tiers[tier_index(Tier::Medium)] = TierRange {
            group_offset: 0,
            group_count: mg,
            task_offset: 0,
            task_count: m,
            ..Default::default()
        };
        tiers[tier_index(Tier::Large)] = TierRange {
            group_offset: mg,
            group_count: lg,
            task_offset: m,
            task_count: l,
            partial_offset: mg + lg,
            partial_count: lp,
            ..Default::default()
        };
        tiers[tier_index(Tier::Small)] = self.small_range();
        let params = self.params(plan.level, plan.child_node_base, plan.task_count(), tiers);
        self.ctx.scoped("uploading a level plan", || {
            let q = self.ctx.queue();
            // Level L reads level_tasks[L % 2] (the GPU planner of level L - 1 wrote it).
            q.write_buffer(
                &self.buffers.level_tasks[(plan.level % 2) as usize],
                0,
                bytemuck::cast_slice(&plan.tasks),
            );
            if !groups.is_empty() {
                q.write_buffer(&self.buffers.groups, 0, bytemuck::cast_slice(&groups));
            }
            q.write_buffer(&self.buffers.params, 0, bytemuck::bytes_of(&params));
        })?;
        Ok(tiers)
    }

    /// The small tier's range in a level's uniform: where the level's planner appends the
    /// subtree roots among its children, and the roots so far (see `LevelParams`).
    fn small_range(&self) -> TierRange {
        TierRange {
            task_offset: self.small_kept,
            task_count: self.small_kept,
            ..Default::default()
        }
    }

    /// The small subtree passes ([`SMALL_STAGES`]) as the level after `level`'s last: their
    /// uniform is that level's (`tiers[Small]` counting every root), their parity its.
    fn small_passes(&self, parity: usize, dispatch: impl Fn(Stage) -> Dispatch) -> Vec<Pass> {
        SMALL_STAGES
            .iter()
            .map(|&stage| Pass {
                key: self.key(stage, Tier::Small),
                stage: timed(stage),
                parity,
                dispatch: dispatch(stage),
            })
            .collect()
    }

    /// Host planning: records the copies of the roots kept since the last submission.
    fn encode_root_copies(&mut self, encoder: &mut wgpu::CommandEncoder) {
        let record = std::mem::size_of::<NodeRecord>() as u64;
        let entry = std::mem::size_of::<SmallSubtree>() as u64;
        for (buffer, offset, root) in self.root_copies.drain(..) {
            encoder.copy_buffer_to_buffer(
                &self.buffers.records[buffer],
                offset,
                &self.buffers.small_roots,
                root as u64 * entry,
                record,
            );
        }
    }

    /// The level passes of a host-made plan: the medium and the large tier's work groups in
    /// one dispatch each (the large tier's follow the medium tier's in `groups`).
    fn host_tier_passes(&self, tiers: &[TierRange; 3], parity: usize) -> Vec<Pass> {
        let groups = tiers[tier_index(Tier::Medium)].group_count
            + tiers[tier_index(Tier::Large)].group_count;
        let mut passes = Vec::new();
        if groups > 0 {
            for (stage, round) in level_passes(self.config.refine) {
                passes.push(Pass {
                    key: self.round_key(stage, Tier::Medium, round),
                    stage: timed(stage),
                    parity,
                    dispatch: Dispatch::Direct(groups),
                });
            }
        }
        passes
    }

    /// Compiles what `passes` need and records them into `encoder`, with their timestamps
    /// (resolved on the GPU into the level's slot) when the device has them.
    fn encode(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        passes: &[Pass],
    ) -> Result<(), GpuError> {
        // Empty direct passes are dropped (every resolved timestamp must have been written).
        let passes: Vec<&Pass> = passes
            .iter()
            .filter(|p| !matches!(p.dispatch, Dispatch::Direct(0)))
            .collect();
        assert!(
            passes.len() as u32 <= MAX_PASSES_PER_LEVEL,
            "query set sized for the passes of a level"
        );
        // Compilation happens once per variant; it is no part of the build's host time.
        let compiling = Instant::now();
        for p in &passes {
            self.kernels.ensure(self.ctx, p.key)?;
        }
        self.host_since += compiling.elapsed();
        let max_dim = self
            .ctx
            .device()
            .limits()
            .max_compute_workgroups_per_dimension;
        // Timed while the resolve buffer has room for another level.
        let timestamps = self
            .buffers
            .timestamps
            .as_ref()
            .filter(|_| (self.timed.len() as u32) < TIMED_LEVELS);
        for (i, p) in passes.iter().enumerate() {
            let (pipeline, group) = self.kernels.get(self.ctx, p.key, p.parity, self.buffers)?;
            let timestamp_writes = timestamps.map(|t| wgpu::ComputePassTimestampWrites {
                query_set: &t.query_set,
                beginning_of_pass_write_index: Some(2 * i as u32),
                end_of_pass_write_index: Some(2 * i as u32 + 1),
            });
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(p.stage.name()),
                timestamp_writes,
            });
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, group, &[]);
            match p.dispatch {
                Dispatch::Direct(groups) => {
                    // 2D dispatch: x capped by the adapter, y the rest; kernels linearise.
                    let x = groups.min(max_dim);
                    let y = groups.div_ceil(x);
                    if y > max_dim {
                        return Err(GpuError::Limit {
                            limit: "max_compute_workgroups_per_dimension",
                            available: max_dim as u64 * max_dim as u64,
                            needed: groups as u64,
                            unit: " work groups",
                            what: format!("one dispatch of kernel {}", p.key),
                        });
                    }
                    pass.dispatch_workgroups(x, y, 1);
                }
                Dispatch::Indirect(offset) => {
                    pass.dispatch_workgroups_indirect(
                        &self.buffers.dispatch_args[p.parity],
                        offset,
                    );
                }
            }
            self.timings.dispatches += 1;
            self.counters.dispatches += 1;
        }
        if let Some(t) = timestamps {
            let offset = self.timed.len() as u64 * TIMESTAMP_BYTES_PER_LEVEL;
            encoder.resolve_query_set(&t.query_set, 0..2 * passes.len() as u32, &t.resolve, offset);
            self.timed.push(passes.iter().map(|p| p.stage).collect());
        } else if self.buffers.timestamps.is_some() {
            self.timings.untimed_levels += 1;
        }
        Ok(())
    }

    fn new_encoder(&mut self) -> wgpu::CommandEncoder {
        let mut encoder =
            self.ctx
                .device()
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("sahbvh levels"),
                });
        if let Some((source, bytes)) = self.positions_from.take() {
            encoder.copy_buffer_to_buffer(source, 0, &self.buffers.positions, 0, bytes);
        }
        if std::mem::take(&mut self.clear_task_bins) {
            encoder.clear_buffer(&self.buffers.task_bins, 0, None);
        }
        encoder
    }

    /// Submits `encoder` and counts the host time before it as planning, the time until the
    /// caller's read-backs end as waiting (see [`GpuExecutor::resume_host`]).
    fn submit(&mut self, encoder: wgpu::CommandEncoder) -> Result<Instant, GpuError> {
        let submitted = Instant::now();
        self.timings.host_planning_ms += (submitted - self.host_since).as_secs_f64() * 1e3;
        self.ctx.scoped("submitting levels", || {
            self.ctx.queue().submit([encoder.finish()]);
        })?;
        self.counters.submits += 1;
        Ok(submitted)
    }

    fn resume_host(&mut self, submitted: Instant) {
        self.timings.round_trips += 1;
        self.host_since = Instant::now();
        self.timings.gpu_wait_ms += (self.host_since - submitted).as_secs_f64() * 1e3;
    }

    /// Records `passes`, copies the first `tasks` cursors (and decisions, when recorded) out,
    /// submits, waits, and returns the cursors.
    fn run(&mut self, passes: &[Pass], tasks: u32) -> Result<Vec<[u32; 2]>, GpuError> {
        let mut encoder = self.new_encoder();
        // The last level's roots, before this level overwrites nothing of theirs yet.
        self.encode_root_copies(&mut encoder);
        self.encode(&mut encoder, passes)?;
        let cursor_bytes = tasks as u64 * 8;
        if cursor_bytes > 0 {
            encoder.copy_buffer_to_buffer(
                &self.buffers.cursors,
                0,
                &self.buffers.cursors_readback,
                0,
                cursor_bytes,
            );
        }
        // The final decisions sit in the sets of the last round (the task_sets partial).
        let set_bytes = self.buffers.capacity.task_set_bytes;
        let decision_bytes = if self.decisions.is_some() {
            tasks as u64 * set_bytes
        } else {
            0
        };
        if decision_bytes > 0 {
            encoder.copy_buffer_to_buffer(
                &self.buffers.task_bins,
                self.config.refine as u64 * decision_bytes,
                &self.buffers.decisions_readback,
                0,
                decision_bytes,
            );
        }
        let submitted = self.submit(encoder)?;
        // One wait covers both copies: the second mapping finds the queue idle already, but
        // it is a blocking poll all the same, so it counts.
        self.counters.host_waits += u32::from(cursor_bytes > 0) + u32::from(decision_bytes > 0);
        let cursors: Vec<u32> = read(
            self.ctx,
            &self.buffers.cursors_readback,
            cursor_bytes,
            "reading the level summary",
        )?;
        let sets: Vec<u32> = read(
            self.ctx,
            &self.buffers.decisions_readback,
            decision_bytes,
            "reading split decisions",
        )?;
        let decision_word = task_set_decision_word(self.config.bins) as usize;
        let decision_words = std::mem::size_of::<SplitDecision>() / 4;
        self.last_decisions = sets
            .chunks_exact((set_bytes / 4) as usize)
            .map(|set| {
                bytemuck::pod_read_unaligned(bytemuck::cast_slice(
                    &set[decision_word..decision_word + decision_words],
                ))
            })
            .collect();
        self.resume_host(submitted);
        Ok(cursors.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
    }

    /// Builds with GPU planning (see the module doc); returns the schedule statistics, equal to
    /// what `run_schedule` reports for the same scene and parameters.
    pub fn run_gpu_planned(&mut self) -> Result<ScheduleStats, GpuError> {
        let n = self.triangle_count;
        self.begin(n)?;
        if n <= self.config.leaf_size {
            self.finish(1)?;
            return Ok(ScheduleStats {
                nodes: 1,
                ..Default::default()
            });
        }
        if n < self.config.small_below {
            // The root is a small subtree: no level, only the small phase, as run_schedule.
            self.keep_small_roots(&[0])?;
            let nodes = self.build_small_subtrees(1)?;
            self.finish(nodes)?;
            return Ok(ScheduleStats {
                nodes,
                tasks_per_tier: [1, 0, 0],
                groups_per_tier: [1, 0, 0],
                ..Default::default()
            });
        }
        // Level 0 is planned by the host, as run_schedule does.
        let root = [PendingTask {
            record: 0,
            count: n,
        }];
        let plan0 = plan_level(0, 1, &root, &self.config);
        let tiers0 = self.upload_plan(&plan0)?;
        let mut stats = PlanStats {
            levels: 1,
            nodes: 1,
            ..Default::default()
        };
        for (i, t) in Tier::ALL.iter().enumerate().skip(1) {
            stats.tasks_per_tier[i] = plan0.tier(*t).tasks.len() as u32;
            stats.groups_per_tier[i] = plan0.tier(*t).groups.len() as u32;
        }
        self.ctx.scoped("uploading the planner's statistics", || {
            self.ctx
                .queue()
                .write_buffer(&self.buffers.stats, 0, bytemuck::bytes_of(&stats));
        })?;
        // Only tiers up to the largest present can occur below (counts shrink down the tree).
        let mut max_tier = plan0.tiers[0];
        let plan_tier = self.root_tier();
        let mut level = 0u32;
        let mut min_batch = LEVELS_PER_SUBMISSION;
        loop {
            let end = batch_end(level, n, &self.config, min_batch);
            // A batch that starts without a large task also records the small phase (empty
            // dispatches if the levels turn out to go on); one that starts with large tasks
            // seldom sees the levels end, and when it does, one more submission runs it.
            let small_phase = max_tier == Tier::Medium;
            if end == level + min_batch {
                min_batch = (2 * min_batch).min(MAX_LEVELS_PER_SUBMISSION);
            }
            let mut encoder = self.new_encoder();
            for l in level..end {
                let parity = (l % 2) as usize;
                let mut passes = Vec::new();
                if l == 0 {
                    passes.push(self.prepare_pass());
                    self.prepare_pending = false;
                    passes.extend(self.host_tier_passes(&tiers0, parity));
                } else {
                    // The uniform of level l, written by the planner of level l - 1.
                    encoder.copy_buffer_to_buffer(
                        &self.buffers.next_params,
                        0,
                        &self.buffers.params,
                        0,
                        std::mem::size_of::<LevelParams>() as u64,
                    );
                    if max_tier >= Tier::Medium {
                        for (stage, round) in level_passes(self.config.refine) {
                            passes.push(Pass {
                                key: self.round_key(stage, Tier::Medium, round),
                                stage: timed(stage),
                                parity,
                                dispatch: Dispatch::Indirect(offset_of!(
                                    LevelDispatches,
                                    level_groups
                                )
                                    as u64),
                            });
                        }
                    }
                }
                let blocks = if l == 0 {
                    Dispatch::Direct(
                        (2 * plan0.task_count())
                            .div_ceil(self.workgroup_size)
                            .max(1),
                    )
                } else {
                    Dispatch::Indirect(offset_of!(LevelDispatches, plan_blocks) as u64)
                };
                passes.push(Pass {
                    key: self.key(Stage::Plan, plan_tier),
                    stage: TimedStage::Planning,
                    parity,
                    dispatch: blocks,
                });
                self.encode(&mut encoder, &passes)?;
                self.counters.levels += 1;
            }
            if small_phase {
                self.encode_small_phase(&mut encoder, end)?;
            }
            stats = self.read_stats(encoder)?;
            level = end;
            if stats.next_tasks == 0 {
                if !small_phase && stats.tasks_per_tier[0] > 0 {
                    // The levels ended earlier than expected: the small phase on its own.
                    let mut encoder = self.new_encoder();
                    self.encode_small_phase(&mut encoder, end)?;
                    stats = self.read_stats(encoder)?;
                }
                break;
            }
            if stats.levels as u64 > 2 * self.buffers.capacity.triangles + 1 {
                return Err(GpuError::Internal(format!(
                    "the GPU planner ran {} levels for {n} triangles",
                    stats.levels
                )));
            }
            max_tier = if stats.next_large > 0 {
                Tier::Large
            } else if stats.next_medium > 0 {
                Tier::Medium
            } else {
                Tier::Small
            };
        }
        if stats.no_progress != 0 {
            return Err(no_progress(stats.no_progress));
        }
        self.timings.levels = stats.levels;
        self.finish(stats.nodes)?;
        Ok(ScheduleStats {
            levels: stats.levels,
            nodes: stats.nodes,
            tasks_per_tier: stats.tasks_per_tier,
            groups_per_tier: stats.groups_per_tier,
        })
    }

    /// Records the small phase (GPU planning) as level `level`, after the batch's last
    /// recorded level: its uniform is the one that level's planner wrote, its dispatch sizes
    /// too (none while any level task is left).
    fn encode_small_phase(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        level: u32,
    ) -> Result<(), GpuError> {
        encoder.copy_buffer_to_buffer(
            &self.buffers.next_params,
            0,
            &self.buffers.params,
            0,
            std::mem::size_of::<LevelParams>() as u64,
        );
        let passes = self.small_passes((level % 2) as usize, |stage| match stage {
            Stage::SmallOffsets => Dispatch::Direct(1),
            _ => Dispatch::Indirect(offset_of!(LevelDispatches, small_subtrees) as u64),
        });
        self.encode(encoder, &passes)
    }

    /// Copies the statistics and the root node out, submits `encoder`, waits and reads them.
    fn read_stats(&mut self, mut encoder: wgpu::CommandEncoder) -> Result<PlanStats, GpuError> {
        encoder.copy_buffer_to_buffer(
            &self.buffers.stats,
            0,
            &self.buffers.stats_readback,
            0,
            std::mem::size_of::<PlanStats>() as u64,
        );
        let root_bytes = std::mem::size_of::<GpuNode>() as u64;
        encoder.copy_buffer_to_buffer(
            &self.buffers.nodes,
            0,
            &self.buffers.stats_readback,
            ROOT_OFFSET,
            root_bytes,
        );
        let submitted = self.submit(encoder)?;
        self.counters.host_waits += 1;
        let read_back: Vec<u32> = read(
            self.ctx,
            &self.buffers.stats_readback,
            ROOT_OFFSET + root_bytes,
            "reading the planner's statistics",
        )?;
        self.resume_host(submitted);
        let bytes: &[u8] = bytemuck::cast_slice(&read_back);
        self.root = Some(bytemuck::pod_read_unaligned(&bytes[ROOT_OFFSET as usize..]));
        Ok(bytemuck::pod_read_unaligned(&bytes[..ROOT_OFFSET as usize]))
    }

    /// Reads the root node back (one more submission and wait, counted), for a build whose
    /// batches did not bring it back with their statistics.
    pub fn read_root(&mut self) -> Result<GpuNode, GpuError> {
        let bytes = std::mem::size_of::<GpuNode>() as u64;
        let mut encoder = self.new_encoder();
        encoder.copy_buffer_to_buffer(
            &self.buffers.nodes,
            0,
            &self.buffers.stats_readback,
            ROOT_OFFSET,
            bytes,
        );
        self.ctx.scoped("copying the root out", || {
            self.ctx.queue().submit([encoder.finish()]);
        })?;
        self.counters.submits += 1;
        let words: Vec<u32> = read(
            self.ctx,
            &self.buffers.stats_readback,
            ROOT_OFFSET + bytes,
            "reading the root back",
        )?;
        self.counters.host_waits += 1;
        let bytes: &[u8] = bytemuck::cast_slice(&words);
        Ok(bytemuck::pod_read_unaligned(&bytes[ROOT_OFFSET as usize..]))
    }

    /// Reads every level's resolved timestamps back (one read-back per build) and adds each
    /// pass's time to its stage.
    fn collect_timestamps(&mut self) -> Result<(), GpuError> {
        let buffers = self.buffers;
        let Some(t) = &buffers.timestamps else {
            return Ok(());
        };
        let bytes = self.timed.len() as u64 * TIMESTAMP_BYTES_PER_LEVEL;
        if bytes == 0 {
            return Ok(());
        }
        let mut encoder = self.new_encoder();
        self.ctx.scoped("copying timestamps out", || {
            encoder.copy_buffer_to_buffer(&t.resolve, 0, &t.readback, 0, bytes);
            self.ctx.queue().submit([encoder.finish()]);
        })?;
        self.counters.submits += 1;
        let ticks: Vec<u64> = read(self.ctx, &t.readback, bytes, "reading timestamps")?;
        self.counters.host_waits += 1;
        self.timings.round_trips += 1;
        let ns_per_tick = self.ctx.queue().get_timestamp_period() as f64;
        let per_level = (TIMESTAMP_BYTES_PER_LEVEL / 8) as usize;
        for (level, stages) in std::mem::take(&mut self.timed).into_iter().enumerate() {
            let q = &ticks[level * per_level..];
            for (i, stage) in stages.into_iter().enumerate() {
                let elapsed = q[2 * i + 1].saturating_sub(q[2 * i]);
                self.timings.add(stage, elapsed as f64 * ns_per_tick * 1e-6);
            }
        }
        Ok(())
    }
}

/// The error of a build whose small subtree kernel failed: `PlanStats::no_progress` counts
/// subtrees that met a split with an empty side (low 16 bits) and subtrees the adapter cut
/// short (high 16 bits).
fn no_progress(failed: u32) -> GpuError {
    let (stuck, cut) = (failed & 0xffff, failed >> 16);
    if cut > 0 {
        return GpuError::Internal(format!(
            "the adapter cut the small subtree kernel short in {cut} subtree(s): it ends a \
             shader's loops after a fixed number of iterations (lavapipe: 65535), and a subtree \
             of many small nodes needs more; a lower `small` or fewer `bins` in the config needs \
             fewer"
        ));
    }
    GpuError::Internal(format!(
        "the build made no progress in {stuck} small subtree(s): a split left a side empty \
         (an executor bug; please report it with the scene)"
    ))
}

/// Maps the first `bytes` of `buffer` (MAP_READ) after the queue drains and copies them out.
pub(crate) fn read<T: bytemuck::Pod>(
    ctx: &GpuContext,
    buffer: &wgpu::Buffer,
    bytes: u64,
    during: &str,
) -> Result<Vec<T>, GpuError> {
    if bytes == 0 {
        return Ok(Vec::new());
    }
    let slice = buffer.slice(0..bytes);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    ctx.wait(during)?;
    let mapped = rx
        .recv()
        .map_err(|_| GpuError::Map(format!("{during}: the mapping callback never ran")))?;
    mapped.map_err(|e| GpuError::Map(format!("{during}: {e}")))?;
    let out = {
        let view = slice
            .get_mapped_range()
            .map_err(|e| GpuError::Map(format!("{during}: {e}")))?;
        bytemuck::pod_collect_to_vec(&view)
    };
    buffer.unmap();
    Ok(out)
}

impl LevelExecutor for GpuExecutor<'_> {
    type Error = GpuError;

    fn begin(&mut self, triangle_count: u32) -> Result<(), GpuError> {
        self.triangle_count = triangle_count;
        let root = NodeRecord::empty(0, 0, triangle_count);
        let params = self.params(0, 1, 0, [TierRange::default(); 3]);
        self.ctx.scoped("uploading the root record", || {
            let q = self.ctx.queue();
            q.write_buffer(&self.buffers.records[0], 0, bytemuck::bytes_of(&root));
            q.write_buffer(&self.buffers.params, 0, bytemuck::bytes_of(&params));
        })?;
        self.prepare_pending = true;
        Ok(())
    }

    fn run_level(&mut self, plan: &LevelPlan) -> Result<Vec<[u32; 2]>, GpuError> {
        let tiers = self.upload_plan(plan)?;
        let parity = (plan.level % 2) as usize;
        let mut passes = Vec::new();
        if std::mem::take(&mut self.prepare_pending) {
            passes.push(self.prepare_pass());
        }
        passes.extend(self.host_tier_passes(&tiers, parity));
        // One emission for the tasks of every tier (GPU planning's `plan` does it instead).
        passes.push(Pass {
            key: self.key(Stage::Emit, self.root_tier()),
            stage: TimedStage::Emission,
            parity,
            dispatch: Dispatch::Direct((2 * plan.task_count()).div_ceil(self.workgroup_size)),
        });
        let summary = self.run(&passes, plan.task_count())?;
        if let Some(recorded) = &mut self.decisions {
            for (task, d) in plan.tasks.iter().zip(&self.last_decisions) {
                // The task's node: the root at level 0, else the previous level's child of its slot.
                let node = if plan.level == 0 {
                    0
                } else {
                    self.previous_child_base + task.record
                };
                recorded.push((node, *d));
            }
        }
        self.previous_child_base = plan.child_node_base;
        self.levels_run += 1;
        self.timings.levels += 1;
        self.counters.levels += 1;
        Ok(summary)
    }

    fn keep_small_roots(&mut self, slots: &[u32]) -> Result<(), GpuError> {
        // The records of the level just run are in records[levels_run % 2] (the root's in
        // records[0]); the root entries' other fields are written now, the records copied at
        // the start of the next submission (queue writes land before it).
        let buffer = (self.levels_run % 2) as usize;
        let record = std::mem::size_of::<NodeRecord>() as u64;
        let entries: Vec<SmallSubtree> = slots
            .iter()
            .map(|_| SmallSubtree {
                refs_buffer: self.levels_run % 2,
                ..bytemuck::Zeroable::zeroed()
            })
            .collect();
        let first = self.small_kept;
        if first as u64 + slots.len() as u64 > self.buffers.capacity.tasks {
            return Err(GpuError::Internal(format!(
                "{} small subtrees, room for {}",
                first as u64 + slots.len() as u64,
                self.buffers.capacity.tasks
            )));
        }
        self.ctx.scoped("uploading small subtree roots", || {
            self.ctx.queue().write_buffer(
                &self.buffers.small_roots,
                first as u64 * std::mem::size_of::<SmallSubtree>() as u64,
                bytemuck::cast_slice(&entries),
            );
        })?;
        for (i, &slot) in slots.iter().enumerate() {
            self.root_copies
                .push((buffer, slot as u64 * record, first + i as u32));
        }
        self.small_kept += slots.len() as u32;
        Ok(())
    }

    fn build_small_subtrees(&mut self, top_nodes: u32) -> Result<u32, GpuError> {
        // The small phase runs as the level after the last one.
        let mut params = self.params(self.levels_run, top_nodes, 0, [TierRange::default(); 3]);
        params.tiers[tier_index(Tier::Small)] = self.small_range();
        let stats = PlanStats {
            nodes: top_nodes,
            ..Default::default()
        };
        self.ctx.scoped("uploading the small phase's uniform", || {
            let q = self.ctx.queue();
            q.write_buffer(&self.buffers.params, 0, bytemuck::bytes_of(&params));
            q.write_buffer(&self.buffers.stats, 0, bytemuck::bytes_of(&stats));
        })?;
        let mut encoder = self.new_encoder();
        if std::mem::take(&mut self.prepare_pending) {
            // The root is a small subtree: its record is the prepare pass's.
            let prepare = self.prepare_pass();
            self.encode(&mut encoder, &[prepare])?;
        }
        self.encode_root_copies(&mut encoder);
        let roots = self.small_kept;
        let passes = self.small_passes((self.levels_run % 2) as usize, |stage| {
            Dispatch::Direct(if stage == Stage::SmallOffsets {
                1
            } else {
                roots
            })
        });
        self.encode(&mut encoder, &passes)?;
        let stats = self.read_stats(encoder)?;
        if stats.no_progress != 0 {
            return Err(no_progress(stats.no_progress));
        }
        Ok(stats.nodes)
    }

    fn finish(&mut self, _node_count: u32) -> Result<(), GpuError> {
        if std::mem::take(&mut self.prepare_pending) {
            // The whole scene is one leaf: only the prepare pass runs.
            let pass = self.prepare_pass();
            self.run(&[pass], 0)?;
        }
        self.collect_timestamps()?;
        self.ctx.check_alive("finishing the build")
    }
}
