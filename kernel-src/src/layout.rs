//! GPU-visible data layouts shared by the host, the CPU backend and the WGSL kernels.
//!
//! Every struct here is `#[repr(C)]`, [`bytemuck::Pod`], and has its byte size pinned by a
//! compile-time assertion. The WGSL declarations of the same structs are generated from
//! [`wgsl_struct_declarations`], so the two sides cannot drift: a field added here appears in
//! every kernel after regeneration, and a size mismatch fails to compile.
//!
//! Layout rule: WGSL aligns a `vec3<f32>` to 16 bytes, so every struct pairs each `vec3` with a
//! 4-byte scalar in its fourth slot. The Rust side mirrors that with `[f32; 3]` + `u32`.

use bytemuck::{Pod, Zeroable};

/// Maps an `f32` to a `u32` whose unsigned order equals the float order (`-0.0 < +0.0`).
///
/// Bounding boxes are merged through these keys on both backends: min/max of integers is exact,
/// order-independent, works with workgroup/global `atomicMin`/`atomicMax`, and never touches
/// float hardware, so subnormals are never flushed. NaN never reaches here (input is checked).
#[inline]
pub const fn ordered_key(x: f32) -> u32 {
    let bits = x.to_bits();
    if bits & 0x8000_0000 != 0 {
        !bits
    } else {
        bits | 0x8000_0000
    }
}

/// Inverse of [`ordered_key`].
#[inline]
pub const fn from_ordered_key(key: u32) -> f32 {
    let bits = if key & 0x8000_0000 != 0 {
        key & 0x7fff_ffff
    } else {
        !key
    };
    f32::from_bits(bits)
}

/// `x`, except that `-0.0` becomes `+0.0` (by bit pattern, so no compiler can fold it away).
#[inline]
pub const fn positive_zero(x: f32) -> f32 {
    if x.to_bits() == 0x8000_0000 {
        0.0
    } else {
        x
    }
}

/// Minimum of two floats in [`ordered_key`] order (exact, `-0.0 < +0.0`).
#[inline]
pub fn key_min(a: f32, b: f32) -> f32 {
    if ordered_key(b) < ordered_key(a) {
        b
    } else {
        a
    }
}

/// Maximum of two floats in [`ordered_key`] order (exact, `-0.0 < +0.0`).
#[inline]
pub fn key_max(a: f32, b: f32) -> f32 {
    if ordered_key(b) > ordered_key(a) {
        b
    } else {
        a
    }
}

/// Axis-aligned bounding box, merged with [`key_min`]/[`key_max`] so that every backend gets the
/// identical bits whatever the merge order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Lower corner.
    pub min: [f32; 3],
    /// Upper corner.
    pub max: [f32; 3],
}

impl Aabb {
    /// The empty box: merging anything into it yields that thing.
    pub const EMPTY: Aabb = Aabb {
        min: [f32::INFINITY; 3],
        max: [f32::NEG_INFINITY; 3],
    };

    /// Box of one point.
    pub fn point(p: [f32; 3]) -> Aabb {
        Aabb { min: p, max: p }
    }

    /// Box of a triangle's three vertices, with `-0.0` corners written as `+0.0`.
    ///
    /// The same box mathematically; it lets hot loops merge boxes with plain float min/max,
    /// which agrees with key order once no `-0.0` is present (NaN never is). The swap is an
    /// integer test, not `x + 0.0`, which GPU compilers may fold away.
    pub fn of_triangle(v: &[[f32; 3]; 3]) -> Aabb {
        let mut b = Aabb::point(v[0]);
        b.grow_point(v[1]);
        b.grow_point(v[2]);
        Aabb {
            min: b.min.map(positive_zero),
            max: b.max.map(positive_zero),
        }
    }

    /// True when nothing was merged in yet.
    pub fn is_empty(&self) -> bool {
        ordered_key(self.min[0]) > ordered_key(self.max[0])
    }

    /// Grows the box to contain `p`.
    #[inline]
    pub fn grow_point(&mut self, p: [f32; 3]) {
        for a in 0..3 {
            self.min[a] = key_min(self.min[a], p[a]);
            self.max[a] = key_max(self.max[a], p[a]);
        }
    }

    /// Grows the box to contain `other`.
    #[inline]
    pub fn merge(&mut self, other: &Aabb) {
        for a in 0..3 {
            self.min[a] = key_min(self.min[a], other.min[a]);
            self.max[a] = key_max(self.max[a], other.max[a]);
        }
    }

    /// The union of two boxes.
    pub fn union(mut self, other: &Aabb) -> Aabb {
        self.merge(other);
        self
    }

    /// True when `other` lies inside `self` (in key order).
    pub fn contains(&self, other: &Aabb) -> bool {
        (0..3).all(|a| {
            ordered_key(self.min[a]) <= ordered_key(other.min[a])
                && ordered_key(self.max[a]) >= ordered_key(other.max[a])
        })
    }

    /// Corner `i` of the box (`0..8`): bit 0 picks `max` over `min` on x, bit 1 on y, bit 2 on z.
    pub fn corner(&self, i: usize) -> [f32; 3] {
        std::array::from_fn(|a| {
            if i >> a & 1 == 0 {
                self.min[a]
            } else {
                self.max[a]
            }
        })
    }

    /// Surface area in `f64`, so that boxes near `f32::MAX` do not overflow. Empty boxes have 0.
    pub fn surface_area_f64(&self) -> f64 {
        if self.is_empty() {
            return 0.0;
        }
        let d: [f64; 3] =
            std::array::from_fn(|a| (self.max[a] as f64 - self.min[a] as f64).max(0.0));
        2.0 * (d[0] * d[1] + d[1] * d[2] + d[2] * d[0])
    }
}

/// A BVH node as the GPU stores it: 32 bytes.
///
/// | bytes | field | meaning |
/// |---|---|---|
/// | 0..12 | `min` | lower corner of the node's box |
/// | 12..16 | `child_or_first` | inner: index of the left child (the right child is `+1`); leaf: first entry in `prim_indices` |
/// | 16..28 | `max` | upper corner |
/// | 28..32 | `count` | 0 for an inner node, else the number of triangles in the leaf |
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct GpuNode {
    /// Lower corner of the node's box.
    pub min: [f32; 3],
    /// Inner node: left child index (right = left + 1). Leaf: first index into `prim_indices`.
    pub child_or_first: u32,
    /// Upper corner of the node's box.
    pub max: [f32; 3],
    /// Triangles in the leaf; 0 marks an inner node.
    pub count: u32,
}
const _: () = assert!(std::mem::size_of::<GpuNode>() == 32);

impl GpuNode {
    /// True for a leaf.
    pub fn is_leaf(&self) -> bool {
        self.count > 0
    }
    /// The node's box.
    pub fn aabb(&self) -> Aabb {
        Aabb {
            min: self.min,
            max: self.max,
        }
    }
}

/// A primitive reference: one triangle's bounding box and its number. 32 bytes.
///
/// The build moves these (not bare indices) so that binning reads contiguous memory.
///
/// | bytes | field | meaning |
/// |---|---|---|
/// | 0..12 | `min` | lower corner of the triangle's box |
/// | 12..16 | `triangle` | the triangle's number (order of faces in the input) |
/// | 16..28 | `max` | upper corner |
/// | 28..32 | `_pad` | zero |
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct PrimRef {
    /// Lower corner of the triangle's box.
    pub min: [f32; 3],
    /// Triangle number.
    pub triangle: u32,
    /// Upper corner of the triangle's box.
    pub max: [f32; 3],
    /// Padding, always zero.
    pub _pad: u32,
}
const _: () = assert!(std::mem::size_of::<PrimRef>() == 32);

impl PrimRef {
    /// Reference to triangle `triangle` with box `aabb`.
    pub fn new(triangle: u32, aabb: &Aabb) -> PrimRef {
        PrimRef {
            min: aabb.min,
            triangle,
            max: aabb.max,
            _pad: 0,
        }
    }
    /// The triangle's box.
    pub fn aabb(&self) -> Aabb {
        Aabb {
            min: self.min,
            max: self.max,
        }
    }
}

/// One bin of one axis: how many centroids fell in it and the box of their triangles. 32 bytes.
///
/// | bytes | field | meaning |
/// |---|---|---|
/// | 0..12 | `min` | lower corner of the merged triangle boxes (`+inf` when empty) |
/// | 12..16 | `count` | triangles whose centroid falls in this bin |
/// | 16..28 | `max` | upper corner (`-inf` when empty) |
/// | 28..32 | `_pad` | zero |
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct Bin {
    /// Lower corner of the bin's triangle boxes.
    pub min: [f32; 3],
    /// Triangles in the bin.
    pub count: u32,
    /// Upper corner of the bin's triangle boxes.
    pub max: [f32; 3],
    /// Padding, always zero.
    pub _pad: u32,
}
const _: () = assert!(std::mem::size_of::<Bin>() == 32);

impl Bin {
    /// An empty bin.
    pub const EMPTY: Bin = Bin {
        min: [f32::INFINITY; 3],
        count: 0,
        max: [f32::NEG_INFINITY; 3],
        _pad: 0,
    };
    /// The bin's box.
    pub fn aabb(&self) -> Aabb {
        Aabb {
            min: self.min,
            max: self.max,
        }
    }
    /// Adds one triangle's box.
    #[inline]
    pub fn add(&mut self, b: &Aabb) {
        let mut bb = self.aabb();
        bb.merge(b);
        self.min = bb.min;
        self.max = bb.max;
        self.count += 1;
    }
    /// Adds another bin (counts add, boxes merge): exact and order-independent.
    #[inline]
    pub fn merge(&mut self, o: &Bin) {
        let mut bb = self.aabb();
        bb.merge(&o.aabb());
        self.min = bb.min;
        self.max = bb.max;
        self.count += o.count;
    }
}

/// The per-work-group assignment the paper passes to every dispatch: which task (node of the
/// current level, by its ordinal in the level) a work group works on, and the group's index
/// within that task. 8 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
pub struct GroupAssignment {
    /// Ordinal of the task in the level's task list.
    pub task: u32,
    /// Index of this group among the task's groups (0-based).
    pub group_in_task: u32,
}
const _: () = assert!(std::mem::size_of::<GroupAssignment>() == 8);

/// Per-task facts of one level that the planner uploads. 16 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
pub struct LevelTask {
    /// Slot of this task's [`NodeRecord`] in the previous level's child records.
    pub record: u32,
    /// Index of the task's first work group in the level's per-group bin storage.
    pub group_base: u32,
    /// Number of work groups (`ceil(count / triangles_per_group)`, 1 for the small tier).
    pub group_count: u32,
    /// Index of the task's first partial reduction (large tier only; 0 otherwise).
    pub partial_base: u32,
}
const _: () = assert!(std::mem::size_of::<LevelTask>() == 16);

/// What the build knows about a node that is not split yet: its place in the tree, its range of
/// references, and its bounds. Written by the parent's partition, read by the node's own level.
/// 64 bytes.
///
/// Bounds are stored as [`ordered_key`]s so that the GPU can merge them with atomics.
/// Centroid bounds are in "quarter space" ([`crate::rules::centroid_quarter`]).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
pub struct NodeRecord {
    /// Ordered keys of the lower corner of the triangle boxes.
    pub tri_min: [u32; 3],
    /// Index of the node in the canonical node array.
    pub node: u32,
    /// Ordered keys of the upper corner of the triangle boxes.
    pub tri_max: [u32; 3],
    /// First reference of the node's range.
    pub start: u32,
    /// Ordered keys of the lower corner of the quarter-space centroids.
    pub cen_min: [u32; 3],
    /// Number of references (triangles).
    pub count: u32,
    /// Ordered keys of the upper corner of the quarter-space centroids.
    pub cen_max: [u32; 3],
    /// Smallest triangle number in the node, for the index-bit fallback split.
    pub min_triangle: u32,
}
const _: () = assert!(std::mem::size_of::<NodeRecord>() == 64);

impl NodeRecord {
    /// A record with the given place and empty bounds, ready to be merged into.
    pub fn empty(node: u32, start: u32, count: u32) -> NodeRecord {
        let e = Aabb::EMPTY;
        NodeRecord {
            tri_min: e.min.map(ordered_key),
            node,
            tri_max: e.max.map(ordered_key),
            start,
            cen_min: e.min.map(ordered_key),
            count,
            cen_max: e.max.map(ordered_key),
            min_triangle: u32::MAX,
        }
    }
    /// Triangle bounds as floats.
    pub fn tri_bounds(&self) -> Aabb {
        Aabb {
            min: self.tri_min.map(from_ordered_key),
            max: self.tri_max.map(from_ordered_key),
        }
    }
    /// Quarter-space centroid bounds as floats.
    pub fn centroid_bounds(&self) -> Aabb {
        Aabb {
            min: self.cen_min.map(from_ordered_key),
            max: self.cen_max.map(from_ordered_key),
        }
    }
    /// Merges one reference into the bounds (what the partition does per reference).
    pub fn add_ref(&mut self, r: &PrimRef) {
        let c = crate::rules::centroid_quarter(&r.aabb());
        for a in 0..3 {
            self.tri_min[a] = self.tri_min[a].min(ordered_key(r.min[a]));
            self.tri_max[a] = self.tri_max[a].max(ordered_key(r.max[a]));
            self.cen_min[a] = self.cen_min[a].min(ordered_key(c[a]));
            self.cen_max[a] = self.cen_max[a].max(ordered_key(c[a]));
        }
        self.min_triangle = self.min_triangle.min(r.triangle);
    }
}

/// The split chosen for a task: written by split search (and rewritten by each refinement
/// round that finds a cheaper plane), read by the next round's binning, the partition and
/// emission. 48 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct SplitDecision {
    /// 0, 1, 2: binned split on that axis; [`SplitDecision::INDEX_BIT`]: fallback on a bit of
    /// the triangle number.
    pub axis: u32,
    /// Binned split: the last bin (of its round's binning) that goes left. Fallback: the bit
    /// tested.
    pub split: u32,
    /// References going to the left child.
    pub left_count: u32,
    /// References going to the right child.
    pub right_count: u32,
    /// Binned split: the plane's fraction `F` of the node's centroid extent; a reference goes
    /// left when `c - origin < extent * F` (see [`crate::rules::goes_left_of_plane`]). Exactly
    /// the threshold its round binned with. 0 for the fallback.
    pub fraction: f32,
    /// The binning round that found the plane: 0, or a refinement round `1..=refine`.
    pub round: u32,
    /// Low word of the plane's integer SAH cost ([`crate::rules::split_cost`]), which later
    /// rounds must beat. 0 for the fallback.
    pub cost_lo: u32,
    /// High word of the cost.
    pub cost_hi: u32,
    /// Per axis, the next refinement round's [`crate::rules::BinWindow::base`] (its shift
    /// depends only on the round); 0 on axes out of the search.
    pub window: [u32; 3],
    /// Bit `a` set: axis `a` is still in the search (it had a valid plane in every round so
    /// far, and the bin count allows refinement).
    pub searching: u32,
}
const _: () = assert!(std::mem::size_of::<SplitDecision>() == 48);

impl SplitDecision {
    /// `axis` value of the index-bit fallback split.
    pub const INDEX_BIT: u32 = 3;

    /// The integer SAH cost of a binned split.
    pub fn cost(&self) -> u64 {
        self.cost_lo as u64 | (self.cost_hi as u64) << 32
    }
}

/// The roots of the small subtrees, as an executor keeps them for the final phase: the record
/// of each root (its node number, reference range and bounds) and which of the two reference
/// buffers holds its references (the one its level wrote: level `L` writes buffer
/// `(L + 1) % 2`; the root of the whole tree, kept before any level, is in buffer 0).
///
/// The phase builds every subtree to its leaves: the subtree with `n` triangles rooted at
/// reference `start` writes its block of at most `2 * (n - 1)` nodes in a scratch area at
/// `2 * start` (ranges of different roots are disjoint), with child indices relative to the
/// block, and its block size; an exclusive prefix sum of the sizes, after the `top_nodes` nodes
/// of the levels, gives each block its place; the placement copies the blocks there, adding the
/// block's base to inner nodes' child indices, and writes each root's node (`child_or_first`
/// = its block's base).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
pub struct SmallSubtree {
    /// The root's record.
    pub record: NodeRecord,
    /// The reference buffer (0 or 1) that holds its references.
    pub refs_buffer: u32,
    /// Padding to the 16-byte alignment of the record.
    pub _pad: [u32; 3],
}
const _: () = assert!(std::mem::size_of::<SmallSubtree>() == 80);

/// WGSL declarations of every contract struct, generated from the Rust definitions above.
///
/// The field order, names and types are written here once; a test in this crate checks that
/// the WGSL byte size of each (by the WGSL layout rules) equals `size_of` of its Rust twin.
pub fn wgsl_struct_declarations() -> String {
    STRUCTS
        .iter()
        .map(|s| {
            let fields: String = s
                .fields
                .iter()
                .map(|(n, t)| format!("    {n}: {t},\n"))
                .collect();
            format!("struct {} {{\n{fields}}}\n", s.name)
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// A WGSL struct description: name, and (field, WGSL type) pairs.
pub struct WgslStruct {
    /// Struct name in WGSL (same as in Rust).
    pub name: &'static str,
    /// Fields in order.
    pub fields: &'static [(&'static str, &'static str)],
    /// `size_of` of the Rust twin.
    pub rust_size: usize,
}

/// Every struct shared with WGSL, in declaration order.
pub const STRUCTS: &[WgslStruct] = &[
    WgslStruct {
        name: "GpuNode",
        fields: &[
            ("min", "vec3<f32>"),
            ("child_or_first", "u32"),
            ("max", "vec3<f32>"),
            ("count", "u32"),
        ],
        rust_size: std::mem::size_of::<GpuNode>(),
    },
    WgslStruct {
        name: "PrimRef",
        fields: &[
            ("min", "vec3<f32>"),
            ("triangle", "u32"),
            ("max", "vec3<f32>"),
            ("pad", "u32"),
        ],
        rust_size: std::mem::size_of::<PrimRef>(),
    },
    WgslStruct {
        name: "Bin",
        fields: &[
            ("min", "vec3<f32>"),
            ("count", "u32"),
            ("max", "vec3<f32>"),
            ("pad", "u32"),
        ],
        rust_size: std::mem::size_of::<Bin>(),
    },
    WgslStruct {
        name: "GroupAssignment",
        fields: &[("task", "u32"), ("group_in_task", "u32")],
        rust_size: std::mem::size_of::<GroupAssignment>(),
    },
    WgslStruct {
        name: "LevelTask",
        fields: &[
            ("record", "u32"),
            ("group_base", "u32"),
            ("group_count", "u32"),
            ("partial_base", "u32"),
        ],
        rust_size: std::mem::size_of::<LevelTask>(),
    },
    WgslStruct {
        name: "NodeRecord",
        fields: &[
            ("tri_min", "vec3<u32>"),
            ("node", "u32"),
            ("tri_max", "vec3<u32>"),
            ("start", "u32"),
            ("cen_min", "vec3<u32>"),
            ("count", "u32"),
            ("cen_max", "vec3<u32>"),
            ("min_triangle", "u32"),
        ],
        rust_size: std::mem::size_of::<NodeRecord>(),
    },
    WgslStruct {
        name: "SmallSubtree",
        fields: &[
            ("record", "NodeRecord"),
            ("refs_buffer", "u32"),
            ("pad0", "u32"),
            ("pad1", "u32"),
            ("pad2", "u32"),
        ],
        rust_size: std::mem::size_of::<SmallSubtree>(),
    },
    WgslStruct {
        name: "SplitDecision",
        fields: &[
            ("axis", "u32"),
            ("split", "u32"),
            ("left_count", "u32"),
            ("right_count", "u32"),
            ("fraction", "f32"),
            ("round", "u32"),
            ("cost_lo", "u32"),
            ("cost_hi", "u32"),
            ("window", "vec3<u32>"),
            ("searching", "u32"),
        ],
        rust_size: std::mem::size_of::<SplitDecision>(),
    },
];

/// Byte size of a struct under WGSL's host-shareable layout rules (scalars, vec2/3/4, arrays).
pub fn wgsl_size(fields: &[(&str, &str)]) -> usize {
    let mut offset = 0usize;
    let mut max_align = 4usize;
    for (_, ty) in fields {
        let (size, align) = match *ty {
            "u32" | "f32" | "i32" => (4, 4),
            t if t.starts_with("vec2") => (8, 8),
            t if t.starts_with("vec3") => (12, 16),
            t if t.starts_with("vec4") => (16, 16),
            // A struct declared before (16-aligned: every one has a vec3 or vec4 field).
            t => {
                let inner = STRUCTS
                    .iter()
                    .find(|s| s.name == t)
                    .unwrap_or_else(|| panic!("wgsl_size: unsupported type {t}"));
                (wgsl_size(inner.fields), 16)
            }
        };
        offset = offset.div_ceil(align) * align + size;
        max_align = max_align.max(align);
    }
    offset.div_ceil(max_align) * max_align
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wgsl_sizes_match_rust() {
        for s in STRUCTS {
            assert_eq!(wgsl_size(s.fields), s.rust_size, "struct {}", s.name);
        }
    }

    #[test]
    fn ordered_key_is_monotonic_and_invertible() {
        let xs = [
            f32::NEG_INFINITY,
            -f32::MAX,
            -1.0,
            -f32::MIN_POSITIVE,
            -1e-45,
            -0.0,
            0.0,
            1e-45,
            f32::MIN_POSITIVE,
            1.0,
            f32::MAX,
            f32::INFINITY,
        ];
        for w in xs.windows(2) {
            assert!(ordered_key(w[0]) < ordered_key(w[1]), "{} < {}", w[0], w[1]);
        }
        for x in xs {
            assert_eq!(from_ordered_key(ordered_key(x)).to_bits(), x.to_bits());
        }
    }

    #[test]
    fn merge_is_order_independent_for_signed_zero() {
        let a = Aabb::point([0.0, -0.0, 1.0]);
        let b = Aabb::point([-0.0, 0.0, 1.0]);
        assert_eq!(
            format!("{:?}", a.union(&b)),
            format!("{:?}", b.union(&a)),
            "min/max by key gives the same bits in both orders"
        );
    }
}
