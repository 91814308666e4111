//! The peer libraries a user would pick instead of sahbvh, each behind [`crate::builders::Builder`].

pub mod bvh_rs;
pub mod embree;
pub mod obvhs;
pub mod parry;

use sahbvh_kernels::bvh::TreeNode;
use sahbvh_kernels::Aabb;

/// Builds a [`TreeNode`] list from a tree given as a recursive structure: `visit(node)` says
/// whether it is a leaf (with its box and triangles) or an inner node (with its box and
/// children). Used by peers whose trees link children by index or pointer.
pub fn collect_tree<N: Copy>(
    root: N,
    mut visit: impl FnMut(N) -> PeerNode<N>,
) -> (Vec<TreeNode>, Vec<u32>) {
    let mut nodes: Vec<TreeNode> = Vec::new();
    let mut prims: Vec<u32> = Vec::new();
    // (peer node, index of its TreeNode slot)
    let mut stack = vec![(root, 0u32)];
    nodes.push(placeholder());
    while let Some((n, slot)) = stack.pop() {
        match visit(n) {
            PeerNode::Leaf { aabb, triangles } => {
                nodes[slot as usize] = TreeNode {
                    aabb,
                    left: 0,
                    right: 0,
                    first: prims.len() as u32,
                    count: triangles.len() as u32,
                };
                prims.extend(triangles);
            }
            PeerNode::Inner { aabb, left, right } => {
                let l = nodes.len() as u32;
                nodes.push(placeholder());
                nodes.push(placeholder());
                nodes[slot as usize] = TreeNode {
                    aabb,
                    left: l,
                    right: l + 1,
                    first: 0,
                    count: 0,
                };
                stack.push((right, l + 1));
                stack.push((left, l));
            }
        }
    }
    (nodes, prims)
}

fn placeholder() -> TreeNode {
    TreeNode {
        aabb: Aabb::EMPTY,
        left: 0,
        right: 0,
        first: 0,
        count: 0,
    }
}

/// One node of a peer's tree, as [`collect_tree`] needs it.
pub enum PeerNode<N> {
    /// A leaf: its box and triangle numbers.
    Leaf {
        /// Box.
        aabb: Aabb,
        /// Triangle numbers (a triangle may appear in several leaves under spatial splits).
        triangles: Vec<u32>,
    },
    /// An inner node: its box and two children.
    Inner {
        /// Box.
        aabb: Aabb,
        /// Left child.
        left: N,
        /// Right child.
        right: N,
    },
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::builders::Builder;
    use sahbvh_kernels::Bvh;

    /// Checks a converted peer tree without spatial splits: every triangle in exactly one
    /// leaf, a full binary tree, and the root box equal to the scene's box.
    pub fn assert_exact_conversion(b: &dyn Builder) {
        let scene = crate::scenes::soup(3000);
        let built = b.build(b.prepare(&scene).as_ref());
        let bvh: Bvh = built.canonical().expect("structure exposed");
        let mut tris = bvh.prim_indices.clone();
        tris.sort_unstable();
        assert_eq!(tris, (0..3000).collect::<Vec<u32>>(), "{}", b.name());
        let leaves = bvh.nodes.iter().filter(|n| n.is_leaf()).count();
        assert_eq!(bvh.nodes.len(), 2 * leaves - 1, "{}", b.name());
        assert!(
            scene.mesh().bounds().contains(&bvh.nodes[0].aabb())
                && bvh.nodes[0].aabb().contains(&scene.mesh().bounds())
        );
        let s = bvh.stats(1.0, 1.0);
        assert!(s.sah.is_finite() && s.sah > 1.0, "{}: {}", b.name(), s.sah);
    }

    #[test]
    fn collect_tree_links_children_and_leaves() {
        // 0 = inner(1, 2), 1 = leaf [7], 2 = inner(3, 4), 3 = leaf [5, 6], 4 = leaf [8].
        let b = |x: f32| Aabb {
            min: [x; 3],
            max: [x + 1.0; 3],
        };
        let (nodes, prims) = collect_tree(0u32, |i| match i {
            0 => PeerNode::Inner {
                aabb: b(0.0).union(&b(3.0)),
                left: 1,
                right: 2,
            },
            2 => PeerNode::Inner {
                aabb: b(1.0).union(&b(3.0)),
                left: 3,
                right: 4,
            },
            1 => PeerNode::Leaf {
                aabb: b(0.0),
                triangles: vec![7],
            },
            3 => PeerNode::Leaf {
                aabb: b(1.0),
                triangles: vec![6, 5],
            },
            _ => PeerNode::Leaf {
                aabb: b(3.0),
                triangles: vec![8],
            },
        });
        let bvh = Bvh::from_tree(&nodes, 0, &prims);
        assert_eq!(bvh.nodes.len(), 5);
        assert_eq!(bvh.prim_indices, vec![7, 5, 6, 8]);
        assert_eq!(bvh.nodes[0].child_or_first, 1);
        assert!(bvh.nodes[1].is_leaf() && !bvh.nodes[2].is_leaf());
    }

    #[test]
    fn peer_trees_convert_exactly() {
        assert_exact_conversion(&obvhs::Obvhs::presets().remove(0));
        assert_exact_conversion(&obvhs::Obvhs::presets().remove(3));
        assert_exact_conversion(&bvh_rs::BvhRs);
        assert_exact_conversion(&parry::Parry(
            parry3d::partitioning::BvhBuildStrategy::Binned,
        ));
        assert_exact_conversion(&parry::Parry(parry3d::partitioning::BvhBuildStrategy::Ploc));
        for e in embree::builders()
            .iter()
            .filter(|e| e.name().ends_with("low") || e.name().ends_with("medium"))
        {
            assert_exact_conversion(e.as_ref());
        }
    }

    #[test]
    fn peer_tracers_agree_with_ours() {
        // Same rays, same hits (up to float noise): the harness feeds every tracer correctly.
        let scene = crate::scenes::soup(3000);
        let bounds = scene.mesh().bounds();
        let ours = crate::ours::Ours::Binned(sahbvh_kernels::BuildConfig::paper())
            .build_mesh(&scene.mesh());
        let ours = crate::ours::OurTracer(sahbvh::trace::CpuTracer::new(&ours, &scene.mesh()));
        let rays = crate::rays::random(&bounds, 500, 9);
        let peers: Vec<Box<dyn Builder>> = vec![
            Box::new(obvhs::Obvhs::presets().remove(3)),
            Box::new(bvh_rs::BvhRs),
            Box::new(parry::Parry(
                parry3d::partitioning::BvhBuildStrategy::Binned,
            )),
        ];
        use crate::builders::Tracer;
        for p in peers.iter().chain(
            embree::builders()
                .iter()
                .filter(|e| e.name().starts_with("embree scene")),
        ) {
            let input = p.prepare(&scene);
            let built = p.build(input.as_ref());
            let t = built.tracer(&scene).expect("traces");
            let mut disagree = 0;
            for r in &rays {
                match (ours.closest(r), t.closest(r)) {
                    (Some(a), Some(b)) if (a - b).abs() <= 1e-3 * a.max(1.0) => {}
                    (None, None) => {}
                    _ => disagree += 1,
                }
                let shadow = crate::rays::Ray { tmax: 0.05, ..*r };
                if ours.occluded(&shadow) != t.occluded(&shadow) {
                    disagree += 1;
                }
            }
            // Edge-on hits may differ between triangle tests; the harness itself must not.
            assert!(
                disagree <= 5,
                "{}: {disagree} of 1000 queries disagree",
                p.name()
            );
        }
    }
}
