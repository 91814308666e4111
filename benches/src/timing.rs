//! Repeated timing: warm-up runs, then the median and the spread of the measured runs.

use std::time::Instant;

/// Timings of one measured operation, in milliseconds.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Timing {
    /// Median over the measured runs.
    pub median_ms: f64,
    /// Fastest measured run.
    pub min_ms: f64,
    /// Slowest measured run.
    pub max_ms: f64,
    /// Measured runs (warm-up excluded).
    pub runs: usize,
}

/// How often to run an operation.
#[derive(Clone, Copy, Debug)]
pub struct Repeats {
    /// Unmeasured runs first (page faults, caches, thread pool start-up).
    pub warmup: usize,
    /// Measured runs.
    pub measured: usize,
}

/// Runs `f` `warmup + measured` times and times the measured runs; returns the timing and the
/// result of the last run.
pub fn measure<R>(repeats: Repeats, mut f: impl FnMut() -> R) -> (Timing, R) {
    for _ in 0..repeats.warmup {
        drop(std::hint::black_box(f()));
    }
    let mut times = Vec::with_capacity(repeats.measured);
    let mut last = None;
    for _ in 0..repeats.measured.max(1) {
        // The previous result is dropped before the clock starts, so freeing it is not timed.
        drop(last.take());
        let t = Instant::now();
        let r = std::hint::black_box(f());
        times.push(t.elapsed().as_secs_f64() * 1e3);
        last = Some(r);
    }
    times.sort_by(f64::total_cmp);
    let timing = Timing {
        median_ms: median(&times),
        min_ms: times[0],
        max_ms: *times.last().expect("at least one run"),
        runs: times.len(),
    };
    (timing, last.expect("at least one run"))
}

/// Median of sorted values (mean of the middle two for an even count).
pub fn median(sorted: &[f64]) -> f64 {
    let n = sorted.len();
    if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(&[1.0, 2.0, 9.0]), 2.0);
        assert_eq!(median(&[1.0, 2.0, 4.0, 9.0]), 3.0);
    }

    #[test]
    fn measure_counts_runs() {
        let mut calls = 0;
        let (t, last) = measure(
            Repeats {
                warmup: 2,
                measured: 3,
            },
            || {
                calls += 1;
                calls
            },
        );
        assert_eq!((calls, last, t.runs), (5, 5, 3));
        assert!(t.min_ms <= t.median_ms && t.median_ms <= t.max_ms);
    }
}
