//! Our GPU backend in the benchmark: build time (host wall) and per-stage GPU time (timestamp
//! queries) of the paper config per scene, with the adapter named, and a check that the GPU
//! tree equals the CPU tree bit for bit.
//!
//! Software adapters (lavapipe, "llvmpipe") are skipped: they run slower than one CPU core, so
//! their times say nothing about the GPU algorithm (the packaged real-GPU check,
//! `benches/gpu-pack.sh`, covers real GPUs).
//! `SAHBVH_BENCH_SOFTWARE_GPU=1` runs them anyway (to exercise this code without a GPU).

use crate::scenes::BenchScene;
use crate::timing::{measure, Repeats, Timing};
use sahbvh::gpu::{GpuBuilder, GpuContext, StageTimings};
use sahbvh_kernels::BuildConfig;

/// One GPU build figure.
pub struct GpuRow {
    /// Scene name.
    pub scene: String,
    /// Scene triangles.
    pub triangles: usize,
    /// Host wall time of the build.
    pub timing: Timing,
    /// Stage times of the last timed build.
    pub stages: StageTimings,
    /// Whether the read-back tree equals the CPU tree (same digest).
    pub identical: bool,
}

/// The adapter, or why there are no GPU rows.
pub enum Adapter {
    /// A hardware adapter: its description and a builder on it.
    Hardware(String, Box<GpuBuilder>),
    /// No usable adapter, in words.
    Missing(String),
}

/// Opens the adapter wgpu picks (`WGPU_ADAPTER_NAME` etc. are honoured).
pub fn open() -> Adapter {
    match GpuContext::new() {
        Ok(ctx)
            if ctx.adapter_info().device_type == sahbvh::gpu::wgpu::DeviceType::Cpu
                && std::env::var_os("SAHBVH_BENCH_SOFTWARE_GPU").is_none_or(|v| v != "1") =>
        {
            Adapter::Missing(format!(
            "only a software adapter here ({}): skipped, its times mean nothing for a GPU; run \
             the package of benches/gpu-pack.sh on a machine with a GPU",
            ctx.description()
            ))
        }
        Ok(ctx) => Adapter::Hardware(ctx.description(), Box::new(GpuBuilder::with_context(ctx))),
        Err(e) => Adapter::Missing(format!("no GPU adapter ({e})")),
    }
}

/// Builds `scene` with the paper config on the GPU: warm-up (kernel compilation, buffer
/// allocation), timed builds, then a read-back compared with the CPU tree.
pub fn run(
    builder: &mut GpuBuilder,
    scene: &BenchScene,
    repeats: Repeats,
) -> Result<GpuRow, String> {
    let mesh = scene.mesh();
    let config = BuildConfig::paper();
    let mut last = None;
    let (timing, ()) = measure(repeats, || {
        last = Some(builder.build(&mesh, &config).map_err(|e| e.to_string()));
    });
    let stages = last.expect("at least one build")?.timings;
    let gpu_tree = builder.read_back().map_err(|e| e.to_string())?;
    let (cpu_tree, _) = sahbvh_cpu::build(&mesh, &config).map_err(|e| e.to_string())?;
    Ok(GpuRow {
        scene: scene.name.clone(),
        triangles: scene.triangle_count(),
        timing,
        stages,
        identical: gpu_tree.digest() == cpu_tree.digest(),
    })
}
