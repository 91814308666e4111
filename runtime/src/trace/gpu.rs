//! The GPU tracer: the WGSL traversal (`kernel-src/templates/trace*.wgsl.tera`, rendered by
//! [`sahbvh_codegen::trace`]) dispatched over batches of rays, on a tree uploaded from the host
//! or left on the GPU by [`GpuBuilder`](crate::gpu::GpuBuilder).
//!
//! The same traversal is a public WGSL module ([`traversal_module`]) for shaders of your own:
//! bind the tree with [`tree_bind_group_layout_entries`] / [`tree_bind_group_entries`] and call
//! `sahbvh_closest_hit(ray)` or `sahbvh_any_hit(ray)` (see `runtime/examples/gpu_ray_queries.rs`).
//!
//! The tracer walks the layout [`GpuTracer::set_layout`] names, as the CPU tracer does
//! ([`TraceBvh`], 8-wide by default): for a wide layout, every new tree is first collapsed on
//! the GPU by the collapse kernels ([`super::gpu_wide`] describes the result), from the binary
//! tree in the builder's buffers or in the tracer's upload, so a frame loop never reads the
//! tree back. The collapse is timed on its own ([`GpuTracer::collapse_ms`]).
//!
//! Results equal the CPU tracer's wherever the device divides correctly rounded (lavapipe
//! does); the kernel's header comment lists what WGSL forces to differ.

use super::gpu_wide::{gpu_width, structural_depth};
use super::{Hit, Ray, RayTracer, TraceBvh, TraceError};
use crate::gpu::{GpuContext, GpuError, GpuTree};
use sahbvh_codegen::trace::{
    collapse_kernel, trace_kernel, TraceMode, COLLAPSE_WORKGROUP_SIZE, DEFAULT_STACK_SIZE,
    TRACE_WORKGROUP_SIZE, WIDE_LANE_BITS,
};
use sahbvh_kernels::{Bvh, GpuNode, TriangleMesh};
use std::time::Instant;

pub use sahbvh_codegen::trace::{trace_module as traversal_module, ModuleOptions, TreeLayout};

/// The GPU tracer's "infinity": ray intervals end here at the latest (WGSL may assume that no
/// value is infinite, so `+inf` is never uploaded).
pub const GPU_FAR: f32 = 1e30;

/// Most rays one dispatch traces (keeps every buffer far below lavapipe's 128 MiB per binding).
const MAX_RAYS_PER_DISPATCH: u64 = 1 << 20;

/// Work groups per row of a dispatch (further rows for more: 65535 per dimension at most).
const GROUPS_PER_ROW: u32 = 32768;

/// The layout entries of the tree at `first_binding ..= first_binding + 3`: nodes, prim
/// indices, positions, indices, all read-only storage buffers, visible to `visibility`.
pub fn tree_bind_group_layout_entries(
    first_binding: u32,
    visibility: wgpu::ShaderStages,
) -> [wgpu::BindGroupLayoutEntry; 4] {
    std::array::from_fn(|i| wgpu::BindGroupLayoutEntry {
        visibility,
        ..storage_entry(first_binding + i as u32, true)
    })
}

/// The bind group entries of `tree` matching [`tree_bind_group_layout_entries`].
pub fn tree_bind_group_entries<'a>(
    tree: &GpuTree<'a>,
    first_binding: u32,
) -> [wgpu::BindGroupEntry<'a>; 4] {
    let buffers = [tree.nodes, tree.prim_indices, tree.positions, tree.indices];
    std::array::from_fn(|i| wgpu::BindGroupEntry {
        binding: first_binding + i as u32,
        resource: buffers[i].as_entire_binding(),
    })
}

fn storage_entry(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

/// `SahbvhCollapseParams` of the collapse kernels. 16 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct CollapseParams {
    node_count: u32,
    width: u32,
    block_count: u32,
    /// Always 0 (the kernels' opaque zero).
    zero: u32,
}

/// The collapse kernels' pipelines, in dispatch order: clear, expand, scan blocks, scan top,
/// write.
struct CollapseKernels {
    layout: wgpu::BindGroupLayout,
    pipelines: [wgpu::ComputePipeline; 5],
    params: wgpu::Buffer,
}

/// The collapse's output and scratch, grown on demand and then reused.
struct CollapseBuffers {
    /// The wide tree's lanes (at most one per binary node).
    lanes: wgpu::Buffer,
    /// Per binary node: state, lane count, offset in its block.
    state: wgpu::Buffer,
    counts: wgpu::Buffer,
    offsets: wgpu::Buffer,
    /// Per block of [`COLLAPSE_WORKGROUP_SIZE`] nodes.
    block_sums: wgpu::Buffer,
    /// One word, nonzero when the expand passes were too few, and its read-back copy.
    status: wgpu::Buffer,
    status_read: wgpu::Buffer,
    /// Binary nodes the buffers hold.
    capacity: u64,
}

/// The GPU collapse of a binary tree into the wide tree of [`super::gpu_wide`], for tracers
/// of your own that include the wide traversal module ([`ModuleOptions::layout`]): collapse the
/// builder's resident tree with [`GpuCollapse::collapse_tree`] and bind the result as usual
/// ([`tree_bind_group_entries`]). [`GpuTracer`] keeps one. Its buffers are reused from tree
/// to tree.
pub struct GpuCollapse {
    ctx: GpuContext,
    kernels: CollapseKernels,
    buffers: Option<CollapseBuffers>,
}

impl std::fmt::Debug for GpuCollapse {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuCollapse")
            .field("device", &self.ctx.description())
            .finish()
    }
}

impl GpuCollapse {
    /// The collapse kernels on `ctx` (rendered, validated and compiled).
    pub fn new(ctx: &GpuContext) -> Result<GpuCollapse, TraceError> {
        let src = collapse_kernel().map_err(|e| TraceError::Gpu(e.to_string()))?;
        let kernels = ctx
            .scoped("compiling the collapse kernels", || {
                collapse_pipelines(ctx.device(), &src)
            })
            .map_err(gpu)?;
        Ok(GpuCollapse {
            ctx: ctx.clone(),
            kernels,
            buffers: None,
        })
    }

    /// `tree` (a [`GpuBuilder`](crate::gpu::GpuBuilder)'s, `levels` its
    /// `ScheduleStats::levels`) as the wide tree of `layout`: the same prim indices, positions
    /// and indices, and this collapse's lanes in place of the nodes (`node_count` then bounds
    /// the lanes). `layout` must be wide.
    pub fn collapse_tree<'a>(
        &'a mut self,
        tree: &GpuTree<'a>,
        levels: u32,
        layout: TraceBvh,
    ) -> Result<GpuTree<'a>, TraceError> {
        let width = gpu_width(layout).ok_or_else(|| {
            TraceError::Gpu("the binary layout needs no collapse: bind the tree as it is".into())
        })?;
        let lanes = self.collapse(tree.nodes, tree.node_count, width, levels)?;
        Ok(GpuTree {
            nodes: lanes,
            ..*tree
        })
    }

    /// Collapses the binary tree in `nodes` (`node_count` nodes, about `depth` levels below
    /// the root) into the wide tree of at most `width` lanes per node (2..=8), on the GPU;
    /// waits for it and returns the buffer of lanes (valid until the next collapse). `depth`
    /// sizes the first try: when the tree is deeper, the kernels say so (one status word read
    /// back) and the collapse runs again with twice the passes.
    pub fn collapse(
        &mut self,
        nodes: &wgpu::Buffer,
        node_count: u32,
        width: u32,
        depth: u32,
    ) -> Result<&wgpu::Buffer, TraceError> {
        if !(2..=sahbvh_codegen::trace::MAX_WIDE_WIDTH).contains(&width) {
            return Err(TraceError::Gpu(format!(
                "wide width {width} outside 2..={}",
                sahbvh_codegen::trace::MAX_WIDE_WIDTH
            )));
        }
        let wg = COLLAPSE_WORKGROUP_SIZE;
        let groups = node_count.div_ceil(wg);
        let max_groups = self
            .ctx
            .device()
            .limits()
            .max_compute_workgroups_per_dimension;
        // Lanes (at most one per node) must fit the packed lane word, and one dispatch row
        // covers every node.
        if groups > max_groups || u64::from(node_count) >= 1 << (32 - WIDE_LANE_BITS) {
            return Err(TraceError::Gpu(format!(
                "a tree of {node_count} nodes is above the GPU collapse's {} (trace it with --trace-bvh binary)",
                (u64::from(max_groups) * u64::from(wg)).min(1 << (32 - WIDE_LANE_BITS)) - 1
            )));
        }
        self.ensure_buffers(u64::from(node_count))?;
        let b = self.buffers.as_ref().expect("allocated");
        let k = &self.kernels;
        let params = CollapseParams {
            node_count,
            width,
            block_count: groups,
            zero: 0,
        };
        // Each expand pass expands at least one more wide level, and there are at most as many
        // wide levels as binary ones.
        let mut passes = depth.max(1);
        loop {
            self.ctx
                .scoped("collapsing the tree for the wide traversal", || {
                    let device = self.ctx.device();
                    let queue = self.ctx.queue();
                    queue.write_buffer(&k.params, 0, bytemuck::bytes_of(&params));
                    let resources = [
                        &k.params,
                        nodes,
                        &b.lanes,
                        &b.state,
                        &b.counts,
                        &b.offsets,
                        &b.block_sums,
                        &b.status,
                    ];
                    let entries: Vec<wgpu::BindGroupEntry> = resources
                        .iter()
                        .enumerate()
                        .map(|(i, r)| wgpu::BindGroupEntry {
                            binding: i as u32,
                            resource: r.as_entire_binding(),
                        })
                        .collect();
                    let group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                        label: Some("sahbvh collapse"),
                        layout: &k.layout,
                        entries: &entries,
                    });
                    let mut encoder =
                        device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                            label: Some("sahbvh collapse"),
                        });
                    {
                        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                            label: Some("sahbvh collapse"),
                            timestamp_writes: None,
                        });
                        pass.set_bind_group(0, &group, &[]);
                        let [clear, expand, scan_blocks, scan_top, write] = &k.pipelines;
                        pass.set_pipeline(clear);
                        pass.dispatch_workgroups(groups, 1, 1);
                        pass.set_pipeline(expand);
                        for _ in 0..passes {
                            pass.dispatch_workgroups(groups, 1, 1);
                        }
                        pass.set_pipeline(scan_blocks);
                        pass.dispatch_workgroups(groups, 1, 1);
                        pass.set_pipeline(scan_top);
                        pass.dispatch_workgroups(1, 1, 1);
                        pass.set_pipeline(write);
                        pass.dispatch_workgroups(groups, 1, 1);
                    }
                    encoder.copy_buffer_to_buffer(&b.status, 0, &b.status_read, 0, 4);
                    queue.submit([encoder.finish()]);
                })
                .map_err(gpu)?;
            let mut pending = 0u32;
            read_mapped(&self.ctx, &b.status_read, 4, |d| {
                pending = u32::from_le_bytes(d.try_into().expect("4 bytes"));
            })
            .map_err(gpu)?;
            if pending == 0 {
                break;
            }
            if passes >= node_count {
                return Err(TraceError::Gpu(format!(
                    "the collapse of a {node_count}-node tree did not finish in {passes} passes: not a tree"
                )));
            }
            passes = passes.saturating_mul(2).min(node_count);
        }
        Ok(&b.lanes)
    }

    fn ensure_buffers(&mut self, nodes: u64) -> Result<(), TraceError> {
        if self.buffers.as_ref().is_some_and(|b| b.capacity >= nodes) {
            return Ok(());
        }
        self.buffers = None;
        let capacity = nodes.next_power_of_two().max(nodes).max(1);
        let blocks = capacity.div_ceil(u64::from(COLLAPSE_WORKGROUP_SIZE));
        let device = self.ctx.device();
        let buffer = |label, size: u64, usage| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        use wgpu::BufferUsages as U;
        let node_bytes = std::mem::size_of::<GpuNode>() as u64;
        let buffers = self
            .ctx
            .scoped("allocating the collapse's buffers", || CollapseBuffers {
                lanes: buffer(
                    "sahbvh wide lanes",
                    capacity * node_bytes,
                    U::STORAGE | U::COPY_SRC,
                ),
                state: buffer("sahbvh collapse state", capacity * 4, U::STORAGE),
                counts: buffer("sahbvh collapse counts", capacity * 4, U::STORAGE),
                offsets: buffer("sahbvh collapse offsets", capacity * 4, U::STORAGE),
                block_sums: buffer("sahbvh collapse block sums", blocks * 4, U::STORAGE),
                status: buffer("sahbvh collapse status", 4, U::STORAGE | U::COPY_SRC),
                status_read: buffer(
                    "sahbvh collapse status read-back",
                    4,
                    U::MAP_READ | U::COPY_DST,
                ),
                capacity,
            })
            .map_err(gpu)?;
        self.buffers = Some(buffers);
        Ok(())
    }
}

/// `SahbvhTraceParams` of the kernel. 16 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct TraceParams {
    ray_count: u32,
    groups_x: u32,
    _pad: [u32; 2],
}

/// The four tree buffers (nodes or wide lanes, prim indices, positions, indices) and what the
/// first one holds.
#[derive(Clone, Debug)]
struct TreeBuffers {
    buffers: [wgpu::Buffer; 4],
    layout: TreeLayout,
    /// The tree has no node: every ray misses (no kernel runs).
    empty: bool,
}

/// Batch buffers, grown on demand and then reused.
struct BatchBuffers {
    rays: wgpu::Buffer,
    results: wgpu::Buffer,
    staging: wgpu::Buffer,
    /// Rays each buffer holds.
    capacity: u64,
}

/// The GPU tracer. Keep one per device and call [`GpuTracer::set_tree`] or
/// [`GpuTracer::set_resident_tree`] every frame: pipelines, tree and batch buffers are reused.
pub struct GpuTracer {
    ctx: GpuContext,
    /// Closest and occluded kernels over the binary tree, then over the wide tree.
    kernels: [[wgpu::ComputePipeline; 2]; 2],
    collapse: GpuCollapse,
    /// The layout the next tree is traced with.
    trace_bvh: TraceBvh,
    /// Time of the last collapse (0 when the last tree was traced as it was built).
    collapse_ms: f64,
    layout: wgpu::BindGroupLayout,
    params: wgpu::Buffer,
    /// Uploaded trees (reused when the next one fits).
    own: Option<(TreeBuffers, [u64; 4])>,
    /// The tree traced now: `own`'s buffers or a builder's.
    tree: Option<TreeBuffers>,
    batch: Option<BatchBuffers>,
    /// Host copy of a batch with `tmax` clamped to [`GPU_FAR`].
    upload: Vec<Ray>,
    stack_size: u32,
}

impl std::fmt::Debug for GpuTracer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuTracer")
            .field("device", &self.ctx.description())
            .finish()
    }
}

fn gpu(e: GpuError) -> TraceError {
    TraceError::Gpu(e.to_string())
}

impl GpuTracer {
    /// A tracer on `ctx` (share the builder's context to trace its resident trees): renders,
    /// validates and compiles the two trace kernels.
    pub fn new(ctx: &GpuContext) -> Result<GpuTracer, TraceError> {
        let stack_size = DEFAULT_STACK_SIZE;
        let device = ctx.device();
        let codegen = |e: sahbvh_codegen::trace::TraceCodegenError| TraceError::Gpu(e.to_string());
        let mut sources = Vec::new();
        for layout in [TreeLayout::Binary, TreeLayout::Wide] {
            for mode in [TraceMode::Closest, TraceMode::Occluded] {
                sources.push((
                    format!("sahbvh trace {layout} {mode}"),
                    trace_kernel(layout, mode, stack_size).map_err(codegen)?,
                ));
            }
        }
        let collapse = GpuCollapse::new(ctx)?;
        let built = ctx
            .scoped("compiling the trace kernels", || {
                let mut entries: Vec<wgpu::BindGroupLayoutEntry> =
                    (0..4).map(|b| storage_entry(b, true)).collect();
                entries.push(wgpu::BindGroupLayoutEntry {
                    binding: 4,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                });
                entries.push(storage_entry(5, true));
                entries.push(storage_entry(6, false));
                let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                    label: Some("sahbvh trace"),
                    entries: &entries,
                });
                let pipeline_layout =
                    device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                        label: Some("sahbvh trace"),
                        bind_group_layouts: &[Some(&layout)],
                        immediate_size: 0,
                    });
                let pipeline = |label: &str, src: &str| {
                    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                        label: Some(label),
                        source: wgpu::ShaderSource::Wgsl(src.into()),
                    });
                    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                        label: Some(label),
                        layout: Some(&pipeline_layout),
                        module: &module,
                        entry_point: Some("main"),
                        compilation_options: Default::default(),
                        cache: None,
                    })
                };
                let p: Vec<wgpu::ComputePipeline> =
                    sources.iter().map(|(l, src)| pipeline(l, src)).collect();
                let kernels = [[p[0].clone(), p[1].clone()], [p[2].clone(), p[3].clone()]];
                let params = device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("sahbvh trace params"),
                    size: std::mem::size_of::<TraceParams>() as u64,
                    usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                });
                (kernels, layout, params)
            })
            .map_err(gpu)?;
        let (kernels, layout, params) = built;
        let mut tracer = GpuTracer {
            ctx: ctx.clone(),
            kernels,
            collapse,
            trace_bvh: TraceBvh::default(),
            collapse_ms: 0.0,
            layout,
            params,
            own: None,
            tree: None,
            batch: None,
            upload: Vec::new(),
            stack_size,
        };
        tracer.warm_up()?;
        Ok(tracer)
    }

    /// Runs both kernels once on a one-triangle tree: drivers that compile pipelines on first
    /// use (lavapipe does) then do it here, not inside the first frame's trace time.
    fn warm_up(&mut self) -> Result<(), TraceError> {
        let positions = [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let triangles = [[0u32, 1, 2]];
        let mesh = TriangleMesh::new(&positions, &triangles);
        let bvh = Bvh {
            nodes: vec![GpuNode {
                min: [0.0; 3],
                child_or_first: 0,
                max: [1.0, 1.0, 0.0],
                count: 1,
            }],
            prim_indices: vec![0],
        };
        let chosen = self.trace_bvh;
        for layout in [TraceBvh::Binary, TraceBvh::Wide8] {
            self.trace_bvh = layout;
            self.set_tree(&bvh, &mesh)?;
            let ray = [Ray::new([0.25, 0.25, 1.0], [0.0, 0.0, -1.0])];
            let (mut hit, mut blocked) = ([Hit::MISS], [false]);
            self.closest_hits(&ray, &mut hit)?;
            self.occluded(&ray, &mut blocked)?;
            if hit[0].triangle != 0 || !blocked[0] {
                return Err(TraceError::Gpu(format!(
                    "the {layout} trace kernels miss a ray through the middle of a triangle on {} (got {:?}, occluded {})",
                    self.ctx.description(),
                    hit[0],
                    blocked[0]
                )));
            }
        }
        self.trace_bvh = chosen;
        self.tree = None;
        self.collapse_ms = 0.0;
        Ok(())
    }

    /// The device.
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// The layout trees are traced with (8-wide unless set otherwise).
    pub fn layout(&self) -> TraceBvh {
        self.trace_bvh
    }

    /// Traces the trees given from now on as `layout`; takes effect at the next
    /// [`GpuTracer::set_tree`] or [`GpuTracer::set_resident_tree`].
    pub fn set_layout(&mut self, layout: TraceBvh) {
        self.trace_bvh = layout;
    }

    /// Milliseconds the last tree's collapse took on the GPU, submission to completion (0 for
    /// the binary layout).
    pub fn collapse_ms(&self) -> f64 {
        self.collapse_ms
    }

    /// The first `count` nodes of the tree traced now, read back: the binary nodes, or the
    /// wide tree's lanes ([`super::gpu_wide`]). For tests and diagnostics; a frame never needs
    /// it.
    pub fn read_traced_nodes(&self, count: usize) -> Result<Vec<GpuNode>, TraceError> {
        let tree = self.tree.as_ref().ok_or_else(|| {
            TraceError::Gpu("no tree set (set_tree or set_resident_tree first)".into())
        })?;
        let bytes = (count * std::mem::size_of::<GpuNode>()) as u64;
        if bytes > tree.buffers[0].size() || (tree.empty && count > 0) {
            return Err(TraceError::Gpu(format!(
                "{count} nodes asked for, more than the traced tree's buffer holds"
            )));
        }
        if count == 0 {
            return Ok(Vec::new());
        }
        let staging = self
            .ctx
            .scoped("reading the traced tree back", || {
                let staging = self.ctx.device().create_buffer(&wgpu::BufferDescriptor {
                    label: Some("sahbvh traced tree read-back"),
                    size: bytes,
                    usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                });
                let mut encoder =
                    self.ctx
                        .device()
                        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                            label: Some("sahbvh traced tree read-back"),
                        });
                encoder.copy_buffer_to_buffer(&tree.buffers[0], 0, &staging, 0, bytes);
                self.ctx.queue().submit([encoder.finish()]);
                staging
            })
            .map_err(gpu)?;
        let mut out = Vec::new();
        read_mapped(&self.ctx, &staging, bytes, |data| {
            out = bytemuck::pod_collect_to_vec(data);
        })
        .map_err(gpu)?;
        Ok(out)
    }

    /// Uploads `bvh` (built from `mesh`) as the tree to trace, into buffers kept from earlier
    /// uploads when they are large enough.
    /// For a wide layout the upload is then collapsed on the GPU, like a builder's tree.
    pub fn set_tree(&mut self, bvh: &Bvh, mesh: &TriangleMesh) -> Result<(), TraceError> {
        let depth = structural_depth(&bvh.nodes).map_err(TraceError::Gpu)?;
        self.check_depth(depth)?;
        let data: [&[u8]; 4] = [
            bytemuck::cast_slice(&bvh.nodes),
            bytemuck::cast_slice(&bvh.prim_indices),
            bytemuck::cast_slice(mesh.positions),
            bytemuck::cast_slice(mesh.triangles),
        ];
        let sizes = data.map(|d| (d.len() as u64).max(4).next_multiple_of(4));
        let fits = self
            .own
            .as_ref()
            .is_some_and(|(_, cap)| (0..4).all(|i| cap[i] >= sizes[i]));
        if !fits {
            self.tree = None;
            self.own = None;
            let device = self.ctx.device();
            let names = [
                "sahbvh trace nodes",
                "sahbvh trace prim indices",
                "sahbvh trace positions",
                "sahbvh trace indices",
            ];
            let buffers = self
                .ctx
                .scoped("allocating the tracer's tree buffers", || {
                    std::array::from_fn(|i| {
                        device.create_buffer(&wgpu::BufferDescriptor {
                            label: Some(names[i]),
                            size: sizes[i],
                            usage: wgpu::BufferUsages::STORAGE
                                | wgpu::BufferUsages::COPY_DST
                                | wgpu::BufferUsages::COPY_SRC,
                            mapped_at_creation: false,
                        })
                    })
                })
                .map_err(gpu)?;
            self.own = Some((
                TreeBuffers {
                    buffers,
                    layout: TreeLayout::Binary,
                    empty: false,
                },
                sizes,
            ));
        }
        let (own, _) = self.own.as_ref().expect("allocated");
        self.ctx
            .scoped("uploading the tree", || {
                for (b, d) in own.buffers.iter().zip(data) {
                    if !d.is_empty() {
                        self.ctx.queue().write_buffer(b, 0, d);
                    }
                }
            })
            .map_err(gpu)?;
        let own = own.clone();
        self.use_tree(own, bvh.nodes.len() as u32, depth)
    }

    /// Traces the tree a [`GpuBuilder`](crate::gpu::GpuBuilder) on the same device left on the
    /// GPU (no copy); `levels` is the build's `ScheduleStats::levels`, which bounds the depth.
    /// For a wide layout the tree is collapsed on the GPU first, into the tracer's buffers.
    pub fn set_resident_tree(&mut self, tree: &GpuTree<'_>, levels: u32) -> Result<(), TraceError> {
        self.check_depth(levels)?;
        let buffers = TreeBuffers {
            buffers: [tree.nodes, tree.prim_indices, tree.positions, tree.indices]
                .map(|b| b.clone()),
            layout: TreeLayout::Binary,
            empty: false,
        };
        self.use_tree(buffers, tree.node_count, levels)
    }

    /// Makes `binary` (a binary tree of `node_count` nodes, at most `depth` levels below the
    /// root) the tree traced, collapsed first when the layout is wide.
    fn use_tree(
        &mut self,
        binary: TreeBuffers,
        node_count: u32,
        depth: u32,
    ) -> Result<(), TraceError> {
        self.tree = None;
        self.collapse_ms = 0.0;
        let empty = node_count == 0;
        let tree = match gpu_width(self.trace_bvh) {
            Some(width) if !empty => {
                let start = Instant::now();
                let lanes = self
                    .collapse
                    .collapse(&binary.buffers[0], node_count, width, depth)?
                    .clone();
                self.collapse_ms = start.elapsed().as_secs_f64() * 1e3;
                let [_, prim, pos, idx] = binary.buffers;
                TreeBuffers {
                    buffers: [lanes, prim, pos, idx],
                    layout: TreeLayout::Wide,
                    empty,
                }
            }
            _ => TreeBuffers { empty, ..binary },
        };
        self.tree = Some(tree);
        Ok(())
    }

    fn check_depth(&self, depth: u32) -> Result<(), TraceError> {
        if depth > self.stack_size {
            return Err(TraceError::Gpu(format!(
                "the tree is {depth} levels deep, above the GPU tracer's stack of {} entries",
                self.stack_size
            )));
        }
        Ok(())
    }

    /// Traces `rays` with `mode`, writing `result_size`-byte results per ray through `store`.
    fn run(
        &mut self,
        rays: &[Ray],
        mode: TraceMode,
        mut store: impl FnMut(usize, &[u8]),
    ) -> Result<(), TraceError> {
        let tree = self.tree.clone().ok_or_else(|| {
            TraceError::Gpu("no tree set (set_tree or set_resident_tree first)".into())
        })?;
        if tree.empty {
            let miss: &[u8] = match mode {
                TraceMode::Closest => bytemuck::bytes_of(&Hit::MISS),
                TraceMode::Occluded => &[0; 4],
            };
            for i in 0..rays.len() {
                store(i, miss);
            }
            return Ok(());
        }
        let result_size: u64 = match mode {
            TraceMode::Closest => std::mem::size_of::<Hit>() as u64,
            TraceMode::Occluded => 4,
        };
        let limit = self.ctx.device().limits().max_storage_buffer_binding_size;
        let per_dispatch = MAX_RAYS_PER_DISPATCH
            .min(limit / std::mem::size_of::<Ray>() as u64)
            .max(1);
        let mut done = 0usize;
        while done < rays.len() {
            let n = (rays.len() - done).min(per_dispatch as usize);
            self.ensure_batch(n as u64)?;
            let batch = self.batch.as_ref().expect("allocated");
            self.upload.clear();
            self.upload.extend(rays[done..done + n].iter().map(|r| Ray {
                tmax: r.tmax.min(GPU_FAR),
                ..*r
            }));
            let groups = (n as u32).div_ceil(TRACE_WORKGROUP_SIZE);
            let (gx, gy) = (groups.min(GROUPS_PER_ROW), groups.div_ceil(GROUPS_PER_ROW));
            let params = TraceParams {
                ray_count: n as u32,
                groups_x: gx,
                _pad: [0; 2],
            };
            let bytes = n as u64 * result_size;
            let kernels = &self.kernels[match tree.layout {
                TreeLayout::Binary => 0,
                TreeLayout::Wide => 1,
            }];
            let pipeline = match mode {
                TraceMode::Closest => &kernels[0],
                TraceMode::Occluded => &kernels[1],
            };
            self.ctx
                .scoped("tracing a batch of rays", || {
                    let device = self.ctx.device();
                    let queue = self.ctx.queue();
                    queue.write_buffer(&self.params, 0, bytemuck::bytes_of(&params));
                    queue.write_buffer(&batch.rays, 0, bytemuck::cast_slice(&self.upload));
                    let mut entries: Vec<wgpu::BindGroupEntry> = tree
                        .buffers
                        .iter()
                        .enumerate()
                        .map(|(i, b)| wgpu::BindGroupEntry {
                            binding: i as u32,
                            resource: b.as_entire_binding(),
                        })
                        .collect();
                    entries.push(wgpu::BindGroupEntry {
                        binding: 4,
                        resource: self.params.as_entire_binding(),
                    });
                    entries.push(wgpu::BindGroupEntry {
                        binding: 5,
                        resource: batch.rays.as_entire_binding(),
                    });
                    entries.push(wgpu::BindGroupEntry {
                        binding: 6,
                        resource: batch.results.as_entire_binding(),
                    });
                    let group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                        label: Some("sahbvh trace"),
                        layout: &self.layout,
                        entries: &entries,
                    });
                    let mut encoder =
                        device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                            label: Some("sahbvh trace"),
                        });
                    {
                        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                            label: Some("sahbvh trace"),
                            timestamp_writes: None,
                        });
                        pass.set_pipeline(pipeline);
                        pass.set_bind_group(0, &group, &[]);
                        pass.dispatch_workgroups(gx, gy, 1);
                    }
                    encoder.copy_buffer_to_buffer(&batch.results, 0, &batch.staging, 0, bytes);
                    queue.submit([encoder.finish()]);
                })
                .map_err(gpu)?;
            read_mapped(&self.ctx, &batch.staging, bytes, |data| {
                for (i, chunk) in data.chunks_exact(result_size as usize).enumerate() {
                    store(done + i, chunk);
                }
            })
            .map_err(gpu)?;
            done += n;
        }
        Ok(())
    }

    fn ensure_batch(&mut self, rays: u64) -> Result<(), TraceError> {
        if self.batch.as_ref().is_some_and(|b| b.capacity >= rays) {
            return Ok(());
        }
        self.batch = None;
        let capacity = rays
            .next_power_of_two()
            .min(MAX_RAYS_PER_DISPATCH)
            .max(rays);
        let device = self.ctx.device();
        let buffer = |label, size: u64, usage| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        use wgpu::BufferUsages as U;
        let batch = self
            .ctx
            .scoped("allocating the tracer's ray buffers", || BatchBuffers {
                rays: buffer("sahbvh trace rays", capacity * 32, U::STORAGE | U::COPY_DST),
                results: buffer(
                    "sahbvh trace results",
                    capacity * 16,
                    U::STORAGE | U::COPY_SRC,
                ),
                staging: buffer(
                    "sahbvh trace read-back",
                    capacity * 16,
                    U::MAP_READ | U::COPY_DST,
                ),
                capacity,
            })
            .map_err(gpu)?;
        self.batch = Some(batch);
        Ok(())
    }
}

/// The bind group layout and pipelines of the collapse kernels (`src`) on `device`.
fn collapse_pipelines(device: &wgpu::Device, src: &str) -> CollapseKernels {
    let mut entries = vec![wgpu::BindGroupLayoutEntry {
        binding: 0,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }];
    entries.push(storage_entry(1, true));
    entries.extend((2..8).map(|b| storage_entry(b, false)));
    let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("sahbvh collapse"),
        entries: &entries,
    });
    let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("sahbvh collapse"),
        bind_group_layouts: &[Some(&layout)],
        immediate_size: 0,
    });
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("sahbvh collapse"),
        source: wgpu::ShaderSource::Wgsl(src.into()),
    });
    let pipelines = [
        "collapse_clear",
        "collapse_expand",
        "collapse_scan_blocks",
        "collapse_scan_top",
        "collapse_write",
    ]
    .map(|entry| {
        device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: Some(&pipeline_layout),
            module: &module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        })
    });
    let params = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("sahbvh collapse params"),
        size: std::mem::size_of::<CollapseParams>() as u64,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    CollapseKernels {
        layout,
        pipelines,
        params,
    }
}

/// Maps the first `bytes` of `buffer`, hands them to `f`, unmaps.
fn read_mapped(
    ctx: &GpuContext,
    buffer: &wgpu::Buffer,
    bytes: u64,
    f: impl FnOnce(&[u8]),
) -> Result<(), GpuError> {
    if bytes == 0 {
        return Ok(());
    }
    let during = "reading traced results back";
    let slice = buffer.slice(0..bytes);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    ctx.wait(during)?;
    rx.recv()
        .map_err(|_| GpuError::Map(format!("{during}: the mapping callback never ran")))?
        .map_err(|e| GpuError::Map(format!("{during}: {e}")))?;
    {
        let view = slice
            .get_mapped_range()
            .map_err(|e| GpuError::Map(format!("{during}: {e}")))?;
        f(&view);
    }
    buffer.unmap();
    Ok(())
}

impl RayTracer for GpuTracer {
    fn closest_hits(&mut self, rays: &[Ray], hits: &mut [Hit]) -> Result<(), TraceError> {
        if rays.len() != hits.len() {
            return Err(TraceError::Mismatch {
                rays: rays.len(),
                out: hits.len(),
            });
        }
        self.run(rays, TraceMode::Closest, |i, bytes| {
            let h: Hit = bytemuck::pod_read_unaligned(bytes);
            hits[i] = if h.is_hit() { h } else { Hit::MISS };
        })
    }

    fn occluded(&mut self, rays: &[Ray], occluded: &mut [bool]) -> Result<(), TraceError> {
        if rays.len() != occluded.len() {
            return Err(TraceError::Mismatch {
                rays: rays.len(),
                out: occluded.len(),
            });
        }
        self.run(rays, TraceMode::Occluded, |i, bytes| {
            occluded[i] = u32::from_le_bytes(bytes.try_into().expect("4 bytes")) != 0;
        })
    }

    fn describe(&self) -> String {
        format!("gpu ({}, {} BVH)", self.ctx.description(), self.trace_bvh)
    }
}

const _: () = assert!(
    std::mem::size_of::<GpuNode>() == 32
        && std::mem::size_of::<Ray>() == 32
        && std::mem::size_of::<Hit>() == 16
);
