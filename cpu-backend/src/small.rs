//! The small subtrees: every node of fewer than `small_below` triangles (and more than a leaf's)
//! is built to its leaves by one job, breadth-first, on a private copy of its references that
//! stays in cache; then the blocks are placed after the levels' nodes. Mirrors the kernels
//! `small` (one work group per subtree), `small_offsets` and `small_place`; the block layout is
//! that of [`sahbvh_kernels::SmallSubtree`].

use crate::bin::{bin_refs, bin_refs_windowed, Stream, WindowedAxis};
use crate::binner::Binner;
use crate::partition::{partition_into, SideBounds, SideTest};
use crate::split_simd;
use rayon::prelude::*;
use sahbvh_kernels::rules::{sah_leaf, traversal_weight, SplitSearch};
use sahbvh_kernels::{Bin, BuildConfig, GpuNode, NoProgress, NodeRecord, PrimRef, SmallSubtree};
use std::collections::VecDeque;

/// A small subtree kept for the final phase: its root and the depth of that root in the tree
/// (for error reports).
#[derive(Clone, Copy, Debug)]
pub(crate) struct KeptRoot {
    pub subtree: SmallSubtree,
    pub depth: u32,
}

/// One subtree's output: its block (child indices relative to the block, leaves' `first`
/// absolute; empty when the root itself stays a leaf) and its leaves' triangle numbers over
/// the root's reference range.
struct Built {
    block: Vec<GpuNode>,
    prims: Vec<u32>,
}

/// Per-job scratch: two buffers for the subtree's references (a node's references are in one,
/// at the node's place, and partitioned into the other at the same place, where its children
/// find them: no copy to partition from; the root's are read where the levels left them), the
/// bins (a refined node's previous and current round).
#[derive(Default)]
struct Scratch {
    refs: [Vec<PrimRef>; 2],
    bins: Vec<Bin>,
    round_bins: Vec<Bin>,
}

/// The split search of a node of at least `refine_from` references (`refs`, record `r`): round
/// 0 over its whole centroid extent, then up to `config.refine` refinement rounds, each binning
/// only the references inside the windows and taking the rest from the round before, as a level
/// does ([`bin_refs_windowed`]).
fn refined_search(
    refs: &[PrimRef],
    r: &NodeRecord,
    config: &BuildConfig,
    [round_bins, next_bins]: [&mut Vec<Bin>; 2],
) -> SplitSearch {
    let bins = config.bins;
    let stride = 3 * bins as usize;
    let cb = r.centroid_bounds();
    let tri_bounds = r.tri_bounds();
    let mut search = SplitSearch::new(bins, true).within(config.refine_within);
    let mut binner = Binner::whole(&cb, bins);
    round_bins.clear();
    round_bins.resize(stride, Bin::EMPTY);
    bin_refs(&binner, Stream::cached(refs), round_bins);
    search.add_round_by(round_bins, &tri_bounds, r.count, split_simd::best_on_axis);
    for _ in 0..config.refine {
        let windows = search.windows();
        if windows.iter().all(Option::is_none) {
            break;
        }
        let next = Binner::windowed(&cb, &windows, bins);
        let axes = WindowedAxis::of_search(&binner, &search, bins);
        next_bins.clear();
        next_bins.resize(stride, Bin::EMPTY);
        bin_refs_windowed(&next, &axes, round_bins, Stream::cached(refs), next_bins);
        search.add_round_by(next_bins, &tri_bounds, r.count, split_simd::best_on_axis);
        std::mem::swap(round_bins, next_bins);
        binner = next;
    }
    search
}

/// The box of a side as the node stores it (the bounds' floats: keys round-trip to them).
fn node_of(side: &SideBounds, child_or_first: u32, count: u32) -> GpuNode {
    let (lo, hi) = (side.tri_min.to_array(), side.tri_max.to_array());
    GpuNode {
        min: [lo[0], lo[1], lo[2]],
        child_or_first,
        max: [hi[0], hi[1], hi[2]],
        count,
    }
}

/// The triangle numbers of `refs`, sorted, into `out`: a leaf's `prim_indices`.
fn write_leaf(out: &mut [u32], refs: &[PrimRef]) {
    for (p, q) in out.iter_mut().zip(refs) {
        *p = q.triangle;
    }
    out.sort_unstable();
}

/// Builds the subtree of `root` (index `index` among the kept roots) from `refs`, the buffer
/// holding its references: each node binned over its whole centroid extent (and, from
/// `refine_from` references, over the refinement rounds' windows: [`refined_search`]) and split
/// exactly as a level would split it (a node of fewer than
/// [`split_simd::SEARCH_OF_REFS_BELOW`] references and no rounds is searched from its
/// references, which gives the same decision) unless [`sahbvh_kernels::rules::sah_leaf`] keeps
/// it a leaf, nodes numbered breadth-first in the block.
fn build_subtree(
    kept: &KeptRoot,
    index: u32,
    refs: &[PrimRef],
    config: &BuildConfig,
    scratch: &mut Scratch,
) -> Result<Built, NoProgress> {
    let root = kept.subtree.record;
    let root_refs = &refs[root.start as usize..(root.start + root.count) as usize];
    // Every place a node reads was written by its parent's partition (the root's by the
    // levels), so what the buffers hold before does not matter: they are only grown.
    for buffer in &mut scratch.refs {
        if buffer.len() < root_refs.len() {
            buffer.resize(root_refs.len(), bytemuck::Zeroable::zeroed());
        }
    }
    let stride = 3 * config.bins as usize;
    let weight = traversal_weight(config.k_t, config.k_i);
    let mut block: Vec<GpuNode> = Vec::with_capacity(2 * root.count as usize);
    let mut prims = vec![0u32; root.count as usize];
    // Pending inner nodes in block order: the record, the block position (None: the root), the
    // depth and the buffer holding the node's references (None: the levels' buffer, for the
    // root).
    let mut queue: VecDeque<(NodeRecord, Option<usize>, u32, Option<usize>)> = VecDeque::new();
    queue.push_back((root, None, kept.depth, None));
    while let Some((r, position, depth, buffer)) = queue.pop_front() {
        let local = (r.start - root.start) as usize;
        let n = r.count as usize;
        let [a, b] = &mut scratch.refs;
        let (from, to): (&[PrimRef], _) = match buffer {
            None => (root_refs, b),
            Some(0) => (a, b),
            Some(_) => (b, a),
        };
        let to_buffer = if buffer == Some(1) { 0 } else { 1 };
        let node_refs = &from[local..local + n];
        let tri_bounds = r.tri_bounds();
        let search = if config.refine > 0 && r.count >= config.refine_from {
            let bins = [&mut scratch.bins, &mut scratch.round_bins];
            refined_search(node_refs, &r, config, bins)
        } else if n < split_simd::SEARCH_OF_REFS_BELOW {
            let binner = Binner::whole(&r.centroid_bounds(), config.bins);
            split_simd::search_of_refs(node_refs, &binner, &tri_bounds, config.bins)
        } else {
            let binner = Binner::whole(&r.centroid_bounds(), config.bins);
            scratch.bins.clear();
            scratch.bins.resize(stride, Bin::EMPTY);
            bin_refs(&binner, Stream::cached(node_refs), &mut scratch.bins);
            split_simd::search_of_bins(&scratch.bins, &tri_bounds)
        };
        let d = split_simd::decide(&search, &r, node_refs);
        if sah_leaf(r.count, config.max_leaf, &tri_bounds, &d, weight) {
            if let Some(p) = position {
                block[p].child_or_first = r.start;
                block[p].count = r.count;
            }
            write_leaf(&mut prims[local..local + n], node_refs);
            continue;
        }
        let children_refs = &mut to[local..local + n];
        let n_left = partition_into(
            Stream::cached(node_refs),
            children_refs,
            SideTest::of(&r, &d),
        );
        if n_left == 0 || n_left == n {
            return Err(NoProgress {
                level: depth,
                task: index,
                count: r.count,
                left: n_left as u32,
                right: (n - n_left) as u32,
            });
        }
        let (left, right) = children_refs.split_at(n_left);
        let sides = [SideBounds::of(left), SideBounds::of(right)];
        let first_child = block.len();
        if let Some(p) = position {
            block[p].child_or_first = first_child as u32;
        }
        let kids = [(0, n_left), (n_left, n - n_left)];
        for (side, &(offset, count)) in kids.iter().enumerate() {
            let start = r.start + (offset) as u32;
            if count as u32 <= config.leaf_size {
                block.push(node_of(&sides[side], start, count as u32));
                let at = local + offset;
                write_leaf(
                    &mut prims[at..at + count],
                    &children_refs[offset..offset + count],
                );
            } else {
                block.push(node_of(&sides[side], 0, 0));
                let record = sides[side].record(0, start, count as u32);
                queue.push_back((record, Some(first_child + side), depth + 1, Some(to_buffer)));
            }
        }
    }
    Ok(Built { block, prims })
}

/// Builds every kept subtree (in parallel, one job each) from `refs` (the two reference
/// buffers), then places the blocks after the `top_nodes` nodes of the levels in the order the
/// roots were kept, writing each root's node and every leaf's triangle numbers. Returns the
/// node count of the whole tree.
pub(crate) fn build_small_subtrees(
    kept: &[KeptRoot],
    refs: &[Vec<PrimRef>; 2],
    config: &BuildConfig,
    top_nodes: u32,
    nodes: &mut Vec<GpuNode>,
    prim_indices: &mut [u32],
) -> Result<u32, NoProgress> {
    let built: Vec<Built> = kept
        .par_iter()
        .enumerate()
        .map_init(Scratch::default, |scratch, (i, k)| {
            let buffer = &refs[k.subtree.refs_buffer as usize];
            build_subtree(k, i as u32, buffer, config, scratch)
        })
        .collect::<Result<_, _>>()?;
    // small_offsets: each block's base, after the levels' nodes.
    let mut bases = Vec::with_capacity(built.len());
    let mut total = top_nodes;
    for b in &built {
        bases.push(total);
        total += b.block.len() as u32;
    }
    debug_assert_eq!(nodes.len(), top_nodes as usize);
    nodes.resize(total as usize, bytemuck::Zeroable::zeroed());
    // small_place: the roots' nodes, then the blocks (ascending, so split off in turn).
    for ((k, &base), built) in kept.iter().zip(&bases).zip(&built) {
        let r = &k.subtree.record;
        let b = r.tri_bounds();
        // An empty block: the root stays a leaf (sah_leaf).
        let (child_or_first, count) = if built.block.is_empty() {
            (r.start, r.count)
        } else {
            (base, 0)
        };
        nodes[r.node as usize] = GpuNode {
            min: b.min,
            child_or_first,
            max: b.max,
            count,
        };
    }
    let mut rest = &mut nodes[top_nodes as usize..];
    let mut windows = Vec::with_capacity(built.len());
    for b in &built {
        let (mine, tail) = std::mem::take(&mut rest).split_at_mut(b.block.len());
        windows.push(mine);
        rest = tail;
    }
    windows
        .into_par_iter()
        .zip(built.par_iter().zip(&bases))
        .for_each(|(out, (b, &base))| {
            for (o, n) in out.iter_mut().zip(&b.block) {
                *o = *n;
                if n.count == 0 {
                    o.child_or_first += base;
                }
            }
        });
    // The leaves' triangle numbers, root ranges being disjoint (in start order).
    let mut order: Vec<usize> = (0..kept.len()).collect();
    order.sort_unstable_by_key(|&i| kept[i].subtree.record.start);
    let mut rest = prim_indices;
    let mut at = 0u32;
    let mut jobs = Vec::with_capacity(order.len());
    for i in order {
        let r = &kept[i].subtree.record;
        let (_, tail) = std::mem::take(&mut rest).split_at_mut((r.start - at) as usize);
        let (mine, tail) = tail.split_at_mut(r.count as usize);
        rest = tail;
        at = r.start + r.count;
        jobs.push((mine, &built[i].prims));
    }
    jobs.into_par_iter()
        .for_each(|(out, prims)| out.copy_from_slice(prims));
    Ok(total)
}
