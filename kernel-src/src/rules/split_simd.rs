//! The SIMD fast path of the split search: each used bin quantized once into four float lanes
//! holding grid integers, and the branch-free sweep over one axis. Tested equal to the plain
//! definition ([`QuantBox`], [`split_cost`]) in `tests.rs`.

#[allow(unused_imports)]
use super::*;

/// The best candidate plane of one axis in one binning round: `(cost, split, n_left)`.
pub(super) type AxisBest = (u64, u32, u32);

/// The cheapest valid plane on one axis of a node's reduced bins (`axis_bins`, `B` bins), under
/// the grid `q`, with `total` references in the node: [`choose_split`]'s order (cheaper, then
/// more balanced, then the lower bin). `None` when no plane has references on both sides.
/// `grid` and `right_area` are scratch (only entries written here are read), shared by the
/// axes of a node so that they are initialised once per node.
pub(super) fn best_on_axis<const N: usize>(
    axis_bins: &[Bin],
    q: &Quantizer,
    total: u32,
    grid: &mut [GridBox4; N],
    right_area: &mut [u32; N],
) -> Option<AxisBest> {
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
        grid[u] = q.grid4(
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
pub(super) struct GridBox4 {
    lo: f32x4,
    hi: f32x4,
}

impl GridBox4 {
    pub(super) const EMPTY: GridBox4 = GridBox4 {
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

impl Quantizer {
    /// [`Quantizer::cell`] of four lanes (lane 3 is 0), clamped to the grid's top (which
    /// [`Quantizer::lo`] and [`Quantizer::hi`] clamp to anyway); the same products in the
    /// same order, in SIMD lanes.
    #[inline(always)]
    fn cells4(&self, x: f32x4) -> f32x4 {
        let origin = f32x4::from([
            self.origin_half[0],
            self.origin_half[1],
            self.origin_half[2],
            0.0,
        ]);
        let (s0, s1) = if self.active {
            (self.scale0, self.scale1)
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
    fn grid4(&self, min: f32x4, max: f32x4) -> GridBox4 {
        // The cells are in `0..=2^15`: truncation is floor, exact in both directions.
        let lo = self.cells4(min).fast_trunc_int().round_float();
        let c = self.cells4(max);
        let t = c.fast_trunc_int().round_float();
        let hi = t + t.cmp_lt(c).blend(f32x4::ONE, f32x4::ZERO);
        GridBox4 { lo, hi }
    }

    /// [`Quantizer::lo`] of lanes 0..3 (lane 3: 0).
    #[cfg(test)]
    pub(super) fn lo4(&self, x: [f32; 4]) -> [u32; 4] {
        let g = self.grid4(f32x4::from(x), f32x4::from(x));
        g.lo.fast_trunc_int().to_array().map(|v| v as u32)
    }

    /// [`Quantizer::hi`] of lanes 0..3 (lane 3: 0).
    #[cfg(test)]
    pub(super) fn hi4(&self, x: [f32; 4]) -> [u32; 4] {
        let g = self.grid4(f32x4::from(x), f32x4::from(x));
        g.hi.fast_trunc_int().to_array().map(|v| v as u32)
    }
}
