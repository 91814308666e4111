//! From linear radiance to a PNG: exposure, ACES filmic tone mapping, the sRGB transfer curve,
//! and image comparison for tests.

/// Maps linear radiance to display-referred 0..1 with the ACES filmic curve fit of
/// K. Narkowicz (2015): bright emitters roll off to white instead of clipping to flat colour.
#[inline]
pub fn tone_map(x: f32) -> f32 {
    let x = x.max(0.0);
    ((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14)).clamp(0.0, 1.0)
}

/// The sRGB transfer function (IEC 61966-2-1) of a 0..1 linear value.
#[inline]
pub fn srgb_encode(x: f32) -> f32 {
    if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
}

/// One 8-bit sRGB channel of linear radiance `x` at `exposure`.
#[inline]
pub fn to_srgb8(x: f32, exposure: f32) -> u8 {
    (srgb_encode(tone_map(x * exposure)) * 255.0 + 0.5).clamp(0.0, 255.0) as u8
}

/// How two 8-bit images of the same size differ.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImageDiff {
    /// Largest difference of one channel (0..=255).
    pub max_channel: u8,
    /// Mean absolute channel difference.
    pub mean_abs: f64,
    /// Pixels with any channel differing.
    pub pixels_differing: usize,
}

/// Compares two RGB8 buffers of equal length.
pub fn diff_rgb8(a: &[u8], b: &[u8]) -> ImageDiff {
    assert_eq!(a.len(), b.len(), "images of different sizes");
    let mut max_channel = 0;
    let mut sum = 0u64;
    let mut pixels_differing = 0;
    for (pa, pb) in a.chunks_exact(3).zip(b.chunks_exact(3)) {
        let mut any = false;
        for (&x, &y) in pa.iter().zip(pb) {
            let d = x.abs_diff(y);
            max_channel = max_channel.max(d);
            sum += d as u64;
            any |= d != 0;
        }
        pixels_differing += any as usize;
    }
    ImageDiff {
        max_channel,
        mean_abs: sum as f64 / a.len().max(1) as f64,
        pixels_differing,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curves_are_monotonic_and_bounded() {
        assert_eq!(to_srgb8(0.0, 1.0), 0);
        assert_eq!(to_srgb8(1e9, 1.0), 255);
        let mut last = 0;
        for i in 0..1000 {
            let v = to_srgb8(i as f32 / 100.0, 1.0);
            assert!(v >= last);
            last = v;
        }
        // Mid grey stays mid grey-ish (gamma applied: 0.18 linear -> about 140 after the filmic curve).
        assert!(
            (100..160).contains(&to_srgb8(0.18, 1.0)),
            "{}",
            to_srgb8(0.18, 1.0)
        );
        assert!((srgb_encode(1.0) - 1.0).abs() < 1e-6);
    }
}
