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
