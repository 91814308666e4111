//! Hybrid builder: LBVH top levels, binned SAH below a cutoff (in the spirit of Lauterbach et
//! al. 2009's hybrid LBVH/SAH, the paper's "Lauterbach 2009" column).
//!
//! The top of the tree comes from the Morton-code radix tree of [`crate::lbvh`], which is
//! cheap but splits blindly at the middle of the Morton range; every radix-tree node of at
//! most `cutoff` triangles is instead built by the binned SAH builder ([`crate::binned`]) over
//! just its triangles. Large cutoffs approach the binned tree, small ones the LBVH.

use crate::lbvh::RadixTree;
use sahbvh_kernels::bvh::TreeNode;
use sahbvh_kernels::{BuildConfig, Bvh, TriangleMesh};
use std::sync::Mutex;

/// The cutoff the benchmark and `sahbvh tune` default to: the medium/small tier boundary
/// region of the binned builder, where binning a whole subtree at once is cheap.
pub const DEFAULT_CUTOFF: u32 = 4096;

/// Builds the hybrid tree: radix-tree nodes with more than `cutoff` triangles are kept, the
/// subtrees below them are binned SAH trees built with `config` (whose `leaf_size` also
/// bounds the leaves of the radix part).
pub fn build(
    mesh: &TriangleMesh,
    config: &BuildConfig,
    cutoff: u32,
) -> Result<Bvh, crate::BuildError> {
    mesh.check()?;
    config.validate()?;
    let radix = RadixTree::new(mesh);
    // Each binned subtree lays out its own triangle order; it is written over the subtree's
    // range of the Morton-ordered array once every subtree is built.
    let orders: Mutex<Vec<(u32, Vec<u32>)>> = Mutex::new(Vec::new());
    let failure: Mutex<Option<crate::BuildError>> = Mutex::new(None);
    let substitute = |span: crate::lbvh::Span, refs: &[sahbvh_kernels::PrimRef]| {
        if span.count > cutoff || span.count <= config.leaf_size {
            return None;
        }
        let mut global: Vec<u32> = refs.iter().map(|r| r.triangle).collect();
        // Ascending local numbering keeps every leaf's triangles sorted after mapping back.
        global.sort_unstable();
        let local_triangles: Vec<[u32; 3]> =
            global.iter().map(|&t| mesh.triangles[t as usize]).collect();
        let sub_mesh = TriangleMesh::new(mesh.positions, &local_triangles);
        let sub = match crate::binned::build(&sub_mesh, config) {
            Ok((bvh, _)) => bvh,
            Err(e) => {
                // Cannot happen for a checked mesh and config; keep the first error anyway.
                failure
                    .lock()
                    .expect("no panics while locked")
                    .get_or_insert(e);
                return None;
            }
        };
        let order = sub
            .prim_indices
            .iter()
            .map(|&l| global[l as usize])
            .collect();
        orders
            .lock()
            .expect("no panics while locked")
            .push((span.first, order));
        Some((tree_nodes(&sub), 0))
    };
    let mut nodes = Vec::new();
    let root = radix.emit(radix.root(), config.leaf_size, &mut nodes, &substitute);
    if let Some(e) = failure.into_inner().expect("no panics while locked") {
        return Err(e);
    }
    let mut prims = radix.sorted_triangles();
    for (first, order) in orders.into_inner().expect("no panics while locked") {
        prims[first as usize..first as usize + order.len()].copy_from_slice(&order);
    }
    Ok(Bvh::from_tree(&nodes, root, &prims))
}

/// A canonical tree as [`TreeNode`]s (root 0, leaf ranges into its own `prim_indices`).
fn tree_nodes(bvh: &Bvh) -> Vec<TreeNode> {
    bvh.nodes
        .iter()
        .map(|n| {
            if n.is_leaf() {
                TreeNode {
                    aabb: n.aabb(),
                    left: 0,
                    right: 0,
                    first: n.child_or_first,
                    count: n.count,
                }
            } else {
                TreeNode {
                    aabb: n.aabb(),
                    left: n.child_or_first,
                    right: n.child_or_first + 1,
                    first: 0,
                    count: 0,
                }
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn valid_at_every_cutoff() {
        let (p, t) = crate::binned::tests::soup(12_000, 21);
        let mesh = TriangleMesh::new(&p, &t);
        let cfg = BuildConfig::paper();
        for cutoff in [1, 4, 5, 300, 4096, 20_000] {
            let bvh = build(&mesh, &cfg, cutoff).unwrap();
            bvh.validate(&mesh, cfg.max_leaf)
                .unwrap_or_else(|e| panic!("cutoff {cutoff}: {e}"));
        }
    }

    #[test]
    fn ends_are_the_lbvh_and_the_binned_tree() {
        let (p, t) = crate::binned::tests::soup(5000, 2);
        let mesh = TriangleMesh::new(&p, &t);
        let cfg = BuildConfig::paper();
        // A cutoff at the leaf size never substitutes: the LBVH itself.
        assert_eq!(
            build(&mesh, &cfg, cfg.leaf_size).unwrap(),
            crate::lbvh::build(&mesh, &cfg).unwrap()
        );
        // A cutoff above the triangle count bins the whole scene: the binned tree itself (in
        // the breadth-first numbering every other builder's tree has).
        let (binned, _) = crate::binned::build(&mesh, &cfg).unwrap();
        assert_eq!(build(&mesh, &cfg, 5000).unwrap(), binned.breadth_first());
        // In between, quality lies between the two (SAH, lower is better).
        let sah = |b: &Bvh| b.stats(1.0, 1.0).sah;
        let mid = sah(&build(&mesh, &cfg, 512).unwrap());
        let lbvh = sah(&crate::lbvh::build(&mesh, &cfg).unwrap());
        assert!(
            mid < lbvh && mid > sah(&binned) * 0.98,
            "lbvh {lbvh}, hybrid {mid}, binned {}",
            sah(&binned)
        );
    }
}
