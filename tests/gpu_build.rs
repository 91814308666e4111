//! The GPU backend builds the same tree as the CPU backend, bit for bit.
//!
//! Every test runs on one shared [`GpuBuilder`] (kernels compile once per variant). Without an
//! adapter the tests skip loudly, unless `SAHBVH_REQUIRE_GPU=1`, where that is a failure.
//! lavapipe is slower than one CPU core: scenes here are small, and large nodes are made with a
//! small `large_above` instead of large scenes.

use sahbvh::gpu::{wgpu, GpuBuilder, GpuError};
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
        Err(e) => sahbvh_tests::skip_without_gpu(test, &e.to_string()),
    }
}

/// Positions and triangles.
type Soup = (Vec<[f32; 3]>, Vec<[u32; 3]>);

/// A seeded soup of `n` small triangles in a unit cube (the tests' shared generator).
fn soup(n: u32, seed: u64) -> Soup {
    let s = sahbvh_tests::soup::random(n as usize, seed, 0.5, 0.01);
    (s.positions, s.triangles)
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
    tree.validate(mesh, config.max_leaf).unwrap();
    tree
}

fn config(bins: u32, leaf_size: u32, large_above: u32, reduction_fan_in: u32) -> BuildConfig {
    BuildConfig {
        bins,
        large_above,
        reduction_fan_in,
        ..BuildConfig::paper().with_leaf_size(leaf_size)
    }
}

#[test]
fn soups_across_tiers_bins_and_leaf_sizes() {
    with_gpu("soups_across_tiers_bins_and_leaf_sizes", |gpu| {
        // (triangles, bins, leaf size, large_above, reduction_fan_in). A small large_above puts
        // the top levels in the large tier; fan-in 2 gives large tasks several partials.
        for (n, bins, leaf, large, fan_in) in [
            (1, 16, 4, 32768, 64),
            (4, 16, 4, 32768, 64),
            (5, 16, 4, 32768, 64),
            (33, 16, 1, 32768, 64),
            (255, 16, 4, 32768, 64),
            (256, 16, 4, 32768, 64),
            (1500, 16, 4, 32768, 64),
            (3000, 16, 4, 1024, 2),
            (3000, 2, 1, 1024, 64),
            (3000, 2, 4, 1024, 2),
            (3000, 64, 4, 1024, 2),
            (2000, 64, 1, 1024, 64),
            (2000, 5, 3, 600, 3),
        ] {
            let (p, t) = soup(n, 7 + n as u64);
            let mesh = TriangleMesh::new(&p, &t);
            let what = format!(
                "soup of {n}, {bins} bins, leaf {leaf}, large above {large}, fan-in {fan_in}"
            );
            assert_same_tree(gpu, &what, &mesh, &config(bins, leaf, large, fan_in));
        }
    });
}

/// Refinement rounds (the default config has two) on both level tiers and in the small
/// subtrees (nodes below `small_below` from `refine_from`), with several partials per large
/// task, bin counts from 4 to 64, and identical centroids (the index-bit fallback, whose
/// decision later rounds must keep), and the `frame` preset's leaves of 16, on both planning
/// modes.
#[test]
fn refinement_rounds_give_the_cpu_tree() {
    use sahbvh::gpu::Planning;
    with_gpu("refinement_rounds_give_the_cpu_tree", |gpu| {
        let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let copies = vec![[0, 1, 2]; 1500];
        let mut scenes: Vec<(String, Soup, BuildConfig)> = Vec::new();
        for (n, bins, refine, within, large, fan_in, from) in [
            (3000, 16, 2, 0, 1024, 2, 1024),
            (3000, 16, 2, 5, 1024, 2, 1024),
            (3000, 4, 3, 1, 600, 3, 1024),
            (2000, 64, 1, 0, 1024, 64, 1024),
            (4000, 32, 3, 3, 32768, 64, 1024),
            (3000, 16, 2, 5, 1024, 2, 100),
            (2000, 8, 3, 0, 32768, 64, 5),
        ] {
            scenes.push((
                format!(
                    "soup of {n}, {bins} bins, {refine} rounds within 2^-{within} from {from}, large above {large}"
                ),
                soup(n, 53 + n as u64),
                BuildConfig {
                    refine,
                    refine_within: within,
                    refine_from: from,
                    ..config(bins, 4, large, fan_in)
                },
            ));
        }
        scenes.push((
            "soup of 3000, frame preset, large above 1024".into(),
            soup(3000, 61),
            BuildConfig {
                large_above: 1024,
                ..BuildConfig::frame()
            },
        ));
        scenes.push((
            "1500 copies, default config refined from 8".into(),
            (p.clone(), copies.clone()),
            BuildConfig {
                large_above: 512,
                refine_from: 8,
                ..BuildConfig::default()
            },
        ));
        scenes.push((
            "1500 copies, default config".into(),
            (p, copies),
            BuildConfig {
                large_above: 512,
                ..BuildConfig::default()
            },
        ));
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            for planning in [Planning::Host, Planning::Gpu] {
                gpu.set_planning(planning);
                for (what, (p, t), cfg) in &scenes {
                    let mesh = TriangleMesh::new(p, t);
                    assert_same_tree(gpu, &format!("{planning:?} planning, {what}"), &mesh, cfg);
                }
            }
        }));
        gpu.set_planning(Planning::default());
        if let Err(e) = result {
            std::panic::resume_unwind(e);
        }
    });
}

/// SAH leaves (`max_leaf` above `leaf_size`): subtree roots kept as leaves, a cheap and a dear
/// traversal step, low small thresholds, identical centroids (the fallback, which stays a
/// leaf). Where the rule must keep leaves above `leaf_size` (copies, a dear traversal step),
/// the tree must have them, or the rule did not run.
#[test]
fn sah_leaves_give_the_cpu_tree() {
    with_gpu("sah_leaves_give_the_cpu_tree", |gpu| {
        let sah = |leaf_size, max_leaf, k_t, small_below| BuildConfig {
            leaf_size,
            max_leaf,
            k_t,
            small_below,
            ..BuildConfig::paper()
        };
        let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        // (what, scene, config, whether leaves above leaf_size must appear)
        let mut scenes: Vec<(String, Soup, BuildConfig, bool)> = vec![
            (
                "6 copies".into(),
                (p.clone(), vec![[0, 1, 2]; 6]),
                sah(1, 8, 1.0, 256),
                true,
            ),
            (
                "1500 copies".into(),
                (p, vec![[0, 1, 2]; 1500]),
                sah(2, 8, 1.0, 256),
                true,
            ),
        ];
        for (n, leaf, max_leaf, k_t, small, must) in [
            (7, 1, 8, 100.0, 256, true),
            (3000, 1, 8, 1.0, 256, false),
            (3000, 2, 16, 1.0, 64, false),
            (3000, 4, 32, 20.0, 512, true),
            (2000, 1, 8, 0.5, 16, false),
        ] {
            scenes.push((
                format!("soup of {n}, leaves {leaf}..={max_leaf}, K_T {k_t}, small below {small}"),
                soup(n, 91 + n as u64),
                sah(leaf, max_leaf, k_t, small),
                must,
            ));
        }
        for (what, (p, t), cfg, must) in &scenes {
            let mesh = TriangleMesh::new(p, t);
            let tree = assert_same_tree(gpu, what, &mesh, cfg);
            let largest = tree.stats(1.0, 1.0).max_leaf_size;
            assert!(
                !must || largest > cfg.leaf_size,
                "{what}: no SAH leaf (largest {largest})"
            );
        }
    });
}

#[test]
fn more_than_32k_triangles_with_the_paper_config() {
    with_gpu("more_than_32k_triangles_with_the_paper_config", |gpu| {
        // The root is in the large tier (> 32768) under the default parameters.
        let (p, t) = soup(33_000, 11);
        let mesh = TriangleMesh::new(&p, &t);
        let tree = assert_same_tree(
            gpu,
            "soup of 33000, paper config",
            &mesh,
            &BuildConfig::paper(),
        );
        assert!(tree.nodes.len() > 10_000);
    });
}

#[test]
fn identical_centroids_take_the_index_bit_fallback() {
    with_gpu("identical_centroids_take_the_index_bit_fallback", |gpu| {
        // Copies of one triangle: every centroid in one bin on every axis, in every tier.
        let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let copies = vec![[0, 1, 2]; 3000];
        let mesh = TriangleMesh::new(&p, &copies);
        assert_same_tree(
            gpu,
            "3000 copies, large above 1024",
            &mesh,
            &config(16, 4, 1024, 2),
        );
        assert_same_tree(gpu, "3000 copies, leaf 1", &mesh, &config(16, 1, 32768, 64));
        // Concentric triangles: one centroid, boxes of every size (the quantizer is active).
        let mut p = Vec::new();
        for i in 1..=600u32 {
            let s = i as f32 / 64.0;
            p.extend([[-s, -s, 0.0], [2.0 * s, -s, 0.0], [-s, 2.0 * s, 0.0]]);
        }
        let t: Vec<[u32; 3]> = (0..600).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect();
        let mesh = TriangleMesh::new(&p, &t);
        assert_same_tree(
            gpu,
            "600 concentric triangles",
            &mesh,
            &config(16, 4, 300, 64),
        );
        // A mix: a cluster of copies inside a soup.
        let (mut p, mut t) = soup(1000, 5);
        let base = p.len() as u32;
        p.extend([[0.5, 0.5, 0.5], [0.51, 0.5, 0.5], [0.5, 0.51, 0.5]]);
        t.extend(std::iter::repeat_n([base, base + 1, base + 2], 400));
        let mesh = TriangleMesh::new(&p, &t);
        assert_same_tree(
            gpu,
            "soup with 400 copies",
            &mesh,
            &config(16, 4, 32768, 64),
        );
    });
}

#[test]
fn rebuilds_reuse_buffers_and_follow_moved_vertices() {
    with_gpu("rebuilds_reuse_buffers_and_follow_moved_vertices", |gpu| {
        let cfg = config(16, 4, 1024, 64);
        let (p, t) = soup(2500, 21);
        assert_same_tree(gpu, "before the move", &TriangleMesh::new(&p, &t), &cfg);
        let generation = gpu.buffer_generation();
        // Fully dynamic: every vertex moves (a twist and a stretch), triangles stay.
        for frame in 1..=2 {
            let moved: Vec<[f32; 3]> = p
                .iter()
                .map(|v| {
                    let a = 0.7 * frame as f32 * v[2];
                    [
                        v[0] * a.cos() - v[1] * a.sin(),
                        (v[0] * a.sin() + v[1] * a.cos()) * 3.0,
                        v[2],
                    ]
                })
                .collect();
            let mesh = TriangleMesh::new(&moved, &t);
            let (cpu, _) = sahbvh_cpu::build(&mesh, &cfg).unwrap();
            let outcome = gpu.build(&mesh, &cfg).unwrap();
            assert!(!outcome.allocated, "frame {frame}: no buffer is re-created");
            assert_eq!(gpu.buffer_generation(), generation);
            assert_eq!(gpu.read_back().unwrap(), cpu, "frame {frame}");
        }
        // Fewer triangles fit too.
        let fewer = TriangleMesh::new(&p, &t[..1200]);
        assert_same_tree(gpu, "fewer triangles", &fewer, &cfg);
        assert_eq!(gpu.buffer_generation(), generation);
    });
}

#[test]
fn the_tree_stays_on_the_gpu_with_the_documented_layout() {
    with_gpu(
        "the_tree_stays_on_the_gpu_with_the_documented_layout",
        |gpu| {
            let (p, t) = soup(700, 2);
            let mesh = TriangleMesh::new(&p, &t);
            let cpu = assert_same_tree(gpu, "soup of 700", &mesh, &BuildConfig::paper());
            let tree = gpu.tree().expect("built");
            assert_eq!(tree.node_count as usize, cpu.nodes.len());
            assert_eq!(tree.triangle_count, 700);
            assert!(tree.nodes.size() >= cpu.nodes.len() as u64 * 32);
            assert!(tree.nodes.usage().contains(wgpu::BufferUsages::STORAGE));
            assert!(tree.prim_indices.size() >= 700 * 4);
        },
    );
}

#[test]
fn auto_backend_takes_a_hardware_gpu_and_else_the_cpu() {
    let (p, t) = soup(300, 8);
    let mesh = TriangleMesh::new(&p, &t);
    let cpu = sahbvh_cpu::build(&mesh, &BuildConfig::paper()).unwrap().0;
    let report = sahbvh::build(&mesh, &BuildConfig::paper(), sahbvh::Backend::Auto).unwrap();
    assert_eq!(report.bvh, cpu);
    match adapter_info() {
        // A software adapter (lavapipe in CI) is slower than the CPU backend: Auto skips it.
        Some(info) if info.device_type != wgpu::DeviceType::Cpu => {
            assert!(
                report.backend.starts_with("gpu: ") && report.backend.contains(&info.name),
                "{}",
                report.backend
            );
            let timings = report
                .gpu_timings
                .expect("a GPU build reports its stage times");
            assert!(timings.levels > 0 && timings.dispatches > 0);
        }
        _ => {
            assert_eq!(report.backend, "cpu (rayon)");
            assert!(report.gpu_timings.is_none());
        }
    }
    // Gpu takes whatever adapter there is.
    if let Some(info) = adapter_info() {
        let gpu = sahbvh::build(&mesh, &BuildConfig::paper(), sahbvh::Backend::Gpu).unwrap();
        assert!(gpu.backend.contains(&info.name), "{}", gpu.backend);
        assert_eq!(gpu.bvh, cpu);
    }
}

/// The shared test device's adapter, if there is one.
fn adapter_info() -> Option<wgpu::AdapterInfo> {
    let guard = shared().lock().unwrap_or_else(|e| e.into_inner());
    guard
        .as_ref()
        .ok()
        .map(|g| g.context().adapter_info().clone())
}

#[test]
fn kernels_compile_lazily_per_variant() {
    with_gpu("kernels_compile_lazily_per_variant", |_| {
        // A builder of its own, so that nothing is compiled yet.
        let mut fresh = GpuBuilder::new().unwrap();
        let (p, t) = soup(10_000, 4);
        let mesh = TriangleMesh::new(&p, &t);
        fresh.build(&mesh, &BuildConfig::paper()).unwrap();
        let compiled: Vec<String> = fresh
            .compiled_variants()
            .iter()
            .map(|(k, _)| k.to_string())
            .collect();
        assert!(
            !compiled.iter().any(|k| k.contains(".large.")),
            "a 10K scene has no large node: {compiled:?}"
        );
        assert!(
            compiled.iter().any(|k| k.starts_with("small.small.b16")),
            "{compiled:?}"
        );
        let before = compiled.len();
        fresh.build(&mesh, &BuildConfig::paper()).unwrap();
        assert_eq!(
            fresh.compiled_variants().len(),
            before,
            "the second build compiles nothing"
        );
        fresh.build(&mesh, &config(8, 4, 32768, 64)).unwrap();
        assert!(fresh
            .compiled_variants()
            .iter()
            .skip(before)
            .all(|(k, _)| k.bins == 8));
    });
}

/// A builder on a new device of `gpu`'s adapter whose limits are `limits` of the adapter's.
fn builder_with_limits(
    gpu: &GpuBuilder,
    limits: impl FnOnce(wgpu::Limits) -> wgpu::Limits,
) -> GpuBuilder {
    let info = gpu.context().adapter_info().clone();
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
    let adapter = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
        .into_iter()
        .find(|a| a.get_info().name == info.name)
        .expect("the adapter is listed");
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        required_limits: limits(adapter.limits()),
        ..Default::default()
    }))
    .unwrap();
    GpuBuilder::from_device(device, queue)
}

#[test]
fn limits_are_reported_by_name_with_the_scene_size() {
    with_gpu("limits_are_reported_by_name_with_the_scene_size", |gpu| {
        // A device with small limits, from the same adapter.
        let mut small = builder_with_limits(gpu, |limits| wgpu::Limits {
            max_storage_buffer_binding_size: 64 * 1024,
            max_compute_workgroup_storage_size: 16 * 1024,
            ..limits
        });
        // 3000 triangles need 96000 bytes of PrimRefs (and 108000 of positions): above 64 KiB.
        let (p, t) = soup(3000, 1);
        let e = small
            .build(&TriangleMesh::new(&p, &t), &BuildConfig::paper())
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "a scene of 3000 triangles: buffer `positions` holds 9000 vertices of 12 bytes needs \
             108000 bytes, above the adapter's max_storage_buffer_binding_size of 65536 bytes"
        );
        // 1000 triangles fit the buffers, and the small subtree kernel for small_below = 256
        // (256 references on-chip) fits 16 KiB of workgroup memory: the tree is the CPU's.
        let (p, t) = soup(1000, 1);
        let mesh = TriangleMesh::new(&p, &t);
        let report = small.build(&mesh, &BuildConfig::paper()).unwrap();
        assert_eq!(report.small_capacity, 256);
        let (cpu, _) = sahbvh_cpu::build(&mesh, &BuildConfig::paper()).unwrap();
        assert_eq!(small.read_back().unwrap(), cpu);
        small.set_planning(sahbvh::gpu::Planning::Host);
        small.build(&mesh, &BuildConfig::paper()).unwrap();
        assert_eq!(small.read_back().unwrap(), cpu);
        // small_below = 512 needs 512 references on-chip: more than 16 KiB. The numbering
        // depends on small_below, so the builder refuses rather than planning with a lower one.
        let big_small = BuildConfig {
            small_below: 512,
            ..BuildConfig::paper()
        };
        let e = small.build(&mesh, &big_small).unwrap_err().to_string();
        assert!(
            e.starts_with("the small subtree kernel for small_below = 512 (512 references on-chip"),
            "{e}"
        );
        assert!(
            e.contains("above the adapter's max_compute_workgroup_storage_size of 16384 bytes"),
            "{e}"
        );
        // A lower small_below needs a smaller kernel: small_below = 64 holds 64 references.
        let low = BuildConfig {
            small_below: 64,
            ..BuildConfig::paper()
        };
        let report = small.build(&mesh, &low).unwrap();
        assert_eq!(report.small_capacity, 64);
        assert_eq!(
            small.read_back().unwrap(),
            sahbvh_cpu::build(&mesh, &low).unwrap().0
        );
        let compiled: Vec<String> = small
            .compiled_variants()
            .iter()
            .map(|(k, _)| k.to_string())
            .collect();
        assert!(
            compiled.contains(&"small.small.b16.w256.c64".to_string()),
            "{compiled:?}"
        );
    });
}

/// The GPU planner emits a level and plans the next in one kernel of 14 storage buffers: a
/// device with WebGPU's default of 8 per stage fails naming the limit, before any pass runs,
/// and host planning (whose kernels bind at most 8) still builds the CPU's tree on it.
#[test]
fn the_planner_s_storage_buffers_are_a_named_limit() {
    with_gpu("the_planner_s_storage_buffers_are_a_named_limit", |gpu| {
        let mut eight = builder_with_limits(gpu, |limits| wgpu::Limits {
            max_storage_buffers_per_shader_stage: 8,
            ..limits
        });
        let (p, t) = soup(2000, 5);
        let mesh = TriangleMesh::new(&p, &t);
        let e = eight.build(&mesh, &BuildConfig::paper()).unwrap_err();
        assert!(matches!(&e, sahbvh::Error::Gpu(g) if g.is_limit()), "{e}");
        let text = e.to_string();
        assert!(
            text.contains("max_storage_buffers_per_shader_stage of 8")
                && text.contains("kernel plan."),
            "{text}"
        );
        eight.set_planning(sahbvh::gpu::Planning::Host);
        eight.build(&mesh, &BuildConfig::paper()).unwrap();
        let (cpu, _) = sahbvh_cpu::build(&mesh, &BuildConfig::paper()).unwrap();
        assert_eq!(eight.read_back().unwrap(), cpu);
    });
}

/// Buffers allocated for one config are reused for another whose bytes fit: the new build's
/// plan (here more tasks per level, over smaller bin sets) must be bounded by its own needs, not
/// by the counts of the build that allocated them.
#[test]
fn reused_buffers_take_the_new_config_s_plan() {
    with_gpu("reused_buffers_take_the_new_config_s_plan", |shared| {
        let mut gpu = GpuBuilder::from_device(
            shared.context().device().clone(),
            shared.context().queue().clone(),
        );
        // 64 bins: task bin sets 24 times the size of 2 bins', so one set's bytes hold 24.
        let (p, t) = soup(10_000, 3);
        gpu.build(&TriangleMesh::new(&p, &t), &config(64, 4, 32768, 64))
            .unwrap();
        let generation = gpu.buffer_generation();
        let copies = sahbvh_tests::soup::copies(1500);
        assert_same_tree(
            &mut gpu,
            "1500 copies after a bigger build",
            &copies.mesh(),
            &config(2, 1, 300, 2),
        );
        assert_eq!(
            gpu.buffer_generation(),
            generation,
            "the buffers were reused"
        );
    });
}

#[test]
fn numerical_extremes_give_the_cpu_tree() {
    use sahbvh_tests::soup;
    with_gpu("numerical_extremes_give_the_cpu_tree", |gpu| {
        let n = 1500;
        let cases: Vec<(&str, soup::Soup)> = vec![
            ("two", soup::random(2, 2, 1.0, 0.1)),
            ("copies", soup::copies(n)),
            ("nested", soup::nested(n)),
            ("coincident", soup::coincident(n)),
            ("plane", soup::plane(30)),
            ("line", soup::line(n)),
            ("points", soup::points(n, 5)),
            ("collinear", soup::collinear(n, 6)),
            ("zero_area_mixed", soup::zero_area_mixed(n, 7)),
            ("signed_zeros", soup::signed_zeros()),
            ("huge_1e30", soup::random(n, 8, 1e30, 1e28)),
            (
                "huge_max_div_4",
                soup::random(n, 9, f32::MAX / 4.0, f32::MAX / 400.0),
            ),
            ("full_range", soup::full_range(n, 10)),
            ("tiny_1e-30", soup::random(n, 11, 1e-30, 1e-32)),
            ("subnormal", soup::subnormal(n, 12)),
            ("wide_range", soup::wide_range(n, 13)),
            ("far_from_origin", soup::far_from_origin(n, 14)),
        ];
        for (name, s) in &cases {
            for cfg in [
                BuildConfig::paper(),
                config(2, 1, 300, 2),
                config(64, 32, 300, 64),
            ] {
                let what = format!("{name}, {}", cfg.to_config_string());
                assert_same_tree(gpu, &what, &s.mesh(), &cfg);
            }
        }
    });
}

#[test]
fn bundled_and_generated_scenes_give_the_cpu_tree() {
    with_gpu("bundled_and_generated_scenes_give_the_cpu_tree", |gpu| {
        for source in ["default", "sphere:3000", "terrain:4096"] {
            let scene = sahbvh::Scene::load(source).unwrap();
            assert_same_tree(gpu, source, &scene.mesh(), &BuildConfig::paper());
        }
    });
}

#[test]
fn shared_scenes_give_the_cpu_tree() {
    let Some(dir) = sahbvh_tests::shared_scenes_or_skip("shared_scenes_give_the_cpu_tree") else {
        return;
    };
    with_gpu("shared_scenes_give_the_cpu_tree", |gpu| {
        // The small two of the shared scenes (the others take minutes on lavapipe: see
        // the package of benches/gpu-pack.sh for all of them on a real GPU).
        for file in [
            "cornell-box/CornellBox-Original.obj.gz",
            "bunny/bunny.obj.gz",
        ] {
            let path = dir.join(file);
            if !path.exists() {
                sahbvh_tests::skip_without_scene(file, "not in ../shared/scenes");
                continue;
            }
            let scene = sahbvh::Scene::load(path.to_str().unwrap()).unwrap();
            assert_same_tree(gpu, file, &scene.mesh(), &BuildConfig::paper());
        }
    });
}

#[test]
fn gpu_planning_gives_the_same_tree_and_schedule_in_fewer_round_trips() {
    use sahbvh::gpu::Planning;
    with_gpu(
        "gpu_planning_gives_the_same_tree_and_schedule_in_fewer_round_trips",
        |gpu| {
            gpu.set_planning(Planning::Gpu);
            let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
            let copies = vec![[0, 1, 2]; 2000];
            let mut scenes: Vec<(String, Soup, BuildConfig)> = Vec::new();
            for (n, bins, leaf, large, fan_in) in [
                (1, 16, 4, 32768, 64),
                (5, 16, 4, 32768, 64),
                (255, 16, 4, 32768, 64),
                (3000, 16, 4, 1024, 2),
                (3000, 2, 1, 1024, 64),
                (2000, 64, 4, 600, 3),
                (33_000, 16, 4, 32768, 64),
            ] {
                scenes.push((
                    format!("soup of {n}, {bins} bins, leaf {leaf}, large above {large}"),
                    soup(n, 31 + n as u64),
                    config(bins, leaf, large, fan_in),
                ));
            }
            scenes.push(("2000 copies".into(), (p, copies), config(16, 4, 1024, 2)));
            let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                for (what, (p, t), cfg) in &scenes {
                    let mesh = TriangleMesh::new(p, t);
                    assert_same_tree(gpu, &format!("GPU planning, {what}"), &mesh, cfg);
                    let o = gpu.build(&mesh, cfg).unwrap();
                    // A read-back per batch of levels (batches end where a tier is expected to
                    // be gone), at most one per 8 levels here, plus the timestamps'.
                    let bound = o.timings.levels.div_ceil(8) + 2;
                    assert!(
                        o.timings.round_trips <= bound,
                        "{what}: {} round trips for {} levels",
                        o.timings.round_trips,
                        o.timings.levels
                    );
                }
            }));
            // The builder is shared: leave it as the other tests expect it.
            gpu.set_planning(Planning::default());
            if let Err(e) = result {
                std::panic::resume_unwind(e);
            }
        },
    );
}

#[test]
fn counters_count_what_the_executor_records() {
    use sahbvh::gpu::Planning;
    with_gpu("counters_count_what_the_executor_records", |gpu| {
        let (p, t) = soup(3000, 77);
        let mesh = TriangleMesh::new(&p, &t);
        // Small subtrees from 8 triangles down: the levels go deep enough for several batches.
        let cfg = BuildConfig {
            small_below: 8,
            ..config(16, 4, 1024, 2)
        };
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            gpu.set_record_decisions(false);
            gpu.set_timestamps(false);
            gpu.set_planning(Planning::Host);
            let host = gpu.build(&mesh, &cfg).unwrap();
            let c = host.counters;
            assert_eq!(c.levels, host.schedule.levels);
            // Host planning: every level is one submission and one wait for its counts (the
            // prepare pass rides with level 0), the small subtrees one more.
            assert!(host.schedule.tasks_per_tier[0] > 0);
            assert_eq!((c.submits, c.host_waits), (c.levels + 1, c.levels + 1));
            assert_eq!(c.dispatches, host.timings.dispatches);
            assert!(host.timings.gpu_ms.is_empty(), "timestamps are opt-in");
            let cpu_levels = sahbvh::backend::build_cpu(&mesh, &cfg).unwrap().counters;
            assert_eq!(cpu_levels.levels, c.levels);

            gpu.set_planning(Planning::Gpu);
            let planned = gpu.build(&mesh, &cfg).unwrap();
            let g = planned.counters;
            assert_eq!(planned.schedule.levels, c.levels);
            // Batches of levels, one wait each, and a few empty levels at most past the end.
            assert!(c.levels >= 10, "{} levels", c.levels);
            assert_eq!(g.submits, g.host_waits, "{g:?}");
            assert!(g.submits <= 4, "{g:?} for {} levels", c.levels);
            assert!(g.levels >= c.levels && g.levels <= c.levels + 8, "{g:?}");
            assert_eq!(
                gpu.read_back().unwrap(),
                sahbvh_cpu::build(&mesh, &cfg).unwrap().0
            );

            gpu.set_timestamps(true);
            let timed = gpu.build(&mesh, &cfg).unwrap();
            if gpu.context().has_timestamps() {
                assert!(!timed.timings.gpu_ms.is_empty());
                // Their read-back is one more submission and wait inside the build.
                assert_eq!(timed.counters.host_waits, g.host_waits + 1);
                assert_eq!(timed.counters.submits, g.submits + 1);
            }
        }));
        // The builder is shared: leave it as the other tests expect it.
        gpu.set_planning(Planning::default());
        gpu.set_timestamps(false);
        if let Err(e) = result {
            std::panic::resume_unwind(e);
        }
    });
}

#[test]
fn indirect_validation_on_gives_the_same_tree() {
    use sahbvh::gpu::{GpuOptions, Planning};
    with_gpu("indirect_validation_on_gives_the_same_tree", |_| {
        let mut validated = GpuBuilder::with_options(GpuOptions {
            indirect_validation: true,
            planning: Planning::Gpu,
            ..Default::default()
        })
        .unwrap();
        let (p, t) = soup(2000, 5);
        let mesh = TriangleMesh::new(&p, &t);
        let cfg = config(16, 4, 600, 3);
        assert_same_tree(&mut validated, "indirect validation on", &mesh, &cfg);
    });
}

/// A soup of 2000 triangles in the unit cube beside three lines of 25 triangles each, along
/// x, y and z at 32, 32^2, ..., 32^25: every split of the top part peels the farthest
/// triangle or two off a line (the rest share the lowest bin), so the tree's top part is some
/// 40 (refined) to 85 (paper) levels deep above ordinary medium and small nodes.
fn soup_beside_deep_lines() -> Soup {
    let (mut p, mut t) = soup(2000, 99);
    for axis in 0..3 {
        for i in 1..=25 {
            let far = 32f32.powi(i);
            let v = p.len() as u32;
            for corner in 0..3 {
                // Two unit offsets on the other axes, the line's axis at `far`.
                let mut q = [0.0f32; 3];
                if corner > 0 {
                    q[(axis + corner) % 3] = 1.0;
                }
                q[axis] = far;
                p.push(q);
            }
            t.push([v, v + 1, v + 2]);
        }
    }
    (p, t)
}

#[test]
fn a_deep_top_takes_more_batches_and_gives_the_cpu_tree() {
    use sahbvh::gpu::Planning;
    with_gpu(
        "a_deep_top_takes_more_batches_and_gives_the_cpu_tree",
        |gpu| {
            let (p, t) = soup_beside_deep_lines();
            let mesh = TriangleMesh::new(&p, &t);
            let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                for cfg in [BuildConfig::paper(), BuildConfig::default()] {
                    for planning in [Planning::Gpu, Planning::Host] {
                        gpu.set_planning(planning);
                        let what = format!("deep lines, {planning:?} planning, {cfg:?}");
                        let tree = assert_same_tree(gpu, &what, &mesh, &cfg);
                        let o = gpu.build(&mesh, &cfg).unwrap();
                        let depth = tree.stats(1.0, 1.0).depth;
                        // The lines are peeled off one triangle per level while the soup keeps
                        // their node above small_below: a deep top (the subtrees below it are
                        // not levels).
                        let levels = o.schedule.levels;
                        assert!(
                            levels >= 25 && levels < depth,
                            "{what}: {levels} of {depth}"
                        );
                        if planning == Planning::Gpu {
                            let c = o.counters;
                            // Past the estimated depth the batches double: a few more of them,
                            // never one per level.
                            assert!(c.submits >= 4 && c.submits <= 16, "{what}: {c:?}");
                            assert_eq!(c.host_waits, c.submits, "{what}: {c:?}");
                            assert!(c.levels >= o.schedule.levels, "{what}: {c:?}");
                            assert!(c.levels < 2 * o.schedule.levels, "{what}: {c:?}");
                        }
                    }
                }
            }));
            gpu.set_planning(Planning::default());
            if let Err(e) = result {
                std::panic::resume_unwind(e);
            }
        },
    );
}

#[test]
fn builds_from_positions_already_on_the_gpu() {
    use sahbvh::gpu::wgpu::util::DeviceExt;
    with_gpu("builds_from_positions_already_on_the_gpu", |gpu| {
        let (p, t) = soup(3000, 8);
        let cfg = config(16, 4, 1024, 2);
        let upload = |gpu: &GpuBuilder, p: &[[f32; 3]], usage| {
            gpu.context()
                .device()
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("caller's positions"),
                    contents: &p
                        .iter()
                        .flatten()
                        .flat_map(|v| v.to_le_bytes())
                        .collect::<Vec<u8>>(),
                    usage,
                })
        };
        let usage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC;
        let buffer = upload(gpu, &p, usage);
        let o = gpu
            .build_from_buffer(&buffer, p.len() as u32, &t, &cfg)
            .unwrap();
        let (cpu, _) = sahbvh_cpu::build(&TriangleMesh::new(&p, &t), &cfg).unwrap();
        assert_eq!(gpu.read_back().unwrap(), cpu);
        // The root's box came back with the batches' statistics: no wait of its own.
        let host = gpu.build(&TriangleMesh::new(&p, &t), &cfg).unwrap();
        assert_eq!(o.counters, host.counters);

        let mut bad = p.clone();
        bad[t[1234][2] as usize][1] = f32::NAN;
        let nan = upload(gpu, &bad, usage);
        let e = gpu
            .build_from_buffer(&nan, p.len() as u32, &t, &cfg)
            .unwrap_err();
        assert!(e.to_string().contains("not finite"), "{e}");
        assert!(gpu.tree().is_none(), "a refused build leaves no tree");

        let e = gpu
            .build_from_buffer(&buffer, p.len() as u32 - 1, &t, &cfg)
            .unwrap_err();
        assert!(e.to_string().contains("out of range"), "{e}");
        let e = gpu
            .build_from_buffer(&buffer, p.len() as u32 + 1, &t, &cfg)
            .unwrap_err();
        assert!(e.to_string().contains("fewer than"), "{e}");
        let storage_only = upload(gpu, &p, wgpu::BufferUsages::STORAGE);
        let e = gpu
            .build_from_buffer(&storage_only, p.len() as u32, &t, &cfg)
            .unwrap_err();
        assert!(e.to_string().contains("COPY_SRC"), "{e}");
    });
}
