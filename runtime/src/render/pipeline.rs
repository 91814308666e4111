//! Build and trace on one backend, frame after frame, with nothing re-created: the frame loop
//! of a dynamic scene.

use crate::gpu::{GpuBuilder, GpuContext};
use crate::trace::{hardware_gpu, CpuTracer, GpuTracer, Hit, Ray, RayTracer, TraceBvh, TraceError};
use crate::{Backend, BuildConfig, Bvh, TriangleMesh};
use std::time::Instant;

/// Why a frame could not be built or traced.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// The build failed.
    #[error(transparent)]
    Build(#[from] crate::Error),
    /// The tracer failed.
    #[error(transparent)]
    Trace(#[from] TraceError),
}

enum Engine {
    Cpu {
        tracer: CpuTracer,
        bvh: Option<Bvh>,
    },
    Gpu {
        builder: Box<GpuBuilder>,
        tracer: Box<GpuTracer>,
    },
}

/// A scene's builder and tracer on one backend.
///
/// CPU: the rayon builder, then the CPU tracer refilled in place. GPU: a
/// [`GpuBuilder`] (its buffers survive from frame to frame) and a [`GpuTracer`] on the same
/// device tracing the tree where the builder left it, so a frame uploads the vertices and the
/// rays and reads back only the hits.
pub struct SceneTracer {
    engine: Engine,
    config: BuildConfig,
    build_backend: String,
}

impl SceneTracer {
    /// A tracer for `backend`. `Auto` takes a hardware GPU when there is one and the CPU
    /// otherwise (a software adapter such as lavapipe is slower than the CPU backend at both).
    pub fn new(backend: Backend, config: &BuildConfig) -> Result<SceneTracer, FrameError> {
        config.validate().map_err(crate::Error::from)?;
        let ctx = match backend {
            Backend::Cpu => None,
            Backend::Gpu => Some(GpuContext::new().map_err(crate::Error::from)?),
            Backend::Auto => hardware_gpu(),
        };
        let (engine, build_backend) = match ctx {
            None => (
                Engine::Cpu {
                    tracer: CpuTracer::new(
                        &Bvh {
                            nodes: Vec::new(),
                            prim_indices: Vec::new(),
                        },
                        &TriangleMesh::new(&[], &[]),
                    ),
                    bvh: None,
                },
                "cpu (rayon)".to_string(),
            ),
            Some(ctx) => {
                let tracer = GpuTracer::new(&ctx)?;
                let desc = ctx.description();
                (
                    Engine::Gpu {
                        builder: Box::new(GpuBuilder::with_context(ctx)),
                        tracer: Box::new(tracer),
                    },
                    desc,
                )
            }
        };
        Ok(SceneTracer {
            engine,
            config: *config,
            build_backend,
        })
    }

    /// Builds the tree of `mesh` (this frame's geometry) and makes it the one traced; returns
    /// the build time in milliseconds (scene upload included on the GPU, kernel compilation
    /// excluded).
    pub fn build(&mut self, mesh: &TriangleMesh) -> Result<f64, FrameError> {
        match &mut self.engine {
            Engine::Cpu { tracer, bvh } => {
                mesh.check().map_err(crate::Error::from)?;
                let start = Instant::now();
                let (tree, _) =
                    sahbvh_cpu::build(mesh, &self.config).map_err(crate::Error::from)?;
                let ms = start.elapsed().as_secs_f64() * 1e3;
                tracer.update(&tree, mesh);
                *bvh = Some(tree);
                Ok(ms)
            }
            Engine::Gpu { builder, tracer } => {
                let outcome = builder.build(mesh, &self.config)?;
                let tree = builder
                    .tree()
                    .ok_or_else(|| TraceError::Gpu("the build left no tree".into()))?;
                // The wide layouts' collapse runs here, on the GPU; its time is reported apart
                // ([`SceneTracer::collapse`]), not in the build's.
                tracer.set_resident_tree(&tree, outcome.schedule.levels)?;
                Ok(outcome.build_ms)
            }
        }
    }

    /// The last tree on the host (the GPU tree is read back).
    pub fn tree(&self) -> Result<Bvh, FrameError> {
        match &self.engine {
            Engine::Cpu { bvh, .. } => bvh
                .clone()
                .ok_or_else(|| TraceError::Gpu("no tree built yet".into()).into()),
            Engine::Gpu { builder, .. } => Ok(builder.read_back().map_err(crate::Error::from)?),
        }
    }

    /// Makes the tracer traverse `layout` from the next [`SceneTracer::build`] on, on either
    /// backend (the GPU collapses the builder's tree on the GPU).
    pub fn set_trace_bvh(&mut self, layout: TraceBvh) -> Result<(), FrameError> {
        match &mut self.engine {
            Engine::Cpu { tracer, .. } => tracer.set_layout(layout),
            Engine::Gpu { tracer, .. } => tracer.set_layout(layout),
        }
        Ok(())
    }

    /// The layout traversed (from the next build on, when just changed).
    pub fn trace_bvh(&self) -> TraceBvh {
        match &self.engine {
            Engine::Cpu { tracer, .. } => tracer.layout(),
            Engine::Gpu { tracer, .. } => tracer.layout(),
        }
    }

    /// The wide layout of the last build and the milliseconds its collapse took (`None` for
    /// the binary layout; the collapse is part of the frame, after the build: on the GPU, from
    /// submission to completion).
    pub fn collapse(&self) -> Option<(TraceBvh, f64)> {
        match &self.engine {
            Engine::Cpu { tracer, .. } if tracer.layout() != TraceBvh::Binary => {
                Some((tracer.layout(), tracer.collapse_ms()))
            }
            Engine::Gpu { tracer, .. } if tracer.layout() != TraceBvh::Binary => {
                Some((tracer.layout(), tracer.collapse_ms()))
            }
            _ => None,
        }
    }

    /// Where trees are built, in words.
    pub fn build_backend(&self) -> &str {
        &self.build_backend
    }
}

impl RayTracer for SceneTracer {
    fn closest_hits(&mut self, rays: &[Ray], hits: &mut [Hit]) -> Result<(), TraceError> {
        match &mut self.engine {
            Engine::Cpu { tracer, .. } => tracer.closest_hits(rays, hits),
            Engine::Gpu { tracer, .. } => tracer.closest_hits(rays, hits),
        }
    }
    fn occluded(&mut self, rays: &[Ray], occluded: &mut [bool]) -> Result<(), TraceError> {
        match &mut self.engine {
            Engine::Cpu { tracer, .. } => tracer.occluded(rays, occluded),
            Engine::Gpu { tracer, .. } => tracer.occluded(rays, occluded),
        }
    }
    fn describe(&self) -> String {
        match &self.engine {
            Engine::Cpu { tracer, .. } => tracer.describe(),
            Engine::Gpu { tracer, .. } => tracer.describe(),
        }
    }
}
