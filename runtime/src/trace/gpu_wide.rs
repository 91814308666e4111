//! The wide tree of the GPU tracer, and its host reference.
//!
//! The GPU tracer traverses a 4- or 8-wide tree that the collapse kernels
//! (`kernel-src/templates/trace_collapse.wgsl.tera`) derive on the GPU from the binary tree the
//! builder left there, with no round trip through the host. Its nodes are [`GpuNode`]s, one per
//! child box (a *lane*):
//!
//! - lane 0 is the root's box (the root itself, when it is a leaf);
//! - a leaf lane (`count > 0`) is a leaf of the binary tree as it is: its triangles are
//!   `prim_indices[child_or_first .. + count]`, so the binary tree's prim indices, positions
//!   and indices buffers serve both layouts;
//! - an inner lane (`count == 0`) points at its wide node, a run of 2 to `width` lanes:
//!   `child_or_first = first_lane << 3 | (lanes - 1)`.
//!
//! A wide node holds the lanes the CPU collapse ([`super::wide`]) chooses when it keeps every
//! binary leaf as a lane (the same rule, [`super::wide::open_lanes`]; the CPU's own tree also
//! turns subtrees of up to two triangle packs into leaf lanes); the GPU's lanes
//! are stored plainly, one node after the other, in the order of the binary nodes they collapse
//! (which makes the layout depend only on the tree, and be identical on every run). There is at
//! most one lane per binary node, so the wide tree fits a buffer of the binary tree's size.
//!
//! [`wide_lanes`] computes the same lanes on the host: the tests compare the GPU's with it bit
//! for bit.

use super::wide::open_lanes;
use super::TraceBvh;
use sahbvh_codegen::trace::{MAX_WIDE_WIDTH, WIDE_LANE_BITS};
use sahbvh_kernels::{Bvh, GpuNode};

/// Lanes per wide node of `layout` on the GPU (`None` for the binary tree).
pub fn gpu_width(layout: TraceBvh) -> Option<u32> {
    match layout {
        TraceBvh::Binary => None,
        TraceBvh::Wide4 => Some(4),
        TraceBvh::Wide8 => Some(8),
    }
}

/// The longest root-to-leaf path of `nodes` in edges, found from the child indices alone (any
/// numbering); an error for child indices out of range or a node reached twice.
pub fn structural_depth(nodes: &[GpuNode]) -> Result<u32, String> {
    if nodes.is_empty() {
        return Ok(0);
    }
    let mut seen = vec![false; nodes.len()];
    let mut stack = vec![(0u32, 0u32)];
    seen[0] = true;
    let mut max = 0;
    while let Some((b, depth)) = stack.pop() {
        let n = &nodes[b as usize];
        if n.is_leaf() {
            max = max.max(depth);
            continue;
        }
        let l = n.child_or_first as usize;
        if l.checked_add(1).is_none_or(|r| r >= nodes.len()) {
            return Err(format!(
                "node {b}: children {l} and {} outside the {} nodes",
                l.wrapping_add(1),
                nodes.len()
            ));
        }
        for c in [l, l + 1] {
            if std::mem::replace(&mut seen[c], true) {
                return Err(format!("node {c} is reached twice: not a tree"));
            }
            stack.push((c as u32, depth + 1));
        }
    }
    Ok(max)
}

/// The wide tree of the GPU tracer for `bvh` with at most `width` lanes per node (2..=8), as
/// the collapse kernels write it: the host reference of the GPU collapse. An error for a
/// malformed tree or one with `2^29` lanes or more.
pub fn wide_lanes(bvh: &Bvh, width: u32) -> Result<Vec<GpuNode>, String> {
    if !(2..=MAX_WIDE_WIDTH).contains(&width) {
        return Err(format!("wide width {width} outside 2..={MAX_WIDE_WIDTH}"));
    }
    let nodes = &bvh.nodes;
    // Checks the child indices, so that the walk below cannot index out of range.
    structural_depth(nodes)?;
    if nodes.is_empty() {
        return Ok(Vec::new());
    }
    let mut counts = vec![0u32; nodes.len()];
    let mut work = Vec::new();
    if !nodes[0].is_leaf() {
        work.push(0u32);
    }
    while let Some(b) = work.pop() {
        let (lanes, len) = open_lanes(nodes, b, width as usize);
        counts[b as usize] = len as u32;
        work.extend(
            lanes[..len]
                .iter()
                .filter(|&&c| !nodes[c as usize].is_leaf()),
        );
    }
    let mut start = vec![0u32; nodes.len()];
    let mut total = 1u64;
    for (s, &c) in start.iter_mut().zip(&counts) {
        *s = total as u32;
        total += u64::from(c);
        if total >= 1 << (32 - WIDE_LANE_BITS) {
            return Err(format!(
                "the wide tree needs {total} lanes or more, above the GPU layout's {}",
                1u64 << (32 - WIDE_LANE_BITS)
            ));
        }
    }
    let lane_of = |c: u32| {
        let mut n = nodes[c as usize];
        if !n.is_leaf() {
            n.child_or_first = start[c as usize] << WIDE_LANE_BITS | (counts[c as usize] - 1);
        }
        n
    };
    let mut out = vec![bytemuck::Zeroable::zeroed(); total as usize];
    out[0] = lane_of(0);
    for b in 0..nodes.len() as u32 {
        if counts[b as usize] == 0 {
            continue;
        }
        let (lanes, len) = open_lanes(nodes, b, width as usize);
        let base = start[b as usize] as usize;
        for (j, &c) in lanes[..len].iter().enumerate() {
            out[base + j] = lane_of(c);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trace::ray::Hit;
    use crate::trace::wide::{Wide4, Wide8, WideBvh};
    use sahbvh_kernels::TriangleMesh;

    fn soup(n: u32) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let mut rng = sahbvh_kernels::rng::SeededRng::new(7);
        let positions: Vec<[f32; 3]> = (0..3 * n)
            .map(|_| [rng.unit_f32() * 10.0, rng.unit_f32() * 4.0, rng.unit_f32()])
            .collect();
        let triangles = (0..n).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect();
        (positions, triangles)
    }

    /// The lanes under GPU lane `lane` match the lanes of the CPU wide node that the child word
    /// `w` names, box for box and triangle for triangle.
    fn same_tree<const K: usize>(
        gpu: &[GpuNode],
        bvh: &Bvh,
        cpu: &WideBvh<K>,
        lane: &GpuNode,
        w: u32,
    ) -> usize {
        let first = (lane.child_or_first >> WIDE_LANE_BITS) as usize;
        let len = (lane.child_or_first & 7) as usize + 1;
        let node = cpu.node(w).expect("an inner lane's word names a node");
        // As many blocks as the lanes need, no more.
        assert_eq!(node.len(), len.div_ceil(4), "blocks of CPU node {w}");
        let mut checked = 0;
        for i in 0..4 * node.len() {
            let (k, l) = (i / 4, i % 4);
            if i >= len {
                assert_eq!(node[k].child[l], u32::MAX, "CPU node {w} has more lanes");
                continue;
            }
            let g = &gpu[first + i];
            let (lo, hi) = node[k].lane_box(l);
            let cpu_box: [u32; 6] =
                std::array::from_fn(|a| if a < 3 { lo[a] } else { hi[a - 3] }.to_bits());
            let gpu_box: [u32; 6] =
                std::array::from_fn(|a| if a < 3 { g.min[a] } else { g.max[a - 3] }.to_bits());
            assert_eq!(gpu_box, cpu_box, "lane {i} of CPU node {w}");
            if g.count > 0 {
                let packs = node[k].packs[l] as usize;
                assert!(packs > 0, "lane {i} of CPU node {w} is not a leaf");
                let first_pack = node[k].child[l] as usize;
                let cpu_ids: Vec<u32> = cpu.packs()[first_pack..first_pack + packs]
                    .iter()
                    .flat_map(|p| p.ids)
                    .filter(|&t| t != Hit::NO_TRIANGLE)
                    .collect();
                let s = g.child_or_first as usize;
                assert_eq!(cpu_ids, bvh.prim_indices[s..s + g.count as usize]);
                checked += 1;
            } else {
                assert_eq!(node[k].packs[l], 0, "lane {i} of CPU node {w} is a leaf");
                checked += same_tree(gpu, bvh, cpu, g, node[k].child[l]);
            }
        }
        checked
    }

    /// The GPU layout's reference has the very wide nodes of the CPU collapse, and every binary
    /// leaf exactly once.
    #[test]
    fn reference_lanes_are_the_cpu_collapse() {
        let (positions, triangles) = soup(700);
        let mesh = TriangleMesh::new(&positions, &triangles);
        for leaf_size in [1, 4, 8] {
            let config = sahbvh_kernels::BuildConfig::paper().with_leaf_size(leaf_size);
            let (bvh, _) = sahbvh_cpu::build(&mesh, &config).expect("build");
            let leaves = bvh.nodes.iter().filter(|n| n.is_leaf()).count();
            let lanes4 = wide_lanes(&bvh, 4).unwrap();
            let lanes8 = wide_lanes(&bvh, 8).unwrap();
            assert!(lanes4.len() <= bvh.nodes.len() && lanes8.len() < lanes4.len());
            let mut w4 = Wide4::unmerged();
            w4.collapse(&bvh, &mesh);
            let mut w8 = Wide8::unmerged();
            w8.collapse(&bvh, &mesh);
            assert_eq!(same_tree(&lanes4, &bvh, &w4, &lanes4[0], w4.root()), leaves);
            assert_eq!(same_tree(&lanes8, &bvh, &w8, &lanes8[0], w8.root()), leaves);
        }
    }

    /// Renumbering the binary nodes (children stay sibling pairs) changes where the wide nodes
    /// go, never which lanes they hold.
    #[test]
    fn lanes_depend_on_structure_only() {
        let (positions, triangles) = soup(300);
        let mesh = TriangleMesh::new(&positions, &triangles);
        let (bvh, _) =
            sahbvh_cpu::build(&mesh, &sahbvh_kernels::BuildConfig::paper()).expect("build");
        // Reverse the order of the sibling pairs: pair k (nodes 2k + 1, 2k + 2) moves to the
        // other end, so children come before their parents.
        let pairs = (bvh.nodes.len() - 1) / 2;
        let moved = |i: u32| -> u32 {
            if i == 0 {
                return 0;
            }
            let (k, side) = ((i - 1) / 2, (i - 1) % 2);
            2 * (pairs as u32 - 1 - k) + 1 + side
        };
        let mut nodes = bvh.nodes.clone();
        for (i, n) in bvh.nodes.iter().enumerate() {
            let mut m = *n;
            if !m.is_leaf() {
                m.child_or_first = moved(m.child_or_first);
            }
            nodes[moved(i as u32) as usize] = m;
        }
        let renumbered = Bvh {
            nodes,
            prim_indices: bvh.prim_indices.clone(),
        };
        assert_eq!(
            structural_depth(&renumbered.nodes),
            structural_depth(&bvh.nodes)
        );
        let a = wide_lanes(&bvh, 8).unwrap();
        let b = wide_lanes(&renumbered, 8).unwrap();
        assert_eq!(a.len(), b.len());
        let mut w8 = Wide8::unmerged();
        w8.collapse(&bvh, &mesh);
        let leaves = bvh.nodes.iter().filter(|n| n.is_leaf()).count();
        assert_eq!(same_tree(&b, &renumbered, &w8, &b[0], w8.root()), leaves);
    }

    #[test]
    fn malformed_trees_are_refused() {
        let leaf = GpuNode {
            min: [0.0; 3],
            child_or_first: 0,
            max: [1.0; 3],
            count: 1,
        };
        let inner = |c| GpuNode {
            count: 0,
            child_or_first: c,
            ..leaf
        };
        let out_of_range = Bvh {
            nodes: vec![inner(1), leaf],
            prim_indices: vec![0],
        };
        assert!(wide_lanes(&out_of_range, 8).is_err());
        let cycle = Bvh {
            nodes: vec![inner(1), inner(1), leaf],
            prim_indices: vec![0],
        };
        assert!(wide_lanes(&cycle, 8).is_err());
        assert!(wide_lanes(&out_of_range, 9).is_err());
        // A root leaf is lane 0 alone.
        let single = Bvh {
            nodes: vec![leaf],
            prim_indices: vec![0],
        };
        assert_eq!(wide_lanes(&single, 4).unwrap(), vec![leaf]);
    }
}
