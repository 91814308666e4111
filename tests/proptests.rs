//! Property tests on random and adversarial triangle soups: every tree keeps every invariant,
//! the tree does not depend on rayon's thread count, and no decision depends on the scale.
//!
//! Case counts are small on purpose (CI runs on 2 cores); `PROPTEST_CASES=N` raises them
//! for a longer local run.

use proptest::prelude::*;
use sahbvh::{Backend, BuildConfig, Bvh};
use sahbvh_tests::soup::{Rng, Soup};
use std::sync::OnceLock;

/// The kinds of soup the strategy draws; each stresses another part of the rules.
#[derive(Clone, Copy, Debug)]
enum Shape {
    /// Coordinates on a coarse grid: many equal centroids and box faces (ties).
    Grid,
    /// Triangles drawn from a pool of 1 to 4, as repeated indices: duplicate boxes.
    Duplicates,
    /// One or two axes flattened to `+0.0`/`-0.0`.
    Flat,
    /// An ordinary soup scaled by `10^e`, `e` in -45..=38 (subnormal up to near overflow).
    Scaled,
    /// Centres over the whole finite range, corners at `±f32::MAX`.
    FullRange,
    /// Points and collinear slivers mixed with ordinary triangles.
    Degenerate,
    /// Two clusters 60 orders of magnitude apart in size and place.
    TwoScales,
}

fn shape() -> impl Strategy<Value = Shape> {
    prop_oneof![
        Just(Shape::Grid),
        Just(Shape::Duplicates),
        Just(Shape::Flat),
        Just(Shape::Scaled),
        Just(Shape::FullRange),
        Just(Shape::Degenerate),
        Just(Shape::TwoScales),
    ]
}

/// A soup of `n` triangles of the given shape, drawn from `seed`.
fn make_soup(shape: Shape, n: usize, seed: u64) -> Soup {
    let mut r = Rng::new(seed);
    let mut s = Soup::default();
    let max = f32::MAX as f64;
    let grid = |r: &mut Rng| (r.below(17) as f64 - 8.0) / 4.0;
    match shape {
        Shape::Grid => {
            for _ in 0..n {
                s.push(std::array::from_fn(|_| {
                    std::array::from_fn(|_| grid(&mut r) as f32)
                }));
            }
        }
        Shape::Duplicates => {
            let pool = 1 + r.below(4) as u32;
            for _ in 0..3 * pool {
                s.positions.push(std::array::from_fn(|_| r.signed() as f32));
            }
            for _ in 0..n {
                let k = r.below(pool as u64) as u32;
                s.triangles.push([3 * k, 3 * k + 1, 3 * k + 2]);
            }
        }
        Shape::Flat => {
            let flat = [r.below(2) == 0, r.below(2) == 0, r.below(2) == 0];
            let flat = if flat.iter().all(|&f| f) {
                [true, false, true]
            } else {
                flat
            };
            for _ in 0..n {
                s.push(std::array::from_fn(|_| {
                    std::array::from_fn(|a| {
                        if !flat[a] {
                            r.signed() as f32
                        } else if r.below(2) == 0 {
                            -0.0
                        } else {
                            0.0
                        }
                    })
                }));
            }
        }
        Shape::Scaled => {
            let scale = 10f64.powi(r.below(84) as i32 - 45);
            for _ in 0..n {
                let c: [f64; 3] = std::array::from_fn(|_| r.signed());
                s.push(std::array::from_fn(|_| {
                    std::array::from_fn(|a| {
                        ((c[a] + 0.05 * r.signed()) * scale).clamp(-max, max) as f32
                    })
                }));
            }
        }
        Shape::FullRange => {
            for _ in 0..n {
                s.push(std::array::from_fn(|_| {
                    std::array::from_fn(|_| match r.below(4) {
                        0 => f32::MAX,
                        1 => -f32::MAX,
                        _ => (r.signed() * max) as f32,
                    })
                }));
            }
        }
        Shape::Degenerate => {
            for _ in 0..n {
                let p: [f32; 3] = std::array::from_fn(|_| grid(&mut r) as f32);
                let d: [f32; 3] = std::array::from_fn(|_| grid(&mut r) as f32 * 0.1);
                s.push(match r.below(3) {
                    0 => [p, p, p],
                    1 => [
                        p,
                        std::array::from_fn(|a| p[a] + d[a]),
                        std::array::from_fn(|a| p[a] + 2.0 * d[a]),
                    ],
                    _ => [
                        p,
                        std::array::from_fn(|a| p[a] + d[a]),
                        std::array::from_fn(|a| p[a] - d[(a + 1) % 3]),
                    ],
                });
            }
        }
        Shape::TwoScales => {
            for i in 0..n {
                let (at, size) = if i % 2 == 0 {
                    (1e30, 1e28)
                } else {
                    (1e-30, 1e-32)
                };
                let c: [f64; 3] = std::array::from_fn(|_| r.signed() * at);
                s.push(std::array::from_fn(|_| {
                    std::array::from_fn(|a| (c[a] + r.signed() * size) as f32)
                }));
            }
        }
    }
    s
}

/// Valid configs that reach every tier and reduction path with a few hundred triangles:
/// small work groups, low tier thresholds, small fan-in, refinement rounds (where the bin
/// count allows them) from low node sizes, and SAH leaves.
fn config() -> impl Strategy<Value = BuildConfig> {
    (
        2u32..=64,
        1u32..=32,
        prop_oneof![Just(64u32), Just(128), Just(512)],
        0u32..=1000,
        0u32..=700,
        2u32..=8,
        0u32..=3,
        0u32..=400,
        prop_oneof![Just(0u32), 1u32..=16],
    )
        .prop_map(
            |(bins, leaf_size, tpg, small, large, fan_in, refine, refine_from, sah_range)| {
                // Half the cases keep the fixed rule, the others decide leaves by SAH.
                let max_leaf = (leaf_size + sah_range).min(32);
                let small_below = max_leaf + 1 + small % (tpg.min(512) - max_leaf);
                BuildConfig {
                    bins,
                    leaf_size,
                    max_leaf,
                    triangles_per_group: tpg,
                    small_below,
                    large_above: small_below + large,
                    reduction_fan_in: fan_in,
                    refine: if sahbvh::kernels::rules::refinable_bins(bins) {
                        refine
                    } else {
                        0
                    },
                    // Below small_below too: the small subtrees refine their larger nodes.
                    refine_from: 1 + refine_from % (small_below + 64),
                    // Every axis refined, or only those within 2^-w of the best.
                    refine_within: [0, 1, 5, 16][(refine_from % 4) as usize],
                    ..BuildConfig::paper()
                }
            },
        )
}

/// `PROPTEST_CASES` when set (a longer local run), else the CI default.
fn case_count(ci_default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(ci_default)
}

fn binned(s: &Soup, c: &BuildConfig) -> Bvh {
    sahbvh::build(&s.mesh(), c, Backend::Cpu)
        .unwrap_or_else(|e| panic!("binned build refused valid input: {e}"))
        .bvh
}

fn pools() -> &'static (rayon::ThreadPool, rayon::ThreadPool) {
    static POOLS: OnceLock<(rayon::ThreadPool, rayon::ThreadPool)> = OnceLock::new();
    POOLS.get_or_init(|| {
        let pool = |n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .expect("thread pool")
        };
        (pool(1), pool(5))
    })
}

/// The tree scaled by `2^k`: the same topology, every box corner multiplied exactly.
fn scaled_tree(b: &Bvh, factor: f32) -> Bvh {
    let mut out = b.clone();
    for n in &mut out.nodes {
        n.min = n.min.map(|x| x * factor);
        n.max = n.max.map(|x| x * factor);
    }
    out
}

proptest! {
    #![proptest_config(ProptestConfig { cases: case_count(64), ..ProptestConfig::default() })]

    #[test]
    fn every_tree_keeps_every_invariant(
        shape in shape(),
        n in 1usize..400,
        seed in any::<u64>(),
        cfg in config(),
    ) {
        cfg.validate().unwrap();
        let s = make_soup(shape, n, seed);
        let mesh = s.mesh();
        mesh.check().unwrap();
        let tree = binned(&s, &cfg);
        tree.validate(&mesh, cfg.max_leaf).map_err(|e| TestCaseError::fail(format!("binned: {e}")))?;
        let st = tree.stats(1.0, 1.0);
        prop_assert!(st.sah.is_finite() && st.sah >= 0.0, "binned SAH {}", st.sah);
        prop_assert_eq!(&binned(&s, &cfg), &tree, "binned build is deterministic");

        let sweep = sahbvh_cpu::sweep::build(&mesh, &cfg).unwrap();
        sweep.validate(&mesh, cfg.max_leaf).map_err(|e| TestCaseError::fail(format!("sweep: {e}")))?;
        prop_assert!(sweep.stats(1.0, 1.0).sah.is_finite());
        // Both split down to the same leaf size over the same triangles: same root box.
        prop_assert_eq!(sweep.nodes[0].aabb(), tree.nodes[0].aabb());
    }

    #[test]
    fn the_tree_does_not_depend_on_the_thread_count(
        shape in shape(),
        n in 300usize..3000,
        seed in any::<u64>(),
        cfg in config(),
    ) {
        let s = make_soup(shape, n, seed);
        let (one, five) = pools();
        let a = one.install(|| binned(&s, &cfg));
        let b = five.install(|| binned(&s, &cfg));
        prop_assert_eq!(a.digest(), b.digest());
        prop_assert_eq!(a, b);
    }

    #[test]
    fn power_of_two_scaling_changes_no_decision(
        n in 1usize..600,
        seed in any::<u64>(),
        k in -100i32..=100,
        cfg in config(),
    ) {
        // Coordinates on a 2^-10 grid below 8: scaling by 2^k for |k| <= 100 is exact (no
        // subnormal, no overflow), and every rule is built from exact scalings, one rounding
        // each and comparisons, so every decision must be the same.
        let mut r = Rng::new(seed);
        let mut s = Soup::default();
        for _ in 0..n {
            s.push(std::array::from_fn(|_| {
                std::array::from_fn(|_| (r.below(1 << 14) as f32 - 8192.0) / 1024.0)
            }));
        }
        let factor = 2f32.powi(k);
        let mut big = s.clone();
        for p in &mut big.positions {
            *p = p.map(|x| x * factor);
        }
        prop_assert_eq!(binned(&big, &cfg), scaled_tree(&binned(&s, &cfg), factor));
        let sweep = |x: &Soup| sahbvh_cpu::sweep::build(&x.mesh(), &cfg).unwrap();
        prop_assert_eq!(sweep(&big), scaled_tree(&sweep(&s), factor));
    }
}

/// A finite float of either sign from 32 random bits, at least `4 * f32::MIN_POSITIVE` in
/// magnitude (the range where `rules` promises FMA immunity).
fn normal_above_limit(bits: u32) -> f32 {
    let x = f32::from_bits(bits & 0x7fff_ffff);
    let x = if x.is_finite() { x } else { f32::MAX };
    let x = x.max(4.0 * f32::MIN_POSITIVE);
    if bits >> 31 == 1 {
        -x
    } else {
        x
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: case_count(4096), ..ProptestConfig::default() })]

    /// The claim `rules` rests on: a GPU that fuses `min * 0.25 + max * 0.25` (either product)
    /// or `x * 0.5 - min * 0.5` into an FMA gets the same bits as the CPU's two roundings.
    #[test]
    fn fused_and_unfused_rules_agree_above_the_subnormal_limit(a in any::<u32>(), b in any::<u32>()) {
        let (lo, hi) = (normal_above_limit(a), normal_above_limit(b));
        let (lo, hi) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        let plain = lo * 0.25 + hi * 0.25;
        prop_assert_eq!(plain.to_bits(), lo.mul_add(0.25, hi * 0.25).to_bits());
        prop_assert_eq!(plain.to_bits(), hi.mul_add(0.25, lo * 0.25).to_bits());
        let half = hi * 0.5 - lo * 0.5;
        prop_assert_eq!(half.to_bits(), hi.mul_add(0.5, -(lo * 0.5)).to_bits());
        prop_assert_eq!(half.to_bits(), (-lo).mul_add(0.5, hi * 0.5).to_bits());
    }
}

#[test]
fn fused_centroids_can_differ_below_the_limit() {
    // The documented limit of `rules`, pinned: 6 and 4 times the smallest subnormal. Unfused:
    // round(1.5) + round(1.0) = 2 + 1 = 3 ulps; fused: round(1.5 + 1.0) = round(2.5) = 2 ulps.
    let u = f32::from_bits(1);
    let (lo, hi) = (4.0 * u, 6.0 * u);
    assert_eq!(
        sahbvh::kernels::rules::centroid_quarter(&sahbvh::kernels::Aabb {
            min: [lo; 3],
            max: [hi; 3]
        })[0]
            .to_bits(),
        3
    );
    assert_eq!(hi.mul_add(0.25, lo * 0.25).to_bits(), 2);
}
