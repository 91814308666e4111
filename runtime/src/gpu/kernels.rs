//! Compiled kernels: rendered, validated and compiled on first use per [`VariantKey`], then
//! cached with their bind groups.

use super::buffers::BuildBuffers;
use super::context::GpuContext;
use super::GpuError;
use sahbvh_codegen::{Access, BindingInfo, VariantKey};
use std::collections::HashMap;
use std::time::Instant;

/// One compiled kernel and its bind groups (one per level parity).
pub(crate) struct CompiledKernel {
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    bindings: Vec<BindingInfo>,
    /// `(buffers generation, bind group)` per parity.
    bind_groups: [Option<(u64, wgpu::BindGroup)>; 2],
}

/// The compiled kernels of a builder.
#[derive(Default)]
pub(crate) struct KernelCache {
    kernels: HashMap<VariantKey, CompiledKernel>,
    /// Variants in the order they were compiled, with the milliseconds it took.
    pub compiled: Vec<(VariantKey, f64)>,
}

impl KernelCache {
    /// Compiles `key` unless it is compiled already. Checks the adapter's limits on
    /// invocations, workgroup memory and storage buffers first, so that a kernel the device
    /// cannot run fails with the limit's name instead of a driver error.
    pub fn ensure(&mut self, ctx: &GpuContext, key: VariantKey) -> Result<(), GpuError> {
        if self.kernels.contains_key(&key) {
            return Ok(());
        }
        let start = Instant::now();
        let kernel = sahbvh_codegen::render_kernel(&key)?;
        let limits = ctx.device().limits();
        let storage = kernel
            .bindings
            .iter()
            .filter(|b| b.access != Access::Uniform)
            .count() as u64;
        let checks: [(&'static str, u64, u64, &'static str); 4] = [
            (
                "max_compute_invocations_per_workgroup",
                key.workgroup_size as u64,
                limits.max_compute_invocations_per_workgroup as u64,
                " invocations",
            ),
            (
                "max_compute_workgroup_size_x",
                key.workgroup_size as u64,
                limits.max_compute_workgroup_size_x as u64,
                " invocations",
            ),
            (
                "max_compute_workgroup_storage_size",
                kernel.workgroup_memory_bytes as u64,
                limits.max_compute_workgroup_storage_size as u64,
                " bytes of workgroup memory",
            ),
            (
                "max_storage_buffers_per_shader_stage",
                storage,
                limits.max_storage_buffers_per_shader_stage as u64,
                " storage buffers",
            ),
        ];
        for (limit, needed, available, unit) in checks {
            if needed > available {
                return Err(GpuError::Limit {
                    limit,
                    available,
                    needed,
                    unit,
                    what: format!("kernel {key}"),
                });
            }
        }
        let label = key.to_string();
        let compiled = ctx.scoped(&format!("compiling kernel {key}"), || {
            let device = ctx.device();
            let entries: Vec<wgpu::BindGroupLayoutEntry> = kernel
                .bindings
                .iter()
                .map(|b| wgpu::BindGroupLayoutEntry {
                    binding: b.binding,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: match b.access {
                            Access::Uniform => wgpu::BufferBindingType::Uniform,
                            Access::ReadOnly => {
                                wgpu::BufferBindingType::Storage { read_only: true }
                            }
                            Access::ReadWrite => {
                                wgpu::BufferBindingType::Storage { read_only: false }
                            }
                        },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                })
                .collect();
            let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some(&label),
                entries: &entries,
            });
            let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(&label),
                bind_group_layouts: &[Some(&layout)],
                immediate_size: 0,
            });
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(&label),
                source: wgpu::ShaderSource::Wgsl(kernel.wgsl.as_str().into()),
            });
            let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(&label),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some(kernel.entry_point),
                compilation_options: Default::default(),
                cache: None,
            });
            CompiledKernel {
                pipeline,
                layout,
                bindings: kernel.bindings.clone(),
                bind_groups: [None, None],
            }
        })?;
        let ms = start.elapsed().as_secs_f64() * 1e3;
        log::info!("compiled kernel {key} in {ms:.1} ms");
        self.kernels.insert(key, compiled);
        self.compiled.push((key, ms));
        Ok(())
    }

    /// The pipeline and bind group of `key` (compiled by [`KernelCache::ensure`]) for a level of
    /// `parity`, creating the bind group when the buffers changed.
    pub fn get(
        &mut self,
        ctx: &GpuContext,
        key: VariantKey,
        parity: usize,
        buffers: &BuildBuffers,
    ) -> Result<(&wgpu::ComputePipeline, &wgpu::BindGroup), GpuError> {
        let k = self
            .kernels
            .get_mut(&key)
            .expect("kernel compiled before use");
        let stale = k.bind_groups[parity]
            .as_ref()
            .is_none_or(|(g, _)| *g != buffers.generation);
        if stale {
            let entries: Vec<wgpu::BindGroupEntry> = k
                .bindings
                .iter()
                .map(|b| wgpu::BindGroupEntry {
                    binding: b.binding,
                    resource: buffers.for_role(b.role, parity).as_entire_binding(),
                })
                .collect();
            let group = ctx.scoped(&format!("binding buffers to kernel {key}"), || {
                ctx.device().create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some(&key.to_string()),
                    layout: &k.layout,
                    entries: &entries,
                })
            })?;
            k.bind_groups[parity] = Some((buffers.generation, group));
        }
        let group = &k.bind_groups[parity].as_ref().expect("just created").1;
        Ok((&k.pipeline, group))
    }
}
