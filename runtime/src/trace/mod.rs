//! Ray tracing against the canonical BVH.
//!
//! | module | what it is |
//! |---|---|
//! | [`ray`] | [`Ray`], [`Hit`] and the `--hits` file record [`HitRecord`] |
//! | [`intersect`] | the robust slab test and the watertight ray/triangle test (Woop et al. 2013) |
//! | [`cpu`] | [`CpuTracer`]: rayon, ordered traversal with a full per-ray stack, over the binary or a wide tree ([`TraceBvh`]) |
//! | [`wide`] | the 4- and 8-wide trees collapsed from the binary tree, with SIMD box and triangle tests |
//! | [`gpu`] | [`GpuTracer`]: the same traversals in WGSL, and the public WGSL traversal module |
//! | [`gpu_wide`] | the wide tree of the GPU tracer (collapsed on the GPU) and its host reference |
//! | [`brute`] | every-triangle references for tests |
//!
//! Tracers work on batches of rays ([`RayTracer`]): the renderer shades on the CPU and hands
//! each generation of rays (primary, shadow, reflected, refracted) to a tracer in one call, so
//! that the CPU and the GPU tracer are interchangeable and the shading is shared.

pub mod brute;
pub mod cpu;
pub mod gpu;
pub mod gpu_wide;
pub mod intersect;
pub mod ray;
pub mod wide;

pub use cpu::{CpuTracer, TraceBvh};
pub use gpu::GpuTracer;
pub use ray::{read_hits, write_hits, Hit, HitRecord, Ray, HITS_MAGIC};

/// Why a batch could not be traced.
#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    /// Output and ray arrays of different lengths (a caller bug, reported instead of a panic).
    #[error("{rays} rays but room for {out} results")]
    Mismatch {
        /// Rays given.
        rays: usize,
        /// Results the output holds.
        out: usize,
    },
    /// The GPU tracer failed (device, limits, ...).
    #[error("GPU tracer: {0}")]
    Gpu(String),
}

/// Something that traces batches of rays against one scene's tree.
pub trait RayTracer {
    /// Writes the closest hit of `rays[i]` to `hits[i]` ([`Hit::MISS`] for misses and skip rays).
    fn closest_hits(&mut self, rays: &[Ray], hits: &mut [Hit]) -> Result<(), TraceError>;
    /// Writes whether anything meets `rays[i]` in its interval to `occluded[i]` (any-hit: the
    /// traversal stops at the first hit).
    fn occluded(&mut self, rays: &[Ray], occluded: &mut [bool]) -> Result<(), TraceError>;
    /// Which tracer this is, in words (for reports).
    fn describe(&self) -> String;
}

/// The tracer of a backend over a tree on the host, reusable from frame to frame:
/// [`Tracer::update`] swaps in the next frame's tree and geometry, keeping the tracer's memory.
/// (To trace a tree the GPU builder left on the GPU, without a copy, see
/// [`crate::render::SceneTracer`].)
#[derive(Debug)]
pub enum Tracer {
    /// The rayon CPU tracer.
    Cpu(CpuTracer),
    /// The WGSL tracer on a GPU.
    Gpu(Box<GpuTracer>),
}

impl Tracer {
    /// A tracer of `backend` over `bvh` (built from `mesh`). `Auto` takes a hardware GPU when
    /// there is one and the CPU otherwise (a software adapter such as lavapipe traces slower
    /// than the CPU tracer).
    pub fn new(
        backend: crate::Backend,
        bvh: &sahbvh_kernels::Bvh,
        mesh: &sahbvh_kernels::TriangleMesh,
    ) -> Result<Tracer, TraceError> {
        let gpu = |ctx: &crate::gpu::GpuContext| -> Result<Tracer, TraceError> {
            let mut t = GpuTracer::new(ctx)?;
            t.set_tree(bvh, mesh)?;
            Ok(Tracer::Gpu(Box::new(t)))
        };
        match backend {
            crate::Backend::Cpu => Ok(Tracer::Cpu(CpuTracer::new(bvh, mesh))),
            crate::Backend::Gpu => {
                gpu(&crate::gpu::GpuContext::new().map_err(|e| TraceError::Gpu(e.to_string()))?)
            }
            crate::Backend::Auto => match hardware_gpu() {
                Some(ctx) => gpu(&ctx),
                None => Ok(Tracer::Cpu(CpuTracer::new(bvh, mesh))),
            },
        }
    }

    /// Replaces the tree and geometry (the next frame of a dynamic scene).
    pub fn update(
        &mut self,
        bvh: &sahbvh_kernels::Bvh,
        mesh: &sahbvh_kernels::TriangleMesh,
    ) -> Result<(), TraceError> {
        match self {
            Tracer::Cpu(t) => {
                t.update(bvh, mesh);
                Ok(())
            }
            Tracer::Gpu(t) => t.set_tree(bvh, mesh),
        }
    }
}

/// A device on a hardware GPU, or `None` when there is no adapter or only a software one
/// (`wgpu::DeviceType::Cpu`: lavapipe, WARP, SwiftShader).
pub fn hardware_gpu() -> Option<crate::gpu::GpuContext> {
    match crate::gpu::GpuContext::new() {
        Ok(ctx) if ctx.adapter_info().device_type != wgpu::DeviceType::Cpu => Some(ctx),
        Ok(ctx) => {
            log::info!(
                "only a software adapter ({}); tracing on the CPU",
                ctx.description()
            );
            None
        }
        Err(e) => {
            log::info!("{e}; tracing on the CPU");
            None
        }
    }
}

impl RayTracer for Tracer {
    fn closest_hits(&mut self, rays: &[Ray], hits: &mut [Hit]) -> Result<(), TraceError> {
        match self {
            Tracer::Cpu(t) => t.closest_hits(rays, hits),
            Tracer::Gpu(t) => t.closest_hits(rays, hits),
        }
    }
    fn occluded(&mut self, rays: &[Ray], occluded: &mut [bool]) -> Result<(), TraceError> {
        match self {
            Tracer::Cpu(t) => t.occluded(rays, occluded),
            Tracer::Gpu(t) => t.occluded(rays, occluded),
        }
    }
    fn describe(&self) -> String {
        match self {
            Tracer::Cpu(t) => t.describe(),
            Tracer::Gpu(t) => t.describe(),
        }
    }
}
