//! The buffers of a GPU build: allocated once, sized to the scene, reused while the scene does
//! not outgrow them.

use super::GpuError;
use sahbvh_codegen::interface::{task_set_size, LevelDispatches, LevelParams, PlanStats, Role};
use sahbvh_kernels::layout::{
    GpuNode, GroupAssignment, LevelTask, NodeRecord, PrimRef, SmallSubtree,
};
use sahbvh_kernels::BuildConfig;
use std::mem::size_of;

/// Timestamp queries per level: a `bin` pass per binning round (up to `1 + MAX_REFINE` = 4), the
/// partition, the prepare pass and the planner's pass (7; the small phase has 3), with room to
/// spare, a multiple of the resolve alignment; two timestamps each.
pub(crate) const MAX_PASSES_PER_LEVEL: u32 = 16;
const _: () = assert!((1 + sahbvh_kernels::rules::MAX_REFINE) + 3 <= MAX_PASSES_PER_LEVEL);
/// Levels whose timestamps one build keeps (resolved on the GPU, read back once at the end);
/// deeper levels run untimed. 256 bytes each: one level's queries, at the resolve alignment.
pub(crate) const TIMED_LEVELS: u32 = 256;
/// Bytes of one level's resolved timestamps.
pub(crate) const TIMESTAMP_BYTES_PER_LEVEL: u64 = 2 * MAX_PASSES_PER_LEVEL as u64 * 8;
const _: () =
    assert!(TIMESTAMP_BYTES_PER_LEVEL.is_multiple_of(wgpu::QUERY_RESOLVE_BUFFER_ALIGNMENT));

/// Where the root node sits in `stats_readback`, after the [`PlanStats`].
pub(crate) const ROOT_OFFSET: u64 = size_of::<PlanStats>() as u64;

/// Element counts of every per-build buffer, from the scene size and the build parameters.
///
/// The per-level bounds follow from the planner: a level's tasks are disjoint node ranges of more
/// than `leaf_size` triangles each; medium and large tasks have at least `small_below`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Capacity {
    /// Triangles.
    pub triangles: u64,
    /// Vertices.
    pub vertices: u64,
    /// Tasks in one level: `n / (leaf_size + 1)`.
    pub tasks: u64,
    /// Medium and large tasks in one level: `n / small_below`.
    pub multi_group_tasks: u64,
    /// Work groups in one level: `ceil(n / triangles_per_group)` plus one per medium/large task
    /// (each task's last group may be partial).
    pub groups: u64,
    /// Bytes of one task's bin set of one round (the bins, the index bits, the decision).
    pub task_set_bytes: u64,
    /// Binning rounds per level task: `1 + refine`.
    pub rounds: u64,
}

impl Capacity {
    /// The capacity a build of `triangles` / `vertices` with `config` needs.
    pub fn needed(triangles: u32, vertices: usize, config: &BuildConfig) -> Capacity {
        let n = triangles as u64;
        let tasks = (n / (config.leaf_size as u64 + 1)).max(1);
        let multi_group_tasks = (n / config.small_below as u64).max(1);
        let groups = n.div_ceil(config.triangles_per_group as u64) + multi_group_tasks;
        Capacity {
            triangles: n.max(1),
            vertices: (vertices as u64).max(1),
            tasks,
            multi_group_tasks,
            groups,
            task_set_bytes: task_set_size(config.bins) as u64,
            rounds: 1 + config.refine as u64,
        }
    }
}

/// One buffer to allocate: its name, size in bytes, what it holds (for error messages), usage.
struct Spec {
    name: &'static str,
    bytes: u64,
    holds: String,
    usage: wgpu::BufferUsages,
}

/// Every buffer of a build. Nothing is re-created between builds that fit.
pub(crate) struct BuildBuffers {
    /// What the buffers hold room for.
    pub capacity: Capacity,
    /// Bumped on every (re)allocation: bind groups of an older generation are stale.
    pub generation: u64,
    pub params: wgpu::Buffer,
    pub positions: wgpu::Buffer,
    pub indices: wgpu::Buffer,
    pub refs: [wgpu::Buffer; 2],
    pub records: [wgpu::Buffer; 2],
    pub nodes: wgpu::Buffer,
    pub prim_indices: wgpu::Buffer,
    /// Level `L`'s tasks are `level_tasks[L % 2]`; its GPU planner writes the other.
    pub level_tasks: [wgpu::Buffer; 2],
    pub groups: wgpu::Buffer,
    /// Per round and task, the bins its work groups merge and its decision (zeroed per level
    /// by the emission; cleared at the start of every build).
    pub task_bins: wgpu::Buffer,
    pub cursors: wgpu::Buffer,
    /// Mappable copy of the cursors (the level summary).
    pub cursors_readback: wgpu::Buffer,
    /// GPU planning: the next level's uniform, copied into `params` before the level runs.
    pub next_params: wgpu::Buffer,
    /// The small subtrees' roots, in the order of their node numbers.
    pub small_roots: wgpu::Buffer,
    /// Per small subtree, its block's size, then its block's first node.
    pub subtree_sizes: wgpu::Buffer,
    /// The small subtrees' blocks before they are placed.
    pub subtree_nodes: wgpu::Buffer,
    /// GPU planning: indirect dispatch sizes; level `L` reads `[L % 2]`, its planner writes the
    /// other.
    pub dispatch_args: [wgpu::Buffer; 2],
    /// GPU planning: schedule statistics summed over levels, and its mappable copy.
    pub stats: wgpu::Buffer,
    /// Mappable copy of `stats`, followed by the root node (`ROOT_OFFSET`): the root's box
    /// comes back with every batch's statistics at no extra wait.
    pub stats_readback: wgpu::Buffer,
    /// Mappable copy of one round's task sets, holding the split decisions (only read when
    /// decisions are recorded).
    pub decisions_readback: wgpu::Buffer,
    /// Timestamp queries, their resolve target and its mappable copy, when the device has them.
    pub timestamps: Option<Timestamps>,
}

/// GPU timestamp resources.
pub(crate) struct Timestamps {
    pub query_set: wgpu::QuerySet,
    pub resolve: wgpu::Buffer,
    pub readback: wgpu::Buffer,
}

/// The per-build buffers `cap` needs (the params uniform and the readback copies aside).
fn specs(cap: &Capacity) -> Vec<Spec> {
    let n = cap.triangles;
    vec![
        Spec {
            name: "positions",
            bytes: cap.vertices * 12,
            holds: format!("{} vertices of 12 bytes", cap.vertices),
            usage: STORAGE,
        },
        Spec {
            name: "indices",
            bytes: n * 12,
            holds: format!("{n} triangles of 3 indices"),
            usage: STORAGE,
        },
        Spec {
            name: "refs",
            bytes: n * size_of::<PrimRef>() as u64,
            holds: format!("{n} PrimRefs of 32 bytes (two such buffers)"),
            usage: STORAGE,
        },
        Spec {
            name: "records",
            bytes: 2 * cap.tasks * size_of::<NodeRecord>() as u64,
            holds: format!(
                "{} NodeRecords of 64 bytes (two such buffers)",
                2 * cap.tasks
            ),
            // Host planning copies the small subtrees' roots out.
            usage: STORAGE_OUT,
        },
        Spec {
            name: "nodes",
            bytes: (2 * n - 1) * size_of::<GpuNode>() as u64,
            holds: format!("{} GpuNodes of 32 bytes", 2 * n - 1),
            usage: STORAGE_OUT,
        },
        Spec {
            name: "prim_indices",
            bytes: n * 4,
            holds: format!("{n} u32"),
            usage: STORAGE_OUT,
        },
        Spec {
            name: "level_tasks",
            bytes: cap.tasks * size_of::<LevelTask>() as u64,
            holds: format!("{} LevelTasks of 16 bytes (two such buffers)", cap.tasks),
            usage: STORAGE,
        },
        Spec {
            name: "groups",
            bytes: cap.groups * size_of::<GroupAssignment>() as u64,
            holds: format!("{} GroupAssignments of 8 bytes", cap.groups),
            usage: STORAGE,
        },
        // Medium and large tasks only: a level's task ordinals are below multi_group_tasks.
        Spec {
            name: "task_bins",
            bytes: cap.rounds * cap.multi_group_tasks * cap.task_set_bytes,
            holds: format!(
                "{} rounds of {} task bin sets of {} bytes",
                cap.rounds, cap.multi_group_tasks, cap.task_set_bytes
            ),
            // Host planning copies the decisions out.
            usage: STORAGE_OUT,
        },
        Spec {
            name: "cursors",
            bytes: cap.tasks * 8,
            holds: format!("{} tasks of 2 u32", cap.tasks),
            usage: STORAGE_OUT,
        },
        // Small subtrees hold disjoint runs of more than leaf_size triangles: at most
        // `cap.tasks` of them.
        Spec {
            name: "small_roots",
            bytes: cap.tasks * size_of::<SmallSubtree>() as u64,
            holds: format!("{} SmallSubtrees of 80 bytes", cap.tasks),
            usage: STORAGE,
        },
        Spec {
            name: "subtree_sizes",
            bytes: cap.tasks * 4,
            holds: format!("{} u32", cap.tasks),
            usage: STORAGE,
        },
        // The subtree of `m` triangles has at most 2 (m - 1) nodes below its root, at
        // 2 * (its first reference).
        Spec {
            name: "subtree_nodes",
            bytes: 2 * n * size_of::<GpuNode>() as u64,
            holds: format!("{} GpuNodes of 32 bytes", 2 * n),
            usage: STORAGE,
        },
    ]
}

/// Bytes of one round of task sets, the decisions a host-planned level reads back.
fn decisions_readback_bytes(cap: &Capacity) -> u64 {
    cap.multi_group_tasks * cap.task_set_bytes
}

const STORAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE.union(wgpu::BufferUsages::COPY_DST);
const STORAGE_OUT: wgpu::BufferUsages = STORAGE.union(wgpu::BufferUsages::COPY_SRC);

impl BuildBuffers {
    /// Allocates buffers with room for `cap`, after checking every one against the device's
    /// limits (the error names the buffer, the scene size and the limit).
    pub fn allocate(
        device: &wgpu::Device,
        cap: Capacity,
        timestamps: bool,
        generation: u64,
    ) -> Result<BuildBuffers, GpuError> {
        let specs = specs(&cap);
        let limits = device.limits();
        for s in &specs {
            for (limit, value) in [
                (
                    "max_storage_buffer_binding_size",
                    limits.max_storage_buffer_binding_size,
                ),
                ("max_buffer_size", limits.max_buffer_size),
            ] {
                if s.bytes > value {
                    return Err(GpuError::Limit {
                        limit,
                        available: value,
                        needed: s.bytes,
                        unit: " bytes",
                        what: format!(
                            "a scene of {} triangles: buffer `{}` holds {}",
                            cap.triangles, s.name, s.holds
                        ),
                    });
                }
            }
        }
        // Indirect dispatch sizes are capped to the device's limits on the GPU (no validation
        // pass checks them): no count of a level may need more than a full 2D grid.
        let grid = limits.max_compute_workgroups_per_dimension as u64;
        let widest = cap.groups.max(cap.tasks).max(cap.triangles);
        if widest > grid * grid {
            return Err(GpuError::Limit {
                limit: "max_compute_workgroups_per_dimension",
                available: grid * grid,
                needed: widest,
                unit: " work groups",
                what: format!("one level of a scene of {} triangles", cap.triangles),
            });
        }
        let make = |s: &Spec| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(s.name),
                // wgpu rejects empty bindings; every element is at least 4 bytes.
                size: s.bytes.max(16).next_multiple_of(4),
                usage: s.usage,
                mapped_at_creation: false,
            })
        };
        let by_name = |name: &str| {
            specs
                .iter()
                .find(|s| s.name == name)
                .map(make)
                .expect("listed")
        };
        let bytes_of = |name: &str| specs.iter().find(|s| s.name == name).expect("listed").bytes;
        let readback = |label, size: u64| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: size.max(16),
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        };
        let small = |label, size: u64, usage| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        let timestamps = timestamps.then(|| {
            let count = 2 * MAX_PASSES_PER_LEVEL;
            Timestamps {
                query_set: device.create_query_set(&wgpu::QuerySetDescriptor {
                    label: Some("stage timestamps"),
                    ty: wgpu::QueryType::Timestamp,
                    count,
                }),
                resolve: device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("timestamp resolve"),
                    size: TIMED_LEVELS as u64 * TIMESTAMP_BYTES_PER_LEVEL,
                    usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                    mapped_at_creation: false,
                }),
                readback: readback(
                    "timestamp readback",
                    TIMED_LEVELS as u64 * TIMESTAMP_BYTES_PER_LEVEL,
                ),
            }
        });
        Ok(BuildBuffers {
            capacity: cap,
            generation,
            params: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("params"),
                size: size_of::<LevelParams>() as u64,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }),
            positions: by_name("positions"),
            indices: by_name("indices"),
            refs: [by_name("refs"), by_name("refs")],
            records: [by_name("records"), by_name("records")],
            nodes: by_name("nodes"),
            prim_indices: by_name("prim_indices"),
            level_tasks: [by_name("level_tasks"), by_name("level_tasks")],
            groups: by_name("groups"),
            task_bins: by_name("task_bins"),
            cursors: by_name("cursors"),
            cursors_readback: readback("cursors readback", bytes_of("cursors")),
            small_roots: by_name("small_roots"),
            subtree_sizes: by_name("subtree_sizes"),
            subtree_nodes: by_name("subtree_nodes"),
            next_params: small("next params", size_of::<LevelParams>() as u64, STORAGE_OUT),
            dispatch_args: [0, 1].map(|_| {
                small(
                    "dispatch args",
                    size_of::<LevelDispatches>() as u64,
                    wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::INDIRECT,
                )
            }),
            stats: small("plan stats", size_of::<PlanStats>() as u64, STORAGE_OUT),
            stats_readback: readback(
                "plan stats readback",
                ROOT_OFFSET + size_of::<GpuNode>() as u64,
            ),
            decisions_readback: readback("decisions readback", decisions_readback_bytes(&cap)),
            timestamps,
        })
    }

    /// Bytes of every buffer held (query sets excluded: wgpu does not report their size).
    pub fn bytes(&self) -> u64 {
        // Destructured without `..`: a buffer added to the struct must be counted here too.
        let BuildBuffers {
            capacity: _,
            generation: _,
            params,
            positions,
            indices,
            refs,
            records,
            nodes,
            prim_indices,
            level_tasks,
            groups,
            task_bins,
            cursors,
            cursors_readback,
            next_params,
            small_roots,
            subtree_sizes,
            subtree_nodes,
            dispatch_args,
            stats,
            stats_readback,
            decisions_readback,
            timestamps,
        } = self;
        let mut all = vec![
            params,
            positions,
            indices,
            nodes,
            prim_indices,
            groups,
            task_bins,
            cursors,
            cursors_readback,
            next_params,
            small_roots,
            subtree_sizes,
            subtree_nodes,
            stats,
            stats_readback,
            decisions_readback,
        ];
        all.extend(
            refs.iter()
                .chain(records)
                .chain(level_tasks)
                .chain(dispatch_args),
        );
        if let Some(t) = timestamps {
            all.extend([&t.resolve, &t.readback]);
        }
        all.iter().map(|b| b.size()).sum()
    }

    /// True when these buffers have room for `cap`.
    pub fn fits(&self, cap: &Capacity) -> bool {
        specs(cap)
            .iter()
            .all(|s| s.bytes.max(16) <= self.by_name(s.name).size())
            && decisions_readback_bytes(cap).max(16) <= self.decisions_readback.size()
    }

    fn by_name(&self, name: &str) -> &wgpu::Buffer {
        match name {
            "positions" => &self.positions,
            "indices" => &self.indices,
            "refs" => &self.refs[0],
            "records" => &self.records[0],
            "nodes" => &self.nodes,
            "prim_indices" => &self.prim_indices,
            "level_tasks" => &self.level_tasks[0],
            "groups" => &self.groups,
            "task_bins" => &self.task_bins,
            "cursors" => &self.cursors,
            "small_roots" => &self.small_roots,
            "subtree_sizes" => &self.subtree_sizes,
            "subtree_nodes" => &self.subtree_nodes,
            other => unreachable!("no buffer {other}"),
        }
    }

    /// The buffer bound for `role` when the level's parity is `parity` (`*_in` is `X[parity]`,
    /// `*_out` is `X[1 - parity]`).
    pub fn for_role(&self, role: Role, parity: usize) -> &wgpu::Buffer {
        match role {
            Role::Params => &self.params,
            Role::Positions => &self.positions,
            Role::Indices => &self.indices,
            Role::RefsIn => &self.refs[parity],
            Role::RefsOut => &self.refs[1 - parity],
            Role::RecordsIn => &self.records[parity],
            Role::RecordsOut => &self.records[1 - parity],
            Role::Nodes => &self.nodes,
            Role::PrimIndices => &self.prim_indices,
            Role::LevelTasks => &self.level_tasks[parity],
            Role::NextLevelTasks => &self.level_tasks[1 - parity],
            Role::Groups => &self.groups,
            Role::TaskBins => &self.task_bins,
            Role::Cursors => &self.cursors,
            Role::NextParams => &self.next_params,
            // Written by the planner of level `parity` for the next level.
            Role::DispatchArgs => &self.dispatch_args[1 - parity],
            Role::Stats => &self.stats,
            Role::SmallRoots => &self.small_roots,
            Role::SubtreeNodes => &self.subtree_nodes,
            Role::SubtreeSizes => &self.subtree_sizes,
        }
    }
}
