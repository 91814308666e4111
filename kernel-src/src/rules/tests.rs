//! The rules' tests: the fast paths against the definitions, thresholds, windows, costs.

use super::*;

/// The definition, written plainly: quantize every non-empty bin, merge, score every plane.
pub(super) fn choose_split_reference(
    bins: &[Bin],
    tri_bounds: &Aabb,
    index_bits: u32,
) -> SplitDecision {
    let b = bins.len() / 3;
    let q = Quantizer::new(tri_bounds);
    let total: u32 = bins[..b].iter().map(|x| x.count).sum();
    let mut best: Option<(u64, u32, u32, u32)> = None;
    for axis in 0..3 {
        let axis_bins = &bins[axis * b..(axis + 1) * b];
        let mut qb = [QuantBox::EMPTY; MAX_BINS as usize];
        for (q_out, x) in qb.iter_mut().zip(axis_bins) {
            if x.count > 0 {
                *q_out = q.quantize(&x.aabb());
            }
        }
        // Suffix boxes: right side of the plane after bin s is bins s+1..B.
        let mut right = [QuantBox::EMPTY; MAX_BINS as usize];
        let mut acc = QuantBox::EMPTY;
        for s in (1..b).rev() {
            acc.merge(&qb[s]);
            right[s - 1] = acc;
        }
        let mut left = QuantBox::EMPTY;
        let mut n_left = 0u32;
        for s in 0..b - 1 {
            left.merge(&qb[s]);
            n_left += axis_bins[s].count;
            let n_right = total - n_left;
            if n_left == 0 || n_right == 0 {
                continue;
            }
            let cost = split_cost(&left, n_left, &right[s], n_right);
            let replaces = best.is_none_or(|(c, _, _, l)| {
                cost < c || (cost == c && n_left.abs_diff(n_right) < l.abs_diff(total - l))
            });
            if replaces {
                best = Some((cost, axis as u32, s as u32, n_left));
            }
        }
    }
    match best {
        Some((cost, axis, split, n_left)) => SplitDecision {
            axis,
            split,
            left_count: n_left,
            right_count: total - n_left,
            fraction: bin_fractions(b as u32)[split as usize + 1],
            round: 0,
            cost_lo: cost as u32,
            cost_hi: (cost >> 32) as u32,
            window: [0; 3],
            searching: 0,
        },
        None => index_bit_fallback(index_bits),
    }
}

use proptest::prelude::*;

fn reference_bin(d: f32, extent: f32, fr: &[f32]) -> u32 {
    (1..fr.len()).filter(|&k| d >= extent * fr[k]).count() as u32
}

proptest! {
    #[test]
    fn bin_matches_definition(cmin in -1e30f32..1e30, span in 0f32..1e30, t in 0f32..=1.0, bins in 2u32..=64) {
        let cmax = cmin + span;
        let c = cmin + (cmax - cmin) * t;
        let c = c.clamp(cmin, cmax);
        let fr = bin_fractions(bins);
        let ab = AxisBinning::new(cmin, cmax, &fr);
        let k = ab.bin(c);
        prop_assert_eq!(k, reference_bin(c - cmin, cmax - cmin, &fr));
        for s in 0..bins - 1 {
            prop_assert_eq!(ab.goes_left(c, s), k <= s);
        }
    }

    #[test]
    fn quantizer_is_monotonic_and_bounded(min in -1e30f32..1e30, span in 0f32..1e30, t0 in 0f32..=1.0, t1 in 0f32..=1.0) {
        let max = min + span;
        let b = Aabb { min: [min; 3], max: [max; 3] };
        let q = Quantizer::new(&b);
        let (x0, x1) = (min + span * t0.min(t1), min + span * t0.max(t1));
        let (x0, x1) = (x0.clamp(min, max), x1.clamp(min, max));
        prop_assert!(q.lo(0, x0) <= q.lo(0, x1));
        prop_assert!(q.hi(0, x0) <= q.hi(0, x1));
        prop_assert!(q.lo(0, x0) <= q.hi(0, x0));
        prop_assert!(q.hi(0, max) <= QUANT_LEVELS);
        if max * 0.5 - min * 0.5 > 0.0 {
            prop_assert!(q.hi(0, max) >= QUANT_LEVELS / 2, "longest axis spans 2^14..=2^15 cells");
        }
    }
}

#[test]
fn bin_matches_definition_at_the_edges() {
    let tiny = f32::from_bits(1);
    let cases = [
        (0.0, 0.0),
        (1.0, 1.0),
        (0.0, tiny),
        (-tiny, tiny),
        (0.0, f32::MIN_POSITIVE),
        (1e-30, 3e-30),
        (-1e30, 1e30),
        (-f32::MAX / 2.0, f32::MAX / 2.0),
        (1.0, 1.0 + f32::EPSILON),
    ];
    for (cmin, cmax) in cases {
        for bins in [2, 3, 16, 17, 64] {
            let fr = bin_fractions(bins);
            let ab = AxisBinning::new(cmin, cmax, &fr);
            let samples = (0..=64).map(|i| cmin + (cmax - cmin) * (i as f32 / 64.0));
            for c in samples.chain([cmin, cmax, f32::NAN]) {
                let k = ab.bin(c);
                assert_eq!(
                    k,
                    reference_bin(c - cmin, cmax - cmin, &fr),
                    "{cmin} {cmax} {c} {bins}"
                );
                assert!(k < bins);
            }
            // Every threshold itself lands in its own bin, and just below it in the previous.
            for k in 1..bins as usize {
                let t = (cmax - cmin) * fr[k];
                let c = cmin + t;
                assert_eq!(ab.bin(c), reference_bin(c - cmin, cmax - cmin, &fr));
            }
        }
    }
}

#[test]
fn pow2_and_floor_log2_are_exact() {
    for p in -126..=127 {
        assert_eq!(pow2(p), 2f32.powi(p));
        assert_eq!(floor_log2(pow2(p)), p);
        assert_eq!(floor_log2(pow2(p) * 1.999), p);
    }
    assert_eq!(floor_log2(f32::from_bits(1)), -149);
    assert_eq!(QUANT_FLUSH_BELOW, 2f32.powi(-64));
}

#[test]
fn tiny_boxes_use_the_split_scale() {
    let b = Aabb {
        min: [0.0; 3],
        max: [f32::from_bits(8), 0.0, 0.0],
    };
    let q = Quantizer::new(&b);
    assert_eq!(q.hi(0, b.max[0]), QUANT_LEVELS / 2);
    assert_eq!(q.lo(0, 0.0), 0);
}

proptest! {
    #[test]
    fn fast_choose_split_equals_definition(
        bins in 2usize..=64,
        seed in any::<u64>(),
        fill in 0.0f64..1.0,
        scale in prop_oneof![Just(1e-30f32), Just(1.0f32), Just(1e30f32)],
    ) {
        let (all, node) = sample_bins(seed, bins, fill, scale);
        prop_assume!(!node.is_empty());
        // The reference knows nothing of refinement windows.
        let fast = SplitDecision { window: [0; 3], searching: 0, ..choose_split(&all, &node, 5) };
        prop_assert_eq!(fast, choose_split_reference(&all, &node, 5));
    }
}

proptest! {
    /// A refinement window's lowest and highest thresholds are exactly the previous round's
    /// thresholds around the plane (so a window never disagrees with the round before about
    /// which references lie outside it), and its inner thresholds ascend strictly inside.
    #[test]
    fn refinement_windows_nest_exactly(
        cmin in -1e30f32..1e30,
        span in 1e-30f32..1e30,
        bins in prop_oneof![Just(4u32), Just(16u32), Just(64u32)],
        splits in proptest::array::uniform3(0u32..62),
    ) {
        let extent = (cmin + span) - cmin;
        prop_assume!(extent > 0.0 && extent.is_finite());
        let t = |w: &BinWindow, j: u32| extent * w.fraction(j);
        let mut w = BinWindow::whole(bins);
        for (r, s) in splits.iter().enumerate() {
            let s = s % (bins - 1);
            let next = w.refine(s, bins);
            prop_assert_eq!(next.shift, BinWindow::shift_of_round(bins, r as u32 + 1));
            prop_assert_eq!(t(&next, 0).to_bits(), t(&w, s).to_bits());
            prop_assert_eq!(t(&next, bins).to_bits(), t(&w, s + 2).to_bits());
            for j in 1..=bins {
                prop_assert!(next.fraction(j) > next.fraction(j - 1));
            }
            w = next;
        }
        prop_assert_eq!(BinWindow::whole(bins).fractions(bins), bin_fractions(bins));
    }
}

#[test]
fn extreme_ranges_stay_finite() {
    let b = Aabb {
        min: [-f32::MAX; 3],
        max: [f32::MAX; 3],
    };
    let c = centroid_quarter(&b);
    assert!(c.iter().all(|x| x.is_finite()));
    let q = Quantizer::new(&b);
    assert_eq!(q.lo(0, -f32::MAX), 0);
    assert!((QUANT_LEVELS / 2..=QUANT_LEVELS).contains(&q.hi(0, f32::MAX)));
    let ab = AxisBinning::new(-f32::MAX * 0.5, f32::MAX * 0.5, &bin_fractions(16));
    assert_eq!(ab.bin(-f32::MAX * 0.5), 0);
    assert_eq!(ab.bin(f32::MAX * 0.5), 15);
}

#[test]
fn fallback_splits_on_highest_differing_bit() {
    let bins = vec![Bin::EMPTY; 3 * 4];
    let d = choose_split(&bins, &Aabb::point([0.0; 3]), 0b1011);
    assert_eq!(d.axis, SplitDecision::INDEX_BIT);
    assert_eq!(d.split, 3);
    assert!(index_bit_goes_left(0b0111, 3));
    assert!(!index_bit_goes_left(0b1000, 3));
}

proptest! {
    /// `SplitSearch::within`: after round 0, exactly the axes whose best plane costs at most
    /// `best >> w` above the best plane stay in the search (the best axis always does); with
    /// `w = 0` every axis with a valid plane stays.
    #[test]
    fn refinement_keeps_exactly_the_competitive_axes(
        seed in any::<u64>(),
        fill in 0.2f64..1.0,
        within in 0u32..=16,
    ) {
        let bins = 16usize;
        let (all, node) = sample_bins(seed, bins, fill, 1.0);
        prop_assume!(!node.is_empty());
        let total: u32 = all[..bins].iter().map(|b| b.count).sum();
        let mut search = SplitSearch::new(bins as u32, true).within(within);
        search.add_round(&all, &node, total);
        let q = Quantizer::new(&node);
        let costs: Vec<Option<u64>> = (0..3)
            .map(|a| best_on_axis(&all[a * bins..(a + 1) * bins], &q, total).map(|b| b.0))
            .collect();
        let Some(best) = costs.iter().flatten().min().copied() else {
            prop_assert!(search.windows().iter().all(Option::is_none));
            return Ok(());
        };
        for (a, cost) in costs.iter().enumerate() {
            let keep = match cost {
                None => false,
                Some(c) => within == 0 || c - best <= best >> within,
            };
            prop_assert_eq!(search.windows()[a].is_some(), keep, "axis {}", a);
        }
    }
}
