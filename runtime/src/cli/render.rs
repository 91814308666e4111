//! `sahbvh render`: build the tree of a scene, Whitted-trace it, write a PNG.

use super::args::{CameraArgs, ConfigArgs};
use sahbvh::render::{Camera, Lighting, RenderSettings, Renderer, SceneTracer, SceneView};
use sahbvh::trace::{write_hits, RayTracer};
use sahbvh::{Backend, Scene, SceneSource};
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `sahbvh render`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The scene: an .obj or .obj.gz file (its .mtl beside it), a generator spec
    /// (sphere:20000, soup:100000:seed=7, terrain:65536) or `default` (the bundled Cornell box
    /// with a mirror and a glass sphere, also used when SCENE is absent).
    pub scene: Option<String>,
    /// Which backend builds the tree and traces the rays (`auto`: a hardware GPU when there is
    /// one, else the CPU; a software adapter such as lavapipe only when asked for by `gpu`).
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: Backend,
    /// Image width in pixels.
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    /// Output PNG.
    #[arg(long, short, default_value = "sahbvh.png")]
    pub out: PathBuf,
    /// Camera rays per pixel.
    #[arg(long, default_value_t = 1)]
    pub spp: u32,
    /// The camera.
    #[command(flatten)]
    pub camera: CameraArgs,
    /// Write the camera rays and their closest hits to this file (`SAHHITS1` format).
    #[arg(long)]
    pub hits: Option<PathBuf>,
    /// Deepest mirror/refraction bounce.
    #[arg(long, default_value_t = 5)]
    pub depth: u32,
    /// Exposure multiplier before tone mapping.
    #[arg(long, default_value_t = 1.0)]
    pub exposure: f32,
    /// Which tree the tracer traverses: `binary` (the build's canonical tree), `wide4` or
    /// `wide8` (the default; both collapsed from it after each build, on the GPU for the GPU
    /// tracer).
    #[arg(long, value_enum)]
    pub trace_bvh: Option<sahbvh::trace::TraceBvh>,
    /// The build parameters.
    #[command(flatten)]
    pub build: ConfigArgs,
}

/// Loads the scene argument: a file, a generator spec, or the bundled default scene.
pub fn load_scene(source: Option<&str>) -> Result<Scene, Box<dyn std::error::Error>> {
    let source: SceneSource = source.unwrap_or("default").parse()?;
    let scene = source.load()?;
    for w in &scene.warnings {
        eprintln!("warning: {w}");
    }
    Ok(scene)
}

/// Runs `sahbvh render`.
pub fn run(a: Args) -> Result<ExitCode, Box<dyn std::error::Error>> {
    if a.width == 0 || a.height == 0 || a.spp == 0 {
        return Err(format!(
            "--width, --height and --spp must be positive (got {}x{}, {} spp)",
            a.width, a.height, a.spp
        )
        .into());
    }
    let config = a.build.resolve()?;
    let scene = load_scene(a.scene.as_deref())?;
    let mesh = scene.mesh();
    let mut tracer = SceneTracer::new(a.backend, &config)?;
    if let Some(layout) = a.trace_bvh {
        tracer.set_trace_bvh(layout)?;
    }
    let build_ms = tracer.build(&mesh)?;
    println!(
        "scene    {} ({} triangles)",
        scene.name,
        mesh.triangle_count()
    );
    println!("build    {build_ms:.2} ms on {}", tracer.build_backend());
    if let Some((layout, ms)) = tracer.collapse() {
        println!("collapse {ms:.2} ms to the {layout} BVH");
    }
    let view = SceneView::probe(&mut tracer, &mesh)?;
    let overrides = a.camera.overrides();
    let camera = Camera::frame(&view, a.width as f32 / a.height as f32, &overrides);
    let lighting = Lighting::for_scene(&scene, &view, camera.eye);
    let mut renderer = Renderer::new(RenderSettings {
        width: a.width,
        height: a.height,
        spp: a.spp,
        max_depth: a.depth,
        exposure: a.exposure,
        keep_primary_hits: a.hits.is_some(),
    });
    let stats = renderer.render(&scene, &mut tracer, &camera, &lighting)?;
    println!(
        "camera   eye {:?} target {:?} fov {:.1} ({}, enclosure {:.2})",
        camera.eye,
        camera.target,
        camera.fov_deg,
        if view.closed { "inside" } else { "outside" },
        view.enclosure
    );
    println!("lights   {}", lighting.lights.len());
    println!(
        "trace    {:.2} ms on {}: {} rays ({} primary, {} shadow)",
        stats.trace_ms,
        tracer.describe(),
        stats.total_rays,
        stats.primary_rays,
        stats.shadow_rays
    );
    println!(
        "speed    {:.2} Mrays/s primary, {:.2} Mrays/s total",
        stats.primary_mrays_per_s(),
        stats.total_mrays_per_s()
    );
    println!(
        "render   {:.2} ms total ({:.2} ms shading and image)",
        stats.total_ms, stats.shade_ms
    );
    renderer
        .image()
        .save(&a.out)
        .map_err(|e| format!("cannot write {}: {e}", a.out.display()))?;
    println!("wrote    {} ({}x{})", a.out.display(), a.width, a.height);
    if let Some(path) = &a.hits {
        let f = std::fs::File::create(path)
            .map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        write_hits(std::io::BufWriter::new(f), renderer.primary_hits())
            .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        println!(
            "wrote    {} ({} rays)",
            path.display(),
            renderer.primary_hits().len()
        );
    }
    Ok(ExitCode::SUCCESS)
}
