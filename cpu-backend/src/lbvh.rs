//! LBVH: the cheap end of the build-speed/tree-quality trade (Morton codes, Karras 2012).
//!
//! The paper rejects linear BVHs because their trees trace slower; this builder exists so the
//! benchmark can measure by how much. Steps:
//! 1. one 30-bit Morton code per triangle centroid (10 bits per axis over the centroid bounds),
//!    made unique by appending the triangle number (Karras' "augmented keys"), as a `u64`;
//! 2. a parallel sort of the keys;
//! 3. Karras' radix tree: every internal node finds its key range and split independently of
//!    the others (in parallel), from the length of the common key prefix;
//! 4. a parallel post-order pass that computes the boxes and turns every subtree of at most
//!    `leaf_size` triangles into one leaf, the same termination rule as the binned builder.
//!    (Karras computes boxes bottom-up with atomic visit flags; a post-order recursion over the
//!    same tree gives the same boxes without shared mutable state.)
//!
//! The result is the canonical [`Bvh`] (via [`Bvh::from_tree`]), so it is validated, measured
//! and traced with the same code as the binned tree.

use rayon::prelude::*;
use sahbvh_kernels::bvh::TreeNode;
use sahbvh_kernels::{Aabb, BuildConfig, Bvh, PrimRef, TriangleMesh};

/// Subtrees above this many triangles are built on two rayon tasks.
const PARALLEL_CUTOFF: u32 = 4096;

/// Builds the LBVH of `mesh` with leaves of at most `config.leaf_size` triangles (the other
/// fields of `config` do not apply to this builder; they are still validated).
pub fn build(mesh: &TriangleMesh, config: &BuildConfig) -> Result<Bvh, crate::BuildError> {
    mesh.check()?;
    config.validate()?;
    let radix = RadixTree::new(mesh);
    let mut nodes = Vec::with_capacity(2 * radix.len() / config.leaf_size.max(1) as usize + 1);
    let root = radix.emit(radix.root(), config.leaf_size, &mut nodes, &|_, _| None);
    Ok(Bvh::from_tree(&nodes, root, &radix.sorted_triangles()))
}

/// Primitive references in Morton order, and Karras' radix tree over them.
pub(crate) struct RadixTree {
    /// References sorted by augmented Morton key.
    refs: Vec<PrimRef>,
    /// Per internal node `i` (there are `n - 1`): its two children (see [`Child`]).
    children: Vec<[Child; 2]>,
}

/// A child in Karras' radix tree: internal node `i`, or the leaf of sorted reference `i`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Child {
    /// Internal node.
    Inner(u32),
    /// Sorted reference.
    Leaf(u32),
}

/// A node of the radix tree together with the sorted-reference range it covers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Span {
    /// The node.
    pub node: Child,
    /// First sorted reference covered.
    pub first: u32,
    /// Sorted references covered.
    pub count: u32,
}

/// Spreads the low 10 bits of `v` to every third bit (bit `i` goes to bit `3 i`).
fn spread_bits(v: u32) -> u32 {
    let mut x = v & 0x3ff;
    x = (x | (x << 16)) & 0x0300_00ff;
    x = (x | (x << 8)) & 0x0300_f00f;
    x = (x | (x << 4)) & 0x030c_30c3;
    x = (x | (x << 2)) & 0x0924_9249;
    x
}

/// 30-bit Morton code of a point given as fractions in `[0, 1]` of the centroid bounds.
fn morton3(u: [f32; 3]) -> u32 {
    let q = u.map(|x| ((x * 1024.0) as u32).min(1023));
    (spread_bits(q[0]) << 2) | (spread_bits(q[1]) << 1) | spread_bits(q[2])
}

impl RadixTree {
    /// Sorts the mesh's triangles by Morton code and builds the radix tree over them.
    pub(crate) fn new(mesh: &TriangleMesh) -> RadixTree {
        let n = mesh.triangle_count();
        let refs: Vec<PrimRef> = (0..n)
            .into_par_iter()
            .map(|t| PrimRef::new(t, &mesh.triangle_aabb(t)))
            .collect();
        let centroid =
            |r: &PrimRef| -> [f32; 3] { std::array::from_fn(|a| r.min[a] * 0.5 + r.max[a] * 0.5) };
        let cb = refs
            .par_iter()
            .fold(
                || Aabb::EMPTY,
                |mut b, r| {
                    b.grow_point(centroid(r));
                    b
                },
            )
            .reduce(|| Aabb::EMPTY, |a, b| a.union(&b));
        let inv: [f32; 3] = std::array::from_fn(|a| {
            let e = cb.max[a] - cb.min[a];
            if e > 0.0 {
                1.0 / e
            } else {
                0.0
            }
        });
        let mut keys: Vec<u64> = refs
            .par_iter()
            .map(|r| {
                let c = centroid(r);
                let u = std::array::from_fn(|a| (c[a] - cb.min[a]) * inv[a]);
                ((morton3(u) as u64) << 32) | r.triangle as u64
            })
            .collect();
        keys.par_sort_unstable();
        let refs: Vec<PrimRef> = keys
            .par_iter()
            .map(|&k| refs[(k & 0xffff_ffff) as usize])
            .collect();
        let children = (0..n.saturating_sub(1))
            .into_par_iter()
            .map(|i| karras_children(&keys, i))
            .collect();
        RadixTree { refs, children }
    }

    /// Number of triangles.
    pub(crate) fn len(&self) -> usize {
        self.refs.len()
    }

    /// The root and its range.
    pub(crate) fn root(&self) -> Span {
        let n = self.refs.len() as u32;
        Span {
            node: if n == 1 {
                Child::Leaf(0)
            } else {
                Child::Inner(0)
            },
            first: 0,
            count: n,
        }
    }

    /// Triangle numbers in sorted (Morton) order.
    pub(crate) fn sorted_triangles(&self) -> Vec<u32> {
        self.refs.iter().map(|r| r.triangle).collect()
    }

    /// The two children of an internal node, with their ranges. In Karras' numbering, internal
    /// node `gamma` is the left child exactly when its range starts at the parent's start.
    fn split(&self, s: Span) -> [Span; 2] {
        let Child::Inner(i) = s.node else {
            unreachable!("leaves have no children")
        };
        let [l, r] = self.children[i as usize];
        let right_first = match r {
            Child::Inner(g) | Child::Leaf(g) => g,
        };
        [
            Span {
                node: l,
                first: s.first,
                count: right_first - s.first,
            },
            Span {
                node: r,
                first: right_first,
                count: s.first + s.count - right_first,
            },
        ]
    }

    /// Appends the subtree of `s` to `out` and returns the index of its root there.
    ///
    /// A node of at most `leaf_size` triangles becomes a leaf over its range of the sorted
    /// references. Before that, `substitute` may take over a node: given the span and the
    /// references it covers, it returns the subtree to use instead (its nodes with leaf
    /// `first`s relative to the span's start, and its root), or `None` to keep the radix tree.
    pub(crate) fn emit<F>(
        &self,
        s: Span,
        leaf_size: u32,
        out: &mut Vec<TreeNode>,
        substitute: &F,
    ) -> u32
    where
        F: Fn(Span, &[PrimRef]) -> Option<(Vec<TreeNode>, u32)> + Sync,
    {
        let range = &self.refs[s.first as usize..(s.first + s.count) as usize];
        if let Some((nodes, root)) = substitute(s, range) {
            let base = out.len() as u32;
            append(out, nodes, s.first);
            return base + root;
        }
        if s.count <= leaf_size {
            let aabb = range.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.aabb()));
            out.push(TreeNode {
                aabb,
                left: 0,
                right: 0,
                first: s.first,
                count: s.count,
            });
            return out.len() as u32 - 1;
        }
        let [l, r] = self.split(s);
        let local = |span: Span| {
            let mut v = Vec::new();
            let root = self.emit(span, leaf_size, &mut v, substitute);
            (root, v)
        };
        let ((lroot, lnodes), (rroot, rnodes)) = if s.count > PARALLEL_CUTOFF {
            rayon::join(|| local(l), || local(r))
        } else {
            (local(l), local(r))
        };
        let lbase = out.len() as u32;
        append(out, lnodes, 0);
        let rbase = out.len() as u32;
        append(out, rnodes, 0);
        let aabb = out[(lbase + lroot) as usize]
            .aabb
            .union(&out[(rbase + rroot) as usize].aabb);
        out.push(TreeNode {
            aabb,
            left: lbase + lroot,
            right: rbase + rroot,
            first: 0,
            count: 0,
        });
        out.len() as u32 - 1
    }
}

/// Appends a subtree's nodes, shifting child links by where they land and leaf ranges by
/// `first_offset`.
fn append(out: &mut Vec<TreeNode>, nodes: Vec<TreeNode>, first_offset: u32) {
    let base = out.len() as u32;
    out.extend(nodes.into_iter().map(|mut n| {
        if n.count == 0 {
            n.left += base;
            n.right += base;
        } else {
            n.first += first_offset;
        }
        n
    }));
}

/// Length of the common prefix of keys `i` and `j`; -1 when `j` is outside the array.
#[inline]
fn delta(keys: &[u64], i: i64, j: i64) -> i64 {
    if j < 0 || j >= keys.len() as i64 {
        -1
    } else {
        (keys[i as usize] ^ keys[j as usize]).leading_zeros() as i64
    }
}

/// Karras 2012, figure 3: the children of internal node `i` from the sorted, unique keys.
fn karras_children(keys: &[u64], i: u32) -> [Child; 2] {
    let i = i as i64;
    // Direction of the node's range: towards the neighbour sharing the longer prefix.
    let d: i64 = if delta(keys, i, i + 1) - delta(keys, i, i - 1) >= 0 {
        1
    } else {
        -1
    };
    let delta_min = delta(keys, i, i - d);
    // Upper bound of the range length, then its exact length by binary search.
    let mut l_max = 2i64;
    while delta(keys, i, i + l_max * d) > delta_min {
        l_max *= 2;
    }
    let mut l = 0i64;
    let mut t = l_max / 2;
    while t >= 1 {
        if delta(keys, i, i + (l + t) * d) > delta_min {
            l += t;
        }
        t /= 2;
    }
    let j = i + l * d;
    // Split position: the last key sharing more than the node's common prefix with key i.
    let delta_node = delta(keys, i, j);
    let mut s = 0i64;
    let mut t = l;
    loop {
        t = (t + 1) / 2;
        if delta(keys, i, i + (s + t) * d) > delta_node {
            s += t;
        }
        if t <= 1 {
            break;
        }
    }
    let gamma = i + s * d + d.min(0);
    let left = if i.min(j) == gamma {
        Child::Leaf(gamma as u32)
    } else {
        Child::Inner(gamma as u32)
    };
    let right = if i.max(j) == gamma + 1 {
        Child::Leaf(gamma as u32 + 1)
    } else {
        Child::Inner(gamma as u32 + 1)
    };
    [left, right]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_valid_trees() {
        for (n, leaf) in [(1, 4), (2, 1), (5, 4), (300, 1), (3000, 4), (20_000, 8)] {
            let (p, t) = crate::binned::tests::soup(n, 5);
            let mesh = TriangleMesh::new(&p, &t);
            let cfg = BuildConfig {
                small_below: 256.max(leaf + 1),
                ..BuildConfig::paper().with_leaf_size(leaf)
            };
            let bvh = build(&mesh, &cfg).unwrap();
            bvh.validate(&mesh, leaf)
                .unwrap_or_else(|e| panic!("n={n}: {e}"));
        }
    }

    #[test]
    fn duplicate_centroids_and_flat_scenes() {
        // All triangles on one point: every Morton code is equal, the triangle number decides.
        let p = vec![[1.0, 1.0, 1.0]; 3];
        let t = vec![[0, 1, 2]; 1000];
        let mesh = TriangleMesh::new(&p, &t);
        let bvh = build(&mesh, &BuildConfig::paper()).unwrap();
        bvh.validate(&mesh, 4).unwrap();
        // A balanced split over 1000 equal keys: depth about log2(1000 / 4).
        assert!(
            bvh.stats(1.0, 1.0).depth <= 9,
            "depth {}",
            bvh.stats(1.0, 1.0).depth
        );
    }

    #[test]
    fn radix_ranges_partition_the_keys() {
        let (p, t) = crate::binned::tests::soup(777, 9);
        let mesh = TriangleMesh::new(&p, &t);
        let tree = RadixTree::new(&mesh);
        // Every internal node's children cover adjacent, non-empty ranges of its own range.
        let mut stack = vec![tree.root()];
        let mut leaves = 0;
        while let Some(s) = stack.pop() {
            match s.node {
                Child::Leaf(i) => {
                    assert_eq!((s.first, s.count), (i, 1));
                    leaves += 1;
                }
                Child::Inner(_) => {
                    let [l, r] = tree.split(s);
                    assert!(l.count > 0 && r.count > 0);
                    assert_eq!(l.first + l.count, r.first);
                    stack.extend([l, r]);
                }
            }
        }
        assert_eq!(leaves, 777);
    }

    #[test]
    fn morton_interleaves_axes() {
        assert_eq!(morton3([0.0; 3]), 0);
        assert_eq!(morton3([1.0; 3]), (1 << 30) - 1);
        // Highest bit is x's top bit, then y's, then z's.
        assert_eq!(morton3([0.5, 0.0, 0.0]), 1 << 29);
        assert_eq!(morton3([0.0, 0.5, 0.0]), 1 << 28);
        assert_eq!(morton3([0.0, 0.0, 0.5]), 1 << 27);
    }
}
