//! The split search: the best plane of a node over its binning rounds, axes and bins, the
//! candidate order, and the index-bit fallback (the partial `split_search.wgsl.tera`, run by
//! every work group of a task at the start of the GPU's refined `bin` and of `partition`, and
//! per node by `small`).

#[allow(unused_imports)]
use super::*;

/// True when a candidate of cost `cost` with `n_left` of `total` on its left replaces `best`
/// (cost, n_left) in candidate order: cheaper, or as cheap and more balanced.
#[inline]
pub fn better(best: Option<(u64, u32)>, cost: u64, n_left: u32, total: u32) -> bool {
    let imbalance = |l: u32| l.abs_diff(total - l);
    best.is_none_or(|(c, l)| cost < c || (cost == c && imbalance(n_left) < imbalance(l)))
}

/// The best candidate plane of one axis in one binning round: `(cost, split, n_left)`.
pub type AxisBest = (u64, u32, u32);

/// The cheapest valid plane on one axis of a node's reduced bins (`axis_bins`, `B` bins), under
/// the grid `q`, with `total` references in the node, by the definition: every non-empty bin
/// quantized ([`Quantizer::quantize`]), the planes scored in order ([`split_cost`]) and the
/// first of the cheapest, most balanced kept ([`better`]): cheaper, then more balanced, then
/// the lower bin. `None` when no plane has references on both sides.
pub fn best_on_axis(axis_bins: &[Bin], q: &Quantizer, total: u32) -> Option<AxisBest> {
    let b = axis_bins.len();
    let mut boxes = [QuantBox::EMPTY; MAX_BINS as usize];
    for (out, x) in boxes.iter_mut().zip(axis_bins) {
        if x.count > 0 {
            *out = q.quantize(&x.aabb());
        }
    }
    // Right side of the plane after bin s: bins s + 1 .. B.
    let mut right = [QuantBox::EMPTY; MAX_BINS as usize];
    let mut acc = QuantBox::EMPTY;
    for s in (1..b).rev() {
        acc.merge(&boxes[s]);
        right[s - 1] = acc;
    }
    let mut best: Option<AxisBest> = None;
    let mut left = QuantBox::EMPTY;
    let mut n_left = 0u32;
    for s in 0..b.saturating_sub(1) {
        left.merge(&boxes[s]);
        n_left += axis_bins[s].count;
        let n_right = total - n_left;
        if n_left == 0 || n_right == 0 {
            continue;
        }
        let cost = split_cost(&left, n_left, &right[s], n_right);
        if better(best.map(|(c, _, l)| (c, l)), cost, n_left, total) {
            best = Some((cost, s as u32, n_left));
        }
    }
    best
}

/// Random reduced bins of a node, for property tests of split searches (the definition's and
/// faster ones): `bins` bins per axis, each axis 0 bin filled with probability `fill` by 1..=5
/// copies of a box of extent up to `scale`; axis 1 is axis 0 reversed and axis 2 rotated by
/// one, so that the three axes bin the same triangles. Returns the bins (axis-major) and the
/// node's box (empty when no bin was filled).
pub fn sample_bins(seed: u64, bins: usize, fill: f64, scale: f32) -> (Vec<Bin>, Aabb) {
    let mut rng = crate::rng::SeededRng::new(seed);
    let mut rnd = move || rng.unit_f64();
    let mut all = vec![Bin::EMPTY; 3 * bins];
    let mut node = Aabb::EMPTY;
    for b in all[..bins].iter_mut() {
        if rnd() < fill {
            let lo: [f32; 3] = std::array::from_fn(|_| (rnd() as f32) * scale);
            let hi: [f32; 3] = std::array::from_fn(|a| lo[a] + (rnd() as f32) * scale * 0.3);
            let bb = Aabb { min: lo, max: hi };
            let n = 1 + (rnd() * 5.0) as u32;
            for _ in 0..n {
                b.add(&bb);
            }
            node.merge(&bb);
        }
    }
    for i in 0..bins {
        all[bins + i] = all[bins - 1 - i];
        all[2 * bins + i] = all[(i + 1) % bins];
    }
    (all, node)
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
    /// An axis whose best plane of a round costs more than the best so far by more than
    /// `best >> within` leaves the search (0: every axis stays): see [`SplitSearch::within`].
    within: u32,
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
            within: 0,
        }
    }

    /// The search with refinement only on competitive axes
    /// (`BuildConfig::refine_within`): after each round an axis stays in the search only
    /// while its best plane of that round costs at most `2^-within` more than the best plane
    /// so far, in integers (`cost - best <= best >> within`); `within = 0` keeps every axis.
    /// A plane refined within two bins rarely gains more than a few percent, so an axis
    /// clearly behind cannot win and binning it again is wasted.
    pub fn within(self, within: u32) -> SplitSearch {
        SplitSearch { within, ..self }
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
    /// references (binned by [`SplitSearch::binning`]), each axis by [`best_on_axis`]. Bins of
    /// axes out of the search are not read.
    pub fn add_round(&mut self, bins: &[Bin], tri_bounds: &Aabb, total: u32) {
        self.add_round_by(bins, tri_bounds, total, best_on_axis)
    }

    /// [`SplitSearch::add_round`] with another implementation of [`best_on_axis`] (the CPU
    /// backend's SIMD sweep), which must return what it returns.
    pub fn add_round_by(
        &mut self,
        bins: &[Bin],
        tri_bounds: &Aabb,
        total: u32,
        mut axis_best: impl FnMut(&[Bin], &Quantizer, u32) -> Option<AxisBest>,
    ) {
        let b = self.bins as usize;
        let q = Quantizer::new(tri_bounds);
        self.add_round_with(total, |axis| {
            axis_best(&bins[axis * b..(axis + 1) * b], &q, total)
        })
    }

    /// [`SplitSearch::add_round`] given each axis' [`best_on_axis`] by `axis_best(axis)`
    /// (called only for axes in the search, in axis order), however it was found: the CPU
    /// backend finds that of a node of a few references from the references themselves, without
    /// bins. It must return what [`best_on_axis`] returns for the round's bins of that axis under
    /// the node's [`Quantizer`].
    pub fn add_round_with(
        &mut self,
        total: u32,
        mut axis_best: impl FnMut(usize) -> Option<AxisBest>,
    ) {
        let round = self.rounds;
        let mut round_cost = [0u64; 3];
        for axis in 0..3 {
            let Some(window) = self.next[axis] else {
                continue;
            };
            match axis_best(axis) {
                Some((cost, split, n_left)) => {
                    round_cost[axis] = cost;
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
        if let (Some(best), true) = (self.best, self.within > 0) {
            let slack = best.0 >> self.within;
            for (next, cost) in self.next.iter_mut().zip(round_cost) {
                if next.is_some() && cost - best.0 > slack {
                    *next = None;
                }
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

/// Chooses the split of a node from its reduced bins, in one round and without refinement (as
/// for a node below `refine_from`: the decision leaves every axis out of the search).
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
