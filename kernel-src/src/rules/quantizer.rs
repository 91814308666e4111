//! The SAH cost in integers: bin boxes quantized onto a power-of-two grid over the node's box,
//! their areas and `area * count` sums (template partial `split_search.wgsl.tera`).

#[allow(unused_imports)]
use super::*;

/// Resolution of the grid the SAH cost is evaluated on (per axis, over the node's box).
pub const QUANT_LEVELS: u32 = 1 << 15;

/// Quantizer of coordinates onto an isotropic power-of-two grid over a node's box: the same
/// cell size on every axis (so grid areas stay proportional to surface areas), chosen so the
/// longest axis spans `2^14 ..= 2^15` cells.
///
/// Definition, per axis `a`, with every step exact or a single rounded operation:
/// - `d = x * 0.5 - min[a] * 0.5` (half space, so nothing overflows; one rounding; the products
///   are exact, so a fused evaluation gives the same `d`);
/// - `e` = the largest `d` of the box's `max` corner over the axes, and `E = floor(log2 e)` read
///   from its bits; the cell size is `2^(E - 14)`;
/// - `X = d * 2^(14 - E)` (an exact scaling; split into two factors `>= 1` when the power
///   exceeds 2^127), and `X = 0` when `X < 2^-64` (so a GPU that flushes subnormals agrees);
/// - `lo(x) = floor(X)`, `hi(x) = ceil(X)`, both in `0..=2^15`.
///
/// Monotonic in `x`, so quantizing bins and then merging equals merging and then quantizing.
/// A box without positive extent quantizes everything to 0.
#[derive(Clone, Debug)]
pub struct Quantizer {
    /// Half the box's lower corner: a cell is `(x * 0.5 - origin_half) * scale0 * scale1`
    /// (public for SIMD implementations of [`Quantizer::lo`] and [`Quantizer::hi`], such as the
    /// CPU backend's).
    pub origin_half: [f32; 3],
    /// First factor of the grid's scale.
    pub scale0: f32,
    /// Second factor of the grid's scale.
    pub scale1: f32,
    /// False for an empty or point box: every cell is 0.
    pub active: bool,
}

/// `2^p` for `p` in `-126..=127`, built from bits (no `powi`, identical on every backend).
#[inline]
pub fn pow2(p: i32) -> f32 {
    f32::from_bits(((p + 127) as u32) << 23)
}

/// `floor(log2(x))` of a positive finite float, from its bits (subnormals included).
#[inline]
pub fn floor_log2(x: f32) -> i32 {
    let b = x.to_bits();
    if b >= 0x0080_0000 {
        (b >> 23) as i32 - 127
    } else {
        31 - b.leading_zeros() as i32 - 149
    }
}

/// Values of `X` below this (2^-64) are taken as 0 (see [`Quantizer`]); the kernels bake the same constant.
pub const QUANT_FLUSH_BELOW: f32 = 5.421_011e-20; // 2^-64, exactly

impl Quantizer {
    /// Quantizer over the box `b`.
    pub fn new(b: &Aabb) -> Quantizer {
        let origin_half = b.min.map(|m| m * 0.5);
        let mut e = 0.0f32;
        for a in 0..3 {
            let d = b.max[a] * 0.5 - origin_half[a];
            if d > e {
                e = d;
            }
        }
        if e <= 0.0 || !e.is_finite() {
            return Quantizer {
                origin_half,
                scale0: 0.0,
                scale1: 0.0,
                active: false,
            };
        }
        let p = 14 - floor_log2(e);
        let (scale0, scale1) = if p > 127 {
            (pow2(127), pow2(p - 127))
        } else {
            (pow2(p), 1.0)
        };
        Quantizer {
            origin_half,
            scale0,
            scale1,
            active: true,
        }
    }

    #[inline]
    fn cell(&self, a: usize, x: f32) -> f32 {
        let d = x * 0.5 - self.origin_half[a];
        let xq = d * self.scale0 * self.scale1;
        if xq < QUANT_FLUSH_BELOW {
            0.0
        } else {
            xq
        }
    }

    /// Grid index at or below `x` on axis `a`.
    #[inline]
    pub fn lo(&self, a: usize, x: f32) -> u32 {
        if !self.active {
            return 0;
        }
        // X is non-negative and below 2^15 + 1, so truncation is floor (and cheaper than the
        // libm call `floor` becomes without SSE4.1).
        (self.cell(a, x) as u32).min(QUANT_LEVELS)
    }

    /// Grid index at or above `x` on axis `a`.
    #[inline]
    pub fn hi(&self, a: usize, x: f32) -> u32 {
        if !self.active {
            return 0;
        }
        let xq = self.cell(a, x);
        let t = xq as u32;
        (if (t as f32) < xq { t + 1 } else { t }).min(QUANT_LEVELS)
    }

    /// The box of a non-empty bin on the grid: per axis `(lo(min), hi(max))`.
    #[inline]
    pub fn quantize(&self, b: &Aabb) -> QuantBox {
        QuantBox {
            lo: [
                self.lo(0, b.min[0]),
                self.lo(1, b.min[1]),
                self.lo(2, b.min[2]),
            ],
            hi: [
                self.hi(0, b.max[0]),
                self.hi(1, b.max[1]),
                self.hi(2, b.max[2]),
            ],
        }
    }
}

/// A box on the quantization grid. Merging is integer min/max, so quantizing then merging
/// equals merging then quantizing (both `lo` and `hi` are monotonic).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct QuantBox {
    /// Lower grid indices.
    pub lo: [u32; 3],
    /// Upper grid indices.
    pub hi: [u32; 3],
}

impl QuantBox {
    /// The empty grid box.
    pub const EMPTY: QuantBox = QuantBox {
        lo: [u32::MAX; 3],
        hi: [0; 3],
    };

    /// Grows to contain `o`.
    #[inline]
    pub fn merge(&mut self, o: &QuantBox) {
        for a in 0..3 {
            self.lo[a] = self.lo[a].min(o.lo[a]);
            self.hi[a] = self.hi[a].max(o.hi[a]);
        }
    }

    /// Half the surface area on the grid: `dx*dy + dy*dz + dz*dx`, at most `3 * 2^30` (fits u32).
    #[inline]
    pub fn half_area(&self) -> u32 {
        let d: [u32; 3] = std::array::from_fn(|a| self.hi[a].saturating_sub(self.lo[a]));
        d[0] * d[1] + d[1] * d[2] + d[2] * d[0]
    }
}

/// Integer SAH cost of a candidate split: `area(L) * N_L + area(R) * N_R` on the grid.
///
/// `K_T` and `K_I` do not change which candidate is cheapest (every node is split until it
/// holds at most `leaf_size` triangles), so they are left out of the comparison.
#[inline]
pub fn split_cost(left: &QuantBox, n_left: u32, right: &QuantBox, n_right: u32) -> u64 {
    split_cost_of_areas(left.half_area(), n_left, right.half_area(), n_right)
}

/// [`split_cost`] from the two sides' grid half areas.
#[inline]
pub fn split_cost_of_areas(left_area: u32, n_left: u32, right_area: u32, n_right: u32) -> u64 {
    left_area as u64 * n_left as u64 + right_area as u64 * n_right as u64
}
