//! Backend selection and the one-call build API.

use sahbvh_kernels::{BuildConfig, Bvh, ScheduleCounters, ScheduleStats, TriangleMesh};
use std::time::Instant;

/// Which executor runs the schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
pub enum Backend {
    /// The rayon CPU executor.
    Cpu,
    /// The wgpu executor on a GPU adapter.
    Gpu,
    /// A hardware GPU when there is one, the CPU otherwise: a software adapter (lavapipe,
    /// WARP, SwiftShader) builds and traces far slower than the CPU backend, so `Auto` does not
    /// take it (`Gpu` does). Also the CPU when the scene exceeds the GPU's limits.
    Auto,
}

/// Anything that stops a build or a scene load; every variant names its cause.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Bad geometry.
    #[error(transparent)]
    Mesh(#[from] sahbvh_kernels::MeshError),
    /// Bad parameters.
    #[error(transparent)]
    Config(#[from] sahbvh_kernels::ConfigError),
    /// A scene that cannot be loaded.
    #[error(transparent)]
    Scene(#[from] crate::scene::SceneError),
    /// A GPU problem (no adapter, limits, device lost, ...).
    #[error(transparent)]
    Gpu(#[from] crate::gpu::GpuError),
    /// A build that made no progress, stopped by the schedule (a bug, never bad input).
    #[error(transparent)]
    NoProgress(#[from] sahbvh_kernels::NoProgress),
}

impl From<sahbvh_cpu::BuildError> for Error {
    fn from(e: sahbvh_cpu::BuildError) -> Self {
        match e {
            sahbvh_cpu::BuildError::Mesh(m) => Error::Mesh(m),
            sahbvh_cpu::BuildError::Config(c) => Error::Config(c),
            sahbvh_cpu::BuildError::NoProgress(p) => Error::NoProgress(p),
        }
    }
}

/// A finished build and how it went.
#[derive(Clone, Debug)]
pub struct BuildReport {
    /// The canonical tree.
    pub bvh: Bvh,
    /// What the schedule did.
    pub schedule: ScheduleStats,
    /// What the schedule cost its executor; a CPU build fills `levels` only.
    pub counters: ScheduleCounters,
    /// Host time handing the scene to a GPU queue (excluded from `build_ms`); `None` for a
    /// CPU build.
    pub upload_ms: Option<f64>,
    /// Build time in milliseconds, scene loading excluded.
    pub build_ms: f64,
    /// CPU threads used (rayon's pool), or 0 for a GPU build.
    pub threads: usize,
    /// Which backend built it, in words (`cpu (rayon)`, or the adapter name, backend, driver).
    pub backend: String,
    /// Per-stage times of a GPU build (GPU timestamps when the adapter has them); `None` for a
    /// CPU build.
    pub gpu_timings: Option<crate::gpu::StageTimings>,
}

/// Builds the tree of `mesh` on the chosen backend.
pub fn build(
    mesh: &TriangleMesh,
    config: &BuildConfig,
    backend: Backend,
) -> Result<BuildReport, Error> {
    build_with(mesh, config, backend, crate::gpu::GpuOptions::default())
}

/// [`build`] with the given options for a GPU build (ignored by a CPU build).
pub fn build_with(
    mesh: &TriangleMesh,
    config: &BuildConfig,
    backend: Backend,
    gpu: crate::gpu::GpuOptions,
) -> Result<BuildReport, Error> {
    match backend {
        Backend::Cpu => build_cpu(mesh, config),
        Backend::Gpu => Ok(gpu_report(crate::gpu::build_once_on(
            crate::gpu::GpuBuilder::with_options(gpu)?,
            mesh,
            config,
        )?)),
        Backend::Auto => match build_on_hardware_gpu(mesh, config, gpu) {
            Err(Error::Gpu(e @ crate::gpu::GpuError::NoAdapter(_))) => {
                log::info!("{e}; building on the CPU");
                build_cpu(mesh, config)
            }
            Err(Error::Gpu(e)) if e.is_limit() => {
                log::warn!("{e}; building on the CPU instead");
                build_cpu(mesh, config)
            }
            other => other,
        },
    }
}

/// Builds on a hardware GPU; a software adapter counts as none (`NoAdapter`).
fn build_on_hardware_gpu(
    mesh: &TriangleMesh,
    config: &BuildConfig,
    options: crate::gpu::GpuOptions,
) -> Result<BuildReport, Error> {
    let builder = crate::gpu::GpuBuilder::with_options(options)?;
    let info = builder.context().adapter_info();
    if info.device_type == wgpu::DeviceType::Cpu {
        return Err(crate::gpu::GpuError::NoAdapter(format!(
            "only a software adapter ({}), slower than the CPU backend",
            builder.context().description()
        ))
        .into());
    }
    Ok(gpu_report(crate::gpu::build_once_on(
        builder, mesh, config,
    )?))
}

/// Builds on a GPU adapter (a fresh device; keep a [`crate::gpu::GpuBuilder`] to rebuild
/// without re-creating anything) and reads the tree back.
pub fn build_gpu(mesh: &TriangleMesh, config: &BuildConfig) -> Result<BuildReport, Error> {
    Ok(gpu_report(crate::gpu::build_once(mesh, config)?))
}

fn gpu_report((bvh, outcome, adapter): (Bvh, crate::gpu::GpuBuild, String)) -> BuildReport {
    BuildReport {
        bvh,
        schedule: outcome.schedule,
        counters: outcome.counters,
        upload_ms: Some(outcome.upload_ms),
        build_ms: outcome.build_ms,
        threads: 0,
        backend: format!("gpu: {adapter}"),
        gpu_timings: Some(outcome.timings),
    }
}

/// Builds on the CPU backend.
pub fn build_cpu(mesh: &TriangleMesh, config: &BuildConfig) -> Result<BuildReport, Error> {
    mesh.check()?;
    config.validate()?;
    let start = Instant::now();
    let (bvh, schedule) = sahbvh_cpu::build(mesh, config)?;
    let build_ms = start.elapsed().as_secs_f64() * 1e3;
    Ok(BuildReport {
        bvh,
        counters: ScheduleCounters {
            levels: schedule.levels,
            ..Default::default()
        },
        upload_ms: None,
        schedule,
        build_ms,
        threads: rayon::current_num_threads(),
        backend: "cpu (rayon)".into(),
        gpu_timings: None,
    })
}
