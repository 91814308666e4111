//! The CPU executor of the level schedule: every plan step runs as the GPU runs it (per work
//! group binning, per-node reduction in fixed order, split search, per-group partition with
//! one offset per group, node emission), on rayon.
//!
//! Reference: the paper restated in `shared/design/paper.md`; the step semantics are defined in
//! [`sahbvh_kernels::plan::LevelExecutor`] and [`sahbvh_kernels::rules`].

//!
//! A level runs the steps of the GPU's kernels, in their order (each step for all the large
//! tasks at once, as the GPU; where the level has enough tasks, a medium task's steps in one
//! job, `medium_split`); the helpers of each step live
//! in the module named like its kernel: [`crate::bin`], [`crate::reduce`], the split search in
//! [`crate::split_simd`], [`crate::partition`], [`crate::emit`]; the references come from
//! [`crate::prepare`], the small subtrees are [`crate::small`]'s.

use crate::bin::{bin_refs, bin_refs_windowed, Stream, WindowedAxis};
use crate::binner::Binner;
use crate::emit::task_outputs;
use crate::partition::{group_left_count, partition_apart, SideBounds, SideTest};
use crate::prepare::reference_pass;
use crate::reduce::merge_bin_set;
use crate::small::{build_small_subtrees, KeptRoot};
use crate::split_simd;
use rayon::prelude::*;
use sahbvh_kernels::plan::{LevelExecutor, LevelPlan};
use sahbvh_kernels::rules;
use sahbvh_kernels::{
    run_schedule, Bin, BuildConfig, Bvh, GpuNode, MeshError, NoProgress, NodeRecord, PrimRef,
    ScheduleStats, SmallSubtree, SplitDecision, Tier, TriangleMesh,
};

/// Builds the canonical binned-SAH tree of `mesh` on the CPU (rayon's global pool).
pub fn build(
    mesh: &TriangleMesh,
    config: &BuildConfig,
) -> Result<(Bvh, ScheduleStats), crate::BuildError> {
    mesh.check_size()?;
    // On a worker thread of the pool: a parallel step started from outside the pool is sent
    // to it and waited for (a wake-up and a hand-over per step, and a build has some two
    // hundred steps); started on a worker, it begins at once and the other workers steal.
    rayon::scope(|_| {
        // The mesh is checked before the parameters (as on every entry point), so that input
        // is fixed before tuning; the executor's reference pass checks it.
        let references = reference_pass(mesh)?;
        config.validate()?;
        let mut exec = CpuExecutor::with_references(mesh, config, references);
        let stats = run_schedule(&mut exec, mesh.triangle_count(), config)?;
        Ok((exec.into_bvh(), stats))
    })
}

/// CPU state of one build: the same buffers the GPU executor keeps.
pub struct CpuExecutor<'m> {
    mesh: TriangleMesh<'m>,
    config: BuildConfig,
    /// Reference ping-pong: level `L` reads `refs[L % 2]` and writes `refs[(L + 1) % 2]`.
    refs: [Vec<PrimRef>; 2],
    /// The root's record, from the pass that made the references.
    root: NodeRecord,
    /// Records of the previous level's children, a pair per task: the slot `s` of a
    /// [`sahbvh_kernels::plan::PendingTask`] is `records[s / 2][s % 2]` (the root's is slot 0).
    records: Vec<[NodeRecord; 2]>,
    nodes: Vec<GpuNode>,
    prim_indices: Vec<u32>,
    /// Levels run so far: the last one wrote `refs[levels_run % 2]`.
    levels_run: u32,
    /// The small subtrees' roots, in the order they were kept.
    small: Vec<KeptRoot>,
}

impl<'m> CpuExecutor<'m> {
    /// An executor for `mesh` and `config` (already validated), with the references of all
    /// triangles made. The same parallel pass checks the mesh (every index in range, every
    /// coordinate a triangle uses finite; the size is [`TriangleMesh::check_size`]'s, not
    /// checked here): a separate check was two more serial passes over the input in every
    /// build. On failure [`TriangleMesh::check`] names the first offending triangle.
    pub fn new(mesh: &TriangleMesh<'m>, config: &BuildConfig) -> Result<Self, MeshError> {
        Ok(CpuExecutor::with_references(
            mesh,
            config,
            reference_pass(mesh)?,
        ))
    }

    /// [`CpuExecutor::new`] with the reference pass already made.
    fn with_references(
        mesh: &TriangleMesh<'m>,
        config: &BuildConfig,
        (refs, root): (Vec<PrimRef>, NodeRecord),
    ) -> Self {
        CpuExecutor {
            mesh: *mesh,
            config: *config,
            refs: [refs, Vec::new()],
            root,
            records: Vec::new(),
            nodes: Vec::new(),
            prim_indices: Vec::new(),
            levels_run: 0,
            small: Vec::new(),
        }
    }

    /// The finished tree.
    pub fn into_bvh(self) -> Bvh {
        Bvh {
            nodes: self.nodes,
            prim_indices: self.prim_indices,
        }
    }
}

/// `n` copies of `value`, written in parallel: the buffers a build fills are megabytes on
/// conference (a level's per-group bins, the second reference buffer), which a serial fill
/// wrote on one core.
fn filled_in_parallel<T: Copy + Send + Sync>(value: T, n: usize) -> Vec<T> {
    let mut v = Vec::with_capacity(n);
    v.par_extend(rayon::iter::repeat_n(value, n));
    v
}

/// A medium task's scratch: its bins of each binning round (a round's windowed binning merges
/// the round before's bins outside its windows).
#[derive(Default)]
struct MediumScratch {
    rounds: Vec<Vec<Bin>>,
}

thread_local! {
    /// Each thread's [`MediumScratch`], kept from task to task and build to build so that a
    /// level's jobs allocate nothing.
    static MEDIUM_SCRATCH: std::cell::RefCell<MediumScratch> = Default::default();
}

/// The split of a medium task (record `r`, its references in `refs`) in one job: per round the
/// node's bins (round 0 over the whole centroid extent, the refinement rounds over the windows)
/// and the round of the split search; then the decision and the task's left count (from its
/// bins of the winning round, or counted for the index-bit fallback). The level's steps for one
/// task, but over one group of all its references where the shared steps have one per
/// `triangles_per_group`: bins merge exactly (min, max and counts), so the node's bins do not
/// depend on how its references are grouped, and one stable partition of the task (its
/// caller's) places them as its groups' stable partitions in group order do. The same tree,
/// without a set of bins per group to clear, fill and merge in every round.
fn medium_split(
    refs: &[PrimRef],
    r: &NodeRecord,
    config: &BuildConfig,
    scratch: &mut MediumScratch,
) -> (SplitDecision, u32) {
    let bins = config.bins;
    let stride = 3 * bins as usize;
    let task = r.start as usize..(r.start + r.count) as usize;
    let refined = config.refine > 0 && r.count >= config.refine_from;
    let mut search = rules::SplitSearch::new(bins, refined).within(config.refine_within);
    let cb = r.centroid_bounds();
    let tri_bounds = r.tri_bounds();
    let mut binner = Binner::whole(&cb, bins);
    let rounds = &mut scratch.rounds;
    if rounds.len() <= config.refine as usize {
        rounds.resize_with(config.refine as usize + 1, Vec::new);
    }
    for round in 0..=config.refine as usize {
        let windows = search.windows();
        if round > 0 && windows.iter().all(Option::is_none) {
            break;
        }
        let (done, rest) = rounds.split_at_mut(round);
        let current = &mut rest[0];
        current.clear();
        current.resize(stride, Bin::EMPTY);
        if round == 0 {
            bin_refs(&binner, Stream::of(refs, task.clone()), current);
        } else {
            let next = Binner::windowed(&cb, &windows, bins);
            let axes = WindowedAxis::of_search(&binner, &search, bins);
            let prev = &done[round - 1];
            bin_refs_windowed(&next, &axes, prev, Stream::of(refs, task.clone()), current);
            binner = next;
        }
        search.add_round_by(current, &tri_bounds, r.count, split_simd::best_on_axis);
    }
    let d = split_simd::decide(&search, r, &refs[task.clone()]);
    let side = SideTest::of(r, &d);
    let left = group_left_count(&rounds[d.round as usize], &d, side, &refs[task]);
    (d, left)
}

impl LevelExecutor for CpuExecutor<'_> {
    /// The CPU steps cannot fail; only the schedule's progress check can stop a build.
    type Error = NoProgress;

    fn begin(&mut self, triangle_count: u32) -> Result<(), Self::Error> {
        debug_assert_eq!(triangle_count, self.mesh.triangle_count());
        let root = self.root;
        let n = triangle_count as usize;
        self.nodes = Vec::with_capacity(2 * n);
        self.prim_indices = filled_in_parallel(0, n);
        let leaf = triangle_count <= self.config.leaf_size;
        self.nodes.push(GpuNode {
            min: root.tri_bounds().min,
            child_or_first: 0,
            max: root.tri_bounds().max,
            count: if leaf { triangle_count } else { 0 },
        });
        if leaf {
            self.prim_indices = (0..triangle_count).collect();
        }
        // What the second buffer holds before a level writes it never matters; zeroed in
        // parallel because safe Rust has no uninitialised buffers (a serial memset of 10 MB
        // was a millisecond of every conference build).
        self.refs[1] = filled_in_parallel(bytemuck::Zeroable::zeroed(), n);
        self.records = vec![[root; 2]];
        self.levels_run = 0;
        self.small.clear();
        Ok(())
    }

    fn run_level(&mut self, plan: &LevelPlan) -> Result<Vec<[u32; 2]>, Self::Error> {
        let parity = (plan.level % 2) as usize;
        let task_count = plan.tasks.len();
        let nb = self.config.bins as usize;
        let stride = 3 * nb;
        let tpg = self.config.triangles_per_group;
        let fan_in = self.config.reduction_fan_in;
        let prev = &self.records;
        let records: Vec<NodeRecord> = plan
            .tasks
            .par_iter()
            .with_min_len(1024)
            .map(|t| prev[t.record as usize / 2][t.record as usize % 2])
            .collect();
        let (refs_a, refs_b) = self.refs.split_at_mut(1);
        let (refs_in, refs_out): (&[PrimRef], &mut [PrimRef]) = if parity == 0 {
            (&refs_a[0], &mut refs_b[0])
        } else {
            (&refs_b[0], &mut refs_a[0])
        };
        let group_range = |t: usize, g: u32| {
            let r = &records[t];
            let s = (r.start + g * tpg) as usize;
            let e = (r.start + r.count).min(r.start + (g + 1) * tpg) as usize;
            s..e
        };
        // Every task of a level is medium or large: several work groups share it. The large
        // tasks run each step for all of them at once, as the GPU runs them (a few tasks of
        // many groups, whose groups keep every thread busy). Where a level has enough tasks to
        // keep the threads busy, each medium task runs its rounds, split search and partition
        // in one job instead (`medium_split`): the refinement rounds and the partition then
        // read its references (1 MB at most with the default tiers) from cache, where the
        // first binning left them, instead of streaming the whole level's from memory once
        // more per step. Its references are binned and partitioned as one group there: the
        // node's bins are those of its groups merged, and one stable partition places the
        // references as the groups' do (`medium_split`), so the tree is the same.
        let many_tasks = task_count >= 2 * rayon::current_num_threads();
        let one_job = |t: usize| many_tasks && plan.tiers[t] == Tier::Medium;
        let shared_tasks: Vec<usize> = (0..task_count).filter(|&t| !one_job(t)).collect();
        let mut owner = vec![None; plan.total_groups as usize];
        for ga in plan.medium.groups.iter().chain(&plan.large.groups) {
            if !one_job(ga.task as usize) {
                owner[(plan.tasks[ga.task as usize].group_base + ga.group_in_task) as usize] =
                    Some((ga.task, ga.group_in_task));
            }
        }
        // Refinement depends on the node's size, never on the tier it runs in.
        let refined =
            |t: usize| self.config.refine > 0 && records[t].count >= self.config.refine_from;
        let mut searches: Vec<rules::SplitSearch> = shared_tasks
            .iter()
            .map(|&t| {
                rules::SplitSearch::new(self.config.bins, refined(t))
                    .within(self.config.refine_within)
            })
            .collect();
        let mut search_of = vec![u32::MAX; task_count];
        for (i, &t) in shared_tasks.iter().enumerate() {
            search_of[t] = i as u32;
        }
        // Per binning round (round 0, then the refinement rounds), the per-group bins: the
        // partition counts each group's left side from the bins of the round that won.
        let mut round_group_bins: Vec<Vec<Bin>> = Vec::new();
        let mut prev_binnings: Vec<Binner> = Vec::new();
        for round in 0..=self.config.refine {
            if shared_tasks.is_empty() {
                break;
            }
            // Binnings of this round: the whole centroid extent, then each axis' window (an
            // axis out of the search keeps an arbitrary binning; its candidates are ignored).
            let bins = self.config.bins;
            let binnings: Vec<Binner> = shared_tasks
                .iter()
                .zip(&searches)
                .map(|(&t, search)| {
                    let cb = records[t].centroid_bounds();
                    if round == 0 {
                        Binner::whole(&cb, bins)
                    } else {
                        Binner::windowed(&cb, &search.windows(), bins)
                    }
                })
                .collect();
            // Refinement rounds: per task and axis in the search, the previous round's bins
            // its window covers.
            let windowed: Vec<[Option<WindowedAxis>; 3]> = if round == 0 {
                Vec::new()
            } else {
                searches
                    .iter()
                    .zip(&prev_binnings)
                    .map(|(search, prev)| WindowedAxis::of_search(prev, search, self.config.bins))
                    .collect()
            };
            let binning = |t: usize| &binnings[search_of[t] as usize];

            // 1. Binning: one job per work group of the medium and large tiers, into the
            //    level's per-group bin storage (slot = task's group_base + group index).
            //    Refinement rounds bin only what lies in the windows (`bin_refs_windowed`).
            let mut group_bins =
                filled_in_parallel(Bin::EMPTY, plan.total_groups as usize * stride);
            let prev_group_bins = round_group_bins.last();
            group_bins
                .par_chunks_mut(stride)
                .zip(owner.par_iter().enumerate())
                .for_each(|(out, (slot, &owner))| {
                    // A group of a task run in one job: binned there.
                    let Some((t, g)) = owner else { return };
                    let t = t as usize;
                    let refs = Stream::of(refs_in, group_range(t, g));
                    match prev_group_bins {
                        None => bin_refs(binning(t), refs, out),
                        Some(prev) => bin_refs_windowed(
                            binning(t),
                            &windowed[search_of[t] as usize],
                            &prev[slot * stride..(slot + 1) * stride],
                            refs,
                            out,
                        ),
                    }
                });

            // 2. Large tier: partial reductions of `reduction_fan_in` groups each, in group
            //    order (exact anyway: integer counts and min/max boxes).
            let reduce_groups = |t: usize, groups: std::ops::Range<u32>, out: &mut [Bin]| {
                for g in groups {
                    let slot = (plan.tasks[t].group_base + g) as usize;
                    merge_bin_set(out, &group_bins, slot);
                }
            };
            let mut partial_bins =
                filled_in_parallel(Bin::EMPTY, plan.large_partials.len() * stride);
            partial_bins
                .par_chunks_mut(stride)
                .zip(plan.large_partials.par_iter())
                .for_each(|(out, p)| {
                    let gc = plan.tasks[p.task as usize].group_count;
                    let first = p.group_in_task * fan_in;
                    reduce_groups(p.task as usize, first..(first + fan_in).min(gc), out)
                });

            // 3. Per-node bins and this round of the split search for the medium tier (one
            //    pass over its groups) and the large tier (final pass over its partials).
            //    Small nodes do theirs in step 4.
            shared_tasks
                .par_iter()
                .zip(searches.par_iter_mut())
                .for_each_init(Vec::new, |scratch: &mut Vec<Bin>, (&t, search)| {
                    if round > 0 && search.windows().iter().all(Option::is_none) {
                        // Out of the refinement: nothing to reduce or search.
                        return;
                    }
                    let task = &plan.tasks[t];
                    scratch.clear();
                    scratch.resize(stride, Bin::EMPTY);
                    let bins = &mut scratch[..];
                    match plan.tiers[t] {
                        Tier::Small => unreachable!("small nodes are subtree roots, not tasks"),
                        Tier::Medium => reduce_groups(t, 0..task.group_count, bins),
                        Tier::Large => {
                            for c in 0..task.group_count.div_ceil(fan_in) {
                                let slot = (task.partial_base + c) as usize;
                                merge_bin_set(bins, &partial_bins, slot);
                            }
                        }
                    }
                    search.add_round_by(
                        bins,
                        &records[t].tri_bounds(),
                        records[t].count,
                        split_simd::best_on_axis,
                    );
                });
            round_group_bins.push(group_bins);
            prev_binnings = binnings;
        }
        // The decisions, by search.
        let decisions: Vec<SplitDecision> = shared_tasks
            .par_iter()
            .zip(&searches)
            .map(|(&t, search)| {
                let r = &records[t];
                split_simd::decide(
                    search,
                    r,
                    &refs_in[r.start as usize..(r.start + r.count) as usize],
                )
            })
            .collect();

        // 4. Partition: each group's left count (from its own bins for a binned split; counted
        //    for the index-bit fallback), offsets in group order (what the GPU's one atomic per
        //    group yields, made deterministic), left from the node's start, right from its end.
        let group_left = |t: usize, d: &SplitDecision, side: SideTest, g: u32| -> u32 {
            let slot = (plan.tasks[t].group_base + g) as usize;
            let bins = &round_group_bins[d.round as usize][slot * stride..(slot + 1) * stride];
            group_left_count(bins, d, side, &refs_in[group_range(t, g)])
        };
        // 5. (in the same job as the task's partition) Child records and node emission: a task
        //    writes its parent node, its two child slots and records, and the triangle numbers
        //    of a leaf child into its own range.
        let child_base = plan.child_node_base;
        let leaf_size = self.config.leaf_size;
        // Zeroed in parallel, then written in parallel (a serial resize was most of a small
        // level's serial time).
        self.nodes.par_extend(rayon::iter::repeat_n(
            <GpuNode as bytemuck::Zeroable>::zeroed(),
            2 * task_count,
        ));
        let (parent_nodes, child_nodes) = self.nodes.split_at_mut(child_base as usize);
        let outputs = task_outputs(refs_out, &mut self.prim_indices, parent_nodes, &records);
        let mut new_records: Vec<[NodeRecord; 2]> = Vec::with_capacity(task_count);
        outputs
            .into_par_iter()
            .zip(child_nodes.par_chunks_mut(2))
            .enumerate()
            .map(|(t, ((out, prims, parent), slots))| {
                let r = &records[t];
                let tri_bounds = r.tri_bounds();
                // The partition's sources with their left counts: the task's groups, or the
                // whole task where it ran in one job (see `medium_split`).
                let (d, lefts): (_, Vec<_>) = if one_job(t) {
                    let (d, left) = MEDIUM_SCRATCH
                        .with_borrow_mut(|scratch| medium_split(refs_in, r, &self.config, scratch));
                    let task = r.start as usize..(r.start + r.count) as usize;
                    (d, vec![(task, left)])
                } else {
                    let d = decisions[search_of[t] as usize];
                    let (groups, side) = (plan.tasks[t].group_count, SideTest::of(r, &d));
                    let lefts = (0..groups)
                        .map(|g| (group_range(t, g), group_left(t, &d, side, g)))
                        .collect();
                    (d, lefts)
                };
                let (sides, n_left) = {
                    let side = SideTest::of(r, &d);
                    let n_left: u32 = lefts.iter().map(|(_, nl)| nl).sum();
                    let (mut lrest, mut rrest) = out.split_at_mut(n_left as usize);
                    let mut jobs = Vec::with_capacity(lefts.len());
                    for (range, nl) in lefts {
                        let src = Stream::of(refs_in, range);
                        let nr = src.refs.len() - nl as usize;
                        let (lw, lt) = std::mem::take(&mut lrest).split_at_mut(nl as usize);
                        let keep = rrest.len() - nr;
                        let (rt, rw) = std::mem::take(&mut rrest).split_at_mut(keep);
                        lrest = lt;
                        rrest = rt;
                        jobs.push((src, lw, rw));
                    }
                    let sides = jobs
                        .into_par_iter()
                        .map(|(src, lw, rw)| partition_apart(src, lw, rw, side))
                        .reduce(
                            || [SideBounds::EMPTY; 2],
                            |mut a, b| {
                                a[0].merge(&b[0]);
                                a[1].merge(&b[1]);
                                a
                            },
                        );
                    (sides, n_left)
                };
                *parent = GpuNode {
                    min: tri_bounds.min,
                    child_or_first: child_base + 2 * t as u32,
                    max: tri_bounds.max,
                    count: 0,
                };
                let kids = [(0, n_left), (n_left, r.count - n_left)];
                let mut recs: [NodeRecord; 2] = bytemuck::Zeroable::zeroed();
                for side in 0..2 {
                    let (local, count) = kids[side];
                    let start = r.start + local;
                    let c = sides[side].record(child_base + (2 * t + side) as u32, start, count);
                    if count <= leaf_size {
                        // The record's box, without the round trip through keys.
                        let (lo, hi) = (sides[side].tri_min, sides[side].tri_max);
                        let (lo, hi) = (lo.to_array(), hi.to_array());
                        slots[side] = GpuNode {
                            min: [lo[0], lo[1], lo[2]],
                            child_or_first: start,
                            max: [hi[0], hi[1], hi[2]],
                            count,
                        };
                        let range = local as usize..(local + count) as usize;
                        let dst = &mut prims[range.clone()];
                        for (d, p) in dst.iter_mut().zip(&out[range]) {
                            *d = p.triangle;
                        }
                        dst.sort_unstable();
                    }
                    recs[side] = c;
                }
                recs
            })
            .collect_into_vec(&mut new_records);
        let summary = new_records
            .par_iter()
            .with_min_len(1024)
            .map(|[l, r]| [l.count, r.count])
            .collect();
        self.records = new_records;
        self.levels_run += 1;
        Ok(summary)
    }

    fn keep_small_roots(&mut self, slots: &[u32]) -> Result<(), Self::Error> {
        let refs_buffer = self.levels_run % 2;
        let depth = self.levels_run;
        self.small.extend(slots.iter().map(|&s| KeptRoot {
            subtree: SmallSubtree {
                record: self.records[s as usize / 2][s as usize % 2],
                refs_buffer,
                _pad: [0; 3],
            },
            depth,
        }));
        Ok(())
    }

    fn build_small_subtrees(&mut self, top_nodes: u32) -> Result<u32, Self::Error> {
        build_small_subtrees(
            &self.small,
            &self.refs,
            &self.config,
            top_nodes,
            &mut self.nodes,
            &mut self.prim_indices,
        )
    }

    fn finish(&mut self, node_count: u32) -> Result<(), Self::Error> {
        debug_assert_eq!(self.nodes.len(), node_count as usize);
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::partition::signed_keys;
    use crate::prepare::reference_of;
    use wide::f32x4;

    /// A seeded soup of `n` small triangles in the unit cube.
    pub(crate) fn soup(n: u32, seed: u64) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let mut rng = sahbvh_kernels::rng::SeededRng::new(seed);
        let mut next = move || rng.unit_f32();
        let mut p = Vec::new();
        for _ in 0..n {
            let c = [next(), next(), next()];
            for _ in 0..3 {
                p.push([
                    c[0] + 0.02 * next(),
                    c[1] + 0.02 * next(),
                    c[2] + 0.02 * next(),
                ]);
            }
        }
        let t = (0..n).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect();
        (p, t)
    }

    #[test]
    fn references_equal_the_shared_definition_bit_for_bit() {
        let values = [
            0.0,
            -0.0,
            1.0,
            -1.5,
            f32::from_bits(1),
            -f32::from_bits(3),
            f32::MIN_POSITIVE,
            f32::MAX,
            f32::MIN,
            1e-30,
            -7e20,
        ];
        let mut positions = Vec::new();
        for (i, &x) in values.iter().enumerate() {
            for &y in &values {
                positions.push([x, y, values[(i + 3) % values.len()]]);
            }
        }
        let n = positions.len() as u32;
        for t in 0..n {
            let tri = [t, (t * 7 + 1) % n, (t * 13 + 5) % n];
            let want = PrimRef::new(t, &TriangleMesh::new(&positions, &[tri]).triangle_aabb(0));
            let got = reference_of(&positions, tri, t);
            assert_eq!(
                bytemuck::bytes_of(&got),
                bytemuck::bytes_of(&want),
                "{tri:?}"
            );
        }
    }

    #[test]
    fn the_reference_pass_rejects_what_the_mesh_check_rejects() {
        let (mut p, mut t) = soup(10_000, 11);
        // Unused bad vertices are fine, as for `TriangleMesh::check`.
        p.push([f32::NAN, 0.0, 0.0]);
        p.push([0.0, f32::INFINITY, 0.0]);
        let mesh = TriangleMesh::new(&p, &t);
        assert!(mesh.check().is_ok());
        assert!(build(&mesh, &BuildConfig::paper()).is_ok());
        let bad = [
            (7_000, [0, 1, p.len() as u32]),
            (9_999, [p.len() as u32 - 2, 1, 2]),
            (4_321, [3, p.len() as u32 - 1, 2]),
        ];
        for (at, tri) in bad {
            let good = t[at];
            t[at] = tri;
            let mesh = TriangleMesh::new(&p, &t);
            // Compared as text: the errors hold a NaN, which equals nothing.
            let want = format!("{:?}", crate::BuildError::from(mesh.check().unwrap_err()));
            let got = format!("{:?}", build(&mesh, &BuildConfig::paper()).unwrap_err());
            assert_eq!(got, want);
            t[at] = good;
        }
    }

    #[test]
    fn builds_valid_trees_across_tiers() {
        for (n, cfg) in [
            (1, BuildConfig::paper()),
            (4, BuildConfig::paper()),
            (5, BuildConfig::paper()),
            (300, BuildConfig::paper()),
            (40_000, BuildConfig::paper()),
            (
                3000,
                BuildConfig {
                    bins: 2,
                    leaf_size: 1,
                    max_leaf: 1,
                    ..BuildConfig::paper()
                },
            ),
            (
                3000,
                BuildConfig {
                    bins: 64,
                    large_above: 600,
                    ..BuildConfig::paper()
                },
            ),
        ] {
            let (p, t) = soup(n, 7);
            let mesh = TriangleMesh::new(&p, &t);
            let (bvh, stats) = build(&mesh, &cfg).unwrap();
            bvh.validate(&mesh, cfg.max_leaf)
                .unwrap_or_else(|e| panic!("n={n}: {e}"));
            assert!(
                bvh.in_canonical_order(cfg.small_below, cfg.leaf_size),
                "n={n}"
            );
            assert_eq!(stats.nodes as usize, bvh.nodes.len());
        }
    }

    /// The small subtrees change the numbering, never the tree: with every node split level
    /// by level (`small_below` at its least, leaf_size + 1) the numbering is breadth-first over
    /// the whole tree, and the same tree renumbered breadth-first equals it. Refinement rounds
    /// from 64 triangles run in the small subtrees as in the levels.
    #[test]
    fn small_subtrees_give_the_tree_the_levels_give() {
        let (p, t) = soup(20_000, 3);
        let mesh = TriangleMesh::new(&p, &t);
        // Fixed leaf rules only: SAH leaves are decided in the small subtrees.
        let refined = BuildConfig {
            max_leaf: 2,
            ..BuildConfig::default()
        };
        let refined_small = BuildConfig {
            refine_from: 64,
            refine: 3,
            ..refined
        };
        for cfg in [BuildConfig::paper(), refined, refined_small] {
            let levels = BuildConfig {
                small_below: cfg.leaf_size + 1,
                ..cfg
            };
            let (by_levels, s0) = build(&mesh, &levels).unwrap();
            let (with_small, s1) = build(&mesh, &cfg).unwrap();
            assert_eq!(s0.tasks_per_tier[0], 0);
            assert!(s1.tasks_per_tier[0] > 0 && s1.levels < s0.levels);
            assert_eq!(by_levels, by_levels.breadth_first());
            assert_ne!(with_small, by_levels);
            assert_eq!(with_small.breadth_first(), by_levels);
            assert_eq!(
                by_levels.canonical(cfg.small_below, cfg.leaf_size),
                with_small
            );
        }
    }

    /// A rayon pool of `threads` threads.
    fn pool(threads: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
    }

    #[test]
    fn tree_does_not_depend_on_thread_count() {
        let (p, t) = soup(20_000, 3);
        let mesh = TriangleMesh::new(&p, &t);
        let cfg = BuildConfig {
            large_above: 4096,
            ..BuildConfig::paper()
        };
        let (one, four) = (pool(1), pool(4));
        let a = one.install(|| build(&mesh, &cfg).unwrap().0);
        let b = four.install(|| build(&mesh, &cfg).unwrap().0);
        assert_eq!(a.digest(), b.digest());
        assert_eq!(a, b);
    }

    /// Binning only the references in the windows and merging the previous round's bins
    /// outside them gives exactly the bins of binning every reference, over two rounds, with
    /// windows at both ends of the range and inside it.
    #[test]
    fn windowed_binning_equals_binning_everything() {
        let (p, t) = soup(3000, 9);
        let mesh = TriangleMesh::new(&p, &t);
        let refs = mesh.prim_refs();
        let cb = SideBounds::of(&refs)
            .record(0, 0, refs.len() as u32)
            .centroid_bounds();
        for bins in [4u32, 16, 64] {
            let nb = bins as usize;
            for first in [0, 1, bins / 2, bins - 2] {
                let splits = [[first, bins - 2, 0], [bins - 2 - first, 0, first]];
                let mut prev_binning = Binner::whole(&cb, bins);
                let mut prev_bins = vec![Bin::EMPTY; 3 * nb];
                bin_refs(&prev_binning, Stream::cached(&refs), &mut prev_bins);
                let mut windows = [Some(rules::BinWindow::whole(bins)); 3];
                for round_splits in splits {
                    let axes: [Option<WindowedAxis>; 3] = std::array::from_fn(|a| {
                        Some(WindowedAxis::new(&prev_binning, a, round_splits[a], bins))
                    });
                    windows = std::array::from_fn(|a| {
                        windows[a].map(|w| w.refine(round_splits[a], bins))
                    });
                    let binning = Binner::windowed(&cb, &windows, bins);
                    // Every reference binned by the rules' definition.
                    let definition = rules::NodeBinning::windowed(&cb, &windows, bins);
                    let mut all = vec![Bin::EMPTY; 3 * nb];
                    for r in &refs {
                        let k = definition.bins_of(&r.aabb());
                        for a in 0..3 {
                            all[a * nb + k[a] as usize].add(&r.aabb());
                        }
                    }
                    let mut windowed = vec![Bin::EMPTY; 3 * nb];
                    bin_refs_windowed(
                        &binning,
                        &axes,
                        &prev_bins,
                        Stream::cached(&refs),
                        &mut windowed,
                    );
                    let bits = |v: &[Bin]| -> Vec<[u32; 8]> {
                        v.iter().map(|b| bytemuck::cast(*b)).collect()
                    };
                    assert_eq!(
                        bits(&windowed),
                        bits(&all),
                        "{bins} bins, splits {round_splits:?}"
                    );
                    assert!(all[..nb].iter().map(|b| b.count).sum::<u32>() == 3000);
                    prev_binning = binning;
                    prev_bins = all;
                }
            }
        }
    }

    /// A level's medium tasks run in one job each where it has at least two tasks per thread:
    /// on one thread at nearly every level, on 64 threads at none for these scenes (at most 78
    /// tasks a level). Both give the same trees, refined or not, and with the index-bit
    /// fallback (identical centroids).
    #[test]
    fn medium_tasks_in_one_job_give_the_stepwise_tree() {
        let (p, t) = soup(20_000, 7);
        let soup = TriangleMesh::new(&p, &t);
        let flat = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let same = vec![[0, 1, 2]; 4000];
        let coincident = TriangleMesh::new(&flat, &same);
        let (one, many) = (pool(1), pool(64));
        let configs = [
            BuildConfig::paper(),
            BuildConfig::standard(),
            BuildConfig {
                bins: 64,
                refine: 3,
                refine_from: 256,
                ..BuildConfig::standard()
            },
        ];
        for mesh in [&soup, &coincident] {
            for cfg in &configs {
                let a = one.install(|| build(mesh, cfg).unwrap().0);
                let b = many.install(|| build(mesh, cfg).unwrap().0);
                assert_eq!(a, b, "{cfg:?}");
            }
        }
    }

    /// The grouping never shows in the tree: bins merge exactly and the partition is stable, so
    /// a task's references binned and partitioned in groups of any size (as the levels' shared
    /// steps do, on 64 threads) or as one group (as a medium task in one job does, on one
    /// thread) give the same tree, bit for bit.
    #[test]
    fn the_work_group_size_never_changes_the_tree() {
        let (p, t) = soup(40_000, 11);
        let mesh = TriangleMesh::new(&p, &t);
        let (one, many) = (pool(1), pool(64));
        for base in [BuildConfig::paper(), BuildConfig::standard()] {
            let reference = many.install(|| build(&mesh, &base).unwrap().0);
            for group in [256, 512, 4096] {
                let cfg = BuildConfig {
                    triangles_per_group: group,
                    ..base
                };
                for threads in [&one, &many] {
                    let tree = threads.install(|| build(&mesh, &cfg).unwrap().0);
                    assert!(tree == reference, "groups of {group}: {cfg:?}");
                }
            }
        }
    }

    #[test]
    fn refinement_rounds_build_valid_trees_independent_of_threads() {
        let (p, t) = soup(20_000, 5);
        let mesh = TriangleMesh::new(&p, &t);
        let paper = build(&mesh, &BuildConfig::paper()).unwrap().0;
        let one = pool(1);
        for refine in 1..=rules::MAX_REFINE {
            for bins in [4, 16, 64] {
                let cfg = BuildConfig {
                    bins,
                    refine,
                    large_above: 4096,
                    ..BuildConfig::paper()
                };
                let a = one.install(|| build(&mesh, &cfg).unwrap().0);
                let b = build(&mesh, &cfg).unwrap().0;
                a.validate(&mesh, cfg.max_leaf).unwrap();
                assert_eq!(a, b, "{bins} bins, {refine} rounds");
                if bins == 16 {
                    assert_ne!(a.digest(), paper.digest(), "refinement changes some plane");
                }
            }
        }
    }

    #[test]
    fn signed_keys_are_the_ordered_keys() {
        let xs = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            f32::from_bits(1),
            -f32::from_bits(1),
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
        ];
        for x in xs {
            let k = signed_keys(f32x4::splat(x)).to_array()[0];
            assert_eq!(
                k as u32 ^ 0x8000_0000,
                sahbvh_kernels::layout::ordered_key(x)
            );
            for y in xs {
                let ky = signed_keys(f32x4::splat(y)).to_array()[0];
                let (ox, oy) = (
                    sahbvh_kernels::layout::ordered_key(x),
                    sahbvh_kernels::layout::ordered_key(y),
                );
                assert_eq!(k.cmp(&ky), ox.cmp(&oy), "{x} {y}");
            }
        }
    }

    #[test]
    fn identical_centroids_use_the_index_fallback() {
        let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let t = vec![[0, 1, 2]; 1000];
        let mesh = TriangleMesh::new(&p, &t);
        // With refinement too: the fallback decision survives the later rounds.
        let (refined, _) = build(&mesh, &BuildConfig::standard()).unwrap();
        let unrefined = BuildConfig {
            refine: 0,
            ..BuildConfig::standard()
        };
        let (bvh, _) = build(&mesh, &unrefined).unwrap();
        assert_eq!(refined, bvh);
        bvh.validate(&mesh, 8).unwrap();
        assert!(
            bvh.stats(1.0, 1.0).depth <= 10,
            "depth {}",
            bvh.stats(1.0, 1.0).depth
        );
    }
}
