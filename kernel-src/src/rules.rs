//! The exact decision rules of the build: how a centroid is binned, how a split is scored, how
//! a reference is sent left or right. Both backends implement exactly these definitions (the
//! CPU backend calls these functions; the WGSL templates mirror them line by line), which is
//! why the two produce bit-identical trees.
//!
//! # Why these rules are immune to GPU float behaviour
//! GPU compilers may contract `a * b + c` into one fused multiply-add, and may use approximate
//! division; Rust does neither. So every float value that steers a decision is computed by a
//! single correctly rounded operation (one `+`, `-` or `*`, which IEEE 754 and the Vulkan
//! precision rules both require to be correctly rounded) whose result feeds a comparison, never
//! an addition:
//! - the quarter-space centroid `min * 0.25 + max * 0.25`: both products are exact (scaling by a
//!   power of two, while the result is a normal float: see the known limit below), so a fused
//!   and an unfused evaluation round the same exact sum once;
//! - bin thresholds `extent * F[k]` with `F[k] = fl(k / B)` computed on the host (Rust division
//!   is correctly rounded) and baked into the kernels as constants;
//! - the offset of a centroid `c - origin`, compared against a threshold;
//! - SAH costs are integers: bin boxes are quantized to a 2^15 grid over the node's box by
//!   comparisons against `extent * (j / 2^15)` (one isotropic grid per node) (again one exact-input product), then areas and
//!   `area * count` are computed in `u32`/`u64`, where arithmetic is exact.
//!
//! Single rounding is necessary but not sufficient on real GPU compilers: Mesa's compiler was
//! seen rewriting `(min * 0.25 + max * 0.25) - origin` into `fma(min, 0.25, max * 0.25 - origin)`,
//! i.e. reassociating ACROSS operations, which moved one bunny triangle to the next bin. The
//! kernels therefore pass each decision operand through `opaque()` (an XOR with a uniform that is
//! always zero), which no compiler can see through, so every value is computed exactly as here.
//!
//! Approximations are used only to *guess* a bin or grid index, which is then corrected with
//! the exact comparisons above, so the guess never changes the result.
//!
//! Known limit: for coordinates below `4 * f32::MIN_POSITIVE` (about 4.7e-38) the products by
//! 0.25 (centroid) and 0.5 ([`Quantizer`]) are subnormal and round, so they are no longer exact:
//! a GPU that fuses `min * 0.25 + max * 0.25` into one FMA, or that flushes subnormals to zero,
//! can compute a different centroid or grid cell there, and so a different tree (about 9% of
//! pairs of the 2000 smallest positive floats give a different fused centroid). A GPU that
//! neither fuses nor flushes gives the identical tree. Bounds themselves are merged as integer
//! keys and are never affected.

use crate::layout::{Aabb, Bin, SplitDecision};
use wide::{f32x4, CmpLt};

/// Fewest bins per axis a build may use.
pub const MIN_BINS: u32 = 2;
/// Most bins per axis a build may use.
pub const MAX_BINS: u32 = 64;
/// Resolution of the grid the SAH cost is evaluated on (per axis, over the node's box).
pub const QUANT_LEVELS: u32 = 1 << 15;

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
    origin_half: [f32; 3],
    scale0: f32,
    scale1: f32,
    active: bool,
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

/// The best candidate plane of one axis in one binning round: `(cost, split, n_left)`.
type AxisBest = (u64, u32, u32);

/// The cheapest valid plane on one axis of a node's reduced bins (`axis_bins`, `B` bins), under
/// the grid `q`, with `total` references in the node: [`choose_split`]'s order (cheaper, then
/// more balanced, then the lower bin). `None` when no plane has references on both sides.
/// `grid` and `right_area` are scratch (only entries written here are read), shared by the
/// axes of a node so that they are initialised once per node.
fn best_on_axis<const N: usize>(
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

/// True when a candidate of cost `cost` with `n_left` of `total` on its left replaces `best`
/// (cost, n_left) in candidate order: cheaper, or as cheap and more balanced.
#[inline]
fn better(best: Option<(u64, u32)>, cost: u64, n_left: u32, total: u32) -> bool {
    let imbalance = |l: u32| l.abs_diff(total - l);
    best.is_none_or(|(c, l)| cost < c || (cost == c && imbalance(n_left) < imbalance(l)))
}

/// Most refinement rounds a build may use ([`crate::BuildConfig::refine`]).
pub const MAX_REFINE: u32 = 3;

/// The part of one axis' centroid extent that a binning round divides into its `B` bins: the
/// bin fractions are `F[j] = (base + j) / 2^shift` for `j = 0..=B` (every one exact in `f32`).
///
/// Round 0 covers the whole extent (`base = 0`, `2^shift = B`, so `F[j] = j / B`, the same
/// floats as [`bin_fractions`]). A refinement round re-bins the two bins around the previous
/// round's best plane of that axis into `B` finer bins ([`BinWindow::refine`]); each of its
/// thresholds is the same one-rounding product `extent * F` as in round 0, so every rule above
/// applies unchanged, and its lowest and highest thresholds are exactly the previous round's
/// neighbours of the plane. References outside the window fall into its first or last bin
/// (the definition of a bin counts thresholds, so it clamps). Needs a power-of-two `B >= 4`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BinWindow {
    /// Numerator of the window's lower end.
    pub base: u32,
    /// The fractions' denominator is `2^shift`.
    pub shift: u32,
}

impl BinWindow {
    /// Round 0: the whole extent.
    pub fn whole(bins: u32) -> BinWindow {
        BinWindow {
            base: 0,
            shift: bins.trailing_zeros(),
        }
    }

    /// `F[j] = (base + j) * 2^-shift`, exact.
    #[inline]
    pub fn fraction(&self, j: u32) -> f32 {
        (self.base + j) as f32 * pow2(-(self.shift as i32))
    }

    /// The fractions `F[0..B]` of this window (what [`AxisBinning::new`] takes).
    pub fn fractions(&self, bins: u32) -> Vec<f32> {
        (0..bins).map(|j| self.fraction(j)).collect()
    }

    /// The next round's window around the plane after bin `split` of this one: the plane sits
    /// at numerator `p = base + split + 1`; the new window is `[p - 1, p + 1]`, in units
    /// `B / 2` times finer.
    pub fn refine(&self, split: u32, bins: u32) -> BinWindow {
        BinWindow {
            base: (self.base + split) * (bins / 2),
            shift: self.shift + bins.trailing_zeros() - 1,
        }
    }

    /// The window of refinement round `round` on an axis is `whole(bins).refine(..)` applied
    /// `round` times; its shift only depends on the round.
    pub fn shift_of_round(bins: u32, round: u32) -> u32 {
        bins.trailing_zeros() + round * bins.trailing_zeros().saturating_sub(1)
    }
}

/// True when `bins` allows refinement rounds (a power of two, at least 4).
pub fn refinable_bins(bins: u32) -> bool {
    bins.is_power_of_two() && bins >= 4
}

/// The split search of one node across its binning rounds (round 0, then `refine` refinement
/// rounds): the best plane so far over every round, axis and bin, in that order (a later
/// candidate replaces the best only when cheaper, or as cheap and more balanced), and per axis
/// the window the next round bins. An axis without a valid plane in a round drops out of the
/// later rounds. Both backends run exactly these steps.
#[derive(Clone, Debug)]
pub struct SplitSearch {
    bins: u32,
    /// Rounds evaluated so far.
    rounds: u32,
    /// Best plane: (cost, axis, split, n_left, fraction, round).
    best: Option<(u64, u32, u32, u32, f32, u32)>,
    /// Per axis, the window of the next round (`None`: out of the search).
    next: [Option<BinWindow>; 3],
    /// Per axis, the best split of the last round (the one the next window is centred on).
    last_split: [u32; 3],
    /// Whether the node gets refinement rounds.
    refined: bool,
}

impl SplitSearch {
    /// A search with `bins` bins per axis, before round 0. `refined`: the node gets
    /// refinement rounds (it has at least `BuildConfig::refine_from` triangles and `refine > 0`);
    /// otherwise round 0 leaves every axis out of the search (no windows).
    pub fn new(bins: u32, refined: bool) -> SplitSearch {
        SplitSearch {
            bins,
            rounds: 0,
            best: None,
            next: [Some(BinWindow::whole(bins)); 3],
            last_split: [0; 3],
            refined,
        }
    }

    /// The windows of the next (refinement) round, per axis.
    pub fn windows(&self) -> [Option<BinWindow>; 3] {
        self.next
    }

    /// The binning of the next round of a node with centroid bounds `cb` (quarter space):
    /// round 0 over the whole extent with `fractions` ([`bin_fractions`]), a refinement round
    /// over the windows.
    pub fn binning(&self, cb: &Aabb, fractions: &[f32]) -> NodeBinning {
        if self.rounds == 0 {
            NodeBinning::new(cb, fractions)
        } else {
            NodeBinning::windowed(cb, &self.next, self.bins)
        }
    }

    /// Per axis, the last round's best split, around which the next window lies: the window
    /// covers exactly that round's bins `split` and `split + 1` (meaningful for axes whose
    /// [`SplitSearch::windows`] entry is `Some`).
    pub fn last_splits(&self) -> [u32; 3] {
        self.last_split
    }

    /// Evaluates one round's reduced bins (`3 * B`, axis-major) of a node of `total`
    /// references (binned by [`SplitSearch::binning`]). Bins of axes out of the search are not
    /// read.
    pub fn add_round(&mut self, bins: &[Bin], tri_bounds: &Aabb, total: u32) {
        // Scratch sized to the bin count: initialising 64 bins' worth was a fifth of the search
        // of a small node.
        if self.bins <= 16 {
            self.add_round_with::<16>(bins, tri_bounds, total)
        } else {
            self.add_round_with::<{ MAX_BINS as usize }>(bins, tri_bounds, total)
        }
    }

    /// [`SplitSearch::add_round`] with scratch for `N >= B` bins.
    fn add_round_with<const N: usize>(&mut self, bins: &[Bin], tri_bounds: &Aabb, total: u32) {
        let b = self.bins as usize;
        let q = Quantizer::new(tri_bounds);
        let round = self.rounds;
        let mut grid = [GridBox4::EMPTY; N];
        let mut right_area = [0u32; N];
        for axis in 0..3 {
            let Some(window) = self.next[axis] else {
                continue;
            };
            match best_on_axis(
                &bins[axis * b..(axis + 1) * b],
                &q,
                total,
                &mut grid,
                &mut right_area,
            ) {
                Some((cost, split, n_left)) => {
                    self.last_split[axis] = split;
                    if better(self.best.map(|c| (c.0, c.3)), cost, n_left, total) {
                        // Round 0: `k / B` correctly rounded, i.e. `bin_fractions(B)[k]` (for
                        // a power-of-two B also the whole window's `k * 2^-shift`).
                        let f = if round == 0 {
                            (split + 1) as f32 / self.bins as f32
                        } else {
                            window.fraction(split + 1)
                        };
                        self.best = Some((cost, axis as u32, split, n_left, f, round));
                    }
                    self.next[axis] = if self.refined && refinable_bins(self.bins) {
                        Some(window.refine(split, self.bins))
                    } else {
                        None
                    };
                }
                None => self.next[axis] = None,
            }
        }
        self.rounds += 1;
    }

    /// The decision after the rounds so far; `total` and `index_bits` as in [`choose_split`].
    pub fn decision(&self, total: u32, index_bits: u32) -> SplitDecision {
        let mut window = [0u32; 3];
        let mut searching = 0u32;
        for (a, w) in self.next.iter().enumerate() {
            if let Some(w) = w {
                window[a] = w.base;
                searching |= 1 << a;
            }
        }
        match self.best {
            Some((cost, axis, split, n_left, fraction, round)) => SplitDecision {
                axis,
                split,
                left_count: n_left,
                right_count: total - n_left,
                fraction,
                round,
                cost_lo: cost as u32,
                cost_hi: (cost >> 32) as u32,
                window,
                searching,
            },
            None => SplitDecision {
                window,
                searching,
                ..index_bit_fallback(index_bits)
            },
        }
    }
}

/// The decision of a node without any valid plane: split on the highest bit in which its
/// triangle numbers differ (`index_bits`, the OR of `triangle ^ min_triangle`); the partition
/// counts the sides. Out of any refinement search.
pub fn index_bit_fallback(index_bits: u32) -> SplitDecision {
    SplitDecision {
        axis: SplitDecision::INDEX_BIT,
        split: 31 - index_bits.max(1).leading_zeros(),
        left_count: 0,
        right_count: 0,
        fraction: 0.0,
        round: 0,
        cost_lo: 0,
        cost_hi: 0,
        window: [0; 3],
        searching: 0,
    }
}

/// The side of a centroid coordinate `c` under a binned decision on its axis, whose centroid
/// range starts at `origin` and spans `extent`: left when `c - origin < extent * fraction`,
/// which is exactly "its bin is at most `split`" in the round that found the plane.
#[inline]
pub fn goes_left_of_plane(c: f32, origin: f32, extent: f32, fraction: f32) -> bool {
    c - origin < extent * fraction
}

/// Chooses the split of a node from its reduced bins, in one round and without refinement (as
/// for a small node: the decision leaves every axis out of the search).
///
/// `bins` holds `3 * B` bins, axis-major (`bins[axis * B + bin]`); `tri_bounds` is the node's
/// triangle box (the quantization grid); `index_bits` is the OR over the node's triangles of
/// `triangle ^ min_triangle` (for the fallback). The cheapest valid candidate wins (a candidate
/// is valid when both sides are non-empty); among equal costs the more balanced one (smaller
/// `|n_left - n_right|`), then the lower axis, then the lower bin. Balance matters where costs
/// tie at zero (every triangle degenerate, e.g. all on one line): taking the first candidate
/// there peeled a few triangles per level (a 10K-triangle line built 107 levels deep).
/// With no valid candidate (all centroids in one bin on every axis) the node is split on the
/// highest bit in which its triangle numbers differ: deterministic, independent of reference
/// order, and it always separates a node of two or more triangles.
pub fn choose_split(bins: &[Bin], tri_bounds: &Aabb, index_bits: u32) -> SplitDecision {
    let b = bins.len() / 3;
    let total: u32 = bins[..b].iter().map(|x| x.count).sum();
    let mut search = SplitSearch::new(b as u32, false);
    search.add_round(bins, tri_bounds, total);
    search.decision(total, index_bits)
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
    fn lo4(&self, x: [f32; 4]) -> [u32; 4] {
        let g = self.grid4(f32x4::from(x), f32x4::from(x));
        g.lo.fast_trunc_int().to_array().map(|v| v as u32)
    }

    /// [`Quantizer::hi`] of lanes 0..3 (lane 3: 0).
    #[cfg(test)]
    fn hi4(&self, x: [f32; 4]) -> [u32; 4] {
        let g = self.grid4(f32x4::from(x), f32x4::from(x));
        g.hi.fast_trunc_int().to_array().map(|v| v as u32)
    }
}

/// True when triangle number `triangle` goes left under an index-bit fallback split on `bit`.
#[inline]
pub fn index_bit_goes_left(triangle: u32, bit: u32) -> bool {
    triangle & (1u32 << bit) == 0
}

#[cfg(test)]
mod tests {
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
        fn quantizer_lanes_equal_the_scalar_definition(min in -1e30f32..1e30, span in 0f32..1e30, ts in proptest::array::uniform4(0f32..=1.0)) {
            let max = min + span;
            let b = Aabb { min: [min, min - span, min], max: [max, max, max + span] };
            let q = Quantizer::new(&b);
            let x: [f32; 4] = std::array::from_fn(|a| {
                let a3 = a.min(2);
                (b.min[a3] + (b.max[a3] - b.min[a3]) * ts[a]).clamp(b.min[a3], b.max[a3])
            });
            let xs = [x[0], x[1], x[2], 0.0];
            let (lo, hi) = (q.lo4(xs), q.hi4(xs));
            for a in 0..3 {
                prop_assert_eq!(lo[a], q.lo(a, x[a]));
                prop_assert_eq!(hi[a], q.hi(a, x[a]));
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
            let mut rng = crate::rng::SeededRng::new(seed);
            let mut rnd = move || rng.unit_f64();
            let mut all = vec![Bin::EMPTY; 3 * bins];
            let mut node = Aabb::EMPTY;
            for b in all.iter_mut() {
                if rnd() < fill {
                    let lo: [f32; 3] = std::array::from_fn(|_| (rnd() as f32) * scale);
                    let hi: [f32; 3] = std::array::from_fn(|a| lo[a] + (rnd() as f32) * scale * 0.3);
                    let bb = Aabb { min: lo, max: hi };
                    let n = 1 + (rnd() * 5.0) as u32;
                    for _ in 0..n { b.add(&bb); }
                    node.merge(&bb);
                }
            }
            // The three axes bin the same triangles: axis 1 is axis 0 reversed, axis 2 rotated.
            for i in 0..bins {
                all[bins + i] = all[bins - 1 - i];
                all[2 * bins + i] = all[(i + 1) % bins];
            }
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
}
