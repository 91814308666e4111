//! The CPU executor of the level schedule: every plan step runs as the GPU runs it (per work
//! group binning, per-node reduction in fixed order, split search, per-group partition with
//! one offset per group, node emission), on rayon.
//!
//! Reference: the paper restated in `shared/design/paper.md`; the step semantics are defined in
//! [`sahbvh_kernels::plan::LevelExecutor`] and [`sahbvh_kernels::rules`].

use crate::binner::Binner;
use crate::lanes::{max4, min4, min4_count};
use crate::small::{build_small_subtrees, KeptRoot};
use crate::split_simd;
use rayon::prelude::*;
use sahbvh_kernels::plan::{LevelExecutor, LevelPlan};
use sahbvh_kernels::rules;
use sahbvh_kernels::{
    run_schedule, Bin, BuildConfig, Bvh, GpuNode, MeshError, NoProgress, NodeRecord, PrimRef,
    ScheduleStats, SmallSubtree, SplitDecision, Tier, TriangleMesh,
};
use wide::{f32x4, i32x4, CmpEq};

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

/// Branch-free [`sahbvh_kernels::layout::ordered_key`] for the hot loops.
#[inline(always)]
fn key(x: f32) -> u32 {
    let bits = x.to_bits();
    bits ^ (((bits as i32) >> 31) as u32 | 0x8000_0000)
}

/// Adds a box, given as four lanes per corner, to a bin. Plain float min/max equals key order
/// here: reference boxes never hold `-0.0` (see `Aabb::of_triangle`) nor NaN, so the bits are
/// those the GPU gets. Lane 3 of the bin's lower corner is its count.
#[inline(always)]
fn bin_add(bin: &mut Bin, min: [f32; 4], max: [f32; 4]) {
    let v: &mut [[f32; 4]; 2] = bytemuck::cast_mut(bin);
    // Lane 3's +inf never wins the min, so the count's bits pass through to be incremented.
    v[0] = min4_count(min, v[0]);
    v[1] = max4(max, v[1]);
}

/// Merges bin `o` into `bin` (same argument as [`bin_add`]).
#[inline(always)]
fn bin_merge(bin: &mut Bin, o: &Bin) {
    let count = bin.count + o.count;
    let ov: &[[f32; 4]; 2] = bytemuck::cast_ref(o);
    let v: &mut [[f32; 4]; 2] = bytemuck::cast_mut(bin);
    v[0] = min4(ov[0], v[0]);
    v[1] = max4(ov[1], v[1]);
    // Lane 3 of the lower corners held the two counts; the sum replaces what min4 kept.
    bin.count = count;
}

/// Merges bin set `slot` of `sets` (consecutive sets of `out.len()` bins) into `out`.
fn merge_bin_set(out: &mut [Bin], sets: &[Bin], slot: usize) {
    let n = out.len();
    for (o, x) in out.iter_mut().zip(&sets[slot * n..(slot + 1) * n]) {
        bin_merge(o, x);
    }
}

/// How many references ahead a [`Stream`] loads (2 KB).
const TOUCH_AHEAD: usize = 64;

/// A run of references read once, in order. Where they come from memory, not cache (a level's
/// binning and partition passes stream 10 MB on conference), each step also loads the
/// reference [`TOUCH_AHEAD`] places ahead in the buffer, so that the loads the loop waits for
/// are already under way: the hardware prefetcher restarts at every 4 KB page, and with it the
/// binning of out-of-cache references took 9.1 ns each instead of 5.2 (microbenchmark).
#[derive(Clone, Copy)]
pub(crate) struct Stream<'a> {
    refs: &'a [PrimRef],
    /// `refs` and what follows it in its buffer (only read ahead).
    ahead: &'a [PrimRef],
}

impl<'a> Stream<'a> {
    /// `buf[range]`, read ahead into the rest of `buf`.
    fn of(buf: &'a [PrimRef], range: std::ops::Range<usize>) -> Self {
        Stream {
            refs: &buf[range.clone()],
            ahead: &buf[range.start..],
        }
    }

    /// References already in cache: nothing to read ahead.
    pub(crate) fn cached(refs: &'a [PrimRef]) -> Self {
        Stream { refs, ahead: &[] }
    }

    #[inline(always)]
    fn for_each(self, mut f: impl FnMut(&PrimRef)) {
        let mut touched = 0u32;
        for (i, r) in self.refs.iter().enumerate() {
            if let Some(x) = self.ahead.get(i + TOUCH_AHEAD) {
                touched |= x.triangle;
            }
            f(r);
        }
        // The loads ahead must happen; their value does not matter.
        std::hint::black_box(touched);
    }
}

/// Bins `refs` into `out` (`3 * B` bins, axis-major).
pub(crate) fn bin_refs(binner: &Binner, refs: Stream, out: &mut [Bin]) {
    let b = out.len() / 3;
    refs.for_each(|r| {
        let k = binner.bins_of(Binner::centroid(r));
        let (min, max) = Binner::corners(r);
        let (min, max) = (min.to_array(), max.to_array());
        bin_add(&mut out[k[0] as usize], min, max);
        bin_add(&mut out[b + k[1] as usize], min, max);
        bin_add(&mut out[2 * b + k[2] as usize], min, max);
    });
}

/// The OR over `refs` of `triangle ^ min_triangle`: what the index-bit fallback splits on
/// ([`rules::index_bit_fallback`]). Only a node without any valid plane needs it, so it is
/// computed for those alone rather than in every binning pass (the GPU's binning kernel
/// computes it on the way; the value is the same).
pub(crate) fn index_bits(refs: &[PrimRef], min_triangle: u32) -> u32 {
    refs.iter()
        .fold(0, |bits, r| bits | (r.triangle ^ min_triangle))
}

/// One axis of a refinement round's binning: its window covers exactly the previous round's
/// bins `split` and `split + 1`, i.e. the offsets `lo <= d < hi` (the previous round's
/// thresholds `t[split]` and `t[split + 2]`, open-ended where those are outside `1..B`).
#[derive(Clone, Copy, Debug)]
struct WindowedAxis {
    lo: f32,
    hi: f32,
    split: u32,
}

impl WindowedAxis {
    fn new(prev: &Binner, axis: usize, split: u32, bins: u32) -> WindowedAxis {
        WindowedAxis {
            lo: if split == 0 {
                f32::NEG_INFINITY
            } else {
                prev.threshold(axis, split)
            },
            hi: if split + 2 >= bins {
                f32::INFINITY
            } else {
                prev.threshold(axis, split + 2)
            },
            split,
        }
    }
}

/// A refinement round's [`bin_refs`] with the previous round's bins of the same references
/// (`prev`) known: on each axis in the search only the references inside its window are binned,
/// then the previous round's bins below and above the window are merged into the first and the
/// last bin. The same bins as binning every reference (the window's outer thresholds are, bit
/// for bit, the previous round's: `rules::BinWindow`), for the work of the references near the
/// plane. Axes out of the search (`None`) are left empty.
fn bin_refs_windowed(
    binner: &Binner,
    axes: &[Option<WindowedAxis>; 3],
    prev: &[Bin],
    refs: Stream,
    out: &mut [Bin],
) {
    if axes.iter().all(Option::is_none) {
        // Out of the refinement: the split search reads none of these bins.
        return;
    }
    let b = out.len() / 3;
    let origin = [0, 1, 2].map(|a| binner.origin(a));
    refs.for_each(|r| {
        let cv = Binner::centroid(r);
        let c = cv.to_array();
        let min = [r.min[0], r.min[1], r.min[2], f32::INFINITY];
        let max = [r.max[0], r.max[1], r.max[2], f32::NEG_INFINITY];
        let inside: [bool; 3] = std::array::from_fn(|a| {
            axes[a].is_some_and(|w| {
                let d = c[a] - origin[a];
                d >= w.lo && d < w.hi
            })
        });
        if inside.iter().any(|&x| x) {
            let k = binner.bins_of(cv);
            for a in 0..3 {
                if inside[a] {
                    bin_add(&mut out[a * b + k[a] as usize], min, max);
                }
            }
        }
    });
    for (a, w) in axes.iter().enumerate() {
        let Some(w) = w else { continue };
        let prev_axis = &prev[a * b..(a + 1) * b];
        let s = w.split as usize;
        for x in &prev_axis[..s] {
            bin_merge(&mut out[a * b], x);
        }
        for x in &prev_axis[(s + 2).min(b)..] {
            bin_merge(&mut out[a * b + b - 1], x);
        }
    }
}

/// Bounds of a run of references (one side of a partition; the GPU merges the same values with
/// atomics, and min/max makes the order irrelevant), in SIMD lanes: the triangle box as floats
/// (lane 3 at its empty value), the centroid box as signed keys ([`signed_keys`]).
#[derive(Clone, Copy)]
pub(crate) struct SideBounds {
    pub(crate) tri_min: f32x4,
    pub(crate) tri_max: f32x4,
    cen_min: i32x4,
    cen_max: i32x4,
    min_triangle: u32,
}

/// [`sahbvh_kernels::layout::ordered_key`] of each lane with its top bit flipped, so that the
/// order is the signed integer order (SIMD has signed min/max on every level): `-0.0` stays
/// below `+0.0`.
#[inline(always)]
fn signed_keys(x: f32x4) -> i32x4 {
    let bits: i32x4 = bytemuck::cast(x);
    bits ^ ((bits >> 31) & i32x4::splat(i32::MAX))
}

impl SideBounds {
    const EMPTY: SideBounds = SideBounds {
        tri_min: f32x4::new([f32::INFINITY; 4]),
        tri_max: f32x4::new([f32::NEG_INFINITY; 4]),
        cen_min: i32x4::new([i32::MAX; 4]),
        cen_max: i32x4::new([i32::MIN; 4]),
        min_triangle: u32::MAX,
    };

    /// The bounds of `refs`. Plain float min/max equals key order for the triangle boxes:
    /// reference boxes hold no `-0.0` and no NaN. Centroids may be `-0.0` (a product by 0.25
    /// that underflows), so they are compared as keys.
    pub(crate) fn of(refs: &[PrimRef]) -> SideBounds {
        let mut s = SideBounds::EMPTY;
        for r in refs {
            let (lo, hi) = Binner::corners(r);
            let c = signed_keys(Binner::centroid(r));
            s.tri_min = s.tri_min.fast_min(lo);
            s.tri_max = s.tri_max.fast_max(hi);
            s.cen_min = s.cen_min.min(c);
            s.cen_max = s.cen_max.max(c);
            s.min_triangle = s.min_triangle.min(r.triangle);
        }
        s
    }

    fn merge(&mut self, o: &SideBounds) {
        self.tri_min = self.tri_min.fast_min(o.tri_min);
        self.tri_max = self.tri_max.fast_max(o.tri_max);
        self.cen_min = self.cen_min.min(o.cen_min);
        self.cen_max = self.cen_max.max(o.cen_max);
        self.min_triangle = self.min_triangle.min(o.min_triangle);
    }

    pub(crate) fn record(&self, node: u32, start: u32, count: u32) -> NodeRecord {
        let tri = |v: f32x4| {
            let v = v.to_array();
            [key(v[0]), key(v[1]), key(v[2])]
        };
        let cen = |v: i32x4| {
            let v = v.to_array();
            [v[0], v[1], v[2]].map(|k| k as u32 ^ 0x8000_0000)
        };
        NodeRecord {
            tri_min: tri(self.tri_min),
            node,
            tri_max: tri(self.tri_max),
            start,
            cen_min: cen(self.cen_min),
            count,
            cen_max: cen(self.cen_max),
            min_triangle: self.min_triangle,
        }
    }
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

/// The reference of triangle `t` with vertex indices `tri`: [`PrimRef::new`] of
/// [`Aabb::of_triangle`], bit for bit, or a reference whose lower corner is NaN (which no
/// valid reference has) when an index is out of range or a coordinate it uses is not finite.
#[inline(always)]
fn reference_of(positions: &[[f32; 3]], tri: [u32; 3], t: u32) -> PrimRef {
    let vertex = |i: u32| {
        let p = positions.get(i as usize).copied().unwrap_or([f32::NAN; 3]);
        f32x4::from([p[0], p[1], p[2], 0.0])
    };
    let (a, b, c) = (vertex(tri[0]), vertex(tri[1]), vertex(tri[2]));
    let zero = f32x4::ZERO;
    // `x * 0` is exactly 0 for a finite `x`, NaN for an infinity or NaN.
    let finite = (a * zero + b * zero + c * zero).cmp_eq(zero).move_mask() == 0b1111;
    // `x + 0` is `x`, except that `-0.0` becomes `+0.0`: a map that keeps the order, so it
    // commutes with min and max, and the float min/max of the results (no `-0.0`, no NaN)
    // equals `Aabb::of_triangle`'s key-order min/max followed by its `positive_zero`.
    let (a, b, c) = (a + zero, b + zero, c + zero);
    let lo = a.fast_min(b).fast_min(c).to_array();
    let hi = a.fast_max(b).fast_max(c).to_array();
    let nan = f32::NAN;
    PrimRef {
        min: if finite {
            [lo[0], lo[1], lo[2]]
        } else {
            [nan; 3]
        },
        triangle: t,
        max: [hi[0], hi[1], hi[2]],
        _pad: 0,
    }
}

/// The references of all triangles of `mesh` and the root's record, made and checked in
/// parallel (see [`CpuExecutor::new`]).
fn reference_pass(mesh: &TriangleMesh) -> Result<(Vec<PrimRef>, NodeRecord), MeshError> {
    const CHUNK: usize = 4096;
    let positions = mesh.positions;
    let mut refs = Vec::with_capacity(mesh.triangles.len());
    refs.par_extend(
        mesh.triangles
            .par_iter()
            .enumerate()
            .with_min_len(CHUNK)
            .map(|(t, &tri)| reference_of(positions, tri, t as u32)),
    );
    // The bounds in a second pass: an indexed collect cannot also reduce.
    let (bounds, valid) = refs
        .par_chunks(CHUNK)
        .map(|chunk| {
            let valid = chunk.iter().fold(true, |ok, r| ok & !r.min[0].is_nan());
            (SideBounds::of(chunk), valid)
        })
        .reduce(
            || (SideBounds::EMPTY, true),
            |(mut a, ok_a), (b, ok_b)| {
                a.merge(&b);
                (a, ok_a & ok_b)
            },
        );
    if !valid {
        // The serial check finds and names the first offending triangle.
        mesh.check()?;
        unreachable!("the reference pass rejects only what TriangleMesh::check rejects");
    }
    Ok((refs, bounds.record(0, 0, mesh.triangle_count())))
}

/// Sends each reference of `src` to the front of `out` or, from its end backwards, to its back
/// (the GPU's per-group offsets: left from the node's start, right from its end), stably in this
/// backend; returns the left count. Branch-free: the side of a reference is data, and the
/// branch mispredicted.
pub(crate) fn partition_into(src: Stream, out: &mut [PrimRef], side: SideTest) -> usize {
    debug_assert_eq!(src.refs.len(), out.len());
    let (mut l, mut r) = (0, out.len());
    src.for_each(|p| {
        let left = side.goes_left(p);
        let at = if left { l } else { r - 1 };
        out[at] = *p;
        l += left as usize;
        r -= !left as usize;
    });
    l
}

/// [`partition_into`] into a left and a right window that are not adjacent (a work group of a
/// shared node writes at its offsets in both children), through a contiguous scratch buffer,
/// from which (still in L1) the bounds of both sides are taken.
fn partition_apart(
    src: Stream,
    left: &mut [PrimRef],
    right: &mut [PrimRef],
    side: SideTest,
    scratch: &mut Vec<PrimRef>,
) -> [SideBounds; 2] {
    let n = src.refs.len();
    if scratch.len() < n {
        scratch.resize(n, bytemuck::Zeroable::zeroed());
    }
    let buf = &mut scratch[..n];
    let n_left = partition_into(src, buf, side);
    assert!(
        n_left == left.len() && n - n_left == right.len(),
        "partition window mismatch"
    );
    let (l, r) = buf.split_at(n_left);
    left.copy_from_slice(l);
    right.copy_from_slice(r);
    [SideBounds::of(l), SideBounds::of(r)]
}

/// A split decision as the partition applies it: one compare per reference.
#[derive(Clone, Copy)]
pub(crate) enum SideTest {
    /// Binned: left when `c[axis] - origin < threshold`, the threshold being the same product
    /// `extent * fraction` the winning round binned with ([`rules::goes_left_of_plane`]).
    Plane {
        axis: usize,
        origin: f32,
        threshold: f32,
    },
    /// Index-bit fallback on this bit.
    IndexBit(u32),
}

impl SideTest {
    pub(crate) fn of(r: &NodeRecord, d: &SplitDecision) -> SideTest {
        if d.axis == SplitDecision::INDEX_BIT {
            return SideTest::IndexBit(d.split);
        }
        let axis = d.axis as usize;
        let cb = r.centroid_bounds();
        let extent = cb.max[axis] - cb.min[axis];
        SideTest::Plane {
            axis,
            origin: cb.min[axis],
            threshold: extent * d.fraction,
        }
    }

    /// The side of a reference: its centroid on the axis computed as
    /// [`rules::centroid_quarter`] does.
    #[inline(always)]
    fn goes_left(self, p: &PrimRef) -> bool {
        match self {
            SideTest::Plane {
                axis,
                origin,
                threshold,
            } => p.min[axis] * 0.25 + p.max[axis] * 0.25 - origin < threshold,
            SideTest::IndexBit(bit) => rules::index_bit_goes_left(p.triangle, bit),
        }
    }
}

/// Hands out ascending, non-overlapping windows of a buffer as separate mutable slices.
struct Windows<'a, T> {
    rest: &'a mut [T],
    /// Index in the buffer of `rest[0]`.
    at: u32,
}

impl<'a, T> Windows<'a, T> {
    fn new(buf: &'a mut [T]) -> Self {
        Windows { rest: buf, at: 0 }
    }

    /// The window `start..start + len`, which must start at or after the previous one's end.
    #[inline]
    fn take(&mut self, start: u32, len: u32) -> &'a mut [T] {
        let (_, tail) = std::mem::take(&mut self.rest).split_at_mut((start - self.at) as usize);
        let (mine, tail) = tail.split_at_mut(len as usize);
        self.rest = tail;
        self.at = start + len;
        mine
    }
}

/// What the partition job of one task writes: its references' window in the output buffer,
/// the same window of the triangle numbers, and its own node.
type TaskOutputs<'a> = (&'a mut [PrimRef], &'a mut [u32], &'a mut GpuNode);

/// [`TaskOutputs`] of every task, in one pass over the records (task ranges and nodes ascend
/// with the ordinal, in BFS order), so that the tasks write them in parallel.
fn task_outputs<'a>(
    refs: &'a mut [PrimRef],
    prims: &'a mut [u32],
    nodes: &'a mut [GpuNode],
    records: &[NodeRecord],
) -> Vec<TaskOutputs<'a>> {
    let (mut refs, mut prims, mut nodes) =
        (Windows::new(refs), Windows::new(prims), Windows::new(nodes));
    records
        .iter()
        .map(|r| {
            (
                refs.take(r.start, r.count),
                prims.take(r.start, r.count),
                &mut nodes.take(r.node, 1)[0],
            )
        })
        .collect()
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
        // Every task of a level is medium or large: several work groups share it.
        let shared_tasks: Vec<usize> = (0..task_count).collect();
        let mut owner = vec![(0u32, 0u32); plan.total_groups as usize];
        for ga in plan.medium.groups.iter().chain(&plan.large.groups) {
            owner[(plan.tasks[ga.task as usize].group_base + ga.group_in_task) as usize] =
                (ga.task, ga.group_in_task);
        }
        // Refinement depends on the node's size, never on the tier it runs in.
        let refined =
            |t: usize| self.config.refine > 0 && records[t].count >= self.config.refine_from;
        let mut searches: Vec<rules::SplitSearch> = shared_tasks
            .iter()
            .map(|&t| rules::SplitSearch::new(self.config.bins, refined(t)))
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
            if round > 0 && shared_tasks.is_empty() {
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
                    .map(|(search, prev)| {
                        let (w, splits) = (search.windows(), search.last_splits());
                        std::array::from_fn(|a| {
                            w[a].map(|_| WindowedAxis::new(prev, a, splits[a], self.config.bins))
                        })
                    })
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
                .for_each(|(out, (slot, &(t, g)))| {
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
                let d = search.decision(r.count, 0);
                if d.axis != SplitDecision::INDEX_BIT {
                    return d;
                }
                let refs = &refs_in[r.start as usize..(r.start + r.count) as usize];
                search.decision(r.count, index_bits(refs, r.min_triangle))
            })
            .collect();

        // 4. Partition: each group's left count (from its own bins for a binned split; counted
        //    for the index-bit fallback), offsets in group order (what the GPU's one atomic per
        //    group yields, made deterministic), left from the node's start, right from its end.
        let count_left = |side: SideTest, refs: &[PrimRef]| {
            refs.iter().filter(|p| side.goes_left(p)).count() as u32
        };
        let group_left = |t: usize, d: &SplitDecision, g: u32| -> u32 {
            if d.axis == SplitDecision::INDEX_BIT {
                count_left(SideTest::of(&records[t], d), &refs_in[group_range(t, g)])
            } else {
                let slot = (plan.tasks[t].group_base + g) as usize;
                let group_bins = &round_group_bins[d.round as usize];
                let axis_bins = &group_bins[slot * stride + d.axis as usize * nb..];
                axis_bins[..=d.split as usize].iter().map(|b| b.count).sum()
            }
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
                let d = decisions[search_of[t] as usize];
                let (sides, n_left) = {
                    let groups = plan.tasks[t].group_count;
                    let side = SideTest::of(r, &d);
                    let lefts: Vec<u32> = (0..groups).map(|g| group_left(t, &d, g)).collect();
                    let n_left: u32 = lefts.iter().sum();
                    let (mut lrest, mut rrest) = out.split_at_mut(n_left as usize);
                    let mut jobs = Vec::with_capacity(groups as usize);
                    for (g, &nl) in lefts.iter().enumerate() {
                        let src = Stream::of(refs_in, group_range(t, g as u32));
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
                        .map_init(Vec::new, |scratch, (src, lw, rw)| {
                            partition_apart(src, lw, rw, side, scratch)
                        })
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
            bvh.validate(&mesh, cfg.leaf_size)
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
    /// the whole tree, and the same tree renumbered breadth-first equals it.
    #[test]
    fn small_subtrees_give_the_tree_the_levels_give() {
        let (p, t) = soup(20_000, 3);
        let mesh = TriangleMesh::new(&p, &t);
        for cfg in [BuildConfig::paper(), BuildConfig::default()] {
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
                a.validate(&mesh, cfg.leaf_size).unwrap();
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
        let (bvh, _) = build(&mesh, &BuildConfig::paper()).unwrap();
        assert_eq!(refined, bvh);
        bvh.validate(&mesh, 4).unwrap();
        assert!(
            bvh.stats(1.0, 1.0).depth <= 10,
            "depth {}",
            bvh.stats(1.0, 1.0).depth
        );
    }
}
