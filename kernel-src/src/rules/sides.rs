//! Which side of a split a reference goes to (template partial `sides.wgsl.tera` and stage
//! `partition`).

#[allow(unused_imports)]
use super::*;

/// The side of a centroid coordinate `c` under a binned decision on its axis, whose centroid
/// range starts at `origin` and spans `extent`: left when `c - origin < extent * fraction`,
/// which is exactly "its bin is at most `split`" in the round that found the plane.
#[inline]
pub fn goes_left_of_plane(c: f32, origin: f32, extent: f32, fraction: f32) -> bool {
    c - origin < extent * fraction
}

/// True when triangle number `triangle` goes left under an index-bit fallback split on `bit`.
#[inline]
pub fn index_bit_goes_left(triangle: u32, bit: u32) -> bool {
    triangle & (1u32 << bit) == 0
}
