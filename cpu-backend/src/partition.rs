//! Step 4 of a level, kernel `partition`: references sent left from the node's start and right
//! from its end, per work group at its offsets, and the bounds of each side (the children's
//! records).

use crate::bin::{key, Stream};
use crate::binner::Binner;
use multiversion::multiversion;
use sahbvh_kernels::rules;
use sahbvh_kernels::{NodeRecord, PrimRef, SplitDecision};
use wide::{f32x4, i32x4};

/// Bounds of a run of references (one side of a partition; the GPU merges the same values with
/// atomics, and min/max makes the order irrelevant), in SIMD lanes: the triangle box as floats
/// (lane 3 at its empty value), the centroid box as signed keys ([`signed_keys`]).
#[derive(Clone, Copy)]
pub(crate) struct SideBounds {
    pub(crate) tri_min: f32x4,
    pub(crate) tri_max: f32x4,
    pub(crate) cen_min: i32x4,
    cen_max: i32x4,
    min_triangle: u32,
}

/// [`sahbvh_kernels::layout::ordered_key`] of each lane with its top bit flipped, so that the
/// order is the signed integer order (SIMD has signed min/max on every level): `-0.0` stays
/// below `+0.0`.
#[inline(always)]
pub(crate) fn signed_keys(x: f32x4) -> i32x4 {
    let bits: i32x4 = bytemuck::cast(x);
    bits ^ ((bits >> 31) & i32x4::splat(i32::MAX))
}

impl SideBounds {
    pub(crate) const EMPTY: SideBounds = SideBounds {
        tri_min: f32x4::new([f32::INFINITY; 4]),
        tri_max: f32x4::new([f32::NEG_INFINITY; 4]),
        cen_min: i32x4::new([i32::MAX; 4]),
        cen_max: i32x4::new([i32::MIN; 4]),
        min_triangle: u32::MAX,
    };

    /// The bounds of `refs`. Plain float min/max equals key order for the triangle boxes:
    /// reference boxes hold no `-0.0` and no NaN. Centroids may be `-0.0` (a product by 0.25
    /// that underflows), so they are compared as keys.
    pub(crate) fn of(refs: &[PrimRef]) -> SideBounds {
        let mut s = SideBounds::EMPTY;
        for r in refs {
            let (lo, hi) = Binner::corners(r);
            let c = signed_keys(Binner::centroid(r));
            s.tri_min = s.tri_min.fast_min(lo);
            s.tri_max = s.tri_max.fast_max(hi);
            s.cen_min = s.cen_min.min(c);
            s.cen_max = s.cen_max.max(c);
            s.min_triangle = s.min_triangle.min(r.triangle);
        }
        s
    }

    pub(crate) fn merge(&mut self, o: &SideBounds) {
        self.tri_min = self.tri_min.fast_min(o.tri_min);
        self.tri_max = self.tri_max.fast_max(o.tri_max);
        self.cen_min = self.cen_min.min(o.cen_min);
        self.cen_max = self.cen_max.max(o.cen_max);
        self.min_triangle = self.min_triangle.min(o.min_triangle);
    }

    pub(crate) fn record(&self, node: u32, start: u32, count: u32) -> NodeRecord {
        let tri = |v: f32x4| {
            let v = v.to_array();
            [key(v[0]), key(v[1]), key(v[2])]
        };
        let cen = |v: i32x4| {
            let v = v.to_array();
            [v[0], v[1], v[2]].map(|k| k as u32 ^ 0x8000_0000)
        };
        NodeRecord {
            tri_min: tri(self.tri_min),
            node,
            tri_max: tri(self.tri_max),
            start,
            cen_min: cen(self.cen_min),
            count,
            cen_max: cen(self.cen_max),
            min_triangle: self.min_triangle,
        }
    }
}

/// Sends each reference of `src` to the front of `out` or, from its end backwards, to its back
/// (the GPU's per-group offsets: left from the node's start, right from its end), stably in this
/// backend; returns the left count. Branch-free: the side of a reference is data, and the
/// branch mispredicted.
pub(crate) fn partition_into(src: Stream, out: &mut [PrimRef], side: SideTest) -> usize {
    // One loop per kind of test: a match per reference was a tenth of the partition. (The
    // plane's closure reads the test through `left_of_plane`: closing over its destructured
    // fields compiled to more instructions in `partition_apart`.)
    match side {
        SideTest::Plane { .. } => partition_into_by(src, out, |p| side.left_of_plane(p)),
        SideTest::IndexBit(bit) => {
            partition_into_by(src, out, |p| rules::index_bit_goes_left(p.triangle, bit))
        }
    }
}

#[inline(always)]
fn partition_into_by(
    src: Stream,
    out: &mut [PrimRef],
    goes_left: impl Fn(&PrimRef) -> bool,
) -> usize {
    debug_assert_eq!(src.refs.len(), out.len());
    let (mut l, mut r) = (0, out.len());
    src.for_each(|p| {
        let left = goes_left(p);
        let at = if left { l } else { r - 1 };
        out[at] = *p;
        l += left as usize;
        r -= !left as usize;
    });
    l
}

/// [`partition_into`] into a left and a right window that are not adjacent (a work group of a
/// shared node writes at its offsets in both children), written in place: the left window from
/// its start, the right one from its end backwards, the window picked by index (branch-free,
/// as in [`partition_into`]); then the bounds of both sides, still in cache. (Through a
/// contiguous scratch buffer copied to the windows, the copies were about a fifth of its
/// instructions.) Compiled for AVX2 too (see the crate's *CPU dispatch*).
#[multiversion(targets("x86_64+avx2+bmi1+bmi2+popcnt+lzcnt"))]
pub(crate) fn partition_apart(
    src: Stream,
    left: &mut [PrimRef],
    right: &mut [PrimRef],
    side: SideTest,
) -> [SideBounds; 2] {
    match side {
        SideTest::Plane { .. } => partition_apart_by(src, left, right, |p| side.left_of_plane(p)),
        SideTest::IndexBit(bit) => partition_apart_by(src, left, right, |p| {
            rules::index_bit_goes_left(p.triangle, bit)
        }),
    }
}

#[inline(always)]
fn partition_apart_by(
    src: Stream,
    left: &mut [PrimRef],
    right: &mut [PrimRef],
    goes_left: impl Fn(&PrimRef) -> bool,
) -> [SideBounds; 2] {
    assert!(
        src.refs.len() == left.len() + right.len(),
        "partition window mismatch"
    );
    let (mut l, mut r) = (0usize, right.len());
    let mut windows = [&mut *left, &mut *right];
    src.for_each(|p| {
        let goes_right = !goes_left(p) as usize;
        // `r - 1` only taken while the right window has room.
        let at = if goes_right == 0 {
            l
        } else {
            r.wrapping_sub(1)
        };
        windows[goes_right][at] = *p;
        l += 1 - goes_right;
        r -= goes_right;
    });
    assert!(l == windows[0].len() && r == 0, "partition window mismatch");
    [SideBounds::of(left), SideBounds::of(right)]
}

/// How many of a work group's references (`refs`, binned into `bins` in the round of the
/// decision `d`) go left: the counts of the bins up to the split on its axis, or for the
/// index-bit fallback (`side` of that test) counted one by one.
pub(crate) fn group_left_count(
    bins: &[sahbvh_kernels::Bin],
    d: &SplitDecision,
    side: SideTest,
    refs: &[PrimRef],
) -> u32 {
    if d.axis == SplitDecision::INDEX_BIT {
        return refs.iter().filter(|p| side.goes_left(p)).count() as u32;
    }
    let b = bins.len() / 3;
    let axis = &bins[d.axis as usize * b..];
    axis[..=d.split as usize].iter().map(|b| b.count).sum()
}

/// A split decision as the partition applies it: one compare per reference.
#[derive(Clone, Copy)]
pub(crate) enum SideTest {
    /// Binned: left when `c[axis] - origin < threshold`, the threshold being the same product
    /// `extent * fraction` the winning round binned with ([`rules::goes_left_of_plane`]).
    Plane {
        axis: usize,
        origin: f32,
        threshold: f32,
    },
    /// Index-bit fallback on this bit.
    IndexBit(u32),
}

impl SideTest {
    pub(crate) fn of(r: &NodeRecord, d: &SplitDecision) -> SideTest {
        if d.axis == SplitDecision::INDEX_BIT {
            return SideTest::IndexBit(d.split);
        }
        let axis = d.axis as usize;
        let cb = r.centroid_bounds();
        let extent = cb.max[axis] - cb.min[axis];
        SideTest::Plane {
            axis,
            origin: cb.min[axis],
            threshold: extent * d.fraction,
        }
    }

    /// The side of a reference.
    #[inline(always)]
    pub(crate) fn goes_left(self, p: &PrimRef) -> bool {
        match self {
            SideTest::Plane { .. } => self.left_of_plane(p),
            SideTest::IndexBit(bit) => rules::index_bit_goes_left(p.triangle, bit),
        }
    }

    /// The side of a reference under [`SideTest::Plane`] (`false` under the other kind): its
    /// centroid on the axis computed as [`rules::centroid_quarter`] does.
    #[inline(always)]
    fn left_of_plane(self, p: &PrimRef) -> bool {
        let SideTest::Plane {
            axis,
            origin,
            threshold,
        } = self
        else {
            return false;
        };
        p.min[axis] * 0.25 + p.max[axis] * 0.25 - origin < threshold
    }
}
