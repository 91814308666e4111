//! The CPU's SIMD split search: each used bin quantized once into four float lanes holding grid
//! integers, and the branch-free sweep over one axis; the same result as the definition,
//! [`rules::best_on_axis`] (tested below on random bins).

use crate::binner::Binner;
use sahbvh_kernels::rules::{
    self, split_cost_of_areas, AxisBest, Quantizer, SplitSearch, QUANT_FLUSH_BELOW, QUANT_LEVELS,
};
use sahbvh_kernels::{Aabb, Bin, NodeRecord, PrimRef, SplitDecision};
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

/// Round 0 of the split search of a node from its bins (`3 * B`, axis-major), by the SIMD
/// sweep: what [`rules::choose_split`] decides from, before the index bits.
pub(crate) fn search_of_bins(bins: &[Bin], tri_bounds: &Aabb) -> SplitSearch {
    let b = bins.len() / 3;
    let total: u32 = bins[..b].iter().map(|x| x.count).sum();
    let mut search = SplitSearch::new(b as u32, false);
    search.add_round_by(bins, tri_bounds, total, best_on_axis);
    search
}

/// The decision of `search` after its rounds for the node of record `r`, whose references are
/// `refs`: for a node without any valid plane, the index-bit fallback's bit from its references
/// (the OR over them is computed for those nodes only).
pub(crate) fn decide(search: &SplitSearch, r: &NodeRecord, refs: &[PrimRef]) -> SplitDecision {
    let d = search.decision(r.count, 0);
    if d.axis != SplitDecision::INDEX_BIT {
        return d;
    }
    search.decision(r.count, crate::bin::index_bits(refs, r.min_triangle))
}

/// [`best_on_axis`] with scratch for `N >= B` bins (only entries written here are read).
fn best_on_axis_with<const N: usize>(
    axis_bins: &[Bin],
    q: &Quantizer,
    total: u32,
) -> Option<AxisBest> {
    let mut grid = [GridBox4::EMPTY; N];
    let mut counts = [0u32; N];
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
    // Each used bin is quantized once; the sweeps then merge grid boxes with integer
    // min/max. Quantizing is monotonic, so this equals quantizing the merged float boxes.
    for (u, &i) in used[..n_used].iter().enumerate() {
        let bin = &axis_bins[i as usize];
        grid[u] = grid4(
            q,
            f32x4::from([bin.min[0], bin.min[1], bin.min[2], 0.0]),
            f32x4::from([bin.max[0], bin.max[1], bin.max[2], 0.0]),
        );
        counts[u] = bin.count;
    }
    Some(sweep::<N>(
        &grid[..n_used],
        &counts[..n_used],
        &used[..n_used],
        total,
    ))
}

/// The best plane of one axis over its used bins (at least two), in bin order: `grid[u]` and
/// `counts[u]` are the grid box and the count of bin `used[u]`.
#[inline(always)]
fn sweep<const N: usize>(grid: &[GridBox4], counts: &[u32], used: &[u8], total: u32) -> AxisBest {
    let len = used.len();
    // Only the right side's area is needed later, so that is all that is kept.
    let mut right_area = [0u32; N];
    let mut acc = GridBox4::EMPTY;
    for u in (1..len).rev() {
        acc.merge(&grid[u]);
        right_area[u - 1] = acc.half_area();
    }
    // Branch-free over the candidates (which one wins is data, and mispredicted): the first
    // candidate always wins, as no cost reaches `u64::MAX` (at most 3 * 2^30 * 2^32).
    let (mut best_cost, mut best_split, mut best_left) = (u64::MAX, 0u32, 0u32);
    let mut left = GridBox4::EMPTY;
    let mut n_left = 0u32;
    let imbalance = |l: u32| l.abs_diff(total - l);
    for u in 0..len - 1 {
        left.merge(&grid[u]);
        n_left += counts[u];
        let cost = split_cost_of_areas(left.half_area(), n_left, right_area[u], total - n_left);
        // `better` without its branches.
        let wins =
            (cost < best_cost) | ((cost == best_cost) & (imbalance(n_left) < imbalance(best_left)));
        // Masks rather than selects, which the compiler turns into (mispredicted) branches.
        let m = (wins as u64).wrapping_neg();
        best_cost = (cost & m) | (best_cost & !m);
        let m = m as u32;
        best_split = (used[u] as u32 & m) | (best_split & !m);
        best_left = (n_left & m) | (best_left & !m);
    }
    (best_cost, best_split, best_left)
}

/// Nodes of fewer references than this are searched from their references
/// ([`search_of_refs`]) instead of from bins (on conference, 9, 17 and 32 cost about the same
/// instructions; 32 mispredicts the fewest branches).
pub(crate) const SEARCH_OF_REFS_BELOW: usize = 32;

/// Round 0 of the split search of a node of fewer than [`SEARCH_OF_REFS_BELOW`] references
/// (`refs`, binned by `binner` with `bins` bins per axis, `tri_bounds` their box), found without
/// bins: every reference quantized once (its grid box serves all three axes), then per axis
/// each reference merged into the used bin it falls in, placed by rank among the used bins,
/// which gives the used bins' grid boxes and counts in bin order. The same search as binning
/// the references and [`search_of_bins`]: quantizing is monotonic, so the merged grid boxes of a
/// bin's references are the grid box of the bin. A node of 4 references filled and swept 48 bins;
/// it now merges 4 boxes into at most 4 per axis.
pub(crate) fn search_of_refs(
    refs: &[PrimRef],
    binner: &Binner,
    tri_bounds: &Aabb,
    bins: u32,
) -> SplitSearch {
    // Scratch sized to the node, as in `best_on_axis`.
    match refs.len() {
        0..=8 => search_of_refs_with::<8>(refs, binner, tri_bounds, bins),
        9..=16 => search_of_refs_with::<16>(refs, binner, tri_bounds, bins),
        _ => search_of_refs_with::<SEARCH_OF_REFS_BELOW>(refs, binner, tri_bounds, bins),
    }
}

/// [`search_of_refs`] with scratch for at most `N` references.
#[inline(always)]
fn search_of_refs_with<const N: usize>(
    refs: &[PrimRef],
    binner: &Binner,
    tri_bounds: &Aabb,
    bins: u32,
) -> SplitSearch {
    let n = refs.len();
    debug_assert!(n <= N);
    let q = Quantizer::new(tri_bounds);
    let mut grid = [GridBox4::EMPTY; N];
    // Per axis: each reference's bin and the set of used bins.
    let mut bin_of = [[0u8; N]; 3];
    let mut occupied = [0u64; 3];
    for (i, r) in refs.iter().enumerate() {
        let k = binner.bins_of(Binner::centroid(r));
        grid[i] = grid4(
            &q,
            f32x4::from([r.min[0], r.min[1], r.min[2], 0.0]),
            f32x4::from([r.max[0], r.max[1], r.max[2], 0.0]),
        );
        for a in 0..3 {
            bin_of[a][i] = k[a] as u8;
            occupied[a] |= 1 << k[a];
        }
    }
    let mut search = SplitSearch::new(bins, false);
    search.add_round_with(n as u32, |axis| {
        // A bin's place among the used bins is the number of used bins below it: no sort
        // (an insertion sort by bin was about a third of the search, and mispredicted). The
        // places are numbered once per used bin: x86-64's baseline has no `popcnt`, and a
        // population count per reference was some 3.5% of the build's instructions.
        let mut place = [0u8; rules::MAX_BINS as usize];
        let mut used = [0u8; N];
        let mut n_used = 0;
        let mut rest = occupied[axis];
        while rest != 0 {
            let k = rest.trailing_zeros() as u8;
            place[k as usize] = n_used as u8;
            used[n_used] = k;
            n_used += 1;
            rest &= rest - 1;
        }
        if n_used < 2 {
            return None;
        }
        let mut bin_grid = [GridBox4::EMPTY; N];
        let mut counts = [0u32; N];
        for (i, &k) in bin_of[axis][..n].iter().enumerate() {
            let u = place[k as usize] as usize;
            bin_grid[u].merge(&grid[i]);
            counts[u] += 1;
        }
        Some(sweep::<N>(
            &bin_grid[..n_used],
            &counts[..n_used],
            &used[..n_used],
            n as u32,
        ))
    });
    search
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

    /// [`rules::QuantBox::half_area`] of the box (a box that was merged into at least once).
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
    use crate::bin::{bin_refs, index_bits, Stream};
    use crate::partition::SideBounds;
    use proptest::prelude::*;
    use sahbvh_kernels::rng::SeededRng;

    /// `n` references of random boxes of extent up to `scale` (around the origin), a fraction
    /// `coincident` of them copies of an earlier one, all flat in z when `flat` (equal centroids
    /// and empty axes are what the search must get right).
    fn sample_refs(seed: u64, n: usize, coincident: f64, flat: bool, scale: f32) -> Vec<PrimRef> {
        let mut rng = SeededRng::new(seed);
        let mut refs: Vec<PrimRef> = Vec::with_capacity(n);
        for i in 0..n {
            let b = if i > 0 && rng.unit_f64() < coincident {
                refs[rng.below(i as u32) as usize].aabb()
            } else {
                let lo: [f32; 3] = std::array::from_fn(|a| {
                    if flat && a == 2 {
                        1.0
                    } else {
                        (rng.unit_f32() - 0.5) * scale
                    }
                });
                let hi: [f32; 3] = std::array::from_fn(|a| lo[a] + rng.unit_f32() * scale * 0.3);
                Aabb { min: lo, max: hi }
            };
            refs.push(PrimRef::new(1000 + 3 * i as u32, &b));
        }
        refs
    }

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
            let total: u32 = all[..bins].iter().map(|b| b.count).sum();
            prop_assert_eq!(search_of_bins(&all, &node).decision(total, 5), rules::choose_split(&all, &node, 5));
            let q = Quantizer::new(&node);
            for axis in 0..3 {
                let axis_bins = &all[axis * bins..(axis + 1) * bins];
                prop_assert_eq!(best_on_axis(axis_bins, &q, total), rules::best_on_axis(axis_bins, &q, total));
            }
        }

        #[test]
        fn search_of_refs_equals_the_search_of_bins(
            bins in prop_oneof![Just(2u32), Just(3), Just(8), Just(16), Just(17), Just(64)],
            n in 1usize..SEARCH_OF_REFS_BELOW,
            seed in any::<u64>(),
            coincident in 0.0f64..1.0,
            flat in any::<bool>(),
            scale in prop_oneof![Just(1e-30f32), Just(1.0f32), Just(1e30f32)],
        ) {
            let refs = sample_refs(seed, n, coincident, flat, scale);
            let record = SideBounds::of(&refs).record(0, 0, n as u32);
            let (tri, binner) = (record.tri_bounds(), Binner::whole(&record.centroid_bounds(), bins));
            let mut all = vec![Bin::EMPTY; 3 * bins as usize];
            bin_refs(&binner, Stream::cached(&refs), &mut all);
            let index = index_bits(&refs, record.min_triangle);
            prop_assert_eq!(
                search_of_refs(&refs, &binner, &tri, bins).decision(n as u32, index),
                search_of_bins(&all, &tri).decision(n as u32, index)
            );
        }
    }
}
