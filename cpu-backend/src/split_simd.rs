//! The CPU's SIMD split search: each used bin quantized once into four float lanes holding grid
//! integers, and the branch-free sweep over one axis; the same result as the definition,
//! [`rules::best_on_axis`] (tested below on random bins).

use sahbvh_kernels::rules::{
    self, better, split_cost_of_areas, AxisBest, Quantizer, SplitSearch, QUANT_FLUSH_BELOW,
    QUANT_LEVELS,
};
use sahbvh_kernels::{Aabb, Bin, SplitDecision};
use wide::{f32x4, CmpLt};

/// [`rules::best_on_axis`], by the SIMD sweep; scratch on the stack, sized to the bin count.
pub(crate) fn best_on_axis(axis_bins: &[Bin], q: &Quantizer, total: u32) -> Option<AxisBest> {
    // Scratch sized to the bin count: initialising 64 bins' worth was a fifth of the search of
    // a small node.
    if axis_bins.len() <= 16 {
        best_on_axis_with::<16>(axis_bins, q, total)
    } else {
        best_on_axis_with::<{ rules::MAX_BINS as usize }>(axis_bins, q, total)
    }
}

/// [`rules::choose_split`] by the SIMD sweep.
pub(crate) fn choose_split(bins: &[Bin], tri_bounds: &Aabb, index_bits: u32) -> SplitDecision {
    let b = bins.len() / 3;
    let total: u32 = bins[..b].iter().map(|x| x.count).sum();
    let mut search = SplitSearch::new(b as u32, false);
    search.add_round_by(bins, tri_bounds, total, best_on_axis);
    search.decision(total, index_bits)
}

/// [`best_on_axis`] with scratch for `N >= B` bins (only entries written here are read).
fn best_on_axis_with<const N: usize>(
    axis_bins: &[Bin],
    q: &Quantizer,
    total: u32,
) -> Option<AxisBest> {
    let mut grid = [GridBox4::EMPTY; N];
    let mut right_area = [0u32; N];
    // Planes between two consecutive non-empty bins `i < j` all split the same way and
    // cost the same; the lowest, `s = i`, wins the tie. So only the non-empty bins matter.
    // Branch-free compaction: which bins are empty is data, and mispredicted.
    // Bin `i` is written at `n_used <= i < N`.
    let mut used = [0u8; N];
    let mut n_used = 0;
    for (i, x) in axis_bins.iter().enumerate() {
        used[n_used] = i as u8;
        n_used += (x.count > 0) as usize;
    }
    if n_used < 2 {
        return None;
    }
    let used = &used[..n_used];
    // Each used bin is quantized once; the sweeps then merge grid boxes with integer
    // min/max. Quantizing is monotonic, so this equals quantizing the merged float boxes.
    for (u, &i) in used.iter().enumerate() {
        let bin = &axis_bins[i as usize];
        grid[u] = grid4(
            q,
            f32x4::from([bin.min[0], bin.min[1], bin.min[2], 0.0]),
            f32x4::from([bin.max[0], bin.max[1], bin.max[2], 0.0]),
        );
    }
    // Only the right side's area is needed later, so that is all that is kept.
    let mut acc = GridBox4::EMPTY;
    for u in (1..n_used).rev() {
        acc.merge(&grid[u]);
        right_area[u - 1] = acc.half_area();
    }
    // Branch-free over the candidates (which one wins is data, and mispredicted): the first
    // candidate always wins, as no cost reaches `u64::MAX` (at most 3 * 2^30 * 2^32).
    let (mut best_cost, mut best_split, mut best_left) = (u64::MAX, 0u32, 0u32);
    let mut left = GridBox4::EMPTY;
    let mut n_left = 0u32;
    for u in 0..n_used - 1 {
        left.merge(&grid[u]);
        n_left += axis_bins[used[u] as usize].count;
        let cost = split_cost_of_areas(left.half_area(), n_left, right_area[u], total - n_left);
        let wins = better(Some((best_cost, best_left)), cost, n_left, total);
        best_cost = if wins { cost } else { best_cost };
        best_split = if wins { used[u] as u32 } else { best_split };
        best_left = if wins { n_left } else { best_left };
    }
    Some((best_cost, best_split, best_left))
}

/// A box on the quantization grid in four lanes (x, y, z and lane 3 at 0), as floats holding
/// the grid's integers (at most 2^15, so exact), so that merging is one SIMD min and one max
/// on every SIMD level (SSE2 has no 32-bit integer min/max).
#[derive(Clone, Copy)]
struct GridBox4 {
    lo: f32x4,
    hi: f32x4,
}

impl GridBox4 {
    const EMPTY: GridBox4 = GridBox4 {
        lo: f32x4::new([QUANT_LEVELS as f32; 4]),
        hi: f32x4::new([0.0; 4]),
    };

    /// Lane-wise min and max: exact on these values (integers, no NaN, no `-0.0`).
    #[inline(always)]
    fn merge(&mut self, o: &GridBox4) {
        self.lo = self.lo.fast_min(o.lo);
        self.hi = self.hi.fast_max(o.hi);
    }

    /// [`QuantBox::half_area`] of the box (a box that was merged into at least once).
    #[inline(always)]
    fn half_area(&self) -> u32 {
        // `hi >= lo` on every lane of a merged box, and lane 3 is 0 - 0.
        let d = (self.hi - self.lo)
            .fast_trunc_int()
            .to_array()
            .map(|x| x as u32);
        d[0] * d[1] + d[1] * d[2] + d[2] * d[0]
    }
}

/// The grid cell of four lanes (lane 3 is 0), clamped to the grid's top (which
/// [`Quantizer::lo`] and [`Quantizer::hi`] clamp to anyway); the same products in the
/// same order, in SIMD lanes.
#[inline(always)]
fn cells4(q: &Quantizer, x: f32x4) -> f32x4 {
    let origin = f32x4::from([q.origin_half[0], q.origin_half[1], q.origin_half[2], 0.0]);
    let (s0, s1) = if q.active {
        (q.scale0, q.scale1)
    } else {
        (0.0, 0.0)
    };
    let d = x * f32x4::splat(0.5) - origin;
    let xq = d * f32x4::splat(s0) * f32x4::splat(s1);
    let xq = xq
        .cmp_lt(f32x4::splat(QUANT_FLUSH_BELOW))
        .blend(f32x4::ZERO, xq);
    let top = f32x4::splat(QUANT_LEVELS as f32);
    xq.cmp_lt(top).blend(xq, top)
}

/// The grid box of the float box `min..max` (lanes 0..3; lane 3 of each is 0):
/// [`Quantizer::lo`] of the lower corner and [`Quantizer::hi`] of the upper one, as
/// [`Quantizer::quantize`].
#[inline(always)]
fn grid4(q: &Quantizer, min: f32x4, max: f32x4) -> GridBox4 {
    // The cells are in `0..=2^15`: truncation is floor, exact in both directions.
    let lo = cells4(q, min).fast_trunc_int().round_float();
    let c = cells4(q, max);
    let t = c.fast_trunc_int().round_float();
    let hi = t + t.cmp_lt(c).blend(f32x4::ONE, f32x4::ZERO);
    GridBox4 { lo, hi }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn lo4(q: &Quantizer, x: [f32; 4]) -> [u32; 4] {
        let g = grid4(q, f32x4::from(x), f32x4::from(x));
        g.lo.fast_trunc_int().to_array().map(|v| v as u32)
    }

    fn hi4(q: &Quantizer, x: [f32; 4]) -> [u32; 4] {
        let g = grid4(q, f32x4::from(x), f32x4::from(x));
        g.hi.fast_trunc_int().to_array().map(|v| v as u32)
    }

    proptest! {
        #[test]
        fn quantizer_lanes_equal_the_scalar_definition(min in -1e30f32..1e30, span in 0f32..1e30, ts in proptest::array::uniform4(0f32..=1.0)) {
            let max = min + span;
            let b = Aabb { min: [min, min - span, min], max: [max, max, max + span] };
            let q = Quantizer::new(&b);
            let x: [f32; 4] = std::array::from_fn(|a| {
                let a3 = a.min(2);
                (b.min[a3] + (b.max[a3] - b.min[a3]) * ts[a]).clamp(b.min[a3], b.max[a3])
            });
            let xs = [x[0], x[1], x[2], 0.0];
            let (lo, hi) = (lo4(&q, xs), hi4(&q, xs));
            for a in 0..3 {
                prop_assert_eq!(lo[a], q.lo(a, x[a]));
                prop_assert_eq!(hi[a], q.hi(a, x[a]));
            }
        }

        #[test]
        fn simd_split_search_equals_the_definition(
            bins in prop_oneof![Just(2usize), Just(3), Just(8), Just(16), Just(17), Just(64)],
            seed in any::<u64>(),
            fill in 0.0f64..1.0,
            scale in prop_oneof![Just(1e-30f32), Just(1.0f32), Just(1e30f32)],
        ) {
            let (all, node) = rules::sample_bins(seed, bins, fill, scale);
            prop_assume!(!node.is_empty());
            prop_assert_eq!(choose_split(&all, &node, 5), rules::choose_split(&all, &node, 5));
            let q = Quantizer::new(&node);
            let total: u32 = all[..bins].iter().map(|b| b.count).sum();
            for axis in 0..3 {
                let axis_bins = &all[axis * bins..(axis + 1) * bins];
                prop_assert_eq!(best_on_axis(axis_bins, &q, total), rules::best_on_axis(axis_bins, &q, total));
            }
        }
    }
}
