//! The workspace's one seeded random generator: procedural scenes, test inputs and benchmark
//! rays all draw from it, so a seed means the same numbers on every machine and in every crate.
//!
//! It is ChaCha8 (`chacha20::ChaCha8Rng`) keyed by the seed's little-endian bytes. The key is
//! built here rather than with `SeedableRng::seed_from_u64`, whose seed expansion `rand_core`
//! may change in a future version: ChaCha8 under a given key is fixed forever, and with it every
//! generated scene (`soup:N:seed=S`) and the snapshots and figures taken from them.

use chacha20::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};

/// A seeded stream of random numbers (ChaCha8 keyed by the seed).
#[derive(Debug)]
pub struct SeededRng(ChaCha8Rng);

impl SeededRng {
    /// The stream of `seed` (any value, 0 included).
    pub fn new(seed: u64) -> SeededRng {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&seed.to_le_bytes());
        SeededRng(ChaCha8Rng::from_seed(key))
    }

    /// 32 random bits.
    pub fn next_u32(&mut self) -> u32 {
        self.0.next_u32()
    }

    /// 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in `[0, 1)`: 24 random bits scaled by 2^-24, so every value is exact in `f32`.
    pub fn unit_f32(&mut self) -> f32 {
        (self.next_u32() >> 8) as f32 * (1.0 / 16_777_216.0)
    }

    /// Uniform in `[0, 1)`: 53 random bits scaled by 2^-53, every value exact in `f64`.
    pub fn unit_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
    }

    /// Uniform in `0..n` (`n > 0`), by multiply-shift: bias below 2^-32 for any `n < 2^32`.
    pub fn below(&mut self, n: u32) -> u32 {
        ((self.next_u32() as u64 * n as u64) >> 32) as u32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_per_seed_and_in_range() {
        // (The procedural scenes' snapshots pin the stream itself.)
        let words = |seed| {
            let mut r = SeededRng::new(seed);
            (0..4).map(|_| r.next_u32()).collect::<Vec<_>>()
        };
        assert_eq!(words(7), words(7));
        assert_ne!(words(7), words(8));
        let mut u = SeededRng::new(1);
        for _ in 0..10_000 {
            let (x, y, k) = (u.unit_f32(), u.unit_f64(), u.below(10));
            assert!((0.0..1.0).contains(&x) && (0.0..1.0).contains(&y) && k < 10);
            assert_eq!(x, (x * 16_777_216.0).floor() / 16_777_216.0);
        }
    }
}
