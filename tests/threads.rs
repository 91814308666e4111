//! Builders used from several threads at once give the trees they give one after the other.
//!
//! The threading model these tests pin down:
//! - The CPU backend (`sahbvh_cpu::build`, `sahbvh::build` with `Backend::Cpu`) is a free
//!   function with no shared state but rayon's global pool: any number of threads may call it
//!   at once; their builds share the pool's threads.
//! - A [`GpuBuilder`] is `Send + Sync`, but [`GpuBuilder::build`] takes `&mut self` (it reuses
//!   its buffers), so one builder builds one scene at a time. The intended use is one builder
//!   per thread, all on one device if wanted (`GpuBuilder::with_context(ctx.clone())`: wgpu
//!   devices and queues are shared handles); a single builder can also be shared behind a
//!   `Mutex`, which serialises its builds.

use sahbvh::gpu::{GpuBuilder, GpuContext, GpuError};
use sahbvh::{BuildConfig, Bvh, Scene, TriangleMesh};
use std::sync::Mutex;

/// Threads that build at once.
const THREADS: usize = 4;

fn assert_send_sync<T: Send + Sync>() {}

#[test]
fn builder_types_are_send_and_sync() {
    assert_send_sync::<GpuBuilder>();
    assert_send_sync::<GpuContext>();
    assert_send_sync::<GpuError>();
    assert_send_sync::<sahbvh::Error>();
    assert_send_sync::<BuildConfig>();
    assert_send_sync::<Bvh>();
    assert_send_sync::<TriangleMesh<'static>>();
    assert_send_sync::<Scene>();
}

/// Four different scenes (one per thread), of `scale` times a few thousand triangles.
fn scenes(scale: u32) -> Vec<Scene> {
    [
        format!("sphere:{}", 3000 * scale),
        format!("soup:{}:seed=11", 4000 * scale),
        format!("terrain:{}", 2048 * scale),
        format!("soup:{}:seed=12", 2500 * scale),
    ]
    .iter()
    .map(|spec| Scene::load(spec).unwrap_or_else(|e| panic!("{spec}: {e}")))
    .collect()
}

/// A config that puts nodes in every tier and refines, at these scene sizes.
fn config() -> BuildConfig {
    BuildConfig {
        large_above: 4096,
        refine_from: 512,
        ..BuildConfig::standard()
    }
}

fn cpu_tree(scene: &Scene, config: &BuildConfig) -> Bvh {
    sahbvh_cpu::build(&scene.mesh(), config).unwrap().0
}

#[test]
fn concurrent_cpu_builds_give_the_sequential_trees() {
    let scenes = scenes(8);
    let config = config();
    let sequential: Vec<Bvh> = scenes.iter().map(|s| cpu_tree(s, &config)).collect();
    // Several rounds, so the threads' builds overlap in different ways.
    for round in 0..3 {
        let concurrent: Vec<Bvh> = std::thread::scope(|scope| {
            let handles: Vec<_> = scenes
                .iter()
                .map(|s| scope.spawn(|| cpu_tree(s, &config)))
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert_eq!(concurrent.len(), THREADS);
        for (i, (c, s)) in concurrent.iter().zip(&sequential).enumerate() {
            assert!(
                c == s,
                "round {round}, scene {}: concurrent tree {} differs from the sequential {}",
                scenes[i].name,
                c.digest(),
                s.digest()
            );
        }
    }
}

/// The shared device, or `None` after a loud skip (a failure under `SAHBVH_REQUIRE_GPU=1`).
fn gpu_context(test: &str) -> Option<GpuContext> {
    match GpuContext::new() {
        Ok(ctx) => Some(ctx),
        Err(e) => {
            if std::env::var("SAHBVH_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("{test}: SAHBVH_REQUIRE_GPU=1 but no GPU: {e}");
            }
            sahbvh_tests::skip(test, &e.to_string());
            None
        }
    }
}

fn gpu_tree(gpu: &mut GpuBuilder, scene: &Scene, config: &BuildConfig) -> Bvh {
    gpu.build(&scene.mesh(), config)
        .unwrap_or_else(|e| panic!("{}: {e}", scene.name));
    gpu.read_back().unwrap()
}

#[test]
fn one_gpu_builder_per_thread_on_one_device_gives_the_cpu_trees() {
    let Some(ctx) = gpu_context("one_gpu_builder_per_thread_on_one_device_gives_the_cpu_trees")
    else {
        return;
    };
    // lavapipe builds slower than one CPU core: small scenes.
    let scenes = scenes(1);
    let config = config();
    let expected: Vec<Bvh> = scenes.iter().map(|s| cpu_tree(s, &config)).collect();
    let trees: Vec<Vec<Bvh>> = std::thread::scope(|scope| {
        let handles: Vec<_> = scenes
            .iter()
            .map(|s| {
                let ctx = ctx.clone();
                let config = &config;
                scope.spawn(move || {
                    let mut gpu = GpuBuilder::with_context(ctx);
                    // Twice on the kept builder: the second build reuses its buffers.
                    (0..2).map(|_| gpu_tree(&mut gpu, s, config)).collect()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (i, per_thread) in trees.iter().enumerate() {
        for (k, t) in per_thread.iter().enumerate() {
            assert!(
                *t == expected[i],
                "scene {}, build {k}: GPU tree {} differs from the CPU's {}",
                scenes[i].name,
                t.digest(),
                expected[i].digest()
            );
        }
    }
}

#[test]
fn one_gpu_builder_shared_by_threads_gives_the_cpu_trees() {
    let Some(ctx) = gpu_context("one_gpu_builder_shared_by_threads_gives_the_cpu_trees") else {
        return;
    };
    let scenes = scenes(1);
    let config = config();
    let expected: Vec<Bvh> = scenes.iter().map(|s| cpu_tree(s, &config)).collect();
    let shared = Mutex::new(GpuBuilder::with_context(ctx));
    let trees: Vec<Bvh> = std::thread::scope(|scope| {
        let handles: Vec<_> = scenes
            .iter()
            .map(|s| {
                let (shared, config) = (&shared, &config);
                // Build and read back under one lock: the tree is the builder's last build.
                scope.spawn(move || gpu_tree(&mut shared.lock().unwrap(), s, config))
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (i, t) in trees.iter().enumerate() {
        assert!(
            *t == expected[i],
            "scene {}: GPU tree {} differs from the CPU's {}",
            scenes[i].name,
            t.digest(),
            expected[i].digest()
        );
    }
}
