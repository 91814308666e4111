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

/// Two operations timed in alternation, for a ratio that the machine's drifting load moves
/// less than it moves two timings taken apart.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Paired {
    /// Pairs measured.
    pub pairs: usize,
    /// Median over the pairs of `time(a) / time(b)`.
    pub median_ratio: f64,
    /// Smallest and largest pair ratio.
    pub min_ratio: f64,
    /// See `min_ratio`.
    pub max_ratio: f64,
    /// Median time of `a` and of `b` over the pairs, in milliseconds.
    pub a_median_ms: f64,
    /// See `a_median_ms`.
    pub b_median_ms: f64,
}

/// Runs `a` and `b` once each unmeasured, then `pairs` times each, alternating which goes
/// first (a b, b a, ...), and compares the two runs of every pair.
pub fn measure_paired<RA, RB>(
    pairs: usize,
    mut a: impl FnMut() -> RA,
    mut b: impl FnMut() -> RB,
) -> Paired {
    // The result is dropped after the clock stops, as in `measure`.
    fn time<R>(f: &mut impl FnMut() -> R) -> f64 {
        let t = Instant::now();
        let r = std::hint::black_box(f());
        let ms = t.elapsed().as_secs_f64() * 1e3;
        drop(r);
        ms
    }
    time(&mut a);
    time(&mut b);
    let (mut ta, mut tb, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..pairs.max(1) {
        let (x, y) = if i % 2 == 0 {
            let x = time(&mut a);
            (x, time(&mut b))
        } else {
            let y = time(&mut b);
            (time(&mut a), y)
        };
        ta.push(x);
        tb.push(y);
        ratios.push(x / y);
    }
    for v in [&mut ta, &mut tb, &mut ratios] {
        v.sort_by(f64::total_cmp);
    }
    Paired {
        pairs: ratios.len(),
        median_ratio: median(&ratios),
        min_ratio: ratios[0],
        max_ratio: ratios[ratios.len() - 1],
        a_median_ms: median(&ta),
        b_median_ms: median(&tb),
    }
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
    fn paired_runs_alternate_and_compare() {
        let log = std::cell::RefCell::new(String::new());
        let run = |name: char, ms: u64| {
            let log = &log;
            move || {
                log.borrow_mut().push(name);
                std::thread::sleep(std::time::Duration::from_millis(ms));
            }
        };
        let p = measure_paired(4, run('a', 2), run('b', 1));
        // One unmeasured run each, then the pairs with the order swapped every pair.
        assert_eq!(log.borrow().as_str(), "ababbaabba");
        assert_eq!(p.pairs, 4);
        assert!(p.min_ratio <= p.median_ratio && p.median_ratio <= p.max_ratio);
        // A sleep lasts at least as long as asked.
        assert!(p.a_median_ms >= 2.0 && p.b_median_ms >= 1.0, "{p:?}");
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
