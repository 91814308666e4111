//! The GPU backend builds the same tree as the CPU backend, bit for bit.
//!
//! Every test runs on one shared [`GpuBuilder`] (kernels compile once per variant). Without an
//! adapter the tests skip loudly, unless `SAHBVH_REQUIRE_GPU=1`, where that is a failure.
//! lavapipe is slower than one CPU core: scenes here are small, and large nodes are made with a
//! small `large_above` instead of large scenes.

use sahbvh::gpu::{GpuBuilder, GpuError};
use sahbvh::{BuildConfig, Bvh, TriangleMesh};
use std::sync::{Mutex, OnceLock};

/// The shared builder, or why there is none.
fn shared() -> &'static Mutex<Result<GpuBuilder, GpuError>> {
    static GPU: OnceLock<Mutex<Result<GpuBuilder, GpuError>>> = OnceLock::new();
    GPU.get_or_init(|| Mutex::new(GpuBuilder::new()))
}

/// Runs `f` on the shared GPU builder; skips (loudly) when there is no adapter, and fails
/// instead under `SAHBVH_REQUIRE_GPU=1`.
pub fn with_gpu(test: &str, f: impl FnOnce(&mut GpuBuilder)) {
    // A failed test poisons the lock; the builder itself is still usable.
    let mut guard = shared().lock().unwrap_or_else(|e| e.into_inner());
    match &mut *guard {
        Ok(builder) => f(builder),
        Err(e) => {
            if std::env::var("SAHBVH_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("{test}: SAHBVH_REQUIRE_GPU=1 but no GPU: {e}");
            }
            sahbvh_tests::skip(test, &format!("no GPU adapter ({e})"));
        }
    }
}

/// A seeded soup of `n` small triangles in the unit cube (xorshift).
fn soup(n: u32, seed: u64) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let mut s = seed | 1;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    let mut p = Vec::new();
    for _ in 0..n {
        let c = [next(), next(), next()];
        for _ in 0..3 {
            p.push([
                c[0] + 0.02 * next(),
                c[1] + 0.02 * next(),
                c[2] + 0.02 * next(),
            ]);
        }
    }
    let t = (0..n).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect();
    (p, t)
}

/// Builds `mesh` on both backends and asserts the trees are identical; returns the GPU tree.
fn assert_same_tree(
    gpu: &mut GpuBuilder,
    what: &str,
    mesh: &TriangleMesh,
    config: &BuildConfig,
) -> Bvh {
    let (cpu, cpu_stats) = sahbvh_cpu::build(mesh, config).unwrap();
    let outcome = gpu
        .build(mesh, config)
        .unwrap_or_else(|e| panic!("{what}: GPU build failed: {e}"));
    let tree = gpu.read_back().unwrap();
    assert_eq!(outcome.schedule, cpu_stats, "{what}: schedule");
    if tree != cpu {
        let first = (0..cpu.nodes.len().max(tree.nodes.len()))
            .find(|&i| cpu.nodes.get(i) != tree.nodes.get(i))
            .map(|i| {
                format!(
                    "first differing node {i} ({}): cpu {:?} gpu {:?}",
                    cpu.path_to(i as u32),
                    cpu.nodes.get(i),
                    tree.nodes.get(i)
                )
            })
            .unwrap_or_else(|| "nodes equal; prim_indices differ".into());
        panic!("{what}: GPU tree differs from the CPU tree: {first}");
    }
    assert_eq!(tree.digest(), cpu.digest());
    tree.validate(mesh, config.leaf_size).unwrap();
    tree
}

#[test]
fn soups_across_tiers_bins_and_leaf_sizes() {
    with_gpu("soups_across_tiers_bins_and_leaf_sizes", |gpu| {
        for (n, bins, leaf, large) in [
            (1, 16, 4, 32768),
            (4, 16, 4, 32768),
            (5, 16, 4, 32768),
            (200, 16, 4, 32768),
            (3000, 16, 4, 32768),
            (6000, 16, 4, 2048),
            (6000, 2, 1, 2048),
            (6000, 64, 4, 2048),
            (3000, 16, 1, 2048),
        ] {
            let (p, t) = soup(n, 7 + n as u64);
            let mesh = TriangleMesh::new(&p, &t);
            let cfg = BuildConfig {
                bins,
                leaf_size: leaf,
                large_above: large,
                ..BuildConfig::paper()
            };
            assert_same_tree(
                gpu,
                &format!("soup {n}, {bins} bins, leaf {leaf}, large above {large}"),
                &mesh,
                &cfg,
            );
        }
    });
}
