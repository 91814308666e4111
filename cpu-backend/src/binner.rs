//! The bin index of a reference on all three axes at once, exactly as
//! [`sahbvh_kernels::rules::AxisBinning::bin`] defines it, for the hot loops.
//!
//! The definition counts the thresholds `t[k] = extent * F[k]` (`k` in `1..B`) at or below the
//! centroid's offset `d = c - origin`. Counting them all costs `B - 1` compares per axis (four
//! SIMD compares and their sums per axis for 16 bins: the binning was a third of a conference
//! build). Here one multiply guesses the bin `k` of each axis, and a check confirms it: in
//! round 0 the guess's distance to the bin boundaries, far larger than every rounding error
//! involved (see [`Binner::bins_of`]); in a refinement round, whose guesses are too large
//! numbers for that, the two thresholds around the guess, computed with the very same
//! single-rounded product as the definition: `k` is the bin exactly when
//! `(k == 0 || d >= t[k]) && (k == B - 1 || d < t[k + 1])` (the thresholds never decrease). A
//! reference whose guess fails the check on some axis (near a threshold, or on an axis whose
//! extent is too small to guess with) is counted the slow way, so the guess decides only the
//! speed, never the bin.

use sahbvh_kernels::rules::{self, BinWindow};
use sahbvh_kernels::{Aabb, PrimRef};
use wide::{f32x4, CmpEq, CmpGe, CmpLe, CmpLt};

/// The fraction numerators `(base + k)` are divided by `denominator`: a power of two (exact as
/// a product by its reciprocal) for the windows and for round 0 of a power-of-two bin count, the
/// bin count itself otherwise (`fl(k / B)`, the correctly rounded quotient `bin_fractions` has).
#[derive(Clone, Copy, Debug)]
enum Fractions {
    /// `F = numerator * reciprocal`, the reciprocal being an exact power of two.
    Scaled(f32x4),
    /// [`Fractions::Scaled`] where `extent * reciprocal` is exact on every axis (it is unless
    /// it underflows): the threshold `extent * (numerator * reciprocal)` is then the one
    /// rounding of the same real number as `numerator * (extent * reciprocal)`, one product
    /// per threshold instead of two in the hot loop.
    Premultiplied {
        reciprocal: f32x4,
        scaled_extent: f32x4,
    },
    /// `F = numerator / denominator`, correctly rounded.
    Divided(f32x4),
}

/// Binning of one node in one round, on the three axes (lane 3 is inert).
#[derive(Clone, Copy, Debug)]
pub struct Binner {
    origin: f32x4,
    extent: f32x4,
    /// Guess `k = d * guess_scale + guess_offset` (before clamping to `0..B`).
    guess_scale: f32x4,
    guess_offset: f32x4,
    /// Numerator offset of each axis' window (`base`; 0 in round 0).
    base: f32x4,
    /// `B - 1` per axis; 0 in lane 3 so that lane always passes the check.
    last: f32x4,
    fractions: Fractions,
    bins: u32,
    /// Round 0 only: the guess's offset for the check by distance ([`Binner::bins_of`]).
    whole_offset: Option<f32x4>,
}

/// How far (in bins) a round-0 guess must be from both bin boundaries to be taken without
/// computing the thresholds: far more than the guess's and the thresholds' rounding errors
/// (together below `2^-16` bins for up to 64 bins; see [`Binner::bins_of`]).
const GUESS_MARGIN: f32 = 1.0 / 4096.0;

/// Lanes 0..3 of the centroid, lane 3 zero (the reference's lane 3 holds the triangle number).
const XYZ: [u32; 4] = [u32::MAX, u32::MAX, u32::MAX, 0];

impl Binner {
    /// The binning of round 0 over the centroid bounds `cb` (quarter space): the fractions
    /// `fl(k / bins)` of [`sahbvh_kernels::rules::bin_fractions`].
    pub fn whole(cb: &Aabb, bins: u32) -> Binner {
        let fractions = if bins.is_power_of_two() {
            Fractions::Scaled(f32x4::splat(1.0 / bins as f32))
        } else {
            Fractions::Divided(f32x4::splat(bins as f32))
        };
        let mut binner = Binner::new(cb, bins, [0; 3], [bins as f32; 3], fractions);
        let (scale, extent) = (binner.guess_scale.to_array(), binner.extent.to_array());
        let last = (bins - 1) as f32;
        binner.whole_offset = Some(f32x4::from(std::array::from_fn::<f32, 4, _>(|a| {
            if a == 3 {
                // Lane 3 guesses bin 0 half a bin from its boundaries: it always passes.
                0.5
            } else if scale[a] != 0.0 {
                0.0
            } else if extent[a] == 0.0 {
                // Every threshold is 0 and every centroid in the last bin: half a bin inside it.
                last + 0.5
            } else {
                // No usable scale (a tiny or infinite extent): a guess on a boundary, so the
                // thresholds are counted.
                last
            }
        })));
        binner
    }

    /// The binning of a refinement round: each axis over its window (an axis out of the
    /// search, `None`, over its whole extent; its bins are not read), as
    /// [`sahbvh_kernels::rules::NodeBinning::windowed`].
    pub fn windowed(cb: &Aabb, windows: &[Option<BinWindow>; 3], bins: u32) -> Binner {
        let w = windows.map(|w| w.unwrap_or(BinWindow::whole(bins)));
        let shift = w.map(|w| w.shift as i32);
        let r = shift.map(|s| rules::pow2(-s));
        Binner::new(
            cb,
            bins,
            w.map(|w| w.base),
            shift.map(rules::pow2),
            Fractions::Scaled(f32x4::from([r[0], r[1], r[2], 1.0])),
        )
    }

    fn new(
        cb: &Aabb,
        bins: u32,
        base: [u32; 3],
        denominators: [f32; 3],
        fractions: Fractions,
    ) -> Binner {
        let origin = [cb.min[0], cb.min[1], cb.min[2], 0.0];
        let extent = [
            cb.max[0] - cb.min[0],
            cb.max[1] - cb.min[1],
            cb.max[2] - cb.min[2],
            1.0,
        ];
        let scale: [f32; 4] = std::array::from_fn(|a| {
            if a < 3 {
                guess_scale(denominators[a], extent[a])
            } else {
                0.0
            }
        });
        let last = (bins - 1) as f32;
        let extent = f32x4::from(extent);
        let fractions = match fractions {
            Fractions::Scaled(r) => {
                let scaled = extent * r;
                // Dividing by a power of two is exact: equality means no bit was lost.
                if (scaled / r).cmp_eq(extent).move_mask() == 0b1111 {
                    Fractions::Premultiplied {
                        reciprocal: r,
                        scaled_extent: scaled,
                    }
                } else {
                    fractions
                }
            }
            other => other,
        };
        Binner {
            origin: f32x4::from(origin),
            extent,
            guess_scale: f32x4::from(scale),
            guess_offset: Binner::offsets(&scale, &base, bins),
            base: f32x4::from([base[0] as f32, base[1] as f32, base[2] as f32, 0.0]),
            last: f32x4::from([last, last, last, 0.0]),
            fractions,
            bins,
            whole_offset: None,
        }
    }

    /// The guess's offset per axis: `-base` where the guess scales, and the last bin where it
    /// cannot (a zero extent puts every threshold at 0 and so every centroid in the last bin;
    /// a tiny one is left to the check).
    fn offsets(scale: &[f32; 4], base: &[u32; 3], bins: u32) -> f32x4 {
        f32x4::from(std::array::from_fn::<f32, 4, _>(|a| {
            if a == 3 {
                0.0
            } else if scale[a] == 0.0 {
                (bins - 1) as f32
            } else {
                -(base[a] as f32)
            }
        }))
    }

    /// The thresholds `extent * F` of the numerators `n` and `n + 1` (see [`Fractions`]).
    #[inline(always)]
    fn thresholds(&self, n: f32x4) -> (f32x4, f32x4) {
        let m = n + f32x4::ONE;
        match self.fractions {
            Fractions::Premultiplied { scaled_extent, .. } => {
                premultiplied_thresholds(n, scaled_extent)
            }
            Fractions::Scaled(r) => (self.extent * (n * r), self.extent * (m * r)),
            Fractions::Divided(d) => (self.extent * (n / d), self.extent * (m / d)),
        }
    }

    /// The threshold `t[k]` of axis `a` for `k` in `1..B`.
    pub fn threshold(&self, a: usize, k: u32) -> f32 {
        let n = self.base.to_array()[a] + k as f32;
        let f = match self.fractions {
            Fractions::Scaled(r) | Fractions::Premultiplied { reciprocal: r, .. } => {
                n * r.to_array()[a]
            }
            Fractions::Divided(d) => n / d.to_array()[a],
        };
        self.extent.to_array()[a] * f
    }

    /// The binning origin of axis `a`.
    pub fn origin(&self, a: usize) -> f32 {
        self.origin.to_array()[a]
    }

    /// The origin on the three axes (lane 3: 0).
    pub(crate) fn origin4(&self) -> f32x4 {
        self.origin
    }

    /// The quarter-space centroid of a reference, lane 3 zero (the products by 0.25 are exact,
    /// the sum one rounding: [`sahbvh_kernels::rules::centroid_quarter`]).
    #[inline(always)]
    pub fn centroid(r: &PrimRef) -> f32x4 {
        let v: &[[f32; 4]; 2] = bytemuck::cast_ref(r);
        let quarter = f32x4::splat(0.25);
        // Masked before any arithmetic: the triangle number's bits are a subnormal float, and
        // a product of one takes a microcode assist (it made the binning three times slower).
        let xyz = bytemuck::cast::<[u32; 4], f32x4>(XYZ);
        (f32x4::from(v[0]) & xyz) * quarter + (f32x4::from(v[1]) & xyz) * quarter
    }

    /// The reference's box as two bin corners: lanes 0..3 the box, lane 3 `+inf` in the lower
    /// corner and `-inf` in the upper one, so that min/max into a bin leave its lane 3 alone.
    #[inline(always)]
    pub fn corners(r: &PrimRef) -> (f32x4, f32x4) {
        let v: &[[f32; 4]; 2] = bytemuck::cast_ref(r);
        let xyz = bytemuck::cast::<[u32; 4], f32x4>(XYZ);
        let inf = f32x4::from([0.0, 0.0, 0.0, f32::INFINITY]);
        let neg_inf = f32x4::from([0.0, 0.0, 0.0, f32::NEG_INFINITY]);
        (
            (f32x4::from(v[0]) & xyz) | inf,
            (f32x4::from(v[1]) & xyz) | neg_inf,
        )
    }

    /// The bin of a quarter-space centroid `c` (lane 3 zero) on each axis (lane 3: 0).
    ///
    /// Round 0 checks the guess by its distance to the bin boundaries. With `x = d * B /
    /// extent` (exact), the guess `g = fl(d * fl(B / extent))` is within `2.0001 * 2^-24 * x`
    /// of `x`, and `d >= t[k]` holds exactly when `x >= k * (1 + e)` with `|e| <= 2.0001 *
    /// 2^-24` (the rounding of `t[k] = fl(extent * fl(k / B))`; underflow adds at most
    /// `2^-22` bins, as a usable scale needs `extent >= B * 2^-128`). For `B <= 64` both are
    /// below `2^-17` bins, so a guess at least [`GUESS_MARGIN`] inside bin `k` is bin `k` by
    /// the definition. Refinement rounds (`x` up to `2^19`, where that margin is not enough)
    /// compute the two thresholds around the guess instead.
    #[inline(always)]
    pub fn bins_of(&self, c: f32x4) -> [u32; 4] {
        match self.whole_offset {
            Some(offset) => self.bins_of_whole(c, offset),
            None => self.bins_by_thresholds(c),
        }
    }

    /// Round 0's offset of the guess checked by distance ([`Binner::bins_of_whole`]); `None`
    /// in a refinement round. A pass over many references asks once.
    #[inline(always)]
    pub(crate) fn whole_offset(&self) -> Option<f32x4> {
        self.whole_offset
    }

    /// [`Binner::bins_of`] in round 0, `offset` being [`Binner::whole_offset`].
    #[inline(always)]
    pub(crate) fn bins_of_whole(&self, c: f32x4, offset: f32x4) -> [u32; 4] {
        // Clamped to half a bin above the last bin's start: a guess beyond it lies in the
        // last bin, far from its lower boundary. The clamp keeps a NaN (`minps` returns
        // its second operand when either is NaN), which fails the check.
        let top = self.last + f32x4::splat(0.5);
        let g = top.fast_min((c - self.origin) * self.guess_scale + offset);
        // `g >= 0`: the truncation is the floor.
        let k = g.fast_trunc_int();
        let kf = k.round_float();
        let frac = g - kf;
        let lo_ok = kf.cmp_eq(f32x4::ZERO) | frac.cmp_ge(f32x4::splat(GUESS_MARGIN));
        let hi_ok = kf.cmp_eq(self.last) | frac.cmp_le(f32x4::splat(1.0 - GUESS_MARGIN));
        if (lo_ok & hi_ok).move_mask() == 0b1111 {
            bytemuck::cast(k)
        } else {
            // Near a boundary, or exactly on one: coordinates on a coarse float grid put
            // one reference in a hundred there on conference.
            self.bins_near_boundary(c)
        }
    }

    /// [`Binner::bins_by_thresholds`] out of line, for the round-0 guesses that fail the check
    /// by distance.
    #[cold]
    #[inline(never)]
    fn bins_near_boundary(&self, c: f32x4) -> [u32; 4] {
        self.bins_by_thresholds(c)
    }

    /// Where this binning's thresholds are one product each ([`Fractions::Premultiplied`]),
    /// the extent they multiply: a pass over many references asks once and bins with
    /// [`Binner::bins_premultiplied`].
    #[inline(always)]
    pub(crate) fn premultiplied_extent(&self) -> Option<f32x4> {
        match (self.whole_offset, self.fractions) {
            (None, Fractions::Premultiplied { scaled_extent, .. }) => Some(scaled_extent),
            _ => None,
        }
    }

    /// [`Binner::bins_of`] of a binning whose [`Binner::premultiplied_extent`] is
    /// `scaled_extent`.
    #[inline(always)]
    pub(crate) fn bins_premultiplied(&self, c: f32x4, scaled_extent: f32x4) -> [u32; 4] {
        self.bins_by(c, |n| premultiplied_thresholds(n, scaled_extent))
    }

    /// The bins of `c` from a guess checked against the two thresholds around it.
    #[inline(always)]
    fn bins_by_thresholds(&self, c: f32x4) -> [u32; 4] {
        self.bins_by(c, |n| self.thresholds(n))
    }

    /// [`Binner::bins_by_thresholds`] with this binning's [`Binner::thresholds`] given as
    /// `thresholds`.
    #[inline(always)]
    fn bins_by(&self, c: f32x4, thresholds: impl Fn(f32x4) -> (f32x4, f32x4)) -> [u32; 4] {
        let d = c - self.origin;
        let guess = (d * self.guess_scale + self.guess_offset)
            .fast_max(f32x4::ZERO)
            .fast_min(self.last);
        // The guess is clamped to `0..=B-1` (a NaN product is clamped to 0): no lane needs the
        // saturating conversion.
        let k = guess.fast_trunc_int();
        let kf = k.round_float();
        let n = kf + self.base;
        let (t_lo, t_hi) = thresholds(n);
        let lo_ok = kf.cmp_eq(f32x4::ZERO) | d.cmp_ge(t_lo);
        let hi_ok = kf.cmp_eq(self.last) | d.cmp_lt(t_hi);
        let k: [u32; 4] = bytemuck::cast(k);
        if (lo_ok & hi_ok).move_mask() == 0b1111 {
            k
        } else {
            self.count_thresholds(c)
        }
    }

    /// The definition itself: per axis, the number of thresholds at or below the offset.
    #[cold]
    fn count_thresholds(&self, c: f32x4) -> [u32; 4] {
        let c = c.to_array();
        std::array::from_fn(|a| {
            if a == 3 {
                return 0;
            }
            let d = c[a] - self.origin(a);
            (1..self.bins)
                .filter(|&k| d >= self.threshold(a, k))
                .count() as u32
        })
    }
}

/// The thresholds of the numerators `n` and `n + 1` under [`Fractions::Premultiplied`].
#[inline(always)]
fn premultiplied_thresholds(n: f32x4, scaled_extent: f32x4) -> (f32x4, f32x4) {
    (n * scaled_extent, (n + f32x4::ONE) * scaled_extent)
}

/// The guess scale `denominator / extent`, or 0 where that is not a usable finite number.
fn guess_scale(denominator: f32, extent: f32) -> f32 {
    let s = denominator / extent;
    if extent > 0.0 && s.is_finite() {
        s
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sahbvh_kernels::rules::NodeBinning;

    /// Centroid coordinates that probe every threshold (each one, its neighbours in ulps) and
    /// the ends of the range, for the given binning.
    fn probes(cb: &Aabb, nb: &NodeBinning, bins: u32) -> Vec<[f32; 3]> {
        let mut out = Vec::new();
        for a in 0..3 {
            let mut xs = vec![cb.min[a], cb.max[a]];
            for k in 1..bins {
                let t = nb.axes[a].threshold(k) + nb.axes[a].origin();
                let bits = t.to_bits() as i64;
                for delta in -3i64..=3 {
                    let x = f32::from_bits((bits + delta) as u32);
                    if x >= cb.min[a] && x <= cb.max[a] {
                        xs.push(x);
                    }
                }
            }
            // Inside the bins (the fast path), at eighths of a bin and at random.
            let extent = cb.max[a] - cb.min[a];
            let mut rng = sahbvh_kernels::rng::SeededRng::new((a as u64) << 32 | bins as u64);
            for j in 0..8 * bins + 200 {
                let f = if j < 8 * bins {
                    j as f32 / (8 * bins) as f32
                } else {
                    rng.unit_f32()
                };
                let x = cb.min[a] + extent * f;
                if x >= cb.min[a] && x <= cb.max[a] {
                    xs.push(x);
                }
            }
            for x in xs {
                let mut c = [cb.min[0], cb.min[1], cb.min[2]];
                c[a] = x;
                out.push(c);
            }
        }
        out
    }

    fn check(cb: &Aabb, bins: u32, windows: Option<[Option<BinWindow>; 3]>) {
        let (fast, slow) = match windows {
            None => (
                Binner::whole(cb, bins),
                NodeBinning::new(cb, &rules::bin_fractions(bins)),
            ),
            Some(w) => (
                Binner::windowed(cb, &w, bins),
                NodeBinning::windowed(cb, &w, bins),
            ),
        };
        let nb = slow.clone();
        for c in probes(cb, &nb, bins) {
            let got = fast.bins_of(f32x4::from([c[0], c[1], c[2], 0.0]));
            let want: [u32; 3] = std::array::from_fn(|a| slow.axes[a].bin(c[a]));
            assert_eq!(&got[..3], &want, "{bins} bins over {cb:?}, centroid {c:?}");
            assert_eq!(got[3], 0);
            for a in 0..3 {
                assert_eq!(fast.origin(a), slow.axes[a].origin());
                for k in 1..bins {
                    assert_eq!(
                        fast.threshold(a, k).to_bits(),
                        slow.axes[a].threshold(k).to_bits()
                    );
                }
            }
        }
    }

    #[test]
    fn equals_the_definition_at_every_threshold() {
        let boxes = [
            Aabb {
                min: [0.0, -1.0, 3.5],
                max: [1.0, 7.25, 3.5000005],
            },
            // A zero extent (every centroid in the last bin), a huge and a subnormal one.
            Aabb {
                min: [2.0, -f32::MAX / 2.0, 0.0],
                max: [2.0, f32::MAX / 2.0, f32::from_bits(37)],
            },
            Aabb {
                min: [-1e-30, 1e20, -5.0],
                max: [1e-30, 1.000001e20, -4.999],
            },
            // Extents too small for a usable guess (the thresholds are counted), tiny but
            // usable, and wide.
            Aabb {
                min: [0.0, 1e-37, -3.0],
                max: [f32::MIN_POSITIVE, 1.5e-37, 1e30],
            },
        ];
        for cb in &boxes {
            for bins in [2, 3, 4, 7, 16, 33, 64] {
                check(cb, bins, None);
            }
            for bins in [4u32, 16, 64] {
                let mut w = [Some(BinWindow::whole(bins)); 3];
                for split in [0, bins / 2, bins - 2] {
                    w = w.map(|x| x.map(|x| x.refine(split, bins)));
                    check(cb, bins, Some(w));
                    check(cb, bins, Some([w[0], None, w[2]]));
                }
            }
        }
    }
}
