//! Your own GPU pipeline doing its own ray queries against a tree sahbvh built on the GPU.
//!
//! sahbvh builds the BVH of the bundled Cornell box with `GpuBuilder`; the tree stays on the
//! GPU, where `GpuCollapse` turns it into the 8-wide tree of the wide traversal. This example's
//! own compute shader includes sahbvh's WGSL traversal module (wide, the default), binds the
//! wide tree (group 0) next to its own output image (group 1), and per pixel shoots a camera
//! ray (`sahbvh_closest_hit`) and a shadow ray (`sahbvh_any_hit`), shading geometry only (no
//! materials). The image is read back and written as `gpu_ray_queries.png`. Nothing but the
//! image comes back to the host.
//!
//! Run: `cargo run -p sahbvh --example gpu_ray_queries [out.png] [binary|wide4|wide8]` (needs
//! a GPU adapter; lavapipe will do). `binary` binds the builder's tree as it is and includes
//! the binary traversal.

use sahbvh::gpu::{wgpu, GpuBuilder};
use sahbvh::trace::gpu::{
    traversal_module, tree_bind_group_entries, tree_bind_group_layout_entries, GpuCollapse,
    ModuleOptions, TreeLayout,
};
use sahbvh::trace::TraceBvh;
use sahbvh::{BuildConfig, Scene};

const WIDTH: u32 = 256;
const HEIGHT: u32 = 256;

/// The example's own shader: camera, shading and output are its business; the traversal is
/// sahbvh's module, pasted in front.
const SHADER: &str = r#"
@group(1) @binding(0) var<storage, read_write> image: array<u32>;

const WIDTH: u32 = 256u;
const HEIGHT: u32 = 256u;

fn triangle_normal(t: u32) -> vec3<f32> {
    let a = sahbvh_vertex(sahbvh_indices[3u * t]);
    let b = sahbvh_vertex(sahbvh_indices[3u * t + 1u]);
    let c = sahbvh_vertex(sahbvh_indices[3u * t + 2u]);
    return normalize(cross(b - a, c - a));
}

@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    if (id.x >= WIDTH || id.y >= HEIGHT) {
        return;
    }
    // A pinhole camera in front of the box's open side (the box spans x, z in -1..1, y in 0..2).
    let eye = vec3<f32>(0.0, 1.0, 3.9);
    let sx = (f32(id.x) + 0.5) / f32(WIDTH) * 2.0 - 1.0;
    let sy = 1.0 - (f32(id.y) + 0.5) / f32(HEIGHT) * 2.0;
    let dir = normalize(vec3<f32>(sx * 0.36, sy * 0.36, -1.0));
    let hit = sahbvh_closest_hit(SahbvhRay(eye, 0.0, dir, 1e30));
    var shade = vec3<f32>(0.1, 0.12, 0.2);
    if (hit.triangle != SAHBVH_NO_TRIANGLE) {
        var n = triangle_normal(hit.triangle);
        if (dot(n, dir) > 0.0) {
            n = -n;
        }
        let p = eye + dir * hit.t + n * 1e-4;
        let light = vec3<f32>(0.0, 1.9, 0.0);
        let to_light = light - p;
        let dist = length(to_light);
        let l = to_light / dist;
        let lit = !sahbvh_any_hit(SahbvhRay(p, 0.0, l, dist));
        let diffuse = max(dot(n, l), 0.0) * select(0.0, 1.0, lit);
        shade = vec3<f32>(0.08) + vec3<f32>(0.9, 0.85, 0.75) * diffuse;
    }
    let c = vec3<u32>(clamp(sqrt(shade), vec3<f32>(0.0), vec3<f32>(1.0)) * 255.0);
    image[id.y * WIDTH + id.x] = c.x | (c.y << 8u) | (c.z << 16u) | (255u << 24u);
}
"#;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "gpu_ray_queries.png".into());
    let layout: TraceBvh = match std::env::args().nth(2) {
        Some(name) => name.parse()?,
        None => TraceBvh::default(),
    };
    let scene = Scene::load("default")?;
    let mut builder = match GpuBuilder::new() {
        Ok(b) => b,
        Err(e) => {
            eprintln!("no GPU to run on ({e}); nothing to do");
            return Ok(());
        }
    };
    let build = builder.build(&scene.mesh(), &BuildConfig::paper())?;
    println!(
        "built {} triangles in {:.2} ms on {}",
        scene.triangle_count(),
        build.build_ms,
        builder.context().description()
    );
    let built = builder.tree().expect("a successful build leaves its tree");
    let device = builder.context().device();
    let queue = builder.context().queue();
    // The wide layouts: collapse the tree where it is (a few dispatches, no read-back).
    let mut collapse = GpuCollapse::new(builder.context())?;
    let (tree, tree_layout) = match layout {
        TraceBvh::Binary => (built, TreeLayout::Binary),
        wide => (
            collapse.collapse_tree(&built, build.schedule.levels, wide)?,
            TreeLayout::Wide,
        ),
    };

    // sahbvh's module at group 0, bindings 0..=3, then this example's code.
    let options = ModuleOptions {
        layout: tree_layout,
        ..ModuleOptions::default()
    };
    let wgsl = traversal_module(&options)? + SHADER;
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("gpu_ray_queries"),
        source: wgpu::ShaderSource::Wgsl(wgsl.into()),
    });
    let tree_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("sahbvh tree"),
        entries: &tree_bind_group_layout_entries(0, wgpu::ShaderStages::COMPUTE),
    });
    let image_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("image"),
        entries: &[wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only: false },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        }],
    });
    let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some("gpu_ray_queries"),
        layout: Some(
            &device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("gpu_ray_queries"),
                bind_group_layouts: &[Some(&tree_layout), Some(&image_layout)],
                immediate_size: 0,
            }),
        ),
        module: &module,
        entry_point: Some("main"),
        compilation_options: Default::default(),
        cache: None,
    });
    let bytes = (WIDTH * HEIGHT * 4) as u64;
    let image = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("image"),
        size: bytes,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    });
    let readback = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("image read-back"),
        size: bytes,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let tree_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("sahbvh tree"),
        layout: &tree_layout,
        entries: &tree_bind_group_entries(&tree, 0),
    });
    let image_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("image"),
        layout: &image_layout,
        entries: &[wgpu::BindGroupEntry {
            binding: 0,
            resource: image.as_entire_binding(),
        }],
    });
    let mut encoder = device.create_command_encoder(&Default::default());
    {
        let mut pass = encoder.begin_compute_pass(&Default::default());
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &tree_group, &[]);
        pass.set_bind_group(1, &image_group, &[]);
        pass.dispatch_workgroups(WIDTH.div_ceil(8), HEIGHT.div_ceil(8), 1);
    }
    encoder.copy_buffer_to_buffer(&image, 0, &readback, 0, bytes);
    queue.submit([encoder.finish()]);
    let slice = readback.slice(..);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    device.poll(wgpu::PollType::wait_indefinitely())?;
    rx.recv()??;
    let rgba = slice.get_mapped_range()?.to_vec();
    image::RgbaImage::from_raw(WIDTH, HEIGHT, rgba)
        .expect("WIDTH * HEIGHT pixels")
        .save(&out)?;
    println!(
        "wrote {out} ({WIDTH}x{HEIGHT}): camera and shadow rays traced over the {layout} tree by the example's own shader"
    );
    Ok(())
}
