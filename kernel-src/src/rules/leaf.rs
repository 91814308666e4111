//! The SAH leaf decision: whether a node of more than `leaf_size` and at most `max_leaf`
//! triangles stays a leaf instead of taking its best split (template stage `small`, function
//! `sah_leaf`).
//!
//! The comparison is the SAH's, `K_I * n * area(node) <= K_T * area(node) + K_I * (n_L *
//! area(L) + n_R * area(R))`, divided by `K_I` and evaluated in integers on the node's
//! quantization grid ([`Quantizer`]), where the split search already scores the right-hand
//! sum ([`split_cost`]): so both backends take the same decision, exactly.

#[allow(unused_imports)]
use super::*;

/// Fixed-point unit of [`traversal_weight`]: `K_T / K_I` in 1/256ths.
pub const TRAVERSAL_WEIGHT_ONE: u32 = 256;

/// Largest [`traversal_weight`] (`K_T / K_I` of 4096): keeps every term of [`sah_leaf`]
/// below 2^53.
pub const MAX_TRAVERSAL_WEIGHT: u32 = 1 << 20;

/// `K_T / K_I` in units of 1/[`TRAVERSAL_WEIGHT_ONE`], rounded, at most
/// [`MAX_TRAVERSAL_WEIGHT`]: the cost of a traversal step against one triangle test, as the
/// leaf decision weighs it. Computed once on the host (the kernels read it as an integer).
pub fn traversal_weight(k_t: f32, k_i: f32) -> u32 {
    let w = (k_t as f64 / k_i as f64 * TRAVERSAL_WEIGHT_ONE as f64).round();
    w.clamp(0.0, MAX_TRAVERSAL_WEIGHT as f64) as u32
}

/// Half the surface area of a node's triangle box on the node's own grid (the grid its split
/// search quantizes bins on): the area every side's area is measured against.
pub fn node_half_area(tri_bounds: &Aabb) -> u32 {
    Quantizer::new(tri_bounds).quantize(tri_bounds).half_area()
}

/// True when a node of `count` triangles (more than `leaf_size`) becomes a leaf instead of
/// taking `decision`, its best split: `count <= max_leaf` and the leaf costs no more than the
/// split by the SAH, `256 n A <= w A + 256 C` with `A` = [`node_half_area`], `w` =
/// [`traversal_weight`] and `C` the decision's cost. A node without a valid plane (the
/// index-bit fallback, whose sides overlap) stays a leaf. With `max_leaf == leaf_size` never
/// called for a node that could be a leaf: the paper's fixed rule.
pub fn sah_leaf(
    count: u32,
    max_leaf: u32,
    tri_bounds: &Aabb,
    decision: &SplitDecision,
    weight: u32,
) -> bool {
    if count > max_leaf {
        return false;
    }
    if decision.axis == SplitDecision::INDEX_BIT {
        return true;
    }
    let area = node_half_area(tri_bounds) as u64;
    let split = decision.cost();
    let one = TRAVERSAL_WEIGHT_ONE as u64;
    area * (count as u64 * one) <= area * weight as u64 + split * one
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;

    fn cube(lo: f32, hi: f32) -> Aabb {
        Aabb {
            min: [lo; 3],
            max: [hi; 3],
        }
    }

    fn decision(cost: u64) -> SplitDecision {
        SplitDecision {
            cost_lo: cost as u32,
            cost_hi: (cost >> 32) as u32,
            ..SplitDecision::zeroed()
        }
    }

    #[test]
    fn traversal_weight_is_fixed_point_and_bounded() {
        assert_eq!(traversal_weight(1.0, 1.0), TRAVERSAL_WEIGHT_ONE);
        assert_eq!(traversal_weight(0.0, 1.0), 0);
        assert_eq!(traversal_weight(1.0, 2.0), 128);
        assert_eq!(traversal_weight(1e30, 1e-30), MAX_TRAVERSAL_WEIGHT);
    }

    #[test]
    fn leaf_when_splitting_does_not_pay() {
        let b = cube(0.0, 1.0);
        let a = node_half_area(&b) as u64;
        assert!(a > 0);
        let w = TRAVERSAL_WEIGHT_ONE;
        // Four triangles: a leaf costs 4A; a split whose sides cover the whole box costs
        // A + 4A (more), one into two sides of a quarter of the area each A + A (less).
        assert!(sah_leaf(4, 8, &b, &decision(4 * a), w));
        assert!(!sah_leaf(4, 8, &b, &decision(a), w));
        // Exactly as dear: the leaf wins.
        assert!(sah_leaf(4, 8, &b, &decision(3 * a), w));
        assert!(!sah_leaf(4, 8, &b, &decision(3 * a - 1), w));
        // Above max_leaf a node always splits.
        assert!(!sah_leaf(9, 8, &b, &decision(9 * a), w));
        // Without a valid plane (all centroids in one bin), the node stays a leaf.
        let fallback = index_bit_fallback(3);
        assert!(sah_leaf(5, 8, &b, &fallback, w));
        // Free traversal: the leaf wins only where a split saves nothing.
        assert!(!sah_leaf(4, 8, &b, &decision(4 * a - 1), 0));
        assert!(sah_leaf(4, 8, &b, &decision(4 * a), 0));
    }

    #[test]
    fn extreme_terms_do_not_overflow() {
        // Largest area, count, weight and cost: every term below 2^53, compared exactly as in
        // 128-bit arithmetic.
        let area = 3u64 << 30;
        let b = cube(0.0, 1.0);
        let grid = node_half_area(&b) as u64;
        assert!(grid <= area);
        for (count, cost) in [(32u32, 32 * area), (32, 0), (2, 2 * area)] {
            let d = decision(cost);
            let one = TRAVERSAL_WEIGHT_ONE as u128;
            let want = grid as u128 * count as u128 * one
                <= grid as u128 * MAX_TRAVERSAL_WEIGHT as u128 + cost as u128 * one;
            assert_eq!(sah_leaf(count, 32, &b, &d, MAX_TRAVERSAL_WEIGHT), want);
        }
    }
}
