//! Refinement windows: the part of an axis' centroid extent a binning round divides into its
//! bins, and which bin counts allow refinement rounds.

#[allow(unused_imports)]
use super::*;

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
