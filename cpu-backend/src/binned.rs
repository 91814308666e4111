//! The CPU executor of the level schedule: every plan step runs as the GPU runs it (per work
//! group binning, per-node reduction in fixed order, split search, per-group partition with
//! one offset per group, node emission), on rayon.
//!
//! Reference: the paper restated in `shared/design/paper.md`; the step semantics are defined in
//! [`sahbvh_kernels::plan::LevelExecutor`] and [`sahbvh_kernels::rules`].

use rayon::prelude::*;
use sahbvh_kernels::plan::{LevelExecutor, LevelPlan};
use sahbvh_kernels::rules::{self, centroid_quarter, NodeBinning};
use sahbvh_kernels::{
    run_schedule, Aabb, Bin, BuildConfig, Bvh, GpuNode, NodeRecord, PrimRef, ScheduleStats,
    SplitDecision, Tier, TriangleMesh,
};

/// Builds the canonical binned-SAH tree of `mesh` on the CPU (rayon's global pool).
pub fn build(mesh: &TriangleMesh, config: &BuildConfig) -> Result<(Bvh, ScheduleStats), crate::BuildError> {
    mesh.check()?;
    config.validate()?;
    let mut exec = CpuExecutor::new(mesh, config);
    let stats = run_schedule(&mut exec, mesh.triangle_count(), config).unwrap_or_else(|e: std::convert::Infallible| match e {});
    Ok((exec.into_bvh(), stats))
}

/// CPU state of one build: the same buffers the GPU executor keeps.
pub struct CpuExecutor<'m> {
    mesh: TriangleMesh<'m>,
    config: BuildConfig,
    fractions: Vec<f32>,
    /// Reference ping-pong: level `L` reads `refs[L % 2]` and writes `refs[(L + 1) % 2]`.
    refs: [Vec<PrimRef>; 2],
    /// Records of the nodes the current level splits (the previous level's children).
    records: Vec<NodeRecord>,
    nodes: Vec<GpuNode>,
    prim_indices: Vec<u32>,
}

/// What the binning of one work group (or one small node) produces.
struct GroupBins {
    bins: Vec<Bin>,
    index_bits: u32,
}

impl GroupBins {
    fn empty(bins: usize) -> GroupBins {
        GroupBins {
            bins: vec![Bin::EMPTY; 3 * bins],
            index_bits: 0,
        }
    }
    fn merge(&mut self, o: &GroupBins) {
        for (a, b) in self.bins.iter_mut().zip(&o.bins) {
            a.merge(b);
        }
        self.index_bits |= o.index_bits;
    }
}

impl<'m> CpuExecutor<'m> {
    /// An executor for `mesh` (already checked) and `config` (already validated).
    pub fn new(mesh: &TriangleMesh<'m>, config: &BuildConfig) -> Self {
        CpuExecutor {
            mesh: *mesh,
            config: *config,
            fractions: rules::bin_fractions(config.bins),
            refs: [Vec::new(), Vec::new()],
            records: Vec::new(),
            nodes: Vec::new(),
            prim_indices: Vec::new(),
        }
    }

    /// The finished tree.
    pub fn into_bvh(self) -> Bvh {
        Bvh {
            nodes: self.nodes,
            prim_indices: self.prim_indices,
        }
    }

    /// Bins `refs` of the node whose record is `rec` (one work group's share).
    fn bin_refs(&self, binning: &NodeBinning, rec: &NodeRecord, refs: &[PrimRef]) -> GroupBins {
        let b = self.config.bins as usize;
        let mut out = GroupBins::empty(b);
        for r in refs {
            let bb = r.aabb();
            let k = binning.bins_of(&bb);
            for (axis, &k) in k.iter().enumerate() {
                out.bins[axis * b + k as usize].add(&bb);
            }
            out.index_bits |= r.triangle ^ rec.min_triangle;
        }
        out
    }
}

/// Sends each reference of `src` to the front of `left` or the back of `right` (the GPU's
/// per-group offsets: left from the node's start, right from its end), stably in this backend.
fn partition_into(src: &[PrimRef], left: &mut [PrimRef], right: &mut [PrimRef], goes_left: impl Fn(&PrimRef) -> bool) {
    let (mut l, mut r) = (0, right.len());
    for p in src {
        if goes_left(p) {
            left[l] = *p;
            l += 1;
        } else {
            r -= 1;
            right[r] = *p;
        }
    }
    debug_assert_eq!(l, left.len());
    debug_assert_eq!(r, 0);
}

/// Record bounds of the references in `refs`.
fn record_of(node: u32, start: u32, refs: &[PrimRef]) -> NodeRecord {
    let mut rec = NodeRecord::empty(node, start, refs.len() as u32);
    for r in refs {
        rec.add_ref(r);
    }
    rec
}

impl LevelExecutor for CpuExecutor<'_> {
    type Error = std::convert::Infallible;

    fn begin(&mut self, triangle_count: u32) -> Result<(), Self::Error> {
        let refs = self.mesh.prim_refs();
        let root = record_of(0, 0, &refs);
        let n = triangle_count as usize;
        self.nodes = Vec::with_capacity(2 * n);
        self.prim_indices = vec![0; n];
        self.nodes.push(GpuNode {
            min: root.tri_bounds().min,
            child_or_first: 0,
            max: root.tri_bounds().max,
            count: if triangle_count <= self.config.leaf_size { triangle_count } else { 0 },
        });
        if triangle_count <= self.config.leaf_size {
            self.prim_indices = (0..triangle_count).collect();
        }
        self.refs = [refs, vec![PrimRef::new(0, &Aabb::point([0.0; 3])); n]];
        self.records = vec![root];
        Ok(())
    }

    fn run_level(&mut self, plan: &LevelPlan) -> Result<Vec<[u32; 2]>, Self::Error> {
        let parity = (plan.level % 2) as usize;
        let task_count = plan.tasks.len();
        let records: Vec<NodeRecord> = plan.tasks.iter().map(|t| self.records[t.record as usize]).collect();
        let binnings: Vec<NodeBinning> = records
            .iter()
            .map(|r| NodeBinning::new(&r.centroid_bounds(), &self.fractions))
            .collect();
        let refs_in = &self.refs[parity];
        let tpg = self.config.triangles_per_group;
        let range_of = |t: usize, g: u32| {
            let r = &records[t];
            let s = (r.start + g * tpg) as usize;
            let e = (r.start + r.count).min(r.start + (g + 1) * tpg) as usize;
            s..e
        };

        // 1. Binning: one job per work group (medium and large tiers) or per small node.
        let mut group_bins: Vec<Option<GroupBins>> = (0..plan.total_groups).map(|_| None).collect();
        let multi_groups: Vec<_> = plan.medium.groups.iter().chain(&plan.large.groups).copied().collect();
        let binned: Vec<(usize, GroupBins)> = multi_groups
            .par_iter()
            .map(|ga| {
                let t = ga.task as usize;
                let slot = (plan.tasks[t].group_base + ga.group_in_task) as usize;
                (slot, self.bin_refs(&binnings[t], &records[t], &refs_in[range_of(t, ga.group_in_task)]))
            })
            .collect();
        for (slot, gb) in binned {
            group_bins[slot] = Some(gb);
        }

        // 2. Reduction, in group order (exact anyway: integer counts, min/max boxes).
        let bins = self.config.bins as usize;
        let reduce = |t: usize, groups: std::ops::Range<u32>| {
            let mut acc = GroupBins::empty(bins);
            for g in groups {
                acc.merge(group_bins[(plan.tasks[t].group_base + g) as usize].as_ref().expect("binned"));
            }
            acc
        };
        let fan_in = self.config.reduction_fan_in;
        let partials: Vec<GroupBins> = plan
            .large_partials
            .par_iter()
            .map(|p| {
                let gc = plan.tasks[p.task as usize].group_count;
                reduce(p.task as usize, p.group_in_task * fan_in..((p.group_in_task + 1) * fan_in).min(gc))
            })
            .collect();

        // 3. Split search (small nodes bin themselves here: one group, no reduction).
        let decisions: Vec<SplitDecision> = (0..task_count)
            .into_par_iter()
            .map(|t| {
                let task = &plan.tasks[t];
                let node_bins = match plan.tiers[t] {
                    Tier::Small => self.bin_refs(&binnings[t], &records[t], &refs_in[range_of(t, 0)]),
                    Tier::Medium => reduce(t, 0..task.group_count),
                    Tier::Large => {
                        let mut acc = GroupBins::empty(bins);
                        for c in 0..task.group_count.div_ceil(fan_in) {
                            acc.merge(&partials[(task.partial_base + c) as usize]);
                        }
                        acc
                    }
                };
                rules::choose_split(&node_bins.bins, &records[t].tri_bounds(), node_bins.index_bits)
            })
            .collect();

        // 4. Partition: count each group's sides, take per-group offsets in group order (what
        //    the GPU's one atomic per group does, made deterministic), write left from the
        //    node's start and right from its end.
        let goes_left = |t: usize, p: &PrimRef| {
            let d = &decisions[t];
            if d.axis == SplitDecision::INDEX_BIT {
                rules::index_bit_goes_left(p.triangle, d.split)
            } else {
                let c = centroid_quarter(&p.aabb());
                binnings[t].axes[d.axis as usize].goes_left(c[d.axis as usize], d.split)
            }
        };
        let left_counts: Vec<u32> = (0..task_count)
            .into_par_iter()
            .map(|t| {
                let r = &records[t];
                refs_in[r.start as usize..(r.start + r.count) as usize]
                    .par_chunks(tpg as usize)
                    .map(|c| c.iter().filter(|p| goes_left(t, p)).count() as u32)
                    .sum()
            })
            .collect();
        let (refs_a, refs_b) = self.refs.split_at_mut(1);
        let (refs_in, refs_out) = if parity == 0 {
            (&refs_a[0], &mut refs_b[0])
        } else {
            (&refs_b[0], &mut refs_a[0])
        };
        // Disjoint output slices per task: task ranges ascend with the ordinal (BFS order).
        let mut task_slices: Vec<&mut [PrimRef]> = Vec::with_capacity(task_count);
        let mut rest: &mut [PrimRef] = refs_out;
        let mut at = 0u32;
        for r in &records {
            let tail = std::mem::take(&mut rest);
            let (_, tail) = tail.split_at_mut((r.start - at) as usize);
            let (mine, tail) = tail.split_at_mut(r.count as usize);
            task_slices.push(mine);
            rest = tail;
            at = r.start + r.count;
        }
        task_slices.into_par_iter().enumerate().for_each(|(t, out)| {
            let r = &records[t];
            let src = &refs_in[r.start as usize..(r.start + r.count) as usize];
            let (left, right) = out.split_at_mut(left_counts[t] as usize);
            let chunks: Vec<&[PrimRef]> = src.chunks(tpg as usize).collect();
            let sides: Vec<u32> = chunks.iter().map(|c| c.iter().filter(|p| goes_left(t, p)).count() as u32).collect();
            // Per-group output windows: lefts in group order from the front, rights in group
            // order from the back.
            let mut jobs = Vec::with_capacity(chunks.len());
            let (mut lrest, mut rrest): (&mut [PrimRef], &mut [PrimRef]) = (left, right);
            for (c, &nl) in chunks.iter().zip(&sides) {
                let nr = c.len() as u32 - nl;
                let (lw, lt) = std::mem::take(&mut lrest).split_at_mut(nl as usize);
                let split = rrest.len() - nr as usize;
                let (rt, rw) = std::mem::take(&mut rrest).split_at_mut(split);
                lrest = lt;
                rrest = rt;
                jobs.push((*c, lw, rw));
            }
            jobs.into_par_iter().for_each(|(c, lw, rw)| partition_into(c, lw, rw, |p| goes_left(t, p)));
        });

        // 5. Child records (bounds of each side) and node emission.
        let child_base = plan.child_node_base;
        let new_records: Vec<NodeRecord> = (0..2 * task_count)
            .into_par_iter()
            .map(|c| {
                let t = c / 2;
                let r = &records[t];
                let nl = left_counts[t];
                let (start, count) = if c % 2 == 0 { (r.start, nl) } else { (r.start + nl, r.count - nl) };
                record_of(child_base + c as u32, start, &refs_out[start as usize..(start + count) as usize])
            })
            .collect();
        self.nodes.resize((child_base as usize) + 2 * task_count, bytemuck::Zeroable::zeroed());
        let leaf_size = self.config.leaf_size;
        let mut summary = Vec::with_capacity(task_count);
        for t in 0..task_count {
            let r = &records[t];
            let b = r.tri_bounds();
            self.nodes[r.node as usize] = GpuNode {
                min: b.min,
                child_or_first: child_base + 2 * t as u32,
                max: b.max,
                count: 0,
            };
            for side in 0..2 {
                let c = &new_records[2 * t + side];
                if c.count <= leaf_size {
                    let cb = c.tri_bounds();
                    self.nodes[c.node as usize] = GpuNode {
                        min: cb.min,
                        child_or_first: c.start,
                        max: cb.max,
                        count: c.count,
                    };
                    let dst = &mut self.prim_indices[c.start as usize..(c.start + c.count) as usize];
                    for (d, p) in dst.iter_mut().zip(&refs_out[c.start as usize..]) {
                        *d = p.triangle;
                    }
                    dst.sort_unstable();
                }
            }
            summary.push([new_records[2 * t].count, new_records[2 * t + 1].count]);
        }
        self.records = new_records;
        Ok(summary)
    }

    fn finish(&mut self, node_count: u32) -> Result<(), Self::Error> {
        debug_assert_eq!(self.nodes.len(), node_count as usize);
        Ok(())
    }
}


#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A seeded soup of `n` small triangles in the unit cube (xorshift; no extra dependency).
    pub(crate) fn soup(n: u32, seed: u64) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let mut s = seed | 1;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        let mut p = Vec::new();
        for _ in 0..n {
            let c = [next(), next(), next()];
            for _ in 0..3 {
                p.push([c[0] + 0.02 * next(), c[1] + 0.02 * next(), c[2] + 0.02 * next()]);
            }
        }
        let t = (0..n).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect();
        (p, t)
    }

    #[test]
    fn builds_valid_trees_across_tiers() {
        for (n, cfg) in [
            (1, BuildConfig::paper()),
            (4, BuildConfig::paper()),
            (5, BuildConfig::paper()),
            (300, BuildConfig::paper()),
            (40_000, BuildConfig::paper()),
            (3000, BuildConfig { bins: 2, leaf_size: 1, ..BuildConfig::paper() }),
            (3000, BuildConfig { bins: 64, large_above: 600, ..BuildConfig::paper() }),
        ] {
            let (p, t) = soup(n, 7);
            let mesh = TriangleMesh::new(&p, &t);
            let (bvh, stats) = build(&mesh, &cfg).unwrap();
            bvh.validate(&mesh, cfg.leaf_size).unwrap_or_else(|e| panic!("n={n}: {e}"));
            assert_eq!(stats.nodes as usize, bvh.nodes.len());
        }
    }

    #[test]
    fn tree_does_not_depend_on_thread_count() {
        let (p, t) = soup(20_000, 3);
        let mesh = TriangleMesh::new(&p, &t);
        let cfg = BuildConfig { large_above: 4096, ..BuildConfig::paper() };
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let four = rayon::ThreadPoolBuilder::new().num_threads(4).build().unwrap();
        let a = one.install(|| build(&mesh, &cfg).unwrap().0);
        let b = four.install(|| build(&mesh, &cfg).unwrap().0);
        assert_eq!(a.digest(), b.digest());
        assert_eq!(a, b);
    }

    #[test]
    fn identical_centroids_use_the_index_fallback() {
        let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let t = vec![[0, 1, 2]; 1000];
        let mesh = TriangleMesh::new(&p, &t);
        let (bvh, _) = build(&mesh, &BuildConfig::paper()).unwrap();
        bvh.validate(&mesh, 4).unwrap();
        assert!(bvh.stats(1.0, 1.0).depth <= 10, "depth {}", bvh.stats(1.0, 1.0).depth);
    }
}
