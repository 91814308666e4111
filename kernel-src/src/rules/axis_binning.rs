//! Binning of one node on all three axes: the quarter-space centroid, the bin fractions
//! `fl(k / B)` and the thresholds `extent * F[k]` a centroid is compared against (template
//! partial `axis_binning.wgsl.tera`).

#[allow(unused_imports)]
use super::*;

/// The centroid of a triangle box, scaled by 1/2 ("quarter space": `(min + max) / 4`).
///
/// Scaling keeps every difference of two such values finite even for coordinates near
/// `f32::MAX`, and the two products by 0.25 are exact, so fused and unfused evaluation agree.
#[inline]
pub fn centroid_quarter(b: &Aabb) -> [f32; 3] {
    [
        b.min[0] * 0.25 + b.max[0] * 0.25,
        b.min[1] * 0.25 + b.max[1] * 0.25,
        b.min[2] * 0.25 + b.max[2] * 0.25,
    ]
}

/// The bin fractions `F[k] = fl(k / bins)` for `k = 0..bins`, correctly rounded.
///
/// These are the constants baked into the WGSL variants for a bin count.
pub fn bin_fractions(bins: u32) -> Vec<f32> {
    (0..bins).map(|k| k as f32 / bins as f32).collect()
}

/// Thresholds per chunk of an [`AxisBinning`]: sixteen compares that vectorize into four SIMD
/// compares (or one on wider machines).
const CHUNK: usize = 16;

/// Binning of one axis of one node.
///
/// Definition: with `d = c - origin` (one rounded subtraction) and thresholds
/// `t[k] = extent * F[k]`, the bin of `c` is the number of `k` in `1..bins` with `d >= t[k]`.
/// [`AxisBinning::bin`] counts exactly that, sixteen thresholds at a time (straight-line SIMD
/// compares). The CPU executor's hot loops use `sahbvh_cpu`'s binner instead, which guesses the
/// bin with one multiply and confirms the guess by its distance to the bin boundaries or by its
/// two thresholds (tested equal to this).
#[derive(Clone, Debug)]
pub struct AxisBinning {
    origin: f32,
    /// Chunks of sixteen thresholds that hold `t[1..bins]`.
    chunks: usize,
    /// `t[k + 1]` at index `k`, `+inf` after `t[bins - 1]`.
    thresholds: [[f32; CHUNK]; MAX_BINS as usize / CHUNK],
}

impl AxisBinning {
    /// Binning over the centroid range `[cmin, cmax]` (quarter space) with the given fractions.
    pub fn new(cmin: f32, cmax: f32, fractions: &[f32]) -> AxisBinning {
        let bins = fractions.len();
        let extent = cmax - cmin;
        let mut thresholds = [[f32::INFINITY; CHUNK]; MAX_BINS as usize / CHUNK];
        for k in 1..bins {
            thresholds[(k - 1) / CHUNK][(k - 1) % CHUNK] = extent * fractions[k];
        }
        AxisBinning {
            origin: cmin,
            chunks: (bins - 1).div_ceil(CHUNK),
            thresholds,
        }
    }

    /// Bin index of a quarter-space centroid coordinate.
    #[inline(always)]
    pub fn bin(&self, c: f32) -> u32 {
        let d = c - self.origin;
        // Four lane counters that each compare adds its 0/1 to (one SIMD compare and one
        // integer subtract of the mask per four thresholds), summed once at the end.
        let mut lanes = [0u32; 4];
        for chunk in &self.thresholds[..self.chunks] {
            for four in chunk.chunks_exact(4) {
                for (n, t) in lanes.iter_mut().zip(four) {
                    *n += (d >= *t) as u32;
                }
            }
        }
        lanes[0] + lanes[1] + lanes[2] + lanes[3]
    }

    /// The threshold `t[k] = extent * F[k]` for `k` in `1..bins`.
    #[inline]
    pub fn threshold(&self, k: u32) -> f32 {
        let i = k as usize - 1;
        self.thresholds[i / CHUNK][i % CHUNK]
    }

    /// The binning origin (the lower end of the centroid range).
    #[inline]
    pub fn origin(&self) -> f32 {
        self.origin
    }

    /// True when a centroid goes left of the plane after bin `split` (its bin is `<= split`).
    #[inline]
    pub fn goes_left(&self, c: f32, split: u32) -> bool {
        let s = split as usize;
        c - self.origin < self.thresholds[s / CHUNK][s % CHUNK]
    }
}

/// The binning of all three axes of a node, from its quarter-space centroid bounds.
#[derive(Clone, Debug)]
pub struct NodeBinning {
    /// Per axis.
    pub axes: [AxisBinning; 3],
}

impl NodeBinning {
    /// Binning for centroid bounds `cb` (quarter space) with the given fractions.
    pub fn new(cb: &Aabb, fractions: &[f32]) -> NodeBinning {
        NodeBinning {
            // Spelled out: `array::from_fn` moved each 260-byte axis through several copies.
            axes: [
                AxisBinning::new(cb.min[0], cb.max[0], fractions),
                AxisBinning::new(cb.min[1], cb.max[1], fractions),
                AxisBinning::new(cb.min[2], cb.max[2], fractions),
            ],
        }
    }

    /// Binning of a refinement round: each axis over its window (an axis out of the search,
    /// `None`, is binned over its whole extent; the split search ignores its bins).
    pub fn windowed(cb: &Aabb, windows: &[Option<BinWindow>; 3], bins: u32) -> NodeBinning {
        let axis = |a: usize| {
            let w = windows[a].unwrap_or(BinWindow::whole(bins));
            AxisBinning::new(cb.min[a], cb.max[a], &w.fractions(bins))
        };
        NodeBinning {
            axes: [axis(0), axis(1), axis(2)],
        }
    }

    /// Bin index on each axis of a triangle with box `b`.
    #[inline]
    pub fn bins_of(&self, b: &Aabb) -> [u32; 3] {
        let c = centroid_quarter(b);
        [
            self.axes[0].bin(c[0]),
            self.axes[1].bin(c[1]),
            self.axes[2].bin(c[2]),
        ]
    }
}
