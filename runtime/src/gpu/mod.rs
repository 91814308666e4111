//! The GPU backend: the paper's schedule on wgpu, building the same tree as the CPU backend, bit
//! for bit.
//!
//! [`GpuBuilder`] keeps a device, the compiled kernels and the build buffers between builds:
//! rebuilding a scene whose triangle count does not grow re-creates nothing (new vertex
//! positions are uploaded with `queue.write_buffer`; unchanged indices stay resident). Positions
//! already on the GPU (a skinning or simulation pass's output) are built from directly with
//! [`GpuBuilder::build_from_buffer`], copied GPU to GPU. Kernels are rendered from the tera
//! templates, validated and compiled on first use per variant (stage, tier, bins, work-group
//! size), so a scene without large nodes never compiles a large-tier kernel.
//!
//! The built tree stays on the GPU ([`GpuBuilder::tree`]): `nodes` is an array of
//! [`GpuNode`](sahbvh_kernels::GpuNode) (32 bytes: `min: vec3<f32>, child_or_first: u32,
//! max: vec3<f32>, count: u32`; `count == 0` marks an inner node whose children are
//! `child_or_first` and `child_or_first + 1`; a leaf covers
//! `prim_indices[child_or_first .. child_or_first + count]`), and `prim_indices` an array of
//! `u32` triangle numbers. Reading it back is an explicit call, [`GpuBuilder::read_back`].
//!
//! Levels are planned by planner kernels on the GPU ([`Planning::Gpu`], the default: indirect
//! dispatch, many levels per submission, a round trip per batch of levels) or, for debugging,
//! by the host through `run_schedule` ([`Planning::Host`], the CPU backend's driver; one round
//! trip per level, reading back the children's counts and optionally every split decision).
//! Both give the same plans and the same tree.
//!
//! ```no_run
//! use sahbvh::gpu::GpuBuilder;
//! use sahbvh::{BuildConfig, TriangleMesh};
//! # fn frames() -> Vec<Vec<[f32; 3]>> { Vec::new() }
//! # fn main() -> Result<(), sahbvh::Error> {
//! let triangles: Vec<[u32; 3]> = vec![[0, 1, 2]];
//! let mut builder = GpuBuilder::new()?; // or GpuBuilder::from_device(device, queue)
//! for positions in frames() {
//!     builder.build(&TriangleMesh::new(&positions, &triangles), &BuildConfig::paper())?;
//!     let tree = builder.tree().expect("built"); // bind tree.nodes / tree.prim_indices
//!     # let _ = tree;
//! }
//! # Ok(()) }
//! ```

mod buffers;
mod context;
mod executor;
mod kernels;
mod timing;

pub use context::{ContextOptions, GpuContext};
pub use timing::{StageTimings, TimedStage, TimingSource};
/// The wgpu this backend is built on, for callers that bring their own device or bind the tree.
pub use wgpu;

use crate::backend::Error;
use buffers::{BuildBuffers, Capacity};
use executor::GpuExecutor;
use kernels::KernelCache;
use sahbvh_codegen::{
    CodegenError, Stage, VariantKey, DEFAULT_WORKGROUP_SIZE, MIN_SMALL_CAPACITY, SMALL_CAPACITY,
    WORKGROUP_SIZES,
};
use sahbvh_kernels::{
    run_schedule, BuildConfig, Bvh, GpuNode, ScheduleCounters, ScheduleStats, Tier, TriangleMesh,
};
use std::time::Instant;

/// A GPU problem. Every variant says what was being done and why it failed.
#[derive(Debug, Clone, thiserror::Error)]
pub enum GpuError {
    /// No adapter could be found.
    #[error("no GPU adapter found ({0})")]
    NoAdapter(String),
    /// The adapter refused a device.
    #[error("the adapter {adapter} refused a device: {message}")]
    RequestDevice {
        /// The adapter, in words.
        adapter: String,
        /// wgpu's message.
        message: String,
    },
    /// Something needs more than a device limit allows.
    #[error("{what} needs {needed}{unit}, above the adapter's {limit} of {available}{unit}")]
    Limit {
        /// The wgpu limit's name.
        limit: &'static str,
        /// The limit's value on this device.
        available: u64,
        /// What was needed.
        needed: u64,
        /// Unit of both numbers, with a leading space (` bytes`), or empty.
        unit: &'static str,
        /// What needed it (scene size, buffer, kernel).
        what: String,
    },
    /// A kernel variant could not be generated.
    #[error(transparent)]
    Kernel(#[from] CodegenError),
    /// wgpu reported an error (validation, out of memory, internal).
    #[error("GPU error while {during}: {message}")]
    Wgpu {
        /// What the builder was doing.
        during: String,
        /// wgpu's message.
        message: String,
    },
    /// The device was lost.
    #[error("GPU device lost while {during}: {reason}")]
    DeviceLost {
        /// What the builder was doing.
        during: String,
        /// The driver's reason.
        reason: String,
    },
    /// Reading results back failed.
    #[error("GPU read-back failed: {0}")]
    Map(String),
    /// A positions buffer given to [`GpuBuilder::build_from_buffer`] cannot be built from.
    #[error("the positions buffer cannot be built from: {0}")]
    PositionsBuffer(String),
    /// A vertex position read from a GPU buffer is NaN or infinite (found in the root's box).
    #[error(
        "a vertex position in the positions buffer is not finite (the root box has {0}); \
         the tree was discarded"
    )]
    NonFinitePositions(f32),
    /// A bug: an invariant of the builder does not hold.
    #[error("internal error in the GPU builder: {0}")]
    Internal(String),
    /// The schedule stopped a build whose level made no progress (a bug, never bad input).
    #[error(transparent)]
    NoProgress(#[from] sahbvh_kernels::NoProgress),
}

impl GpuError {
    /// True when the adapter cannot take this scene or kernel (a limit), as opposed to a
    /// failure of the device or the builder.
    pub fn is_limit(&self) -> bool {
        matches!(self, GpuError::Limit { .. })
    }
}

/// Who plans the levels of a GPU build.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum Planning {
    /// The host, through the same `run_schedule` as the CPU backend: per level it uploads the
    /// plan and reads the children's counts back (one round trip per level). For debugging: it
    /// can record every split decision ([`GpuBuilder::set_record_decisions`]).
    Host,
    /// The GPU, the default: one planner kernel after each level writes the next level's
    /// plan, uniform and indirect dispatch sizes, so the host records a batch of levels per
    /// submission (first every level that certainly has work, then as many again per batch)
    /// and reads back only the schedule statistics after each. Same plans, same tree.
    #[default]
    Gpu,
}

/// Where a build's vertex positions come from.
#[derive(Clone, Copy)]
enum Positions<'a> {
    /// The mesh's, uploaded through the queue.
    Host,
    /// A buffer on the device, copied GPU to GPU.
    Device(&'a wgpu::Buffer),
}

/// How a [`GpuBuilder`] made by [`GpuBuilder::with_options`] runs; the default is what a timed
/// build wants.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GpuOptions {
    /// Time every pass with GPU timestamps ([`GpuBuilder::set_timestamps`]).
    pub timestamps: bool,
    /// Let wgpu validate every indirect dispatch ([`ContextOptions::indirect_validation`]).
    pub indirect_validation: bool,
    /// Who plans the levels ([`GpuBuilder::set_planning`]).
    pub planning: Planning,
}

/// The outcome of [`GpuBuilder::build`]; the tree itself stays on the GPU.
#[derive(Clone, Debug)]
pub struct GpuBuild {
    /// What the schedule did.
    pub schedule: ScheduleStats,
    /// What the schedule cost: levels dispatched, dispatches, submissions, host waits.
    pub counters: ScheduleCounters,
    /// Where the time went, per stage (per-stage GPU times only with
    /// [`GpuBuilder::set_timestamps`]).
    pub timings: StageTimings,
    /// Host wall time of the build (all levels, read-backs of the summaries), in milliseconds;
    /// kernel compilation and the upload of the scene ([`GpuBuild::upload_ms`]) excluded.
    pub build_ms: f64,
    /// Host time handing the scene to the queue (`queue.write_buffer` of the positions, and of
    /// the indices when they changed since the last build), in milliseconds. The copies
    /// themselves run on the GPU at the start of the build's first submission.
    pub upload_ms: f64,
    /// True when this build had to (re)allocate the buffers.
    pub allocated: bool,
    /// References the small subtree kernel holds on-chip (at least `small_below - 1`).
    pub small_capacity: u32,
}

/// The GPU-resident tree of the last build.
#[derive(Clone, Copy, Debug)]
pub struct GpuTree<'a> {
    /// `node_count` [`GpuNode`]s (32 bytes each), node 0 the root, in canonical order.
    pub nodes: &'a wgpu::Buffer,
    /// `triangle_count` `u32` triangle numbers, leaf by leaf.
    pub prim_indices: &'a wgpu::Buffer,
    /// The scene's vertex positions as the build read them (three `f32` per vertex), for
    /// shaders that intersect the triangles (the traversal module of `sahbvh::trace::gpu`).
    pub positions: &'a wgpu::Buffer,
    /// The scene's vertex indices (three `u32` per triangle).
    pub indices: &'a wgpu::Buffer,
    /// Valid nodes at the start of `nodes` (the buffer may be larger).
    pub node_count: u32,
    /// Valid entries at the start of `prim_indices`.
    pub triangle_count: u32,
}

/// A GPU BVH builder that keeps its device, kernels and buffers between builds.
pub struct GpuBuilder {
    ctx: GpuContext,
    kernels: KernelCache,
    buffers: Option<BuildBuffers>,
    generation: u64,
    workgroup_size: u32,
    /// `(node_count, triangle_count)` of the last build.
    built: Option<(u32, u32)>,
    /// Whether builds read back every split decision (diagnostics, host planning only).
    record_decisions: bool,
    /// Who plans the levels.
    planning: Planning,
    /// The split decision of every inner node of the last build, when recorded.
    decisions: std::collections::HashMap<u32, sahbvh_kernels::SplitDecision>,
    /// Workgroup memory of the small kernel per `(bins, workgroup size, capacity)`.
    small_capacities: std::collections::HashMap<(u32, u32, u32), u32>,
    /// Whether builds time every pass with GPU timestamps.
    timestamps: bool,
    /// The vertex indices in the index buffer, kept so that a rebuild of the same triangles
    /// uploads only the positions.
    resident_indices: Vec<[u32; 3]>,
}

impl GpuBuilder {
    /// A builder on a device of its own (see [`GpuContext::new`]).
    pub fn new() -> Result<GpuBuilder, GpuError> {
        Ok(GpuBuilder::with_context(GpuContext::new()?))
    }

    /// A builder on a device of its own, made with `options`.
    pub fn with_options(options: GpuOptions) -> Result<GpuBuilder, GpuError> {
        let mut builder = GpuBuilder::with_context(GpuContext::with_options(ContextOptions {
            indirect_validation: options.indirect_validation,
        })?);
        builder.set_timestamps(options.timestamps);
        builder.set_planning(options.planning);
        Ok(builder)
    }

    /// A builder on the caller's device and queue (a renderer's, say); the built tree is then
    /// directly usable by the caller's shaders.
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue) -> GpuBuilder {
        GpuBuilder::with_context(GpuContext::from_device(device, queue))
    }

    /// A builder on `ctx`.
    pub fn with_context(ctx: GpuContext) -> GpuBuilder {
        let limits = ctx.device().limits();
        let max = limits
            .max_compute_invocations_per_workgroup
            .min(limits.max_compute_workgroup_size_x);
        let workgroup_size = WORKGROUP_SIZES
            .iter()
            .copied()
            .filter(|w| *w <= DEFAULT_WORKGROUP_SIZE && *w <= max)
            .max()
            .unwrap_or(WORKGROUP_SIZES[0]);
        GpuBuilder {
            ctx,
            kernels: KernelCache::default(),
            buffers: None,
            generation: 0,
            workgroup_size,
            built: None,
            record_decisions: false,
            planning: Planning::default(),
            decisions: Default::default(),
            small_capacities: Default::default(),
            timestamps: false,
            resident_indices: Vec::new(),
        }
    }

    /// The small-kernel capacity a build with `config` needs: the smallest power of two that
    /// holds a small subtree's `small_below - 1` references (at least [`MIN_SMALL_CAPACITY`]).
    /// The canonical numbering depends on `small_below` (small subtrees are numbered as
    /// blocks), so the GPU cannot plan with a lower one: a device whose workgroup memory cannot
    /// hold the kernel gets a limit error that names the threshold to lower.
    fn fit_small_tier(&mut self, config: &BuildConfig) -> Result<u32, GpuError> {
        let capacity = (config.small_below - 1)
            .next_power_of_two()
            .clamp(MIN_SMALL_CAPACITY, SMALL_CAPACITY);
        let slot = (config.bins, self.workgroup_size, capacity);
        let needed = match self.small_capacities.get(&slot) {
            Some(&bytes) => bytes,
            None => {
                let key = VariantKey {
                    workgroup_size: self.workgroup_size,
                    small_capacity: capacity,
                    ..VariantKey::new(Stage::Small, Tier::Small, config.bins)
                };
                let bytes = sahbvh_codegen::render_kernel(&key)?.workgroup_memory_bytes;
                self.small_capacities.insert(slot, bytes);
                bytes
            }
        };
        let limit = self
            .ctx
            .device()
            .limits()
            .max_compute_workgroup_storage_size;
        if needed > limit {
            return Err(GpuError::Limit {
                limit: "max_compute_workgroup_storage_size",
                available: limit as u64,
                needed: needed as u64,
                unit: " bytes",
                what: format!(
                    "the small subtree kernel for small_below = {} ({capacity} references \
                     on-chip; a lower `small` in the config needs less)",
                    config.small_below
                ),
            });
        }
        Ok(capacity)
    }

    /// Uses work groups of `size` invocations (one of [`WORKGROUP_SIZES`]) from the next build.
    pub fn set_workgroup_size(&mut self, size: u32) -> Result<(), GpuError> {
        if !WORKGROUP_SIZES.contains(&size) {
            return Err(GpuError::Internal(format!(
                "work-group size {size} is not one of {WORKGROUP_SIZES:?}"
            )));
        }
        self.workgroup_size = size;
        Ok(())
    }

    /// Makes later builds time every pass with GPU timestamps (off by default: writing and
    /// resolving them costs time of its own). Without timestamp queries on the device the
    /// builds run untimed either way ([`TimingSource::HostWall`]). Changing it re-allocates
    /// the buffers at the next build.
    pub fn set_timestamps(&mut self, on: bool) {
        self.timestamps = on;
    }

    /// Whether builds are timed per pass (see [`GpuBuilder::set_timestamps`]).
    pub fn timestamps(&self) -> bool {
        self.timestamps
    }

    /// Chooses who plans the levels of later builds ([`Planning::Gpu`] by default).
    pub fn set_planning(&mut self, planning: Planning) {
        self.planning = planning;
    }

    /// Who plans the levels.
    pub fn planning(&self) -> Planning {
        self.planning
    }

    /// Makes later builds read back the split decision of every node (one more read-back per
    /// level), for [`GpuBuilder::recorded_decision`]; `sahbvh diff` uses it. Host planning only:
    /// under [`Planning::Gpu`] nothing is recorded.
    pub fn set_record_decisions(&mut self, on: bool) {
        self.record_decisions = on;
    }

    /// The split the last build chose for inner node `node`, if decisions were recorded.
    pub fn recorded_decision(&self, node: u32) -> Option<sahbvh_kernels::SplitDecision> {
        self.decisions.get(&node).copied()
    }

    /// The device the builder runs on.
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// The variants compiled so far, in compilation order, with the milliseconds each took.
    pub fn compiled_variants(&self) -> &[(VariantKey, f64)] {
        &self.kernels.compiled
    }

    /// Increases every time the builder (re)allocates its buffers.
    pub fn buffer_generation(&self) -> u64 {
        self.generation
    }

    /// Bytes of the build buffers the builder holds now (0 before the first build). They grow
    /// with the largest scene built so far and are reused, never shrunk, for smaller ones;
    /// `sahbvh soak` watches this figure for growth.
    pub fn buffer_bytes(&self) -> u64 {
        self.buffers.as_ref().map_or(0, |b| b.bytes())
    }

    /// Builds the tree of `mesh`; it stays on the GPU ([`GpuBuilder::tree`]).
    pub fn build(&mut self, mesh: &TriangleMesh, config: &BuildConfig) -> Result<GpuBuild, Error> {
        mesh.check()?;
        self.build_from(mesh, Positions::Host, config)
    }

    /// Builds the tree of `triangles` over `vertex_count` vertex positions already on the GPU
    /// (`positions`: three `f32` per vertex, tightly packed, from this builder's device, with
    /// `COPY_SRC` usage), copied GPU to GPU into the build's own buffer at the start of the
    /// build: nothing passes through the host. Indices are checked on the host as in
    /// [`GpuBuilder::build`]; the positions cannot be, so a NaN or infinite coordinate of a
    /// used vertex is found from the root's box after the build and refused with
    /// [`GpuError::NonFinitePositions`] (the tree is discarded).
    pub fn build_from_buffer(
        &mut self,
        positions: &wgpu::Buffer,
        vertex_count: u32,
        triangles: &[[u32; 3]],
        config: &BuildConfig,
    ) -> Result<GpuBuild, Error> {
        let bytes = vertex_count as u64 * 12;
        if positions.size() < bytes {
            return Err(GpuError::PositionsBuffer(format!(
                "it holds {} bytes, fewer than the {bytes} of {vertex_count} vertices",
                positions.size()
            ))
            .into());
        }
        if !positions.usage().contains(wgpu::BufferUsages::COPY_SRC) {
            return Err(GpuError::PositionsBuffer(format!(
                "its usage {:?} lacks COPY_SRC",
                positions.usage()
            ))
            .into());
        }
        // The index check needs only the vertex count: finite stand-ins for the positions.
        let stand_ins = vec![[0.0f32; 3]; vertex_count as usize];
        let mesh = TriangleMesh::new(&stand_ins, triangles);
        mesh.check()?;
        self.build_from(&mesh, Positions::Device(positions), config)
    }

    /// The build proper, on a checked mesh whose positions come from `source`.
    fn build_from(
        &mut self,
        mesh: &TriangleMesh,
        source: Positions,
        config: &BuildConfig,
    ) -> Result<GpuBuild, Error> {
        config.validate()?;
        self.built = None;
        let n = mesh.triangle_count();
        let small_capacity = self.fit_small_tier(config)?;
        let cap = Capacity::needed(n, mesh.positions.len(), config);
        let timestamps = self.timestamps && self.ctx.has_timestamps();
        let allocated = !self
            .buffers
            .as_ref()
            .is_some_and(|b| b.fits(&cap) && b.timestamps.is_some() == timestamps);
        if allocated {
            // Drop the old buffers first so that both sets never coexist.
            self.buffers = None;
            self.resident_indices.clear();
            self.generation += 1;
            let (device, generation) = (self.ctx.device(), self.generation);
            let buffers = self.ctx.scoped("allocating the build buffers", || {
                BuildBuffers::allocate(device, cap, timestamps, generation)
            })??;
            log::info!("allocated GPU build buffers for {n} triangles");
            self.buffers = Some(buffers);
        } else if let Some(b) = self.buffers.as_mut() {
            // The buffers hold at least what this build needs (compared in bytes): its plans are
            // bounded by this build's counts, not by those of the build that allocated them (a
            // bigger bin set there fit fewer partials than this config makes).
            b.capacity = cap;
        }
        let buffers = self.buffers.as_ref().expect("allocated");
        let upload_start = Instant::now();
        let indices_changed = self.resident_indices.as_slice() != mesh.triangles;
        if indices_changed {
            // Forgotten before the write: a failed write leaves the buffer's content unknown.
            self.resident_indices.clear();
        }
        self.ctx.scoped("uploading the scene", || {
            let q = self.ctx.queue();
            if matches!(source, Positions::Host) {
                q.write_buffer(&buffers.positions, 0, bytemuck::cast_slice(mesh.positions));
            }
            if indices_changed {
                q.write_buffer(&buffers.indices, 0, bytemuck::cast_slice(mesh.triangles));
            }
        })?;
        if indices_changed {
            self.resident_indices.extend_from_slice(mesh.triangles);
        }
        let upload_ms = upload_start.elapsed().as_secs_f64() * 1e3;
        let start = Instant::now();
        let compile_ms_before: f64 = self.kernels.compiled.iter().map(|(_, ms)| ms).sum();
        let mut exec = GpuExecutor::new(
            &self.ctx,
            &mut self.kernels,
            buffers,
            config,
            self.workgroup_size,
            small_capacity,
            n,
        );
        if self.record_decisions && self.planning == Planning::Host {
            exec.decisions = Some(Vec::new());
        }
        if let Positions::Device(buffer) = source {
            exec.positions_from = Some((buffer, mesh.positions.len() as u64 * 12));
        }
        self.decisions.clear();
        let schedule = match self.planning {
            Planning::Host => run_schedule(&mut exec, n, config)?,
            Planning::Gpu => exec.run_gpu_planned()?,
        };
        if let Positions::Device(_) = source {
            let root = match exec.root {
                Some(root) => root,
                None => exec.read_root()?,
            };
            let corners = root.min.iter().chain(&root.max);
            if let Some(v) = corners.copied().find(|v| !v.is_finite()) {
                return Err(GpuError::NonFinitePositions(v).into());
            }
        }
        let (timings, counters) = (exec.timings, exec.counters);
        self.decisions.extend(exec.decisions.into_iter().flatten());
        let compile_ms: f64 =
            self.kernels.compiled.iter().map(|(_, ms)| ms).sum::<f64>() - compile_ms_before;
        let build_ms = start.elapsed().as_secs_f64() * 1e3 - compile_ms;
        self.built = Some((schedule.nodes, n));
        Ok(GpuBuild {
            schedule,
            counters,
            timings,
            build_ms,
            upload_ms,
            allocated,
            small_capacity,
        })
    }

    /// The tree of the last successful build, on the GPU.
    pub fn tree(&self) -> Option<GpuTree<'_>> {
        let (node_count, triangle_count) = self.built?;
        let b = self.buffers.as_ref()?;
        Some(GpuTree {
            nodes: &b.nodes,
            prim_indices: &b.prim_indices,
            positions: &b.positions,
            indices: &b.indices,
            node_count,
            triangle_count,
        })
    }

    /// Copies the tree of the last build to the host.
    pub fn read_back(&self) -> Result<Bvh, GpuError> {
        let tree = self
            .tree()
            .ok_or_else(|| GpuError::Internal("read_back before a successful build".into()))?;
        let node_bytes = tree.node_count as u64 * std::mem::size_of::<GpuNode>() as u64;
        let index_bytes = tree.triangle_count as u64 * 4;
        let device = self.ctx.device();
        let staging = |label, size: u64| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: size.max(4),
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        };
        let (nodes_out, indices_out) = self.ctx.scoped("copying the tree out", || {
            let nodes_out = staging("nodes readback", node_bytes);
            let indices_out = staging("prim_indices readback", index_bytes);
            let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("read back"),
            });
            encoder.copy_buffer_to_buffer(tree.nodes, 0, &nodes_out, 0, node_bytes);
            encoder.copy_buffer_to_buffer(tree.prim_indices, 0, &indices_out, 0, index_bytes);
            self.ctx.queue().submit([encoder.finish()]);
            (nodes_out, indices_out)
        })?;
        Ok(Bvh {
            nodes: executor::read(&self.ctx, &nodes_out, node_bytes, "reading the nodes back")?,
            prim_indices: executor::read(
                &self.ctx,
                &indices_out,
                index_bytes,
                "reading the prim indices back",
            )?,
        })
    }
}

/// Builds on a fresh GPU builder and reads the tree back: the one-call API of
/// [`crate::build`] for [`crate::Backend::Gpu`].
pub fn build_once(
    mesh: &TriangleMesh,
    config: &BuildConfig,
) -> Result<(Bvh, GpuBuild, String), Error> {
    build_once_on(GpuBuilder::new()?, mesh, config)
}

/// [`build_once`] on a given builder (its device).
pub fn build_once_on(
    mut builder: GpuBuilder,
    mesh: &TriangleMesh,
    config: &BuildConfig,
) -> Result<(Bvh, GpuBuild, String), Error> {
    let outcome = builder.build(mesh, config)?;
    let bvh = builder.read_back()?;
    Ok((bvh, outcome, builder.context().description()))
}
