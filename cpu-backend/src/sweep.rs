//! Full-sweep SAH reference builder: at every node, the exact SAH over ALL object splits
//! (every position of every axis' centroid order), as in MacDonald & Booth 1990 and Wald 2007.
//!
//! It exists to measure what binning costs in tree quality, so it uses the same termination
//! rule as the binned builder (split until a node holds at most `leaf_size` triangles; between
//! `leaf_size` and `max_leaf`, keep a leaf where the SAH says it costs no more than the best
//! split) and the same SAH definition; only the candidate set differs. Costs are evaluated in `f64`. Subtrees
//! are built in parallel with `rayon::join`; the result does not depend on the thread count
//! (every decision is a deterministic function of the node's triangle set, ties broken by
//! axis, then position, and sorting is by (centroid, triangle number)).

use rayon::prelude::*;
use sahbvh_kernels::bvh::TreeNode;
use sahbvh_kernels::{Aabb, BuildConfig, Bvh, PrimRef, TriangleMesh};

/// Builds the full-sweep SAH tree of `mesh`, in canonical form.
pub fn build(mesh: &TriangleMesh, config: &BuildConfig) -> Result<Bvh, crate::BuildError> {
    mesh.check()?;
    config.validate()?;
    let mut refs = mesh.prim_refs();
    let mut nodes = Vec::new();
    let leaves = Leaves {
        min: config.leaf_size,
        max: config.max_leaf,
        traversal: config.k_t as f64 / config.k_i as f64,
    };
    let root = subtree(&mut refs, 0, leaves, &mut nodes);
    let prims: Vec<u32> = refs.iter().map(|r| r.triangle).collect();
    Ok(Bvh::from_tree(&nodes, root, &prims))
}

/// The leaf rule: at most `min` triangles always a leaf; up to `max` a leaf when `n * SA <=
/// traversal * SA + (the best split's cost)`, `traversal` being `K_T / K_I`.
#[derive(Clone, Copy)]
struct Leaves {
    min: u32,
    max: u32,
    traversal: f64,
}

fn centroid(r: &PrimRef, axis: usize) -> f64 {
    r.min[axis] as f64 + r.max[axis] as f64
}

fn bounds(refs: &[PrimRef]) -> Aabb {
    refs.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.aabb()))
}

/// Builds the subtree over `refs` (which start at `offset` in the whole array); appends its
/// nodes to `out` and returns the root's index in `out`.
fn subtree(refs: &mut [PrimRef], offset: u32, leaves: Leaves, out: &mut Vec<TreeNode>) -> u32 {
    let aabb = bounds(refs);
    let n = refs.len() as u32;
    let leaf = |out: &mut Vec<TreeNode>| {
        out.push(TreeNode {
            aabb,
            left: 0,
            right: 0,
            first: offset,
            count: n,
        });
        out.len() as u32 - 1
    };
    if n <= leaves.min {
        return leaf(out);
    }
    let (axis, split, cost) = best_split(refs);
    let area = aabb.surface_area_f64();
    if n <= leaves.max && n as f64 * area <= leaves.traversal * area + cost {
        return leaf(out);
    }
    refs.sort_unstable_by(|a, b| {
        centroid(a, axis)
            .total_cmp(&centroid(b, axis))
            .then(a.triangle.cmp(&b.triangle))
    });
    let (l, r) = refs.split_at_mut(split);
    // Large subtrees in parallel; each side collects its own nodes, then they are appended.
    let ((lroot, lnodes), (rroot, rnodes)) = if l.len() + r.len() > 4096 {
        rayon::join(
            || local(l, offset, leaves),
            || local(r, offset + split as u32, leaves),
        )
    } else {
        (
            local(l, offset, leaves),
            local(r, offset + split as u32, leaves),
        )
    };
    let lbase = out.len() as u32;
    append(out, lnodes);
    let rbase = out.len() as u32;
    append(out, rnodes);
    out.push(TreeNode {
        aabb,
        left: lbase + lroot,
        right: rbase + rroot,
        first: 0,
        count: 0,
    });
    out.len() as u32 - 1
}

fn local(refs: &mut [PrimRef], offset: u32, leaves: Leaves) -> (u32, Vec<TreeNode>) {
    let mut v = Vec::new();
    let root = subtree(refs, offset, leaves, &mut v);
    (root, v)
}

/// Appends a subtree's nodes, shifting its child links by where they land.
fn append(out: &mut Vec<TreeNode>, nodes: Vec<TreeNode>) {
    let base = out.len() as u32;
    out.extend(nodes.into_iter().map(|mut n| {
        if n.count == 0 {
            n.left += base;
            n.right += base;
        }
        n
    }));
}

/// The exact SAH-best object split: `(axis, number of refs going left, its cost SA(L) * N_L +
/// SA(R) * N_R)`.
fn best_split(refs: &[PrimRef]) -> (usize, usize, f64) {
    let n = refs.len();
    let candidates: Vec<(f64, usize, usize)> = (0..3)
        .into_par_iter()
        .map(|axis| {
            let mut sorted = refs.to_vec();
            sorted.sort_unstable_by(|a, b| {
                centroid(a, axis)
                    .total_cmp(&centroid(b, axis))
                    .then(a.triangle.cmp(&b.triangle))
            });
            let mut right_area = vec![0.0f64; n];
            let mut acc = Aabb::EMPTY;
            for i in (1..n).rev() {
                acc.merge(&sorted[i].aabb());
                right_area[i] = acc.surface_area_f64();
            }
            let mut left = Aabb::EMPTY;
            let mut best = (f64::INFINITY, axis, n / 2);
            for i in 1..n {
                left.merge(&sorted[i - 1].aabb());
                let cost = left.surface_area_f64() * i as f64 + right_area[i] * (n - i) as f64;
                // Equal costs go to the more balanced split: where the SAH cannot tell the
                // candidates apart (identical boxes, zero-area scenes) taking the first one
                // peels one triangle per level, a tree of depth n (quadratic time, and a
                // stack overflow in this recursion).
                if cost < best.0 || (cost == best.0 && i.abs_diff(n / 2) < best.2.abs_diff(n / 2)) {
                    best = (cost, axis, i);
                }
            }
            best
        })
        .collect();
    // Lowest cost; ties to the lower axis (the collect keeps axis order).
    let best = candidates
        .iter()
        .fold(candidates[0], |b, c| if c.0 < b.0 { *c } else { b });
    (best.1, best.2, best.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sweep_is_valid_and_not_worse_than_binned() {
        let (p, t) = crate::binned::tests::soup(3000, 11);
        let mesh = TriangleMesh::new(&p, &t);
        let cfg = BuildConfig::paper();
        let sweep = build(&mesh, &cfg).unwrap();
        sweep.validate(&mesh, cfg.max_leaf).unwrap();
        let (binned, _) = crate::binned::build(&mesh, &cfg).unwrap();
        let (s, b) = (sweep.stats(1.0, 1.0).sah, binned.stats(1.0, 1.0).sah);
        // Greedy top-down choices are not globally optimal, but on a uniform soup the exact
        // sweep is never meaningfully worse than 16 bins.
        assert!(s <= b * 1.01, "sweep {s} vs binned {b}");
    }

    #[test]
    fn cost_ties_split_in_the_middle() {
        // 1000 references to one triangle: every candidate costs the same.
        let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let t = vec![[0, 1, 2]; 1000];
        let mesh = TriangleMesh::new(&p, &t);
        let bvh = build(&mesh, &BuildConfig::paper()).unwrap();
        bvh.validate(&mesh, 4).unwrap();
        assert_eq!(bvh.stats(1.0, 1.0).depth, 8, "ceil(log2(1000 / 4))");
    }
}
