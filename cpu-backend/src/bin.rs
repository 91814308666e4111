//! Step 1 of a level, kernel `bin`: per work group bins of its share of a node's references,
//! over the node's whole centroid extent or, in a refinement round, the windows of the last
//! round (`bin_refs_windowed`); and the references as a stream read ahead.

use crate::binner::Binner;
use crate::lanes::{max4, min4, min4_count};
use multiversion::multiversion;
use sahbvh_kernels::rules::SplitSearch;
use sahbvh_kernels::{Bin, PrimRef};
use wide::{f32x4, CmpGe, CmpLt};

/// Branch-free [`sahbvh_kernels::layout::ordered_key`] for the hot loops.
#[inline(always)]
pub(crate) fn key(x: f32) -> u32 {
    let bits = x.to_bits();
    bits ^ (((bits as i32) >> 31) as u32 | 0x8000_0000)
}

/// Adds a box, given as four lanes per corner, to a bin. Plain float min/max equals key order
/// here: reference boxes never hold `-0.0` (see `Aabb::of_triangle`) nor NaN, so the bits are
/// those the GPU gets. Lane 3 of the bin's lower corner is its count.
#[inline(always)]
pub(crate) fn bin_add(bin: &mut Bin, min: [f32; 4], max: [f32; 4]) {
    let v: &mut [[f32; 4]; 2] = bytemuck::cast_mut(bin);
    // Lane 3's +inf never wins the min, so the count's bits pass through to be incremented.
    v[0] = min4_count(min, v[0]);
    v[1] = max4(max, v[1]);
}

/// Merges bin `o` into `bin` (same argument as [`bin_add`]).
#[inline(always)]
pub(crate) fn bin_merge(bin: &mut Bin, o: &Bin) {
    let count = bin.count + o.count;
    let ov: &[[f32; 4]; 2] = bytemuck::cast_ref(o);
    let v: &mut [[f32; 4]; 2] = bytemuck::cast_mut(bin);
    v[0] = min4(ov[0], v[0]);
    v[1] = max4(ov[1], v[1]);
    // Lane 3 of the lower corners held the two counts; the sum replaces what min4 kept.
    bin.count = count;
}

/// How many references ahead a [`Stream`] loads (2 KB).
pub(crate) const TOUCH_AHEAD: usize = 64;

/// A run of references read once, in order. Where they come from memory, not cache (a level's
/// binning and partition passes stream 10 MB on conference), each step also loads the
/// reference [`TOUCH_AHEAD`] places ahead in the buffer, so that the loads the loop waits for
/// are already under way: the hardware prefetcher restarts at every 4 KB page, and with it the
/// binning of out-of-cache references took 9.1 ns each instead of 5.2 (microbenchmark).
#[derive(Clone, Copy)]
pub(crate) struct Stream<'a> {
    pub(crate) refs: &'a [PrimRef],
    /// `refs` and what follows it in its buffer (only read ahead).
    ahead: &'a [PrimRef],
}

impl<'a> Stream<'a> {
    /// `buf[range]`, read ahead into the rest of `buf`.
    pub(crate) fn of(buf: &'a [PrimRef], range: std::ops::Range<usize>) -> Self {
        Stream {
            refs: &buf[range.clone()],
            ahead: &buf[range.start..],
        }
    }

    /// References already in cache: nothing to read ahead.
    pub(crate) fn cached(refs: &'a [PrimRef]) -> Self {
        Stream { refs, ahead: &[] }
    }

    #[inline(always)]
    pub(crate) fn for_each(self, mut f: impl FnMut(&PrimRef)) {
        let mut touched = 0u32;
        // One load ahead per pair of references: a 64-byte cache line holds two.
        let mut pairs = self.refs.chunks_exact(2);
        for (i, pair) in pairs.by_ref().enumerate() {
            if let Some(x) = self.ahead.get(2 * i + TOUCH_AHEAD) {
                touched |= x.triangle;
            }
            f(&pair[0]);
            f(&pair[1]);
        }
        pairs.remainder().iter().for_each(f);
        // The loads ahead must happen; their value does not matter.
        std::hint::black_box(touched);
    }
}

/// Bins `refs` into `out` (`3 * B` bins, axis-major). Compiled for AVX2 too (see the crate's
/// *CPU dispatch*).
#[multiversion(targets("x86_64+avx2+bmi1+bmi2+popcnt+lzcnt"))]
pub(crate) fn bin_refs(binner: &Binner, refs: Stream, out: &mut [Bin]) {
    // The kind of binning is asked once, not per reference (the test was some 2% of the
    // build's instructions): round 0 is the common case.
    match binner.whole_offset() {
        Some(offset) => bin_refs_by(|c| binner.bins_of_whole(c, offset), refs, out),
        None => bin_refs_by(|c| binner.bins_of(c), refs, out),
    }
}

/// [`bin_refs`] with the binning's bin function. With 16 bins per axis (the default) each bin
/// index is masked with 15, which changes nothing (every index is below 16) and lets the
/// compiler drop the three bounds checks per reference (a tenth of the loop's instructions).
#[inline(always)]
fn bin_refs_by(bins_of: impl Fn(f32x4) -> [u32; 4], refs: Stream, out: &mut [Bin]) {
    let b = out.len() / 3;
    let (x, rest) = out.split_at_mut(b);
    let (y, z) = rest.split_at_mut(b);
    if b == 16 {
        fn axis(a: &mut [Bin]) -> &mut [Bin; 16] {
            a.try_into().expect("3 * 16 bins")
        }
        bin_axes(bins_of, refs, [axis(x), axis(y), axis(z)], 15);
    } else {
        bin_axes(bins_of, refs, [x, y, z], usize::MAX);
    }
}

/// The loop of [`bin_refs_by`] over the three axes' bins, each bin index masked with `mask`
/// (a constant that keeps every index as it is).
#[inline(always)]
fn bin_axes<A: std::ops::IndexMut<usize, Output = Bin> + ?Sized>(
    bins_of: impl Fn(f32x4) -> [u32; 4],
    refs: Stream,
    [x, y, z]: [&mut A; 3],
    mask: usize,
) {
    refs.for_each(|r| {
        let k = bins_of(Binner::centroid(r)).map(|k| k as usize);
        debug_assert!(k[..3].iter().all(|&k| k & mask == k));
        let (min, max) = Binner::corners(r);
        let (min, max) = (min.to_array(), max.to_array());
        bin_add(&mut x[k[0] & mask], min, max);
        bin_add(&mut y[k[1] & mask], min, max);
        bin_add(&mut z[k[2] & mask], min, max);
    });
}

/// The OR over `refs` of `triangle ^ min_triangle`: what the index-bit fallback splits on
/// ([`rules::index_bit_fallback`]). Only a node without any valid plane needs it, so it is
/// computed for those alone rather than in every binning pass (the GPU's binning kernel
/// computes it on the way; the value is the same).
pub(crate) fn index_bits(refs: &[PrimRef], min_triangle: u32) -> u32 {
    refs.iter()
        .fold(0, |bits, r| bits | (r.triangle ^ min_triangle))
}

/// One axis of a refinement round's binning: its window covers exactly the previous round's
/// bins `split` and `split + 1`, i.e. the offsets `lo <= d < hi` (the previous round's
/// thresholds `t[split]` and `t[split + 2]`, open-ended where those are outside `1..B`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct WindowedAxis {
    pub(crate) lo: f32,
    hi: f32,
    split: u32,
}

impl WindowedAxis {
    /// The windows of `search`'s next round on the axes still in it, over `prev`, the binning
    /// of its last round.
    pub(crate) fn of_search(
        prev: &Binner,
        search: &SplitSearch,
        bins: u32,
    ) -> [Option<WindowedAxis>; 3] {
        let (windows, splits) = (search.windows(), search.last_splits());
        std::array::from_fn(|a| windows[a].map(|_| WindowedAxis::new(prev, a, splits[a], bins)))
    }

    pub(crate) fn new(prev: &Binner, axis: usize, split: u32, bins: u32) -> WindowedAxis {
        WindowedAxis {
            lo: if split == 0 {
                f32::NEG_INFINITY
            } else {
                prev.threshold(axis, split)
            },
            hi: if split + 2 >= bins {
                f32::INFINITY
            } else {
                prev.threshold(axis, split + 2)
            },
            split,
        }
    }
}

/// A refinement round's [`bin_refs`] with the previous round's bins of the same references
/// (`prev`) known: on each axis in the search only the references inside its window are binned,
/// then the previous round's bins below and above the window are merged into the first and the
/// last bin. The same bins as binning every reference (the window's outer thresholds are, bit
/// for bit, the previous round's: `rules::BinWindow`), for the work of the references near the
/// plane. Axes out of the search (`None`) are left empty. Compiled for AVX2 too (see the
/// crate's *CPU dispatch*).
#[multiversion(targets("x86_64+avx2+bmi1+bmi2+popcnt+lzcnt"))]
pub(crate) fn bin_refs_windowed(
    binner: &Binner,
    axes: &[Option<WindowedAxis>; 3],
    prev: &[Bin],
    refs: Stream,
    out: &mut [Bin],
) {
    if axes.iter().all(Option::is_none) {
        // Out of the refinement: the split search reads none of these bins.
        return;
    }
    let b = out.len() / 3;
    // The window tests of the three axes in one SIMD compare, each lane the scalar
    // `lo <= c - origin < hi`; an axis out of the search (and lane 3) has an empty window.
    let bound = |pick: fn(&WindowedAxis) -> f32, empty: f32| {
        f32x4::from(std::array::from_fn::<f32, 4, _>(|a| {
            axes.get(a).copied().flatten().map_or(empty, |w| pick(&w))
        }))
    };
    let lo = bound(|w| w.lo, f32::INFINITY);
    let hi = bound(|w| w.hi, f32::NEG_INFINITY);
    let window = (binner.origin4(), lo, hi);
    // The kind of thresholds is asked once, not per reference.
    match binner.premultiplied_extent() {
        Some(e) => bin_inside(|c| binner.bins_premultiplied(c, e), window, refs, out),
        None => bin_inside(|c| binner.bins_of(c), window, refs, out),
    }
    for (a, w) in axes.iter().enumerate() {
        let Some(w) = w else { continue };
        let prev_axis = &prev[a * b..(a + 1) * b];
        let s = w.split as usize;
        for x in &prev_axis[..s] {
            bin_merge(&mut out[a * b], x);
        }
        for x in &prev_axis[(s + 2).min(b)..] {
            bin_merge(&mut out[a * b + b - 1], x);
        }
    }
}

/// The binning of [`bin_refs_windowed`]: each reference inside the window `(origin, lo, hi)`
/// on some axis is binned on those axes by `bins_of`.
#[inline(always)]
fn bin_inside(
    bins_of: impl Fn(f32x4) -> [u32; 4],
    (origin, lo, hi): (f32x4, f32x4, f32x4),
    refs: Stream,
    out: &mut [Bin],
) {
    let b = out.len() / 3;
    refs.for_each(|r| {
        let cv = Binner::centroid(r);
        let d = cv - origin;
        let inside = (d.cmp_ge(lo) & d.cmp_lt(hi)).move_mask();
        if inside != 0 {
            let k = bins_of(cv);
            let (min, max) = Binner::corners(r);
            let (min, max) = (min.to_array(), max.to_array());
            for a in 0..3 {
                if inside & (1 << a) != 0 {
                    bin_add(&mut out[a * b + k[a] as usize], min, max);
                }
            }
        }
    });
}
