//! The built tree, in the canonical form both backends emit, and its checks and statistics.

use crate::layout::{Aabb, GpuNode};
use crate::mesh::TriangleMesh;
use serde::Serialize;

/// A BVH in canonical form.
///
/// - `nodes[0]` is the root; nodes are numbered level by level, left child before right.
/// - An inner node's children are `child_or_first` and `child_or_first + 1`.
/// - A leaf covers `prim_indices[first .. first + count]`, sorted ascending.
/// - `prim_indices` holds triangle numbers (the order of faces in the input).
#[derive(Clone, Debug, PartialEq)]
pub struct Bvh {
    /// The nodes, 32 bytes each (see [`GpuNode`]).
    pub nodes: Vec<GpuNode>,
    /// Triangle numbers, leaf by leaf.
    pub prim_indices: Vec<u32>,
}

/// Size and quality figures of a tree.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TreeStats {
    /// Triangles referenced.
    pub triangles: u32,
    /// All nodes.
    pub nodes: u32,
    /// Leaf nodes.
    pub leaves: u32,
    /// Levels below the root of the deepest leaf (a single-leaf tree has depth 0).
    pub depth: u32,
    /// SAH cost with the given K_T, K_I, normalised by the root's surface area.
    pub sah: f64,
    /// Largest leaf.
    pub max_leaf_size: u32,
}

/// A broken invariant, with the node it was found at.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid tree at node {node}: {what}")]
pub struct InvalidTree {
    /// Node index.
    pub node: u32,
    /// What is wrong.
    pub what: String,
}

impl Bvh {
    /// Statistics; `k_t` and `k_i` weigh inner and leaf nodes in the SAH cost.
    ///
    /// SAH = (K_T * sum over inner nodes of SA(n) + K_I * sum over leaves of SA(n) * count(n))
    /// / SA(root), in `f64` so that huge boxes do not overflow. When the root's area is zero
    /// (all triangles on one point) every node counts with area ratio 1.
    pub fn stats(&self, k_t: f64, k_i: f64) -> TreeStats {
        let root_area = self.nodes[0].aabb().surface_area_f64();
        let ratio = |n: &GpuNode| {
            if root_area > 0.0 {
                n.aabb().surface_area_f64() / root_area
            } else {
                1.0
            }
        };
        let mut depth = vec![0u32; self.nodes.len()];
        let (mut sah, mut leaves, mut max_depth, mut max_leaf) = (0.0, 0, 0, 0);
        for (i, n) in self.nodes.iter().enumerate() {
            if n.is_leaf() {
                leaves += 1;
                max_leaf = max_leaf.max(n.count);
                max_depth = max_depth.max(depth[i]);
                sah += k_i * ratio(n) * n.count as f64;
            } else {
                sah += k_t * ratio(n);
                let l = n.child_or_first as usize;
                if l + 1 < depth.len() {
                    depth[l] = depth[i] + 1;
                    depth[l + 1] = depth[i] + 1;
                }
            }
        }
        TreeStats {
            triangles: self.prim_indices.len() as u32,
            nodes: self.nodes.len() as u32,
            leaves,
            depth: max_depth,
            sah,
            max_leaf_size: max_leaf,
        }
    }

    /// Checks every invariant of a tree against the mesh it was built from:
    /// each triangle in exactly one leaf; leaf ranges tile `prim_indices` and are sorted; every
    /// node but the root the child of exactly one node numbered before it, children in adjacent
    /// pairs (the order itself is [`Bvh::in_canonical_order`]'s to check); leaf
    /// boxes equal the union of their triangles' boxes and inner boxes the union of their
    /// children's (bounds are exact min/max, so equality, not mere containment); no leaf above
    /// `max_leaf_size`.
    pub fn validate(&self, mesh: &TriangleMesh, max_leaf_size: u32) -> Result<(), InvalidTree> {
        let n = mesh.triangle_count();
        let err = |node: usize, what: String| {
            Err(InvalidTree {
                node: node as u32,
                what,
            })
        };
        if self.nodes.is_empty() {
            return err(0, "no nodes".into());
        }
        if self.prim_indices.len() != n as usize {
            return err(
                0,
                format!(
                    "{} prim indices for {} triangles",
                    self.prim_indices.len(),
                    n
                ),
            );
        }
        let mut seen = vec![false; n as usize];
        for &t in &self.prim_indices {
            if t >= n || std::mem::replace(&mut seen[t as usize], true) {
                return err(0, format!("triangle {t} out of range or referenced twice"));
            }
        }
        // Every node but the root is the child of exactly one node numbered before it.
        let mut parent_of = vec![u32::MAX; self.nodes.len()];
        let mut next_first = 0u32;
        let mut children = 0usize;
        for (i, node) in self.nodes.iter().enumerate() {
            if i > 0 && parent_of[i] == u32::MAX {
                return err(
                    i,
                    "not a child of any node numbered before it (unreachable or out of order)"
                        .into(),
                );
            }
            if node.is_leaf() {
                if node.count > max_leaf_size {
                    return err(
                        i,
                        format!("leaf of {} triangles > {max_leaf_size}", node.count),
                    );
                }
                // Leaves appear in BFS order, but their ranges need not: a leaf at a shallow
                // level may cover references after a deeper leaf's. Check ranges separately.
                let (f, c) = (node.child_or_first as usize, node.count as usize);
                if f + c > self.prim_indices.len() {
                    return err(i, format!("leaf range {f}+{c} out of bounds"));
                }
                let tris = &self.prim_indices[f..f + c];
                if tris.windows(2).any(|w| w[0] >= w[1]) {
                    return err(i, format!("leaf triangles not sorted: {tris:?}"));
                }
                let mut b = Aabb::EMPTY;
                for &t in tris {
                    b.merge(&mesh.triangle_aabb(t));
                }
                if b != node.aabb() {
                    return err(
                        i,
                        format!(
                            "leaf box {:?} != union of its triangles {:?}",
                            node.aabb(),
                            b
                        ),
                    );
                }
                next_first += node.count;
            } else {
                let l = node.child_or_first as usize;
                if l <= i || l + 1 >= self.nodes.len() {
                    return err(
                        i,
                        format!(
                            "children {l} and {} not after the node and within the {} nodes",
                            l + 1,
                            self.nodes.len()
                        ),
                    );
                }
                for c in [l, l + 1] {
                    if parent_of[c] != u32::MAX {
                        return err(
                            i,
                            format!("child {c} is already a child of node {}", parent_of[c]),
                        );
                    }
                    parent_of[c] = i as u32;
                }
                children += 2;
                let u = self.nodes[l].aabb().union(&self.nodes[l + 1].aabb());
                if u != node.aabb() {
                    return err(
                        i,
                        format!("box {:?} != union of children {:?}", node.aabb(), u),
                    );
                }
            }
        }
        if children + 1 != self.nodes.len() {
            return err(
                0,
                format!("{} nodes but {children} children", self.nodes.len()),
            );
        }
        if next_first != n {
            return err(0, format!("leaves cover {next_first} of {n} triangles"));
        }
        // Ranges tile [0, n): sort leaves by first and check contiguity.
        let mut ranges: Vec<(u32, u32, usize)> = self
            .nodes
            .iter()
            .enumerate()
            .filter(|(_, x)| x.is_leaf())
            .map(|(i, x)| (x.child_or_first, x.count, i))
            .collect();
        ranges.sort_unstable();
        let mut at = 0;
        for (f, c, i) in ranges {
            if f != at {
                return err(i, format!("leaf range starts at {f}, expected {at}"));
            }
            at += c;
        }
        Ok(())
    }

    /// A 64-bit FNV-1a hash of the canonical node array and `prim_indices`, as 16 hex digits.
    /// Equal trees have equal hashes on every machine.
    pub fn digest(&self) -> String {
        let mut h = fnv::FnvHasher::default();
        use std::hash::Hasher;
        h.write(bytemuck::cast_slice(&self.nodes));
        h.write(bytemuck::cast_slice(&self.prim_indices));
        format!("{:016x}", h.finish())
    }

    /// Triangles under each node.
    fn subtree_counts(&self) -> Vec<u32> {
        let mut counts = vec![0u32; self.nodes.len()];
        // Children are numbered after their parents: a reverse sweep sees them first.
        for i in (0..self.nodes.len()).rev() {
            let n = &self.nodes[i];
            counts[i] = if n.is_leaf() {
                n.count
            } else {
                let l = n.child_or_first as usize;
                counts.get(l).copied().unwrap_or(0) + counts.get(l + 1).copied().unwrap_or(0)
            };
        }
        counts
    }

    /// The same tree in the binned builder's canonical numbering for small subtrees below
    /// `small_below` triangles and leaves of at most `leaf_size` (see
    /// [`crate::plan`]): the nodes split level by level (at least `small_below` triangles) and
    /// their children breadth-first, then each small subtree as one breadth-first block, blocks
    /// in the order of their roots. Needs a valid tree ([`Bvh::validate`]).
    pub fn canonical(&self, small_below: u32, leaf_size: u32) -> Bvh {
        let counts = self.subtree_counts();
        let inner = |i: u32| !self.nodes[i as usize].is_leaf();
        let children = |i: u32| {
            let l = self.nodes[i as usize].child_or_first;
            [l, l + 1]
        };
        // Old indices in canonical order.
        let mut order = vec![0u32];
        let mut small_roots = Vec::new();
        let mut at = 0;
        while at < order.len() {
            let i = order[at];
            if inner(i) && counts[i as usize] >= small_below {
                order.extend(children(i));
            } else if inner(i) && counts[i as usize] > leaf_size {
                small_roots.push(i);
            } else if inner(i) {
                // A node of at most leaf_size triangles that was split anyway: not canonical,
                // but still a tree; number it with the top.
                order.extend(children(i));
            }
            at += 1;
        }
        for root in small_roots {
            let mut queue = vec![root];
            let mut q = 0;
            while q < queue.len() {
                let i = queue[q];
                if inner(i) {
                    queue.extend(children(i));
                    order.extend(children(i));
                }
                q += 1;
            }
        }
        let mut new_of = vec![0u32; self.nodes.len()];
        for (new, &old) in order.iter().enumerate() {
            new_of[old as usize] = new as u32;
        }
        let nodes = order
            .iter()
            .map(|&old| {
                let mut n = self.nodes[old as usize];
                if !n.is_leaf() {
                    n.child_or_first = new_of[n.child_or_first as usize];
                }
                n
            })
            .collect();
        Bvh {
            nodes,
            prim_indices: self.prim_indices.clone(),
        }
    }

    /// Whether the tree is numbered in the binned builder's canonical order for `small_below`
    /// and `leaf_size` ([`Bvh::canonical`]).
    pub fn in_canonical_order(&self, small_below: u32, leaf_size: u32) -> bool {
        self.canonical(small_below, leaf_size).nodes == self.nodes
    }

    /// The same tree numbered breadth-first over the whole tree (left before right, leaf
    /// ranges left to right): a numbering-independent form, so that two builds can be compared
    /// as trees (same nodes, boxes and leaves) whatever order their nodes were written in.
    pub fn breadth_first(&self) -> Bvh {
        let nodes: Vec<TreeNode> = self
            .nodes
            .iter()
            .map(|n| TreeNode {
                aabb: Aabb {
                    min: n.min,
                    max: n.max,
                },
                left: n.child_or_first,
                right: n.child_or_first + 1,
                first: n.child_or_first,
                count: n.count,
            })
            .collect();
        Bvh::from_tree(&nodes, 0, &self.prim_indices)
    }

    /// The tree as `sahbvh-tree-v1` JSON (see the README), ready for `serde_json::to_writer`.
    /// Floats are serialized as `f32`, i.e. in their shortest form that reads back to the
    /// identical `f32` (not widened to `f64` digits).
    pub fn to_json(&self) -> TreeDump<'_> {
        TreeDump {
            format: "sahbvh-tree-v1",
            triangle_count: self.prim_indices.len(),
            nodes: self
                .nodes
                .iter()
                .map(|n| {
                    if n.is_leaf() {
                        DumpNode::Leaf {
                            min: n.min,
                            max: n.max,
                            first: n.child_or_first,
                            count: n.count,
                        }
                    } else {
                        DumpNode::Inner {
                            min: n.min,
                            max: n.max,
                            left: n.child_or_first,
                            right: n.child_or_first + 1,
                        }
                    }
                })
                .collect(),
            prim_indices: &self.prim_indices,
        }
    }

    /// Path from the root to node `i`, as `L`/`R` letters (empty for the root).
    pub fn path_to(&self, i: u32) -> String {
        let mut parent = vec![u32::MAX; self.nodes.len()];
        for (p, n) in self.nodes.iter().enumerate() {
            if !n.is_leaf() && (n.child_or_first as usize + 1) < self.nodes.len() {
                parent[n.child_or_first as usize] = p as u32;
                parent[n.child_or_first as usize + 1] = p as u32;
            }
        }
        let mut path = Vec::new();
        let mut at = i;
        while at != 0 && (at as usize) < parent.len() && parent[at as usize] != u32::MAX {
            let p = parent[at as usize];
            path.push(if self.nodes[p as usize].child_or_first == at {
                'L'
            } else {
                'R'
            });
            at = p;
        }
        path.iter().rev().collect()
    }
}

/// The `sahbvh-tree-v1` dump of a tree: `{"format", "triangle_count", "nodes", "prim_indices"}`.
#[derive(Debug, Serialize)]
pub struct TreeDump<'a> {
    /// Always `sahbvh-tree-v1`.
    pub format: &'static str,
    /// Triangles in the tree.
    pub triangle_count: usize,
    /// Node 0 is the root.
    pub nodes: Vec<DumpNode>,
    /// Triangle numbers, leaf by leaf.
    pub prim_indices: &'a [u32],
}

/// One node of a [`TreeDump`].
#[derive(Debug, Serialize)]
#[serde(untagged)]
pub enum DumpNode {
    /// An inner node and its two children.
    Inner {
        /// Lower corner.
        min: [f32; 3],
        /// Upper corner.
        max: [f32; 3],
        /// Left child.
        left: u32,
        /// Right child.
        right: u32,
    },
    /// A leaf covering `prim_indices[first .. first + count]`.
    Leaf {
        /// Lower corner.
        min: [f32; 3],
        /// Upper corner.
        max: [f32; 3],
        /// First entry in `prim_indices`.
        first: u32,
        /// Number of triangles.
        count: u32,
    },
}

/// A node of a tree in any order, as a builder other than the binned one produces it.
/// `count > 0`: a leaf over `prims[first .. first + count]`; otherwise children `left`, `right`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TreeNode {
    /// The node's box.
    pub aabb: Aabb,
    /// Left child (inner nodes).
    pub left: u32,
    /// Right child (inner nodes).
    pub right: u32,
    /// First entry in the builder's primitive array (leaves).
    pub first: u32,
    /// Triangles in the leaf; 0 for an inner node.
    pub count: u32,
}

impl Bvh {
    /// The canonical form of any binary tree: nodes renumbered breadth-first (left before
    /// right), leaf ranges laid out in left-to-right order (as the binned build's partition lays
    /// them out), each leaf's triangles sorted. Lets every builder be compared and validated
    /// with the same code.
    pub fn from_tree(nodes: &[TreeNode], root: u32, prims: &[u32]) -> Bvh {
        let mut order = Vec::with_capacity(nodes.len());
        order.push(root);
        let mut i = 0;
        while i < order.len() {
            let n = &nodes[order[i] as usize];
            if n.count == 0 {
                order.push(n.left);
                order.push(n.right);
            }
            i += 1;
        }
        // Leaf offsets in left-to-right (depth-first) order.
        let mut first_of = vec![0u32; nodes.len()];
        let mut prim_indices = Vec::with_capacity(prims.len());
        let mut stack = vec![root];
        while let Some(at) = stack.pop() {
            let n = &nodes[at as usize];
            if n.count > 0 {
                first_of[at as usize] = prim_indices.len() as u32;
                let start = prim_indices.len();
                prim_indices
                    .extend_from_slice(&prims[n.first as usize..(n.first + n.count) as usize]);
                prim_indices[start..].sort_unstable();
            } else {
                stack.push(n.right);
                stack.push(n.left);
            }
        }
        let mut next_child = 1u32;
        let out = order
            .iter()
            .map(|&at| {
                let n = &nodes[at as usize];
                let (child_or_first, count) = if n.count > 0 {
                    (first_of[at as usize], n.count)
                } else {
                    next_child += 2;
                    (next_child - 2, 0)
                };
                GpuNode {
                    min: n.aabb.min,
                    child_or_first,
                    max: n.aabb.max,
                    count,
                }
            })
            .collect();
        Bvh {
            nodes: out,
            prim_indices,
        }
    }
}
