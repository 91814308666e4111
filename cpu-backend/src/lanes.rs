//! Four-lane float min/max as one SIMD instruction each, where the compiler would not find it
//! on its own (it kept the bin updates scalar: 13 instructions per bin instead of 5).
//!
//! Semantics: lane-wise `if a < b { a } else { b }` (and `>` for max), which is what the scalar
//! rules compute, for the inputs the builder gives them: no NaN and no `-0.0` (triangle boxes
//! never hold either; see `Aabb::of_triangle`). On x86 this is `minps`/`maxps` exactly, for
//! every input; NEON's `vminq`/`vmaxq` differ only on NaN and signed zeros.

use wide::{f32x4, u32x4};

/// Lane-wise `if a < b { a } else { b }` (see the module documentation).
#[inline(always)]
pub fn min4(a: [f32; 4], b: [f32; 4]) -> [f32; 4] {
    f32x4::from(a).fast_min(f32x4::from(b)).to_array()
}

/// [`min4`] of lanes 0..3, and lane 3 of `b` read as a `u32` count plus one, in one SIMD
/// register: a bin's lower corner with its count in lane 3 is updated by one 16-byte store
/// (a separate 4-byte store of the count made the next update of the same bin, whose 16-byte
/// load then spans two stores, miss store-to-load forwarding). Lane 3 of `a` must be `+inf`.
#[inline(always)]
pub fn min4_count(a: [f32; 4], b: [f32; 4]) -> [f32; 4] {
    let m = f32x4::from(a).fast_min(f32x4::from(b));
    let counted: u32x4 = bytemuck::cast::<f32x4, u32x4>(m) + u32x4::from([0, 0, 0, 1]);
    bytemuck::cast(counted)
}

/// Lane-wise `if a > b { a } else { b }` (see the module documentation).
#[inline(always)]
pub fn max4(a: [f32; 4], b: [f32; 4]) -> [f32; 4] {
    f32x4::from(a).fast_max(f32x4::from(b)).to_array()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simd_equals_the_scalar_rule_bit_for_bit() {
        // Every value the builder can meet: finite, infinite, subnormal (a bin's count bits
        // sit in lane 3), never NaN or -0.0.
        let values = [
            0.0,
            1.0,
            -1.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::from_bits(1),
            f32::from_bits(7),
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
        ];
        for &x in &values {
            for &y in &values {
                let (a, b) = ([x, y, x, y], [y, x, x, y]);
                let min: [u32; 4] =
                    std::array::from_fn(|i| if a[i] < b[i] { a[i] } else { b[i] }.to_bits());
                let max: [u32; 4] =
                    std::array::from_fn(|i| if a[i] > b[i] { a[i] } else { b[i] }.to_bits());
                assert_eq!(min4(a, b).map(f32::to_bits), min, "{x} {y}");
                assert_eq!(max4(a, b).map(f32::to_bits), max, "{x} {y}");
                let counted = min4_count([x, y, x, f32::INFINITY], [y, x, x, f32::from_bits(41)]);
                assert_eq!(
                    counted[..3].iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    min[..3]
                );
                assert_eq!(counted[3].to_bits(), 42);
            }
        }
    }
}
