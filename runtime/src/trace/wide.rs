//! The wide BVH the CPU tracer traverses: the canonical binary tree collapsed to 4 or 8
//! children per node, child boxes stored lane by lane so one SIMD comparison tests four of
//! them, and the triangles in leaf order, four to a pack, in the form the watertight test
//! reads.
//!
//! The binary tree stays the build's output (the thing both backends agree on bit for bit);
//! the wide tree is derived from it after every build by [`WideBvh::collapse`], a measured step
//! of its own. Every wide leaf lane is a leaf of the binary tree, or a binary subtree of at most
//! eight triangles (two packs) under the subtree's box, so every triangle lies in the boxes
//! above it and the closest hit (distance, triangle, barycentrics) is the one the binary
//! traversal and the brute-force reference find: the triangle test is the same sequence of `f32`
//! operations, lane by lane, and the tie rule is [`Hit::beats`].
//!
//! # Collapse
//! A wide node starts from the two children of a binary inner node and, while it has fewer
//! than `N` children, replaces the inner child of largest surface area by that child's two
//! children (ties: the earlier child in canonical order). Under the surface area heuristic a
//! child is entered in proportion to its area, so opening the largest child removes the most
//! expected box tests per ray; leaves are never opened. Nor, in the CPU tree, is a subtree of at
//! most [`MERGE_MAX`] triangles: it becomes one leaf lane whose packs hold its leaves' triangles
//! (left leaf first), as testing up to two packs costs about what the subtree's wide node and its
//! leaves' packs would, and the lane it keeps in its parent is free for opening another node.
//! On conference this halves the wide nodes. (The GPU's wide tree keeps the binary leaves as
//! they are, [`open_lanes`]; [`WideBvh`] collapses that way in the tests that compare the two.)
//! Wide nodes are numbered depth first, the children of a node next to each other, and leaf
//! packs in the order their parents are numbered, so a traversal walks memory mostly forward.
//! The wide nodes under each binary subtree of at most [`SEGMENT_TRIANGLES`] triangles are a
//! segment, collapsed on its own (in parallel with the others) and stored as one run of blocks
//! and packs behind the top of the tree: the same wide nodes in another order.

use super::intersect::{largest, major_axis, RayPre, SLAB_SLACK};
use super::ray::{Hit, Ray};
use rayon::prelude::*;
use sahbvh_kernels::{Bvh, GpuNode, TriangleMesh};
use std::cell::RefCell;
use wide::{f32x4, CmpEq, CmpGe, CmpLe, CmpNe};

/// Lanes of one SIMD block.
const LANES: usize = 4;

/// The widest node supported (two blocks of four lanes).
pub(crate) const MAX_WIDTH: usize = 8;

/// Subtrees of at most this many triangles become one leaf lane of the CPU tree (two packs).
const MERGE_MAX: usize = 2 * LANES;

/// The child word of an empty lane.
const EMPTY: u32 = u32::MAX;

thread_local! {
    /// The traversal stack of the thread (grown to the deepest tree traced on it).
    static STACK: RefCell<Vec<Entry>> = const { RefCell::new(Vec::new()) };
}

/// Four lanes of a wide node: their boxes lane by lane, then what each child is, in 128 bytes
/// (two cache lines). A wide node of at most four children is one block, one of five to eight
/// (the 8-wide tree) two consecutive blocks: most 8-wide nodes near the leaves have at most four
/// children, and a ray visiting one reads two cache lines instead of four.
///
/// `bounds` words 0..3 are the lower corners' x, y, z, words 3..6 the upper corners'. An empty
/// lane has the box `[+inf, -inf]`, which no ray enters.
#[repr(C, align(128))]
#[derive(Clone, Copy, Debug)]
pub struct NodeBlock {
    /// Child boxes, a SIMD register per coordinate.
    pub bounds: [f32x4; 6],
    /// Inner child: its wide node, as [`WideBvh::node`] reads it (first block, and
    /// [`TWO_BLOCKS`] when it has two). Leaf child: its first [`TriPack`]. Empty: `u32::MAX`.
    pub child: [u32; LANES],
    /// Leaf child: how many packs it has (at least 1). Inner or empty child: 0.
    pub packs: [u32; LANES],
}

const _: () = assert!(std::mem::size_of::<NodeBlock>() == 128);

/// The bit of an inner child word that says its wide node has two blocks (five to eight
/// lanes); the other bits are the index of its first block.
pub const TWO_BLOCKS: u32 = 1 << 31;

impl NodeBlock {
    /// A block whose lanes are all empty.
    const EMPTY: NodeBlock = {
        let inf = f32x4::new([f32::INFINITY; LANES]);
        let ninf = f32x4::new([f32::NEG_INFINITY; LANES]);
        NodeBlock {
            bounds: [inf, inf, inf, ninf, ninf, ninf],
            child: [EMPTY; LANES],
            packs: [0; LANES],
        }
    };

    /// The box of lane `i`: lower and upper corner.
    pub fn lane_box(&self, i: usize) -> ([f32; 3], [f32; 3]) {
        let word = |p: usize| self.bounds[p].as_array_ref()[i];
        ([word(0), word(1), word(2)], [word(3), word(4), word(5)])
    }
}

/// A wide node being filled, in plain arrays (lanes are written one at a time).
struct NodeBuilder<const K: usize> {
    bounds: [[[f32; LANES]; 6]; K],
    child: [[u32; LANES]; K],
    packs: [[u32; LANES]; K],
}

impl<const K: usize> NodeBuilder<K> {
    fn new() -> NodeBuilder<K> {
        NodeBuilder {
            bounds: [[
                [f32::INFINITY; LANES],
                [f32::INFINITY; LANES],
                [f32::INFINITY; LANES],
                [f32::NEG_INFINITY; LANES],
                [f32::NEG_INFINITY; LANES],
                [f32::NEG_INFINITY; LANES],
            ]; K],
            child: [[EMPTY; LANES]; K],
            packs: [[0; LANES]; K],
        }
    }

    fn set_lane(&mut self, lane: usize, node: &GpuNode, child: u32, packs: u32) {
        let (k, i) = (lane / LANES, lane % LANES);
        for a in 0..3 {
            self.bounds[k][a][i] = node.min[a];
            self.bounds[k][3 + a][i] = node.max[a];
        }
        self.child[k][i] = child;
        self.packs[k][i] = packs;
    }

    /// Block `k` of the node.
    fn block(&self, k: usize) -> NodeBlock {
        NodeBlock {
            bounds: self.bounds[k].map(f32x4::from),
            child: self.child[k],
            packs: self.packs[k],
        }
    }
}

/// Blocks of a wide node of `lanes` children.
fn blocks_for(lanes: usize) -> usize {
    lanes.div_ceil(LANES)
}

/// Appends the empty blocks of a wide node of `lanes` children; returns its child word.
fn reserve(blocks: &mut Vec<NodeBlock>, lanes: usize) -> u32 {
    let first = blocks.len() as u32;
    let n = blocks_for(lanes);
    // A node of `L >= 2` lanes opens `L - 1` binary inner nodes and takes at most that many
    // blocks, so the blocks number at most the binary tree's inner nodes plus one (a leaf
    // root): below 2^31 for a tree numbered in `u32`.
    debug_assert!(first as usize + n < TWO_BLOCKS as usize);
    blocks.extend(std::iter::repeat_n(NodeBlock::EMPTY, n));
    first | if n > 1 { TWO_BLOCKS } else { 0 }
}

/// Up to four triangles of one leaf, coordinate by coordinate: `v[corner][axis]` holds that
/// coordinate of the four triangles. Lanes past the leaf's end are NaN, which every comparison
/// of the triangle test rejects, and carry [`Hit::NO_TRIANGLE`].
#[repr(C, align(16))]
#[derive(Clone, Copy, Debug, bytemuck::Zeroable)]
pub struct TriPack {
    /// Corner coordinates: `v[corner][axis]`, lane `i` is the pack's `i`-th triangle.
    pub v: [[f32x4; 3]; 3],
    /// Triangle numbers of the lanes.
    pub ids: [u32; LANES],
}

impl TriPack {
    /// The vertices of lane `i`.
    fn triangle(&self, i: usize) -> [[f32; 3]; 3] {
        std::array::from_fn(|c| std::array::from_fn(|a| self.v[c][a].as_array_ref()[i]))
    }
}

/// A stack entry: a child of a wide node and the distance at which the ray enters its box.
#[derive(Clone, Copy, Debug)]
struct Entry {
    child: u32,
    packs: u32,
    dist: f32,
}

const NO_ENTRY: Entry = Entry {
    child: EMPTY,
    packs: 0,
    dist: 0.0,
};

/// Where the collapse's fill puts the packs of the leaf lanes it makes, in the order it makes
/// them, each gathered from the mesh while the leaf's slots are at hand: the top's into the
/// start of the packs array, each segment's into its own run of it (the runs' lengths known
/// beforehand from the binary tree: [`WideBvh::collapse`]).
struct PackWriter<'a, 'm> {
    out: &'a mut [TriPack],
    /// Global number of `out[0]`.
    first: u32,
    len: usize,
    prim: &'a [u32],
    mesh: &'a TriangleMesh<'m>,
}

impl PackWriter<'_, '_> {
    /// The number the next pack gets, so that a lane can name its first pack.
    fn next(&self) -> u32 {
        self.first + self.len as u32
    }

    /// The pack of the triangles in `slots` (at most [`LANES`] slots of `prim_indices`).
    fn push(&mut self, slots: &[u32]) {
        let prim = self.prim;
        self.out[self.len] = pack(slots.iter().map(|&s| prim[s as usize]), self.mesh);
        self.len += 1;
    }
}

/// Binary subtrees of at most this many triangles are collapsed apart, in parallel, each as a
/// segment of consecutive blocks (on conference some two hundred of them); the wide nodes above
/// them are filled first, on one thread. A constant, so that the layout is the same on every
/// machine.
const SEGMENT_TRIANGLES: u32 = 4096;

/// A wide node whose blocks are reserved and whose lanes are chosen, waiting to be filled.
#[derive(Clone, Copy, Debug)]
struct Pending {
    /// Its lanes (binary nodes) and how many.
    lanes: [u32; MAX_WIDTH],
    len: usize,
    /// Its first block.
    block: u32,
    /// Its depth in the wide tree, the root's 1.
    depth: u32,
}

/// What filling a wide node and the nodes below it made.
#[derive(Clone, Copy, Debug, Default)]
struct Filled {
    /// Wide nodes reserved below it.
    nodes: usize,
    /// The deepest of them (or its own depth).
    max_depth: u32,
}

/// One subtree's share of the collapse, numbered from 0: its root's blocks, the blocks below
/// it, its packs' sources.
#[derive(Clone, Debug, Default)]
struct Segment {
    blocks: Vec<NodeBlock>,
    work: Vec<Pending>,
    filled: Filled,
}

/// The triangles under a binary node, and the packs they take in the wide tree (each leaf lane
/// takes its triangles' count over [`LANES`], rounded up).
#[derive(Clone, Copy, Debug, Default)]
struct Subtree {
    tris: u32,
    packs: u32,
}

/// How a segment's blocks move behind the top: local blocks from `local_first` on (those
/// below its root) to `block` on. Its packs are numbered in place already.
struct Shift {
    local_first: u32,
    block: u32,
}

impl Shift {
    fn apply(&self, b: &NodeBlock) -> NodeBlock {
        let mut b = *b;
        for i in 0..LANES {
            let w = b.child[i];
            if b.packs[i] == 0 && w != EMPTY {
                b.child[i] = ((w & !TWO_BLOCKS) - self.local_first + self.block) | (w & TWO_BLOCKS);
            }
        }
        b
    }
}

/// A wide BVH of `4 * K` children per node (`K = 1`: 4-wide, `K = 2`: 8-wide), collapsed from
/// a canonical binary tree. Reuse one across frames: [`WideBvh::collapse`] refills its arrays.
#[derive(Clone, Debug)]
pub struct WideBvh<const K: usize> {
    /// The wide nodes' blocks, the root's first.
    blocks: Vec<NodeBlock>,
    /// The root's child word (block 0, and whether it has two blocks).
    root: u32,
    /// How many wide nodes the blocks hold.
    node_count: usize,
    packs: Vec<TriPack>,
    /// Most stack entries a traversal can hold: `(width - 1)` per level plus one.
    stack_bound: usize,
    /// Work list of the collapse's top, kept for its memory.
    work: Vec<Pending>,
    /// The wide roots of the subtrees left to segments, in the order they were met, with the
    /// packs under each.
    deferred: Vec<(Pending, u32)>,
    /// The segments' scratch, kept for its memory.
    segments: Vec<Segment>,
    /// Per binary node: the triangles and the packs under it (kept for its memory).
    subtree: Vec<Subtree>,
    /// Whether subtrees of at most [`LANES`] triangles become one leaf lane (the CPU tree);
    /// off, the wide nodes are exactly the GPU layout's ([`open_lanes`]).
    merge_small: bool,
    /// Subtrees of at most this many triangles are collapsed as segments
    /// ([`SEGMENT_TRIANGLES`]; 0 in a test: none, all on one thread in one depth-first order).
    segment_triangles: u32,
}

impl<const K: usize> Default for WideBvh<K> {
    fn default() -> WideBvh<K> {
        WideBvh::new()
    }
}

/// The 4-wide BVH.
pub type Wide4 = WideBvh<1>;
/// The 8-wide BVH.
pub type Wide8 = WideBvh<2>;

/// Half the surface area of a node's box (the SAH's measure; the factor 2 cancels).
fn half_area(n: &GpuNode) -> f32 {
    let d: [f32; 3] = std::array::from_fn(|a| (n.max[a] - n.min[a]).max(0.0));
    d[0] * d[1] + d[1] * d[2] + d[2] * d[0]
}

/// The lanes (binary nodes) of the wide node rooted at binary node `b`, at most `width`: the
/// collapse rule of the module header. The root may be a leaf (then it is its only lane); every
/// other node handed here is inner. Shared with the GPU collapse's host reference
/// ([`super::gpu_wide::wide_lanes`]), so both trees have the same nodes.
pub(crate) fn open_lanes(bin: &[GpuNode], b: u32, width: usize) -> ([u32; MAX_WIDTH], usize) {
    open_lanes_until(bin, b, width, |c| bin[c as usize].is_leaf())
}

/// [`open_lanes`] with `closed(c)` telling which nodes stay lanes (are never opened): the leaves
/// for the GPU's tree, also the small subtrees that the CPU tree turns into one pack.
fn open_lanes_until(
    bin: &[GpuNode],
    b: u32,
    width: usize,
    closed: impl Fn(u32) -> bool,
) -> ([u32; MAX_WIDTH], usize) {
    let mut lanes = [0u32; MAX_WIDTH];
    lanes[0] = b;
    if closed(b) {
        return (lanes, 1);
    }
    // The measure of each lane, computed once: `-inf` for a lane never opened (no node's
    // half area is below 0, and a NaN one is never opened either, as before).
    let measure = |c: u32| {
        if closed(c) {
            f32::NEG_INFINITY
        } else {
            half_area(&bin[c as usize])
        }
    };
    let l = bin[b as usize].child_or_first;
    lanes[0] = l;
    lanes[1] = l + 1;
    let mut area = [f32::NEG_INFINITY; MAX_WIDTH];
    area[0] = measure(l);
    area[1] = measure(l + 1);
    let mut len = 2;
    while len < width {
        let mut open = None;
        let mut open_area = f32::NEG_INFINITY;
        for (i, &a) in area[..len].iter().enumerate() {
            if a > open_area {
                open = Some(i);
                open_area = a;
            }
        }
        let Some(i) = open else { break };
        let l = bin[lanes[i] as usize].child_or_first;
        lanes.copy_within(i + 1..len, i + 2);
        area.copy_within(i + 1..len, i + 2);
        lanes[i] = l;
        lanes[i + 1] = l + 1;
        area[i] = measure(l);
        area[i + 1] = measure(l + 1);
        len += 1;
    }
    (lanes, len)
}

impl<const K: usize> WideBvh<K> {
    const WIDTH: usize = {
        assert!(K >= 1 && K * LANES <= MAX_WIDTH, "4- or 8-wide nodes only");
        K * LANES
    };

    /// An empty wide tree (traces nothing until [`WideBvh::collapse`]).
    pub fn new() -> WideBvh<K> {
        WideBvh {
            blocks: Vec::new(),
            root: EMPTY,
            node_count: 0,
            packs: Vec::new(),
            stack_bound: 0,
            work: Vec::new(),
            deferred: Vec::new(),
            segments: Vec::new(),
            subtree: Vec::new(),
            merge_small: true,
            segment_triangles: SEGMENT_TRIANGLES,
        }
    }

    /// An empty wide tree whose collapse keeps every binary leaf as a lane of its own and opens
    /// the very nodes the GPU collapse opens (for the tests that compare the two).
    #[cfg(test)]
    pub(crate) fn unmerged() -> WideBvh<K> {
        WideBvh {
            merge_small: false,
            ..WideBvh::new()
        }
    }

    /// An empty wide tree collapsed on one thread, depth first throughout (for the test that
    /// compares it with the segmented collapse).
    #[cfg(test)]
    fn unsegmented() -> WideBvh<K> {
        WideBvh {
            segment_triangles: 0,
            ..WideBvh::new()
        }
    }

    /// Children per node.
    pub fn width(&self) -> usize {
        Self::WIDTH
    }

    /// The blocks of the wide nodes, the root's first.
    pub fn blocks(&self) -> &[NodeBlock] {
        &self.blocks
    }

    /// How many wide nodes there are.
    pub fn node_count(&self) -> usize {
        self.node_count
    }

    /// The root's child word (`u32::MAX` when the tree is empty), for [`WideBvh::node`].
    pub fn root(&self) -> u32 {
        self.root
    }

    /// The blocks of the wide node named by an inner child word (one or two), or `None` for a
    /// word naming no node (an empty lane's).
    pub fn node(&self, child: u32) -> Option<&[NodeBlock]> {
        let first = (child & !TWO_BLOCKS) as usize;
        let blocks = 1 + (child >> 31) as usize;
        self.blocks.get(first..first + blocks)
    }

    /// The triangle packs, leaf by leaf.
    pub fn packs(&self) -> &[TriPack] {
        &self.packs
    }

    /// Replaces the tree with the collapse of `bvh` (a canonical tree built from `mesh`),
    /// reusing the arrays' memory.
    pub fn collapse(&mut self, bvh: &Bvh, mesh: &TriangleMesh) {
        let width = Self::WIDTH;
        self.blocks.clear();
        self.root = EMPTY;
        self.node_count = 0;
        self.work.clear();
        self.stack_bound = 1;
        let bin = &bvh.nodes;
        if bin.is_empty() {
            self.packs.clear();
            return;
        }
        let merge = self.merge_small;
        // A subtree of at most two packs' triangles costs two pack tests as a leaf lane, against
        // a wide node's box tests and a pack or more per leaf entered as a subtree (and its lane
        // in the parent is free for opening another node).
        let closes = |n: &GpuNode, tris: u32| n.is_leaf() || (merge && tris <= MERGE_MAX as u32);
        // Triangles and packs per subtree, children after parents in the canonical order: the
        // packs under a node are the same whichever wide nodes open it, so every segment's run
        // of packs is known before any is filled.
        self.subtree.clear();
        self.subtree.resize(bin.len(), Subtree::default());
        for i in (0..bin.len()).rev() {
            let n = &bin[i];
            let tris = if n.is_leaf() {
                n.count
            } else {
                let l = n.child_or_first as usize;
                self.subtree[l]
                    .tris
                    .saturating_add(self.subtree[l + 1].tris)
            };
            let packs = if closes(n, tris) {
                tris.div_ceil(LANES as u32)
            } else {
                let l = n.child_or_first as usize;
                self.subtree[l].packs + self.subtree[l + 1].packs
            };
            self.subtree[i] = Subtree { tris, packs };
        }
        let sub = &self.subtree;
        let segment_triangles = self.segment_triangles;
        let closed = |c: u32| closes(&bin[c as usize], sub[c as usize].tris);
        let (lanes, len) = open_lanes_until(bin, 0, width, closed);
        self.root = reserve(&mut self.blocks, len);
        let root = Pending {
            lanes,
            len,
            block: 0,
            depth: 1,
        };
        // The top of the tree here; the wide nodes under a node of at most `SEGMENT_TRIANGLES`
        // triangles are left to a segment of their own (their wide root's blocks are reserved
        // here, in its parent's run of children).
        let mut deferred = std::mem::take(&mut self.deferred);
        deferred.clear();
        // The packs: the top's first, then each segment's run, in the order the segments are
        // met (as one depth-first fill would number them). Memory kept from the last collapse
        // is overwritten; fresh memory comes zeroed from the allocator, not written twice, with
        // an eighth to spare, so that frames whose trees need a few more packs than any before
        // do not allocate again (pages never written are never touched).
        let total = sub[0].packs as usize;
        if self.packs.capacity() < total {
            self.packs = bytemuck::zeroed_vec(total + total / 8);
            self.packs.truncate(total);
        } else {
            self.packs.resize(total, bytemuck::Zeroable::zeroed());
        }
        let prim = &bvh.prim_indices;
        let mut top_packs = PackWriter {
            out: &mut self.packs,
            first: 0,
            len: 0,
            prim,
            mesh,
        };
        let top = Self::fill(
            bin,
            &closed,
            root,
            &mut self.blocks,
            &mut top_packs,
            &mut self.work,
            &mut |p: &Pending, c: u32| {
                let defer = sub[c as usize].tris <= segment_triangles;
                if defer {
                    deferred.push((*p, sub[c as usize].packs));
                }
                defer
            },
        );
        self.node_count = 1 + top.nodes;
        let mut max_depth = top.max_depth;
        let top_len = top_packs.len;
        let mut rest = &mut self.packs[top_len..];
        let mut runs = Vec::with_capacity(deferred.len());
        let mut first = top_len as u32;
        for &(_, packs) in &deferred {
            let (run, tail) = std::mem::take(&mut rest).split_at_mut(packs as usize);
            runs.push((run, first));
            first += packs;
            rest = tail;
        }
        assert!(
            rest.is_empty(),
            "the packs under the root are the top's and the segments'"
        );
        // The segments in parallel, each numbered from 0 (its root's blocks first) and
        // gathering its triangles as it goes.
        if self.segments.len() < deferred.len() {
            self.segments.resize_with(deferred.len(), Segment::default);
        }
        let segments = &mut self.segments[..deferred.len()];
        segments.par_iter_mut().zip(runs).zip(&deferred).for_each(
            |((seg, (out, first)), &(p, _))| {
                seg.blocks.clear();
                seg.work.clear();
                reserve(&mut seg.blocks, p.len);
                let mut writer = PackWriter {
                    out,
                    first,
                    len: 0,
                    prim,
                    mesh,
                };
                seg.filled = Self::fill(
                    bin,
                    &closed,
                    Pending { block: 0, ..p },
                    &mut seg.blocks,
                    &mut writer,
                    &mut seg.work,
                    &mut |_: &Pending, _: u32| false,
                );
                assert_eq!(writer.len, writer.out.len(), "a segment fills its run");
            },
        );
        // ... then moved behind the top in order: the root's blocks into the slot its parent
        // reserved, the rest appended, child words shifted on the way.
        for (seg, (p, _)) in segments.iter().zip(&deferred) {
            let root_blocks = blocks_for(p.len);
            let shift = Shift {
                local_first: root_blocks as u32,
                block: self.blocks.len() as u32,
            };
            for (k, b) in seg.blocks[..root_blocks].iter().enumerate() {
                self.blocks[p.block as usize + k] = shift.apply(b);
            }
            self.blocks
                .extend(seg.blocks[root_blocks..].iter().map(|b| shift.apply(b)));
            self.node_count += seg.filled.nodes;
            max_depth = max_depth.max(seg.filled.max_depth);
        }
        self.deferred = deferred;
        self.stack_bound = (width - 1) * max_depth as usize + 1;
    }

    /// Fills the wide node `start` (its blocks already reserved in `blocks`) and, depth first,
    /// the wide nodes below it, reserving each node's children's blocks next to each other when
    /// the node is filled; an inner child for which `defer` says true has its blocks reserved
    /// but is not filled here.
    fn fill(
        bin: &[GpuNode],
        closed: &impl Fn(u32) -> bool,
        start: Pending,
        blocks: &mut Vec<NodeBlock>,
        packs: &mut PackWriter,
        work: &mut Vec<Pending>,
        defer: &mut impl FnMut(&Pending, u32) -> bool,
    ) -> Filled {
        let width = Self::WIDTH;
        let mut filled = Filled {
            nodes: 0,
            max_depth: start.depth,
        };
        work.push(start);
        while let Some(p) = work.pop() {
            filled.max_depth = filled.max_depth.max(p.depth);
            let mut node = NodeBuilder::<K>::new();
            let mut inner = [p; MAX_WIDTH];
            let mut inner_len = 0;
            for (lane, &c) in p.lanes[..p.len].iter().enumerate() {
                let n = &bin[c as usize];
                if n.is_leaf() {
                    let first_pack = packs.next();
                    let (first, count) = (n.child_or_first, n.count);
                    for start in (first..first + count).step_by(LANES) {
                        let len = (first + count - start).min(LANES as u32);
                        let slots: [u32; LANES] = std::array::from_fn(|i| start + i as u32);
                        packs.push(&slots[..len as usize]);
                    }
                    node.set_lane(lane, n, first_pack, packs.next() - first_pack);
                } else if closed(c) {
                    // A small subtree: its leaves' triangles in at most two packs, under its
                    // box, left leaf first.
                    let mut slots = [0u32; MERGE_MAX];
                    let mut len = 0usize;
                    let mut todo = [0u32; MERGE_MAX];
                    let mut top = 1;
                    todo[0] = c;
                    while top > 0 {
                        top -= 1;
                        let m = &bin[todo[top] as usize];
                        if m.is_leaf() {
                            for slot in m.child_or_first..m.child_or_first + m.count {
                                slots[len] = slot;
                                len += 1;
                            }
                        } else {
                            todo[top] = m.child_or_first + 1;
                            todo[top + 1] = m.child_or_first;
                            top += 2;
                        }
                    }
                    let first_pack = packs.next();
                    for chunk in slots[..len].chunks(LANES) {
                        packs.push(chunk);
                    }
                    node.set_lane(lane, n, first_pack, packs.next() - first_pack);
                } else {
                    // The child's lanes now, so that its block count is in this node's word.
                    let (lanes, len) = open_lanes_until(bin, c, width, closed);
                    let word = reserve(blocks, len);
                    filled.nodes += 1;
                    node.set_lane(lane, n, word, 0);
                    let child = Pending {
                        lanes,
                        len,
                        block: word & !TWO_BLOCKS,
                        depth: p.depth + 1,
                    };
                    if !defer(&child, c) {
                        inner[inner_len] = child;
                        inner_len += 1;
                    }
                }
            }
            for k in 0..blocks_for(p.len) {
                blocks[p.block as usize + k] = node.block(k);
            }
            // Reversed, so that the first child's subtree is numbered next.
            work.extend(inner[..inner_len].iter().rev());
        }
        filled
    }

    /// The closest hit of `ray` in `[tmin, tmax]` (ties: lower triangle number, see
    /// [`Hit::beats`]); [`Hit::MISS`] when there is none or the ray is a skip ray.
    pub fn closest_hit(&self, ray: &Ray) -> Hit {
        self.with_stack(|stack| self.traverse::<false>(ray, stack))
    }

    /// The closest hit of each ray of `rays` into `hits`, as [`WideBvh::closest_hit`] finds it
    /// (bit for bit). Runs of consecutive rays that share their origin, their `tmin`, the
    /// signs of their direction and its largest component (a pinhole camera's rays in image
    /// order), at most [`PACKET_RAYS`] of them, are traced as one packet: the packet walks the
    /// inner nodes once, culled by an interval test that bounds every ray's own slab test, and
    /// each ray tests the leaves the packet reaches with its own slab and triangle tests (on an
    /// x86-64 CPU with AVX, detected at run time, eight rays per SIMD test where enough of them
    /// reach a pack). Other rays are traced one by one.
    ///
    /// # Panics
    /// When `hits` is not as long as `rays`.
    pub fn closest_hits(&self, rays: &[Ray], hits: &mut [Hit]) {
        assert_eq!(rays.len(), hits.len(), "one hit per ray");
        PACKET_STACK.with_borrow_mut(|stack| {
            if self.blocks.is_empty() {
                for (r, h) in rays.iter().zip(hits.iter_mut()) {
                    *h = self.closest_hit(r);
                }
                return;
            }
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx") {
                let packet = |r: &[Ray], h: &mut [Hit]| {
                    #[allow(unsafe_code)]
                    // SAFETY: `closest_packet` only needs AVX, which the CPU has (checked
                    // above).
                    unsafe {
                        self.closest_packet(r, h, stack)
                    }
                };
                in_packets(rays, hits, PACKET_RAYS, packet, |r| self.closest_hit(r));
                return;
            }
            self.closest_hits_portable(rays, hits, stack);
        });
    }

    /// [`WideBvh::closest_hits`] without AVX: packets of [`WideBvh::trace_packet`].
    fn closest_hits_portable(&self, rays: &[Ray], hits: &mut [Hit], stack: &mut Vec<(u32, f32)>) {
        let packet = |r: &[Ray], h: &mut [Hit]| {
            let n = packet_run(r);
            if n >= MIN_PACKET_RAYS && self.trace_packet(&r[..n], &mut h[..n], stack) {
                n
            } else {
                0
            }
        };
        in_packets(rays, hits, PACKET_RAYS, packet, |r| self.closest_hit(r));
    }

    /// The packet traversal of [`WideBvh::closest_hits`] (`rays` pass [`packet_run`]); false,
    /// tracing nothing, when a ray's reciprocal direction is not finite (a component so small
    /// that `1 / d` overflows). Each ray tests the triangles of the leaves it enters with its
    /// own test, four triangles at a time.
    fn trace_packet(&self, rays: &[Ray], hits: &mut [Hit], stack: &mut Vec<(u32, f32)>) -> bool {
        let n = rays.len();
        debug_assert!((1..=PACKET_RAYS).contains(&n));
        let pre: [WidePre; PACKET_RAYS] =
            std::array::from_fn(|i| WidePre::new(&rays[i.min(n - 1)]));
        if !pre[..n].iter().all(WidePre::finite_reciprocals) {
            return false;
        }
        let setup = PacketSetup {
            first: pre[0],
            interval: PacketPre::new(&pre[..n]),
            inv4: std::array::from_fn(|g| {
                std::array::from_fn(|a| {
                    f32x4::from(std::array::from_fn::<f32, LANES, _>(|j| {
                        pre[(LANES * g + j).min(n - 1)].inv_dir[a].as_array_ref()[0]
                    }))
                })
            }),
        };
        self.trace_packet_with(rays, hits, stack, &setup, |pack, rel, mut who, best| {
            while who != 0 {
                let i = who.trailing_zeros() as usize;
                who &= who - 1;
                pack_ray(&pre[i], pack, rel, &mut best[i]);
            }
        });
        true
    }

    /// The traversal of a packet of closest-hit rays (`rays` pass [`packet_run`], what they
    /// share and their reciprocals in `setup`), with the triangle tests of a pack done by
    /// `leaf(pack, rel, who, best)`: the rays of the bit mask `who` (their closest hits so far
    /// `best`) against `pack`, whose corners relative to the shared origin, in the triangle
    /// test's axis order, are `rel`; it leaves in `best` what [`pack_ray`] would for each.
    #[inline(always)]
    fn trace_packet_with(
        &self,
        rays: &[Ray],
        hits: &mut [Hit],
        stack: &mut Vec<(u32, f32)>,
        setup: &PacketSetup,
        mut leaf: impl FnMut(&TriPack, &Corners, u32, &mut [Hit; PACKET_RAYS]),
    ) {
        let n = rays.len();
        let mut best: [Hit; PACKET_RAYS] = std::array::from_fn(|i| Hit {
            t: rays[i.min(n - 1)].tmax,
            ..Hit::MISS
        });
        let ia = &setup.interval;
        let tmin = rays[0].tmin;
        let tmin_v = f32x4::splat(tmin);
        let slack = f32x4::splat(SLAB_SLACK);
        let origin = rays[0].origin;
        let groups = n.div_ceil(LANES);
        let inv4 = &setup.inv4;
        let all_rays = (1u32 << n) - 1;
        let limit_of = |best: &[Hit; PACKET_RAYS]| {
            best[..n].iter().fold(f32::NEG_INFINITY, |m, h| m.max(h.t)) * SLAB_SLACK
        };
        let mut limit = limit_of(&best);
        stack.clear();
        let mut cur = self.root;
        loop {
            if let Some(node) = self.node(cur) {
                let limit_v = f32x4::splat(limit);
                let mut near = [0f32; MAX_WIDTH];
                let mut inner = 0u32;
                let mut touched_leaves = false;
                for (k, block) in node.iter().enumerate() {
                    let (d, m) = ia.slab(&block.bounds, tmin_v, limit_v);
                    if m == 0 {
                        continue;
                    }
                    near[k * LANES..k * LANES + LANES].copy_from_slice(d.as_array_ref());
                    let leaf_lanes = (block.packs[0] != 0) as u32
                        | ((block.packs[1] != 0) as u32) << 1
                        | ((block.packs[2] != 0) as u32) << 2
                        | ((block.packs[3] != 0) as u32) << 3;
                    inner |= (m & !leaf_lanes) << (k * LANES);
                    let leaves = m & leaf_lanes;
                    if leaves == 0 {
                        continue;
                    }
                    touched_leaves = true;
                    // Each ray's own slab test of each leaf lane, four rays per SIMD test (the
                    // lane's planes less the shared origin, times each ray's reciprocal: the
                    // very operations of `WidePre::slab`), then, pack by pack, the triangle
                    // tests of the rays that enter the pack's lane (the pack's corners relative
                    // to the shared origin made once).
                    let mut rays_in = [0u32; LANES];
                    let mut any = 0u32;
                    let mut lanes = leaves;
                    while lanes != 0 {
                        let lane = lanes.trailing_zeros() as usize;
                        lanes &= lanes - 1;
                        let plane = |w: usize| block.bounds[w].as_array_ref()[lane];
                        let rel: [[f32x4; 2]; 3] = std::array::from_fn(|a| {
                            let s = ia.sign[a] & 1;
                            [
                                f32x4::splat(plane(a + 3 * s) - origin[a]),
                                f32x4::splat(plane(a + 3 - 3 * s) - origin[a]),
                            ]
                        });
                        let mut m = 0u32;
                        for (g, inv) in inv4[..groups].iter().enumerate() {
                            let limit4 = f32x4::from(std::array::from_fn::<f32, LANES, _>(|j| {
                                best[(LANES * g + j).min(n - 1)].t
                            })) * slack;
                            let mut near = tmin_v;
                            let mut far = limit4;
                            for a in 0..3 {
                                near = max_keep(rel[a][0] * inv[a], near);
                                far = min_keep(rel[a][1] * inv[a], far);
                            }
                            m |= (near.cmp_le(far * slack).move_mask() as u32) << (LANES * g);
                        }
                        rays_in[lane] = m & all_rays;
                        if rays_in[lane] != 0 {
                            any |= 1 << lane;
                        }
                    }
                    while any != 0 {
                        let lane = any.trailing_zeros() as usize;
                        any &= any - 1;
                        let first = block.child[lane] as usize;
                        let count = block.packs[lane] as usize;
                        for pack in &self.packs[first..first + count] {
                            leaf(pack, &setup.first.relative(pack), rays_in[lane], &mut best);
                        }
                    }
                }
                if touched_leaves {
                    limit = limit_of(&best);
                }
                // Inner children: the farthest pushed first, so the nearest is visited next.
                let base = stack.len();
                while inner != 0 {
                    let lane = inner.trailing_zeros() as usize;
                    inner &= inner - 1;
                    if near[lane] <= limit {
                        stack.push((node[lane / LANES].child[lane % LANES], near[lane]));
                    }
                }
                let entered = &mut stack[base..];
                for a in 1..entered.len() {
                    let e = entered[a];
                    let mut j = a;
                    while j > 0 && entered[j - 1].1 < e.1 {
                        entered[j] = entered[j - 1];
                        j -= 1;
                    }
                    entered[j] = e;
                }
            }
            // The next node the packet may still find a closer hit in.
            let mut next = None;
            while let Some((child, dist)) = stack.pop() {
                if dist <= limit {
                    next = Some(child);
                    break;
                }
            }
            match next {
                Some(c) => cur = c,
                None => break,
            }
        }
        for (h, b) in hits.iter_mut().zip(&best) {
            *h = finish(*b);
        }
    }

    /// Whether each ray of `rays` meets a triangle in its interval, into `occluded`: the answers
    /// of [`WideBvh::any_hit`]. On an x86-64 CPU with AVX (detected at run time), runs of up to
    /// eight consecutive rays with the same direction signs and largest direction component
    /// (shadow rays from a camera's hits towards one light, in image order) are traced as one
    /// packet, eight rays per SIMD box test: each ray enters exactly the boxes its own test
    /// enters, and tests their triangles until its first hit (where several rays reach a leaf,
    /// one triangle against eight rays per SIMD test, by the operations of its own test). Other
    /// rays, and every ray elsewhere, are traced one by one.
    ///
    /// # Panics
    /// When `occluded` is not as long as `rays`.
    pub fn any_hits(&self, rays: &[Ray], occluded: &mut [bool]) {
        assert_eq!(rays.len(), occluded.len(), "one answer per ray");
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") && !self.blocks.is_empty() {
            OCCLUSION_STACK.with_borrow_mut(|stack| {
                let packet = |r: &[Ray], o: &mut [bool]| {
                    #[allow(unsafe_code)]
                    // SAFETY: `occlusion_packet` only needs AVX, which the CPU has (checked
                    // above).
                    unsafe {
                        self.occlusion_packet(r, o, stack)
                    }
                };
                in_packets(rays, occluded, eight::RAYS, packet, |r| self.any_hit(r));
            });
            return;
        }
        for (r, o) in rays.iter().zip(occluded) {
            *o = self.any_hit(r);
        }
    }

    /// True when any triangle meets `ray` in `[tmin, tmax]`; false for skip rays.
    pub fn any_hit(&self, ray: &Ray) -> bool {
        self.with_stack(|stack| self.traverse::<true>(ray, stack))
            .is_hit()
    }

    #[inline(always)]
    fn with_stack(&self, f: impl FnOnce(&mut [Entry]) -> Hit) -> Hit {
        // One stack per thread, reused: a fresh zeroed array per ray costs more than a short
        // ray's traversal.
        STACK.with_borrow_mut(|stack| {
            if stack.len() < self.stack_bound {
                stack.resize(self.stack_bound, NO_ENTRY);
            }
            f(stack)
        })
    }

    /// The traversal loop; `ANY` stops at the first hit in the interval.
    #[inline(always)]
    fn traverse<const ANY: bool>(&self, ray: &Ray, stack: &mut [Entry]) -> Hit {
        if ray.is_skip() || self.blocks.is_empty() {
            return Hit::MISS;
        }
        let w = WidePre::new(ray);
        let tmin = ray.tmin;
        let tmin_v = f32x4::splat(tmin);
        let mut best = Hit {
            t: ray.tmax,
            ..Hit::MISS
        };
        let mut cur = Entry {
            child: self.root,
            packs: 0,
            dist: tmin,
        };
        let mut sp = 0usize;
        loop {
            if cur.packs == 0 {
                // An empty lane's child word names no node: reached only by a ray with
                // non-finite components, which sees its `[+inf, -inf]` box as entered.
                let Some(node) = self.node(cur.child) else {
                    match pop::<ANY>(stack, &mut sp, best.t) {
                        Some(e) => {
                            cur = e;
                            continue;
                        }
                        None => return finish(best),
                    }
                };
                // `best.t * SLAB_SLACK`: a box entered exactly at the current best distance may
                // hold an equally distant triangle with a lower number.
                let limit = f32x4::splat(best.t * SLAB_SLACK);
                let mut near = [0f32; MAX_WIDTH];
                let mut mask = 0u32;
                for (k, block) in node.iter().enumerate() {
                    let (n, m) = w.slab(&block.bounds, tmin_v, limit);
                    near[k * LANES..k * LANES + LANES].copy_from_slice(n.as_array_ref());
                    mask |= m << (k * LANES);
                }
                if mask == 0 {
                    match pop::<ANY>(stack, &mut sp, best.t) {
                        Some(e) => {
                            cur = e;
                            continue;
                        }
                        None => return finish(best),
                    }
                }
                let lane = |i: usize| Entry {
                    child: node[i / LANES].child[i % LANES],
                    packs: node[i / LANES].packs[i % LANES],
                    dist: near[i],
                };
                let first = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                if mask == 0 {
                    // One child entered, the common case below the top levels: no stack.
                    cur = lane(first);
                    continue;
                }
                let second = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                if mask == 0 {
                    let (a, b) = (lane(first), lane(second));
                    // Two children: the nearer now, the farther on the stack (any-hit rays
                    // take them in lane order).
                    let (now, later) = if ANY || a.dist <= b.dist {
                        (a, b)
                    } else {
                        (b, a)
                    };
                    stack[sp] = later;
                    sp += 1;
                    cur = now;
                    continue;
                }
                // Three or more: all onto the stack, the nearest is then taken off.
                let base = sp;
                stack[sp] = lane(first);
                stack[sp + 1] = lane(second);
                sp += 2;
                while mask != 0 {
                    let i = mask.trailing_zeros() as usize;
                    mask &= mask - 1;
                    stack[sp] = lane(i);
                    sp += 1;
                }
                if !ANY {
                    // Farthest first, so the nearest is visited now and the next nearest
                    // pops first.
                    let hits = &mut stack[base..sp];
                    for i in 1..hits.len() {
                        let e = hits[i];
                        let mut j = i;
                        while j > 0 && hits[j - 1].dist < e.dist {
                            hits[j] = hits[j - 1];
                            j -= 1;
                        }
                        hits[j] = e;
                    }
                }
                sp -= 1;
                cur = stack[sp];
                continue;
            }
            let first = cur.child as usize;
            for pack in &self.packs[first..first + cur.packs as usize] {
                let Some(found) = w.triangles(pack, tmin, best.t) else {
                    continue;
                };
                for hit in pack_hits(pack, found) {
                    if ANY {
                        return hit;
                    }
                    keep_closer(&mut best, hit);
                }
            }
            match pop::<ANY>(stack, &mut sp, best.t) {
                Some(e) => cur = e,
                None => return finish(best),
            }
        }
    }
}

/// The next box off the stack that may still hold a hit no farther than `best_t` (any-hit
/// rays keep their interval, so every entry qualifies).
#[inline(always)]
fn pop<const ANY: bool>(stack: &[Entry], sp: &mut usize, best_t: f32) -> Option<Entry> {
    let limit = best_t * SLAB_SLACK;
    while *sp > 0 {
        *sp -= 1;
        let e = stack[*sp];
        if ANY || e.dist <= limit {
            return Some(e);
        }
    }
    None
}

/// The result of a finished traversal.
#[inline(always)]
fn finish(best: Hit) -> Hit {
    if best.is_hit() {
        best
    } else {
        Hit::MISS
    }
}

/// Most rays in one packet of [`WideBvh::closest_hits`].
pub const PACKET_RAYS: usize = 16;

/// Fewer compatible rays than this are traced one by one.
const MIN_PACKET_RAYS: usize = 4;

thread_local! {
    /// The packet traversal's stack of the thread (inner child word, packet entry distance).
    static PACKET_STACK: RefCell<Vec<(u32, f32)>> = const { RefCell::new(Vec::new()) };
}

/// How many of the first rays of `rays` (at most [`PACKET_RAYS`]) can be one packet of closest
/// hits: they share the first ray's origin, `tmin`, direction signs and largest direction
/// component (so one axis order of the triangle test), and each fits a packet ([`run_of`]).
fn packet_run(rays: &[Ray]) -> usize {
    run_of(rays, PACKET_RAYS, |r, r0| {
        r.origin.map(f32::to_bits) == r0.origin.map(f32::to_bits)
            && r.tmin.to_bits() == r0.tmin.to_bits()
            && major_axis(r.dir) == major_axis(r0.dir)
    })
}

/// How many of the first rays of `rays` (at most `max`) have the first ray's direction signs,
/// are `alike` it, and fit a packet: a finite origin and finite nonzero direction components (so
/// that every slab distance is a number, never NaN, once the packet has checked that the
/// reciprocals are finite too). 0 when the first ray itself does not fit.
fn run_of(rays: &[Ray], max: usize, alike: impl Fn(&Ray, &Ray) -> bool) -> usize {
    let Some(r0) = rays.first() else { return 0 };
    let fits = |r: &Ray| {
        !r.is_skip()
            && r.origin.iter().all(|x| x.is_finite())
            && r.dir.iter().all(|&d| d.is_finite() && d != 0.0)
    };
    if !fits(r0) {
        return 0;
    }
    let signs = |r: &Ray| r.dir.map(|d| d.is_sign_negative());
    1 + rays[1..rays.len().min(max)]
        .iter()
        .take_while(|r| signs(r) == signs(r0) && alike(r, r0) && fits(r))
        .count()
}

#[cfg(target_arch = "x86_64")]
thread_local! {
    /// The any-hit packets' stack of the thread: an inner child word and the rays entering it.
    static OCCLUSION_STACK: RefCell<Vec<(u32, u32)>> = const { RefCell::new(Vec::new()) };
}

/// The packets' AVX code, one register per quantity of eight rays: the any-hit packets, and the
/// triangle test of one triangle against eight rays that both kinds of packet use where enough
/// of their rays reach a leaf.
#[cfg(target_arch = "x86_64")]
mod eight {
    use super::*;
    use std::arch::x86_64::*;

    /// Rays per any-hit packet.
    pub(super) const RAYS: usize = 8;

    /// A register of the eight rays' `f(i)` (ray `i` of the packet).
    #[target_feature(enable = "avx")]
    fn lanes(f: impl Fn(usize) -> f32) -> __m256 {
        _mm256_setr_ps(f(0), f(1), f(2), f(3), f(4), f(5), f(6), f(7))
    }

    /// Rays of a group of eight in a camera packet from which on a pack's triangles are tested
    /// one triangle against eight rays ([`Rays::triangle`]) rather than one ray against the
    /// pack's four ([`WidePre::triangles`]): with fewer rays, the four triangles cost more
    /// tests than the rays do. (The any-hit packets, with no per-ray setup left to save, always
    /// test a triangle against the packet.)
    pub(super) const RAY_PARALLEL_MIN: u32 = 4;

    /// What the watertight test needs of eight rays that share the sheared space's axes, one
    /// AVX lane per ray: the values of their [`WidePre`]s.
    pub(super) struct Rays {
        k: [usize; 3],
        origin_k: [__m256; 3],
        shear: [__m256; 3],
        tmin: __m256,
    }

    /// What [`Rays::triangle`] finds: the rays that hit the triangle strictly inside within
    /// their intervals, the rays on one of its edges (an edge function of exactly zero, to be
    /// redone by the scalar test), and per ray `t`, `u`, `v`.
    pub(super) type RayHits = (u32, u32, __m256, __m256, __m256);

    /// Eight rays, one register per component of theirs (lane `i`: ray `i`), and what a
    /// packet derives from them.
    pub(super) struct Packet {
        origin: [__m256; 3],
        tmin: __m256,
        dir: [__m256; 3],
        tmax: __m256,
        /// `1 / dir`, one IEEE division per lane (the value of [`WidePre::inv_dir`]).
        inv: [__m256; 3],
        /// The first ray's direction signs ([`WidePre::sign`]).
        sign: [usize; 3],
        /// Per ray (bit `i`) whether it fits a packet: not a skip ray, a finite origin, finite
        /// nonzero direction components with finite reciprocals.
        fits: u32,
        /// Per axis the rays whose direction component has its sign bit set.
        negative: [u32; 3],
        /// Per axis the rays whose direction is largest in magnitude along it (ties to the
        /// lower axis, as [`largest`]).
        largest_along: [u32; 3],
        /// The first ray's triangle-test axes ([`WidePre::k`]).
        k: [usize; 3],
    }

    impl Packet {
        /// The first rays of `rays` (1 to 8 of them; lanes past them repeat the last ray),
        /// read as eight rows of eight `f32` and transposed.
        #[target_feature(enable = "avx")]
        #[inline]
        pub(super) fn load(rays: &[Ray]) -> Packet {
            let row = |i: usize| {
                let r = bytemuck::cast::<Ray, [f32; 8]>(rays[i.min(rays.len() - 1)]);
                bytemuck::cast::<[f32; 8], __m256>(r)
            };
            let r: [__m256; 8] = std::array::from_fn(row);
            // The 8x8 transpose: pairs, quads, then the 128-bit halves.
            let t0 = _mm256_unpacklo_ps(r[0], r[1]);
            let t1 = _mm256_unpackhi_ps(r[0], r[1]);
            let t2 = _mm256_unpacklo_ps(r[2], r[3]);
            let t3 = _mm256_unpackhi_ps(r[2], r[3]);
            let t4 = _mm256_unpacklo_ps(r[4], r[5]);
            let t5 = _mm256_unpackhi_ps(r[4], r[5]);
            let t6 = _mm256_unpacklo_ps(r[6], r[7]);
            let t7 = _mm256_unpackhi_ps(r[6], r[7]);
            let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
            let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
            let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
            let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
            let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
            let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
            let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
            let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
            let col = |lo, hi, imm: bool| {
                if imm {
                    _mm256_permute2f128_ps::<0x31>(lo, hi)
                } else {
                    _mm256_permute2f128_ps::<0x20>(lo, hi)
                }
            };
            // Words 0..8 of `Ray`: origin x, y, z, tmin, dir x, y, z, tmax.
            let c = [
                col(u0, u4, false),
                col(u1, u5, false),
                col(u2, u6, false),
                col(u3, u7, false),
                col(u0, u4, true),
                col(u1, u5, true),
                col(u2, u6, true),
                col(u3, u7, true),
            ];
            let origin = [c[0], c[1], c[2]];
            let dir = [c[4], c[5], c[6]];
            let one = _mm256_set1_ps(1.0);
            let inv = dir.map(|d| _mm256_div_ps(one, d));
            let abs = |x: __m256| _mm256_andnot_ps(_mm256_set1_ps(-0.0), x);
            let finite = |x: __m256| {
                _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(
                    abs(x),
                    _mm256_set1_ps(f32::INFINITY),
                )) as u32
            };
            let nonzero = |x: __m256| {
                _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_NEQ_OQ>(x, _mm256_setzero_ps())) as u32
            };
            // `!is_skip`: `tmin <= tmax`, neither NaN.
            let mut fits = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(c[3], c[7])) as u32;
            for a in 0..3 {
                fits &= finite(origin[a]) & finite(dir[a]) & nonzero(dir[a]) & finite(inv[a]);
            }
            let negative = dir.map(|d| _mm256_movemask_ps(d) as u32);
            let sign = negative.map(|m| (m & 1) as usize);
            let ad = dir.map(abs);
            let ge = |x, y| _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(x, y)) as u32;
            let x_largest = ge(ad[0], ad[1]) & ge(ad[0], ad[2]);
            let y_largest = !x_largest & ge(ad[1], ad[2]);
            let largest_along = [x_largest, y_largest, !x_largest & !y_largest];
            let kz = largest_along.iter().position(|m| m & 1 != 0).unwrap_or(2);
            let next = if kz == 2 { 0 } else { kz + 1 };
            let after = if kz == 0 { 2 } else { kz - 1 };
            let k = if rays[0].dir[kz] < 0.0 {
                [after, next, kz]
            } else {
                [next, after, kz]
            };
            Packet {
                origin,
                tmin: c[3],
                dir,
                tmax: c[7],
                inv,
                sign,
                fits,
                negative,
                largest_along,
                k,
            }
        }

        /// The rays that fit a packet and have the direction signs and the largest direction
        /// component (so the triangle test's axes) of the first ray of `like`.
        #[target_feature(enable = "avx")]
        #[inline]
        pub(super) fn fitting_like(&self, like: &Packet) -> u32 {
            let mut ok = self.fits & self.largest_along[like.k[2]];
            for a in 0..3 {
                ok &= if like.sign[a] == 1 {
                    self.negative[a]
                } else {
                    !self.negative[a]
                };
            }
            ok & 0xff
        }

        /// How many of the first `len` rays are one packet: the first ray and those after it
        /// that fit and are alike it, up to the first that is not.
        #[target_feature(enable = "avx")]
        #[inline]
        pub(super) fn run(&self, len: usize) -> usize {
            let ok = self.fitting_like(self) & ((1u32 << len) - 1);
            ok.trailing_ones() as usize
        }

        /// The triangle test's constants of the rays ([`WidePre::shear`], `origin_k`).
        #[target_feature(enable = "avx")]
        #[inline]
        pub(super) fn rays(&self) -> Rays {
            let [kx, ky, kz] = self.k;
            let sz = self.inv[kz];
            Rays {
                k: self.k,
                origin_k: [self.origin[kx], self.origin[ky], self.origin[kz]],
                shear: [
                    _mm256_mul_ps(self.dir[kx], sz),
                    _mm256_mul_ps(self.dir[ky], sz),
                    sz,
                ],
                tmin: self.tmin,
            }
        }
    }

    /// The reduction of the eight lanes of `x` by `op` (`_mm_min_ps` or `_mm_max_ps`).
    #[target_feature(enable = "avx")]
    #[inline]
    fn horizontal(x: __m256, op: impl Fn(__m128, __m128) -> __m128) -> f32 {
        let m = op(_mm256_castps256_ps128(x), _mm256_extractf128_ps::<1>(x));
        let m = op(m, _mm_movehl_ps(m, m));
        _mm_cvtss_f32(op(m, _mm_shuffle_ps::<0b01>(m, m)))
    }

    impl Rays {
        /// The corners of triangle `j` of `pack` relative to each ray's origin, in the
        /// triangle test's axis order (per ray what [`WidePre::relative`] gives).
        #[target_feature(enable = "avx")]
        #[inline]
        pub(super) fn corners(&self, pack: &TriPack, j: usize) -> [[__m256; 3]; 3] {
            std::array::from_fn(|c| {
                std::array::from_fn(|a| {
                    let w = pack.v[c][self.k[a]].as_array_ref()[j];
                    _mm256_sub_ps(_mm256_set1_ps(w), self.origin_k[a])
                })
            })
        }

        /// The corners of triangle `j` from the corners `rel` of its pack relative to the
        /// rays' shared origin.
        #[target_feature(enable = "avx")]
        #[inline]
        pub(super) fn shared_corners(rel: &Corners, j: usize) -> [[__m256; 3]; 3] {
            rel.map(|c| c.map(|w| _mm256_set1_ps(w.as_array_ref()[j])))
        }

        /// The triangle of corners `[a, b, c]` ([`Rays::corners`]) against the eight rays,
        /// each with its interval's end in `tmax`: per ray the `f32` operations of
        /// [`WidePre::triangles_from`] on the triangle's lane, in the same order; `None` when no
        /// ray hits it or meets an edge.
        #[target_feature(enable = "avx")]
        #[inline]
        pub(super) fn triangle(
            &self,
            [a, b, c]: [[__m256; 3]; 3],
            tmax: __m256,
        ) -> Option<RayHits> {
            let [sx, sy, sz] = self.shear;
            let (mul, sub, add) = (_mm256_mul_ps, _mm256_sub_ps, _mm256_add_ps);
            let ax = sub(a[0], mul(sx, a[2]));
            let ay = sub(a[1], mul(sy, a[2]));
            let bx = sub(b[0], mul(sx, b[2]));
            let by = sub(b[1], mul(sy, b[2]));
            let cx = sub(c[0], mul(sx, c[2]));
            let cy = sub(c[1], mul(sy, c[2]));
            let eu = sub(mul(cx, by), mul(cy, bx));
            let ev = sub(mul(ax, cy), mul(ay, cx));
            let ew = sub(mul(bx, ay), mul(by, ax));
            let zero = _mm256_setzero_ps();
            let eq = |x| _mm256_cmp_ps::<_CMP_EQ_OQ>(x, zero);
            let ge = |x| _mm256_cmp_ps::<_CMP_GE_OQ>(x, zero);
            let le = |x| _mm256_cmp_ps::<_CMP_LE_OQ>(x, zero);
            let (and, or) = (_mm256_and_ps, _mm256_or_ps);
            let on_edge = _mm256_movemask_ps(or(or(eq(eu), eq(ev)), eq(ew))) as u32;
            let same_sign = _mm256_movemask_ps(or(
                and(and(ge(eu), ge(ev)), ge(ew)),
                and(and(le(eu), le(ev)), le(ew)),
            )) as u32;
            let inside = same_sign & !on_edge;
            if inside | on_edge == 0 {
                return None;
            }
            let det = add(add(eu, ev), ew);
            let az = mul(sz, a[2]);
            let bz = mul(sz, b[2]);
            let cz = mul(sz, c[2]);
            let t_scaled = add(add(mul(eu, az), mul(ev, bz)), mul(ew, cz));
            let inv_det = _mm256_div_ps(_mm256_set1_ps(1.0), det);
            let t = mul(t_scaled, inv_det);
            let ok = _mm256_movemask_ps(and(
                and(
                    _mm256_cmp_ps::<_CMP_NEQ_UQ>(det, zero),
                    _mm256_cmp_ps::<_CMP_GE_OQ>(t, self.tmin),
                ),
                _mm256_cmp_ps::<_CMP_LE_OQ>(t, tmax),
            )) as u32;
            Some((ok & inside, on_edge, t, mul(ev, inv_det), mul(ew, inv_det)))
        }
    }

    impl<const K: usize> WideBvh<K> {
        /// [`WideBvh::trace_packet`] on AVX, for the first rays of `rays` (at most
        /// [`PACKET_RAYS`]) that pass [`packet_run`]; how many it traced, 0 (tracing nothing)
        /// when fewer than [`MIN_PACKET_RAYS`] do. The rays are read and their reciprocals
        /// made in registers ([`Packet`]); where at least [`RAY_PARALLEL_MIN`] of a group of
        /// eight rays reach a pack, each of its triangles is tested against the group at once
        /// ([`Rays::triangle`], the same operations per ray), else ray by ray.
        #[target_feature(enable = "avx")]
        pub(super) fn closest_packet(
            &self,
            rays: &[Ray],
            hits: &mut [Hit],
            stack: &mut Vec<(u32, f32)>,
        ) -> usize {
            let len = rays.len();
            let p = [
                Packet::load(&rays[..len.min(RAYS)]),
                Packet::load(if len > RAYS { &rays[RAYS..] } else { rays }),
            ];
            // `packet_run`: one origin and `tmin`, bit for bit; the direction signs and axes.
            let key = |r: &Ray| {
                bytemuck::cast::<Ray, [u32; 8]>(*r)[..4]
                    == bytemuck::cast::<Ray, [u32; 8]>(rays[0])[..4]
            };
            let shared = rays
                .iter()
                .enumerate()
                .fold(0u32, |m, (i, r)| m | (key(r) as u32) << i);
            let fitting = p[0].fitting_like(&p[0]) | p[1].fitting_like(&p[0]) << RAYS;
            let n = (fitting & shared).trailing_ones() as usize;
            if n < MIN_PACKET_RAYS {
                return 0;
            }
            let (rays, hits) = (&rays[..n], &mut hits[..n]);
            // Per axis the least and the greatest reciprocal of the packet's rays, in registers
            // (a scalar fold over the rays was some 8% of the camera rays' instructions); the
            // lanes of rays past the packet are masked off. Every reciprocal is finite and
            // nonzero (`fitting`), so min and max are exact and NaN-free.
            let n_lanes = _mm256_set1_ps(n as f32);
            let in_packet: [__m256; 2] = std::array::from_fn(|g| {
                _mm256_cmp_ps::<_CMP_LT_OQ>(lanes(|i| (g * RAYS + i) as f32), n_lanes)
            });
            let range = |a: usize| {
                let only = |g: usize, outside: f32| {
                    _mm256_blendv_ps(_mm256_set1_ps(outside), p[g].inv[a], in_packet[g])
                };
                let lo = _mm256_min_ps(only(0, f32::INFINITY), only(1, f32::INFINITY));
                let hi = _mm256_max_ps(only(0, f32::NEG_INFINITY), only(1, f32::NEG_INFINITY));
                (
                    horizontal(lo, |x, y| _mm_min_ps(x, y)),
                    horizontal(hi, |x, y| _mm_max_ps(x, y)),
                )
            };
            let r = [range(0), range(1), range(2)];
            let first = WidePre::new(&rays[0]);
            let setup = PacketSetup {
                interval: PacketPre {
                    origin: first.origin,
                    inv_lo: r.map(|(lo, _)| f32x4::splat(lo)),
                    inv_hi: r.map(|(_, hi)| f32x4::splat(hi)),
                    sign: first.sign,
                },
                first,
                inv4: std::array::from_fn(|g| {
                    std::array::from_fn(|a| {
                        bytemuck::cast::<__m256, [f32x4; 2]>(p[g / 2].inv[a])[g % 2]
                    })
                }),
            };
            let groups = [p[0].rays(), p[1].rays()];
            let mut single: [Option<WidePre>; PACKET_RAYS] = [None; PACKET_RAYS];
            self.trace_packet_with(rays, hits, stack, &setup, |pack, rel, who, best| {
                for (g, tri) in groups.iter().enumerate() {
                    let base = g * RAYS;
                    let sub = who >> base & 0xff;
                    if sub.count_ones() < RAY_PARALLEL_MIN {
                        let mut who = sub << base;
                        while who != 0 {
                            let i = who.trailing_zeros() as usize;
                            who &= who - 1;
                            let pre = single[i].get_or_insert_with(|| WidePre::new(&rays[i]));
                            pack_ray(pre, pack, rel, &mut best[i]);
                        }
                        continue;
                    }
                    let tmax = lanes(|i| best[base + i].t);
                    for j in 0..LANES {
                        if pack.ids[j] == Hit::NO_TRIANGLE {
                            break;
                        }
                        let Some((hit, edge, t, u, v)) =
                            tri.triangle(Rays::shared_corners(rel, j), tmax)
                        else {
                            continue;
                        };
                        let (mut hit, mut redo) = (hit & sub, edge & sub);
                        if hit != 0 {
                            let tuv: [[f32; RAYS]; 3] = [t, u, v].map(bytemuck::cast);
                            while hit != 0 {
                                let i = hit.trailing_zeros() as usize;
                                hit &= hit - 1;
                                let hit = Hit {
                                    t: tuv[0][i],
                                    triangle: pack.ids[j],
                                    u: tuv[1][i],
                                    v: tuv[2][i],
                                };
                                keep_closer(&mut best[base + i], hit);
                            }
                        }
                        while redo != 0 {
                            let i = redo.trailing_zeros() as usize;
                            redo &= redo - 1;
                            let b = &mut best[base + i];
                            let r = &rays[base + i];
                            if let Some((t, u, v)) =
                                RayPre::new(r).triangle(&pack.triangle(j), r.tmin, b.t)
                            {
                                let triangle = pack.ids[j];
                                keep_closer(b, Hit { t, triangle, u, v });
                            }
                        }
                    }
                }
            });
            n
        }

        /// The packet traversal of [`WideBvh::any_hits`] for the first rays of `rays` (at most
        /// [`RAYS`]) that can be one packet ([`Packet::run`]); how many it traced, 0 (tracing
        /// nothing) when fewer than [`MIN_PACKET_RAYS`] can. Every box is tested for each ray
        /// still without a hit that entered its parent, by the operations of
        /// [`WidePre::slab`] (the box's planes less the ray's origin, times its reciprocal; the
        /// same NaN rule and slack), one ray per lane: each ray enters the very boxes it enters
        /// alone, and tests their triangles ([`Rays::triangle`]) by the operations of its own
        /// test.
        #[target_feature(enable = "avx")]
        pub(super) fn occlusion_packet(
            &self,
            rays: &[Ray],
            occluded: &mut [bool],
            stack: &mut Vec<(u32, u32)>,
        ) -> usize {
            let p = Packet::load(rays);
            let n = p.run(rays.len());
            if n < MIN_PACKET_RAYS {
                return 0;
            }
            let org = p.origin;
            let inv8 = p.inv;
            let tmin8 = p.tmin;
            let slack = _mm256_set1_ps(SLAB_SLACK);
            let limit8 = _mm256_mul_ps(p.tmax, slack);
            let sign = p.sign;
            let tri = p.rays();
            let tmax8 = p.tmax;
            // The rays still without a hit.
            let mut open: u32 = (1 << n) - 1;
            stack.clear();
            let mut cur = (self.root, open);
            'walk: loop {
                let (word, entered) = cur;
                if let (Some(node), true) = (self.node(word), entered & open != 0) {
                    // First every lane's box test, branch-free: which rays enter it. An empty
                    // lane's box `[+inf, -inf]` gives infinite distances (a packet's origins
                    // and reciprocals are finite), and no ray enters it.
                    let mut rays_in = [0u32; MAX_WIDTH];
                    let mut lanes_in = 0u32;
                    for (k, block) in node.iter().enumerate() {
                        for lane in 0..LANES {
                            let plane =
                                |w: usize| _mm256_set1_ps(block.bounds[w].as_array_ref()[lane]);
                            let mut near = tmin8;
                            let mut far = limit8;
                            for a in 0..3 {
                                let s = sign[a] & 1;
                                let t_lo =
                                    _mm256_mul_ps(_mm256_sub_ps(plane(a + 3 * s), org[a]), inv8[a]);
                                let t_hi = _mm256_mul_ps(
                                    _mm256_sub_ps(plane(a + 3 - 3 * s), org[a]),
                                    inv8[a],
                                );
                                // MAXPS/MINPS keep the second operand when either is NaN, as
                                // `max_keep` and `min_keep` do.
                                near = _mm256_max_ps(t_lo, near);
                                far = _mm256_min_ps(t_hi, far);
                            }
                            let inside =
                                _mm256_cmp_ps::<_CMP_LE_OQ>(near, _mm256_mul_ps(far, slack));
                            let m = _mm256_movemask_ps(inside) as u32 & entered;
                            rays_in[k * LANES + lane] = m;
                            lanes_in |= ((m != 0) as u32) << (k * LANES + lane);
                        }
                    }
                    let mut inner = [(0u32, 0u32); MAX_WIDTH];
                    let mut inner_len = 0;
                    while lanes_in != 0 {
                        let lane = lanes_in.trailing_zeros() as usize;
                        lanes_in &= lanes_in - 1;
                        let m = rays_in[lane] & open;
                        let block = &node[lane / LANES];
                        let (child, packs) = (block.child[lane % LANES], block.packs[lane % LANES]);
                        if packs == 0 {
                            inner[inner_len] = (child, m);
                            inner_len += 1;
                            continue;
                        }
                        let leaf = &self.packs[child as usize..(child + packs) as usize];
                        'packs: for pack in leaf {
                            for j in 0..LANES {
                                let live = m & open;
                                if live == 0 {
                                    break 'packs;
                                }
                                if pack.ids[j] == Hit::NO_TRIANGLE {
                                    break;
                                }
                                let corners = tri.corners(pack, j);
                                let Some((hit, edge, ..)) = tri.triangle(corners, tmax8) else {
                                    continue;
                                };
                                open &= !(hit & live);
                                let mut redo = edge & live;
                                while redo != 0 {
                                    let i = redo.trailing_zeros() as usize;
                                    redo &= redo - 1;
                                    let r = &rays[i];
                                    if RayPre::new(r)
                                        .triangle(&pack.triangle(j), r.tmin, r.tmax)
                                        .is_some()
                                    {
                                        open &= !(1 << i);
                                    }
                                }
                            }
                        }
                        if open == 0 {
                            break 'walk;
                        }
                    }
                    // In lane order, as one by one: the first lane pops first.
                    stack.extend(inner[..inner_len].iter().rev());
                }
                match stack.pop() {
                    Some(e) => cur = e,
                    None => break,
                }
            }
            for (i, o) in occluded[..n].iter_mut().enumerate() {
                *o = open & (1 << i) == 0;
            }
            n
        }
    }
}

/// A packet's interval form of the slab test: the shared origin and, per axis, the least and
/// the greatest reciprocal direction of its rays.
struct PacketPre {
    origin: [f32x4; 3],
    inv_lo: [f32x4; 3],
    inv_hi: [f32x4; 3],
    sign: [usize; 3],
}

impl PacketPre {
    fn new(pre: &[WidePre]) -> PacketPre {
        let inv = |p: &WidePre, a: usize| p.inv_dir[a].as_array_ref()[0];
        let range = |a: usize| {
            pre.iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
                    (lo.min(inv(p, a)), hi.max(inv(p, a)))
                })
        };
        let r = [range(0), range(1), range(2)];
        PacketPre {
            origin: pre[0].origin,
            inv_lo: r.map(|(lo, _)| f32x4::splat(lo)),
            inv_hi: r.map(|(_, hi)| f32x4::splat(hi)),
            sign: pre[0].sign,
        }
    }

    /// Per lane a lower bound of every ray's entry distance (what [`WidePre::slab`] gives it),
    /// and the lanes that some ray of the packet may enter within `[tmin, limit]`, `limit` being
    /// at least every ray's own limit. With the origin shared, `(plane - origin) * inv` is
    /// monotonic in `inv` (rounding keeps the order), so its extremes over the rays are at the
    /// least and the greatest `inv`: each axis' interval holds every ray's distance exactly, and
    /// a lane no ray can enter is never kept by a ray's own test either.
    #[inline(always)]
    fn slab(&self, b: &[f32x4; 6], tmin: f32x4, limit: f32x4) -> (f32x4, u32) {
        let mut near = tmin;
        let mut far = limit;
        for a in 0..3 {
            let s = self.sign[a] & 1;
            let d_lo = b[a + 3 * s] - self.origin[a];
            let d_hi = b[a + 3 - 3 * s] - self.origin[a];
            let t_lo = (d_lo * self.inv_lo[a]).fast_min(d_lo * self.inv_hi[a]);
            let t_hi = (d_hi * self.inv_lo[a]).fast_max(d_hi * self.inv_hi[a]);
            near = max_keep(t_lo, near);
            far = min_keep(t_hi, far);
        }
        let slack = f32x4::splat(SLAB_SLACK);
        (near, near.cmp_le(far * slack).move_mask() as u32)
    }
}

/// Traces `rays` into `out`: from each ray on, `packet` traces the packet that starts there (it
/// is handed at most `max` rays and says how many it traced; 0: none), else `one` that ray alone.
#[inline(always)]
fn in_packets<T>(
    rays: &[Ray],
    out: &mut [T],
    max: usize,
    mut packet: impl FnMut(&[Ray], &mut [T]) -> usize,
    one: impl Fn(&Ray) -> T,
) {
    let mut i = 0;
    while i < rays.len() {
        let end = rays.len().min(i + max);
        let traced = packet(&rays[i..end], &mut out[i..end]);
        if traced > 0 {
            i += traced;
        } else {
            out[i] = one(&rays[i]);
            i += 1;
        }
    }
}

/// A pack's corners relative to a ray origin, in the triangle test's axis order
/// ([`WidePre::relative`]).
type Corners = [[f32x4; 3]; 3];

/// What a closest-hit packet derives from its rays before its traversal.
struct PacketSetup<'a> {
    /// The first ray's constants: the pack corners relative to its origin serve every ray.
    first: WidePre<'a>,
    /// The inner nodes' interval test.
    interval: PacketPre,
    /// The rays' reciprocal directions four rays to a register, for the leaf lanes' slab tests
    /// (lanes past the packet's rays hold any finite or infinite values; they are masked off).
    inv4: [[f32x4; 3]; PACKET_RAYS / LANES],
}

/// The closest-hit packet's triangle test of `pack` (corners `rel`) for the ray of `pre`, one
/// ray against the pack's four triangles: its hits in `[tmin, best.t]` that beat its best so
/// far replace it.
#[inline(always)]
fn pack_ray(pre: &WidePre, pack: &TriPack, rel: &Corners, best: &mut Hit) {
    if let Some(found) = pre.triangles_from(pack, rel, pre.ray.tmin, best.t) {
        for hit in pack_hits(pack, found) {
            keep_closer(best, hit);
        }
    }
}

/// The hits a triangle test found in `pack` ([`WidePre::triangles`]), lane by lane.
#[inline(always)]
fn pack_hits(pack: &TriPack, (mut mask, t, u, v): PackHits) -> impl Iterator<Item = Hit> + '_ {
    std::iter::from_fn(move || {
        (mask != 0).then(|| {
            let i = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            Hit {
                t: t[i],
                triangle: pack.ids[i],
                u: u[i],
                v: v[i],
            }
        })
    })
}

/// `hit` replaces `best` where it beats it ([`Hit::beats`]).
#[inline(always)]
fn keep_closer(best: &mut Hit, hit: Hit) {
    if Hit::beats(hit.t, hit.triangle, best) {
        *best = hit;
    }
}

/// A pack of the triangles `ids` (at most four), NaN-padded.
fn pack(ids: impl IntoIterator<Item = u32>, mesh: &TriangleMesh) -> TriPack {
    let mut v = [[[f32::NAN; LANES]; 3]; 3];
    let mut out_ids = [Hit::NO_TRIANGLE; LANES];
    for (i, t) in ids.into_iter().enumerate().take(LANES) {
        let tri = mesh.triangle(t);
        for c in 0..3 {
            for a in 0..3 {
                v[c][a][i] = tri[c][a];
            }
        }
        out_ids[i] = t;
    }
    TriPack {
        v: v.map(|c| c.map(f32x4::from)),
        ids: out_ids,
    }
}

/// The per-ray constants of [`RayPre`], splatted across the lanes and computed straight from
/// the ray (the same values: one IEEE division per component, the same axis rule).
#[derive(Clone, Copy)]
struct WidePre<'a> {
    /// The ray, for the scalar test of a lane on an edge.
    ray: &'a Ray,
    origin: [f32x4; 3],
    inv_dir: [f32x4; 3],
    /// Per axis: 1 when the direction's sign bit is set (the ray enters the slab at the upper
    /// plane, word `3 + a` of [`NodeBlock::bounds`]), else 0. Kept as 0 or 1 so that the plane's
    /// word is provably in range: no bounds check in the box test.
    sign: [usize; 3],
    /// The sheared space's axes (see [`RayPre::kx`]).
    k: [usize; 3],
    shear: [f32x4; 3],
    /// The origin in the sheared space's axis order (`kx`, `ky`, `kz`): the triangle test
    /// reads these lanes in registers instead of indexing `origin`.
    origin_k: [f32x4; 3],
}

/// `x > keep ? x : keep`, keeping `keep` when `x` is NaN (the scalar slab test's rule).
#[inline(always)]
fn max_keep(x: f32x4, keep: f32x4) -> f32x4 {
    if cfg!(target_feature = "sse") {
        // MAXPS returns its second operand when either is NaN.
        x.fast_max(keep)
    } else {
        x.max(keep)
    }
}

/// `x < keep ? x : keep`, keeping `keep` when `x` is NaN.
#[inline(always)]
fn min_keep(x: f32x4, keep: f32x4) -> f32x4 {
    if cfg!(target_feature = "sse") {
        x.fast_min(keep)
    } else {
        x.min(keep)
    }
}

impl WidePre<'_> {
    #[inline(always)]
    fn new(ray: &Ray) -> WidePre<'_> {
        let d = f32x4::new([ray.dir[0], ray.dir[1], ray.dir[2], 1.0]);
        // One IEEE division per lane: each lane is the scalar `1.0 / d[a]`.
        let inv = (f32x4::ONE / d).to_array();
        let neg = d.move_mask();
        // The magnitudes from the register already loaded: `major_axis` on the ray's array
        // (three scalar `abs`) made conference's traversal about 7% slower.
        let ad = d.abs().to_array();
        let kz = largest([ad[0], ad[1], ad[2]]);
        let next = if kz == 2 { 0 } else { kz + 1 };
        let after = if kz == 0 { 2 } else { kz - 1 };
        let negative = ray.dir[kz] < 0.0;
        let kx = if negative { after } else { next };
        let ky = if negative { next } else { after };
        // The lane of the division above: the scalar `1.0 / ray.dir[kz]`, bit for bit.
        let sz = inv[kz];
        let o = ray.origin;
        let splat = f32x4::splat;
        WidePre {
            ray,
            origin: [splat(o[0]), splat(o[1]), splat(o[2])],
            inv_dir: [splat(inv[0]), splat(inv[1]), splat(inv[2])],
            // The sign bit decides, so that `-0` counts as negative (`RayPre::entry_word`).
            sign: [
                (neg & 1) as usize,
                (neg >> 1 & 1) as usize,
                (neg >> 2 & 1) as usize,
            ],
            k: [kx, ky, kz],
            shear: [splat(ray.dir[kx] * sz), splat(ray.dir[ky] * sz), splat(sz)],
            origin_k: [splat(o[kx]), splat(o[ky]), splat(o[kz])],
        }
    }

    /// Whether every reciprocal direction component is finite: what a packet needs, so that its
    /// slab distances are numbers (a component so small that `1 / d` overflows fails).
    fn finite_reciprocals(&self) -> bool {
        self.inv_dir.iter().all(|v| v.as_array_ref()[0].is_finite())
    }

    /// The slab test of [`RayPre::slab_words`] on four boxes at once: entry distances and the
    /// bit mask of the boxes entered within `[tmin, limit]`.
    #[inline(always)]
    fn slab(&self, b: &[f32x4; 6], tmin: f32x4, limit: f32x4) -> (f32x4, u32) {
        let mut near = tmin;
        let mut far = limit;
        for a in 0..3 {
            let s = self.sign[a] & 1;
            let t_lo = (b[a + 3 * s] - self.origin[a]) * self.inv_dir[a];
            let t_hi = (b[a + 3 - 3 * s] - self.origin[a]) * self.inv_dir[a];
            near = max_keep(t_lo, near);
            far = min_keep(t_hi, far);
        }
        let slack = f32x4::splat(SLAB_SLACK);
        (near, near.cmp_le(far * slack).move_mask() as u32)
    }

    /// [`RayPre::triangle`] on the four lanes of `p`: the bit mask of hits in `[tmin, tmax]`
    /// and their `t`, `u`, `v`, or `None` when no lane can hit. The same `f32` operations in
    /// the same order as the scalar test; a lane with an edge function of exactly zero is redone
    /// by the scalar test (its `f64` fallback).
    #[inline(always)]
    fn triangles(&self, p: &TriPack, tmin: f32, tmax: f32) -> Option<PackHits> {
        self.triangles_from(p, &self.relative(p), tmin, tmax)
    }

    /// The corners of `p` relative to the origin, in the sheared space's axis order: the first
    /// step of [`WidePre::triangles`], the same for every ray of one origin and axis order.
    #[inline(always)]
    fn relative(&self, p: &TriPack) -> [[f32x4; 3]; 3] {
        let [kx, ky, kz] = self.k;
        let [ox, oy, oz] = self.origin_k;
        std::array::from_fn(|c| [p.v[c][kx] - ox, p.v[c][ky] - oy, p.v[c][kz] - oz])
    }

    /// [`WidePre::triangles`] from the pack's corners made [`WidePre::relative`] (by this ray
    /// or by one with the same origin and axis order).
    #[inline(always)]
    fn triangles_from(
        &self,
        p: &TriPack,
        [a, b, c]: &[[f32x4; 3]; 3],
        tmin: f32,
        tmax: f32,
    ) -> Option<PackHits> {
        let [sx, sy, sz] = self.shear;
        let ax = a[0] - sx * a[2];
        let ay = a[1] - sy * a[2];
        let bx = b[0] - sx * b[2];
        let by = b[1] - sy * b[2];
        let cx = c[0] - sx * c[2];
        let cy = c[1] - sy * c[2];
        let eu = cx * by - cy * bx;
        let ev = ax * cy - ay * cx;
        let ew = bx * ay - by * ax;
        let zero = f32x4::ZERO;
        let on_edge = (eu.cmp_eq(zero) | ev.cmp_eq(zero) | ew.cmp_eq(zero)).move_mask() as u32;
        // The scalar test's sign rule ("not some negative and some positive") for lanes without
        // NaN; a NaN lane fails it here, as it fails the scalar test's distance check.
        let same_sign = ((eu.cmp_ge(zero) & ev.cmp_ge(zero) & ew.cmp_ge(zero))
            | (eu.cmp_le(zero) & ev.cmp_le(zero) & ew.cmp_le(zero)))
        .move_mask() as u32;
        let inside = same_sign & !on_edge;
        // Most packs a ray reaches miss on every lane: stop before the division.
        if inside | on_edge == 0 {
            return None;
        }
        let det = eu + ev + ew;
        let az = sz * a[2];
        let bz = sz * b[2];
        let cz = sz * c[2];
        let t_scaled = eu * az + ev * bz + ew * cz;
        let inv_det = f32x4::ONE / det;
        let t = t_scaled * inv_det;
        let ok = (det.cmp_ne(zero) & t.cmp_ge(f32x4::splat(tmin)) & t.cmp_le(f32x4::splat(tmax)))
            .move_mask() as u32;
        let mut mask = ok & inside;
        let mut t = t.to_array();
        let mut u = (ev * inv_det).to_array();
        let mut v = (ew * inv_det).to_array();
        let mut redo = on_edge;
        while redo != 0 {
            let i = redo.trailing_zeros() as usize;
            redo &= redo - 1;
            // Rare (rays through shared edges and vertices): the scalar test from scratch.
            let pre = RayPre::new(self.ray);
            if let Some((ti, ui, vi)) = pre.triangle(&p.triangle(i), tmin, tmax) {
                mask |= 1 << i;
                (t[i], u[i], v[i]) = (ti, ui, vi);
            }
        }
        Some((mask, t, u, v))
    }
}

/// What [`WidePre::triangles`] finds in a pack: the mask of the lanes hit, and per lane `t`,
/// `u`, `v` (meaningful where the mask is set).
type PackHits = (u32, [f32; LANES], [f32; LANES], [f32; LANES]);

#[cfg(test)]
mod tests {
    use super::*;

    /// A pack's lanes agree bit for bit with the scalar test, including rays through shared
    /// edges and vertices (the f64 fallback) and NaN padding lanes.
    #[test]
    fn pack_test_matches_the_scalar_test() {
        let positions: Vec<[f32; 3]> = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.1],
            [0.3, 0.7, -0.4],
        ];
        let triangles: Vec<[u32; 3]> = vec![[0, 1, 2], [1, 3, 2], [0, 4, 1]];
        let mesh = TriangleMesh::new(&positions, &triangles);
        let p = pack([0, 1, 2], &mesh);
        let mut rng = sahbvh_kernels::rng::SeededRng::new(99);
        let mut rnd = || rng.unit_f32();
        let mut hits = 0;
        for i in 0..5000 {
            let o = [rnd() * 3.0 - 1.0, rnd() * 3.0 - 1.0, 2.0 + rnd()];
            let target = if i % 3 == 0 {
                // On the shared edge 1-2, or at a vertex.
                let s = if i % 2 == 0 { rnd() } else { 0.0 };
                [1.0 - s, s, 0.0]
            } else {
                [rnd() * 1.5 - 0.25, rnd() * 1.5 - 0.25, rnd() * 0.2 - 0.1]
            };
            let d = std::array::from_fn(|a| target[a] - o[a]);
            let ray = Ray::new(o, d);
            let pre = RayPre::new(&ray);
            let w = WidePre::new(&ray);
            let (mask, t, u, v) = w.triangles(&p, 0.0, f32::INFINITY).unwrap_or_default();
            assert_eq!(mask & !0b111, 0, "a padding lane hit");
            for lane in 0..3 {
                let scalar = pre.triangle(&mesh.triangle(lane as u32), 0.0, f32::INFINITY);
                let simd = (mask >> lane & 1 == 1).then(|| (t[lane], u[lane], v[lane]));
                assert_eq!(
                    scalar.map(|(a, b, c)| [a.to_bits(), b.to_bits(), c.to_bits()]),
                    simd.map(|(a, b, c)| [a.to_bits(), b.to_bits(), c.to_bits()]),
                    "ray {i}, lane {lane}"
                );
                hits += usize::from(scalar.is_some());
            }
        }
        assert!(hits > 1000, "only {hits} hits: the rays miss the pack");
    }

    /// Four- and eight-wide collapses keep every leaf of the binary tree exactly once.
    #[test]
    fn collapse_keeps_every_triangle_once() {
        let positions: Vec<[f32; 3]> = (0..300)
            .map(|i| {
                let f = i as f32;
                [(f * 0.37).sin() * 5.0, (f * 0.11).cos() * 3.0, f * 0.01]
            })
            .collect();
        let triangles: Vec<[u32; 3]> = (0..298).map(|i| [i, i + 1, i + 2]).collect();
        let mesh = TriangleMesh::new(&positions, &triangles);
        let (bvh, _) =
            sahbvh_cpu::build(&mesh, &sahbvh_kernels::BuildConfig::paper()).expect("build");
        fn ids<const K: usize>(w: &WideBvh<K>) -> Vec<u32> {
            let mut v: Vec<u32> = w
                .packs()
                .iter()
                .flat_map(|p| p.ids)
                .filter(|&t| t != Hit::NO_TRIANGLE)
                .collect();
            v.sort_unstable();
            v
        }
        let mut w4 = Wide4::new();
        w4.collapse(&bvh, &mesh);
        let mut w8 = Wide8::new();
        w8.collapse(&bvh, &mesh);
        let all: Vec<u32> = (0..298).collect();
        assert_eq!(ids(&w4), all);
        assert_eq!(ids(&w8), all);
        // Full nodes: far fewer wide nodes than binary inner nodes.
        let inner = bvh.nodes.iter().filter(|n| !n.is_leaf()).count();
        assert!(
            w4.node_count() * 2 < inner,
            "{} vs {inner}",
            w4.node_count()
        );
        assert!(w8.node_count() < w4.node_count());
        // Subtrees of up to two packs are leaf lanes: fewer nodes than the GPU's wide tree, and
        // still every triangle once.
        let mut u8 = Wide8::unmerged();
        u8.collapse(&bvh, &mesh);
        assert_eq!(ids(&u8), all);
        assert!(
            w8.node_count() < u8.node_count(),
            "{} vs {}",
            w8.node_count(),
            u8.node_count()
        );
    }

    /// The wide node under `word` of `a` and of `b`, lane for lane (boxes, block counts, the
    /// triangles of leaf lanes, the nodes below): equal whatever their numbering. Returns the
    /// leaf lanes seen.
    fn same_structure<const K: usize>(a: &WideBvh<K>, wa: u32, b: &WideBvh<K>, wb: u32) -> usize {
        let (na, nb) = (a.node(wa).expect("a node"), b.node(wb).expect("a node"));
        assert_eq!(na.len(), nb.len(), "blocks of node {wa} / {wb}");
        let mut leaves = 0;
        for (x, y) in na.iter().zip(nb) {
            for l in 0..LANES {
                let bits = |n: &NodeBlock| {
                    let (lo, hi) = n.lane_box(l);
                    [lo, hi].map(|c| c.map(f32::to_bits))
                };
                assert_eq!(bits(x), bits(y), "lane {l} of node {wa} / {wb}");
                assert_eq!(x.packs[l], y.packs[l]);
                if x.packs[l] > 0 {
                    // Triangle numbers and corners, bit for bit.
                    let packs = |w: &WideBvh<K>, n: &NodeBlock| {
                        let first = n.child[l] as usize;
                        w.packs()[first..first + n.packs[l] as usize]
                            .iter()
                            .map(|p| {
                                (
                                    p.ids,
                                    p.v.map(|c| c.map(|v| v.to_array().map(f32::to_bits))),
                                )
                            })
                            .collect::<Vec<_>>()
                    };
                    assert_eq!(packs(a, x), packs(b, y));
                    leaves += 1;
                } else if x.child[l] != EMPTY {
                    assert_eq!(x.child[l] & TWO_BLOCKS, y.child[l] & TWO_BLOCKS);
                    leaves += same_structure(a, x.child[l], b, y.child[l]);
                } else {
                    assert_eq!(y.child[l], EMPTY);
                }
            }
        }
        leaves
    }

    /// A tree large enough for many segments collapses to the very wide tree of the
    /// one-thread, depth-first collapse, and keeps its arrays' sizes when collapsed again.
    #[test]
    fn segmented_collapse_is_the_depth_first_one() {
        let scene = crate::procedural::soup(40_000, 3);
        let mesh = scene.mesh();
        let (bvh, _) =
            sahbvh_cpu::build(&mesh, &sahbvh_kernels::BuildConfig::default()).expect("build");
        fn check<const K: usize>(
            bvh: &Bvh,
            mesh: &TriangleMesh,
            others: &[(Bvh, crate::scene::Scene)],
        ) {
            let mut one = WideBvh::<K>::unsegmented();
            one.collapse(bvh, mesh);
            let mut seg = WideBvh::<K>::new();
            seg.collapse(bvh, mesh);
            assert!(one.deferred.is_empty(), "{} segments", one.deferred.len());
            assert!(seg.deferred.len() > 4, "{} segments", seg.deferred.len());
            assert_eq!(seg.node_count(), one.node_count());
            assert_eq!(seg.blocks().len(), one.blocks().len());
            assert_eq!(seg.packs().len(), one.packs().len());
            assert_eq!(seg.stack_bound, one.stack_bound);
            let leaves = same_structure(&seg, seg.root(), &one, one.root());
            assert!(leaves > 1000, "{leaves} leaf lanes");
            // Again over the kept arrays: the same tree, also where they last held a larger
            // tree (more packs than this one needs) or a smaller one (fewer, in memory that
            // holds more).
            let blocks = seg.blocks().len();
            for other in others {
                seg.collapse(&other.0, &other.1.mesh());
                assert_ne!(seg.packs().len(), one.packs().len());
                seg.collapse(bvh, mesh);
                assert_eq!(seg.blocks().len(), blocks);
                assert_eq!(seg.packs().len(), one.packs().len());
                same_structure(&seg, seg.root(), &one, one.root());
            }
        }
        let others = [60_000, 5_000].map(|n| {
            let scene = crate::procedural::soup(n, 4);
            let (bvh, _) =
                sahbvh_cpu::build(&scene.mesh(), &sahbvh_kernels::BuildConfig::default())
                    .expect("build");
            (bvh, scene)
        });
        check::<1>(&bvh, &mesh, &others);
        check::<2>(&bvh, &mesh, &others);
    }

    /// A packet is a run of rays with one origin, one `tmin` and one sign per axis, each with
    /// finite reciprocal directions; anything else ends it (or, first, makes it empty).
    #[test]
    fn packet_runs_end_where_rays_differ() {
        let o = [0.5, 0.25, -1.0];
        let camera: Vec<Ray> = (0..40)
            .map(|i| Ray::new(o, [0.1 + 0.01 * i as f32, -0.2, 1.0]))
            .collect();
        assert_eq!(packet_run(&camera), PACKET_RAYS);
        assert_eq!(packet_run(&camera[..5]), 5);
        assert_eq!(packet_run(&[]), 0);
        let with = |i: usize, r: Ray| {
            let mut v = camera.clone();
            v[i] = r;
            packet_run(&v)
        };
        assert_eq!(with(3, Ray::new(o, [-0.1, -0.2, 1.0])), 3, "a sign flips");
        assert_eq!(with(3, Ray::new(o, [-0.0, -0.2, 1.0])), 3, "negative zero");
        assert_eq!(with(0, Ray::new(o, [0.0, -0.2, 1.0])), 0, "zero component");
        assert_eq!(
            with(4, Ray::new([0.5, 0.25, -0.5], [0.1, -0.2, 1.0])),
            4,
            "origin"
        );
        let mut later = camera[6];
        later.tmin = 0.5;
        assert_eq!(with(6, later), 6, "tmin");
        let mut skip = camera[0];
        skip.tmax = f32::NAN;
        assert_eq!(with(0, skip), 0, "skip ray");
        assert_eq!(
            with(0, Ray::new([f32::INFINITY, 0.0, 0.0], [0.1, -0.2, 1.0])),
            0
        );
    }

    /// Camera rays traced in packets find the hits of the one-ray traversal, bit for bit
    /// (distance, triangle, barycentrics), from inside and outside the scene, on both widths;
    /// shadow rays from those hits are occluded in packets exactly when one by one.
    #[test]
    fn packets_find_the_hits_of_single_rays() {
        let scene = crate::procedural::soup(20_000, 11);
        let mesh = scene.mesh();
        let (bvh, _) =
            sahbvh_cpu::build(&mesh, &sahbvh_kernels::BuildConfig::default()).expect("build");
        let mut w4 = Wide4::new();
        w4.collapse(&bvh, &mesh);
        let mut w8 = Wide8::new();
        w8.collapse(&bvh, &mesh);
        let (w, h) = (64, 48);
        let mut hit = 0;
        for eye in [[0.5, 0.5, 0.5], [1.6, 1.3, -0.7], [-0.2, 0.9, 0.4]] {
            let rays: Vec<Ray> = (0..w * h)
                .map(|i| {
                    let (x, y) = ((i % w) as f32 / w as f32, (i / w) as f32 / h as f32);
                    let target = [x, y, 0.5 + 0.3 * (x - y)];
                    Ray::new(eye, std::array::from_fn(|a| target[a] - eye[a]))
                })
                .collect();
            let bits = |h: &Hit| [h.t.to_bits(), h.triangle, h.u.to_bits(), h.v.to_bits()];
            let mut packed = vec![Hit::MISS; rays.len()];
            w8.closest_hits(&rays, &mut packed);
            for (r, p) in rays.iter().zip(&packed) {
                assert_eq!(bits(p), bits(&w8.closest_hit(r)), "wide8, {r:?}");
                hit += p.is_hit() as usize;
            }
            w4.closest_hits(&rays, &mut packed);
            for (r, p) in rays.iter().zip(&packed) {
                assert_eq!(bits(p), bits(&w4.closest_hit(r)), "wide4, {r:?}");
            }
            // The packets of CPUs without AVX.
            w8.closest_hits_portable(&rays, &mut packed, &mut Vec::new());
            for (r, p) in rays.iter().zip(&packed) {
                assert_eq!(bits(p), bits(&w8.closest_hit(r)), "wide8 portable, {r:?}");
            }
            // Shadow rays from the hits towards a light (any-hit packets where there is AVX).
            let light = [0.3, 1.2, 0.6];
            let shadow: Vec<Ray> = rays
                .iter()
                .zip(&packed)
                .filter(|(_, p)| p.is_hit())
                .map(|(r, p)| {
                    let q = r.at(p.t * 0.9999);
                    Ray::segment(q, std::array::from_fn(|a| light[a] - q[a]), 0.999)
                })
                .collect();
            let mut occluded = vec![false; shadow.len()];
            w8.any_hits(&shadow, &mut occluded);
            let blocked = occluded.iter().filter(|&&o| o).count();
            assert!(
                blocked > 0 && blocked < shadow.len(),
                "{blocked} of {}",
                shadow.len()
            );
            for (r, &o) in shadow.iter().zip(&occluded) {
                assert_eq!(o, w8.any_hit(r), "wide8 shadow {r:?}");
            }
            w4.any_hits(&shadow, &mut occluded);
            for (r, &o) in shadow.iter().zip(&occluded) {
                assert_eq!(o, w4.any_hit(r), "wide4 shadow {r:?}");
            }
        }
        assert!(hit > w * h, "{hit} hits");
        // A run whose rays share everything, one with a component whose reciprocal overflows:
        // traced one by one, the same hits.
        let eye = [0.5, 0.5, -0.5];
        let mut rays: Vec<Ray> = (0..24)
            .map(|i| Ray::new(eye, [0.01 * i as f32 + 0.001, 0.02, 1.0]))
            .collect();
        rays[2].dir[0] = 1e-39;
        assert_eq!(packet_run(&rays), PACKET_RAYS);
        let mut packed = vec![Hit::MISS; rays.len()];
        w8.closest_hits(&rays, &mut packed);
        for (r, p) in rays.iter().zip(&packed) {
            let want = w8.closest_hit(r);
            assert_eq!(
                (p.t.to_bits(), p.triangle),
                (want.t.to_bits(), want.triangle)
            );
        }
    }
}
