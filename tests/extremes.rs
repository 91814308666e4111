//! Numerical extremes through every builder: each case must give a valid tree (or, for the
//! backends that promise it, the identical tree) with a finite SAH cost, never a panic.
//!
//! One table: every case in [`cases`] runs through every builder in [`BUILDERS`]. A builder
//! with `same_tree_as` set must reproduce that builder's tree bit for bit and adds no rows to
//! the snapshot (so the snapshot does not depend on whether a GPU adapter exists); the others
//! add a row (case, config, builder, depth, nodes, SAH) to `extremes__results.snap`.

use sahbvh::{Backend, BuildConfig, Bvh, TriangleMesh};
use sahbvh_tests::soup::{self, Soup};

/// One builder column of the table.
struct Builder {
    /// Column name in the snapshot.
    name: &'static str,
    /// Builds a tree; `Ok(None)` means "not available here" (skipped loudly by the callee).
    build: fn(&TriangleMesh, &BuildConfig) -> Result<Option<Bvh>, String>,
    /// The builder whose tree this one must equal exactly (the backends' contract).
    same_tree_as: Option<&'static str>,
}

/// Every builder the table exercises.
const BUILDERS: &[Builder] = &[
    Builder {
        name: "binned",
        build: binned,
        same_tree_as: None,
    },
    Builder {
        name: "sweep",
        build: sweep,
        same_tree_as: None,
    },
    Builder {
        name: "gpu",
        build: gpu,
        same_tree_as: Some("binned"),
    },
];

/// The GPU backend on the shared test device (kernels compile once per variant); skips loudly
/// without an adapter, and fails instead under `SAHBVH_REQUIRE_GPU=1` (see `gpu_build`).
fn gpu(mesh: &TriangleMesh, cfg: &BuildConfig) -> Result<Option<Bvh>, String> {
    let mut out = Ok(None);
    crate::gpu_build::with_gpu("extremes on the gpu backend", |g| {
        out = g
            .build(mesh, cfg)
            .and_then(|_| Ok(g.read_back()?))
            .map(Some)
            .map_err(|e| e.to_string());
    });
    out
}

fn binned(mesh: &TriangleMesh, cfg: &BuildConfig) -> Result<Option<Bvh>, String> {
    sahbvh::build(mesh, cfg, Backend::Cpu)
        .map(|r| Some(r.bvh))
        .map_err(|e| e.to_string())
}

fn sweep(mesh: &TriangleMesh, cfg: &BuildConfig) -> Result<Option<Bvh>, String> {
    sahbvh_cpu::sweep::build(mesh, cfg)
        .map(Some)
        .map_err(|e| e.to_string())
}

/// A named config variant of the table.
struct Variant {
    name: &'static str,
    config: BuildConfig,
}

fn paper() -> Variant {
    Variant {
        name: "paper",
        config: BuildConfig::paper(),
    }
}

/// The default config: the paper's plus two refinement rounds (windows over tiny, huge and
/// subnormal extents).
fn default() -> Variant {
    Variant {
        name: "default",
        config: BuildConfig::default(),
    }
}

/// The paper's config and the default.
fn paper_and_default() -> Vec<Variant> {
    vec![paper(), default()]
}

/// The non-default parameter extremes: fewest and most bins, smallest and largest leaves, SAH
/// leaves over the widest range of sizes, most refinement rounds at the fewest refinable bins.
fn param_extremes() -> Vec<Variant> {
    let p = BuildConfig::paper();
    vec![
        paper(),
        default(),
        Variant {
            name: "bins=4,refine=3",
            config: BuildConfig {
                bins: 4,
                refine: 3,
                ..p
            },
        },
        Variant {
            name: "bins=2",
            config: BuildConfig { bins: 2, ..p },
        },
        Variant {
            name: "bins=64",
            config: BuildConfig { bins: 64, ..p },
        },
        Variant {
            name: "leaf=1",
            config: p.with_leaf_size(1),
        },
        Variant {
            name: "leaf=32",
            config: p.with_leaf_size(32),
        },
        Variant {
            name: "leaf=1,max_leaf=8",
            config: BuildConfig {
                leaf_size: 1,
                max_leaf: 8,
                ..p
            },
        },
    ]
}

/// One row group of the table: a scene, the configs to run it with, and optional bounds on
/// the depth of the trees built from it.
struct Case {
    name: String,
    soup: Soup,
    variants: Vec<Variant>,
    /// Bound for every builder.
    max_depth: Option<u32>,
    /// Bound for the binned schedule (and so for every builder that must give its tree): the
    /// index-bit fallback halves the triangle-number range per level, whatever the boxes.
    binned_max_depth: Option<u32>,
}

fn case(name: &str, soup: Soup, variants: Vec<Variant>) -> Case {
    Case {
        name: name.into(),
        soup,
        variants,
        max_depth: None,
        binned_max_depth: None,
    }
}

/// `ceil(log2(n))`: the depth of a tree that halves its triangle set at every level.
fn ceil_log2(n: usize) -> u32 {
    usize::BITS - (n.max(1) - 1).leading_zeros()
}

fn cases() -> Vec<Case> {
    let mut v = vec![
        case("single", soup::random(1, 1, 1.0, 0.1), param_extremes()),
        case("two", soup::random(2, 2, 1.0, 0.1), param_extremes()),
        case("two_identical", soup::copies(2), param_extremes()),
    ];
    // Every centroid in one bin on every axis: only the index-bit fallback can split. It
    // halves the triangle-number range per level, so depth <= ceil(log2(n)). Where the boxes
    // are identical too, every SAH candidate ties and the sweep must split in the middle.
    let n = 100_000;
    v.push(Case {
        max_depth: Some(ceil_log2(n)),
        ..case("copies_100k", soup::copies(n), vec![paper()])
    });
    v.push(Case {
        binned_max_depth: Some(ceil_log2(10_000)),
        ..case(
            "same_centroid_nested",
            soup::nested(10_000),
            param_extremes(),
        )
    });
    v.push(Case {
        max_depth: Some(ceil_log2(1000)),
        ..case("coincident_points", soup::coincident(1000), vec![paper()])
    });
    v.extend([
        case("plane_z0", soup::plane(70), param_extremes()),
        case("line_x", soup::line(10_000), param_extremes()),
        case("points", soup::points(10_000, 5), param_extremes()),
        case("collinear", soup::collinear(10_000, 6), paper_and_default()),
        case(
            "zero_area_mixed",
            soup::zero_area_mixed(10_000, 7),
            paper_and_default(),
        ),
        case("signed_zeros", soup::signed_zeros(), param_extremes()),
        case(
            "huge_1e30",
            soup::random(10_000, 8, 1e30, 1e28),
            paper_and_default(),
        ),
        case(
            "huge_max_div_4",
            soup::random(10_000, 9, f32::MAX / 4.0, f32::MAX / 400.0),
            paper_and_default(),
        ),
        case("huge_max", soup::full_range(10_000, 10), param_extremes()),
        case(
            "tiny_1e-30",
            soup::random(10_000, 11, 1e-30, 1e-32),
            paper_and_default(),
        ),
        case("subnormal", soup::subnormal(10_000, 12), param_extremes()),
        case(
            "wide_range_km_mm",
            soup::wide_range(20_000, 13),
            paper_and_default(),
        ),
        case(
            "far_from_origin",
            soup::far_from_origin(10_000, 14),
            paper_and_default(),
        ),
        // Minimal cases on which another backend once diverged (see their docs).
        case(
            "far_from_origin_min",
            soup::far_from_origin_minimal(),
            param_extremes(),
        ),
        case("huge_max_min", soup::full_range_minimal(), param_extremes()),
    ]);
    // Exactly at the tier thresholds of the root (small below 256, large above 32768) and of a
    // work group (512 triangles).
    for n in [255, 256, 257, 512, 513, 32_767, 32_768, 32_769] {
        v.push(case(
            &format!("soup_{n}"),
            soup::random(n, n as u64, 1.0, 0.02),
            vec![paper()],
        ));
    }
    v
}

/// Six significant digits, in a form that does not depend on the magnitude.
fn sig6(x: f64) -> String {
    format!("{x:.5e}")
}

#[test]
fn every_extreme_through_every_builder() {
    let mut rows = vec![format!(
        "{:<22} {:<15} {:<7} {:>5} {:>7} {:>12}",
        "case", "config", "builder", "depth", "nodes", "sah"
    )];
    let mut failures = Vec::new();
    for c in cases() {
        let mesh = c.soup.mesh();
        mesh.check().unwrap_or_else(|e| panic!("{}: {e}", c.name));
        for var in &c.variants {
            let mut trees: Vec<(&str, Bvh)> = Vec::new();
            for b in BUILDERS {
                let what = format!("{} [{}] on {}", c.name, var.name, b.name);
                let bvh = match (b.build)(&mesh, &var.config) {
                    Ok(Some(bvh)) => bvh,
                    Ok(None) => continue,
                    Err(e) => {
                        failures.push(format!("{what}: build failed: {e}"));
                        continue;
                    }
                };
                if let Err(e) = bvh.validate(&mesh, var.config.max_leaf) {
                    failures.push(format!("{what}: {e}"));
                    continue;
                }
                let s = bvh.stats(var.config.k_t as f64, var.config.k_i as f64);
                if !s.sah.is_finite() {
                    failures.push(format!("{what}: SAH cost {} is not finite", s.sah));
                }
                let binned_schedule = b.name == "binned" || b.same_tree_as == Some("binned");
                let bound = c
                    .max_depth
                    .or(c.binned_max_depth.filter(|_| binned_schedule));
                if let Some(max) = bound {
                    if s.depth > max {
                        failures.push(format!("{what}: depth {} > bound {max}", s.depth));
                    }
                }
                if let Some(reference) = b.same_tree_as {
                    match trees.iter().find(|(n, _)| *n == reference) {
                        Some((_, r)) if *r == bvh => {}
                        Some((_, r)) => failures.push(format!(
                            "{what}: tree {} differs from {reference}'s {}",
                            bvh.digest(),
                            r.digest()
                        )),
                        None => failures.push(format!("{what}: no {reference} tree to compare")),
                    }
                } else {
                    rows.push(format!(
                        "{:<22} {:<15} {:<7} {:>5} {:>7} {:>12}",
                        c.name,
                        var.name,
                        b.name,
                        s.depth,
                        s.nodes,
                        sig6(s.sah)
                    ));
                }
                trees.push((b.name, bvh));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    insta::assert_snapshot!("results", rows.join("\n"));
}

#[test]
fn ceil_log2_is_the_halving_depth() {
    assert_eq!(ceil_log2(1), 0);
    assert_eq!(ceil_log2(2), 1);
    assert_eq!(ceil_log2(100_000), 17);
    assert_eq!(ceil_log2(1 << 16), 16);
    assert_eq!(ceil_log2((1 << 16) + 1), 17);
}
