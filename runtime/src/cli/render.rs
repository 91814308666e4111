//! `sahbvh render`: build the tree of a scene, Whitted-trace it, write a PNG.

use sahbvh::render::{Camera, CameraOverrides, Lighting, RenderSettings, Renderer, SceneView};
use sahbvh::trace::{write_hits, RayTracer, Tracer};
use sahbvh::{Backend, BuildConfig, Scene};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Arguments of `sahbvh render`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scene file (`.obj` or `.obj.gz`, with its `.mtl` beside it); the bundled default scene
    /// when absent.
    pub scene: Option<PathBuf>,
    /// Which backend builds the tree and traces the rays.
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
    /// Camera position `x,y,z` (default: framed from the scene's bounds).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    pub eye: Option<[f32; 3]>,
    /// Point looked at, `x,y,z` (default: the scene's centre, or along the room).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    pub target: Option<[f32; 3]>,
    /// Vertical field of view in degrees.
    #[arg(long)]
    pub fov: Option<f32>,
    /// Write the camera rays and their closest hits to this file (`SAHHITS1` format).
    #[arg(long)]
    pub hits: Option<PathBuf>,
    /// Deepest mirror/refraction bounce.
    #[arg(long, default_value_t = 5)]
    pub depth: u32,
    /// Exposure multiplier before tone mapping.
    #[arg(long, default_value_t = 1.0)]
    pub exposure: f32,
    /// Build parameters: a preset (`paper`, `fast`, `quality`) and/or `key=value` pairs.
    #[arg(long, default_value = "paper")]
    pub config: String,
}

/// Parses `x,y,z`.
pub fn parse_vec3(s: &str) -> Result<[f32; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!("`{s}`: expected three comma-separated numbers x,y,z"));
    }
    let mut v = [0.0f32; 3];
    for (k, p) in parts.iter().enumerate() {
        v[k] = p.parse().map_err(|_| format!("`{s}`: `{p}` is not a number"))?;
        if !v[k].is_finite() {
            return Err(format!("`{s}`: `{p}` is not finite"));
        }
    }
    Ok(v)
}

/// Loads the scene argument: a file, or the bundled default scene.
pub fn load_scene(path: Option<&Path>) -> Result<Scene, Box<dyn std::error::Error>> {
    match path {
        Some(p) => shim::load_obj(p),
        None => Ok(sahbvh::render::fixtures::cornell_box()),
    }
}

/// Runs `sahbvh render`.
pub fn run(a: Args) -> Result<ExitCode, Box<dyn std::error::Error>> {
    if a.width == 0 || a.height == 0 || a.spp == 0 {
        return Err(format!("--width, --height and --spp must be positive (got {}x{}, {} spp)", a.width, a.height, a.spp).into());
    }
    let config = BuildConfig::parse(&a.config)?;
    let scene = load_scene(a.scene.as_deref())?;
    let mesh = scene.mesh();
    let report = sahbvh::build(&mesh, &config, a.backend)?;
    println!("scene    {} ({} triangles)", scene.name, mesh.triangle_count());
    println!("build    {:.2} ms on {}", report.build_ms, report.backend);
    let mut tracer = Tracer::new(a.backend, &report.bvh, &mesh)?;
    let view = SceneView::probe(&mut tracer, &mesh)?;
    let overrides = CameraOverrides {
        eye: a.eye,
        target: a.target,
        fov_deg: a.fov,
    };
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
    println!("render   {:.2} ms total ({:.2} ms shading and image)", stats.total_ms, stats.shade_ms);
    renderer
        .image()
        .save(&a.out)
        .map_err(|e| format!("cannot write {}: {e}", a.out.display()))?;
    println!("wrote    {} ({}x{})", a.out.display(), a.width, a.height);
    if let Some(path) = &a.hits {
        let f = std::fs::File::create(path).map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        write_hits(std::io::BufWriter::new(f), renderer.primary_hits()).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        println!("wrote    {} ({} rays)", path.display(), renderer.primary_hits().len());
    }
    Ok(ExitCode::SUCCESS)
}

/// A stand-in OBJ loader until `Scene::load` lands (scenes branch).
mod shim {
    use sahbvh::{Material, Scene};
    use std::path::Path;

    pub fn load_obj(path: &Path) -> Result<Scene, Box<dyn std::error::Error>> {
        let dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
        let file = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let mut rd: Box<dyn std::io::BufRead> = if path.extension().is_some_and(|e| e == "gz") {
            Box::new(std::io::BufReader::new(flate2::read::GzDecoder::new(file)))
        } else {
            Box::new(std::io::BufReader::new(file))
        };
        let opts = tobj::LoadOptions {
            triangulate: true,
            ..Default::default()
        };
        let (models, mats) = tobj::load_obj_buf(&mut rd, &opts, |m| tobj::load_mtl(dir.join(m))).map_err(|e| format!("{}: {e}", path.display()))?;
        let mats = mats.unwrap_or_default();
        let mut scene = Scene {
            name: path.file_name().map(|n| n.to_string_lossy().trim_end_matches(".gz").trim_end_matches(".obj").to_string()).unwrap_or_default(),
            ..Scene::default()
        };
        scene.materials.push(Material {
            name: "default".into(),
            color: [0.7; 3],
            reflectivity: 0.0,
            transparency: 0.0,
            ior: 1.0,
            emission: [0.0; 3],
        });
        for m in &mats {
            let illum = m.illumination_model.unwrap_or(2);
            let ks = m.specular.unwrap_or([0.0; 3]);
            let ke = m.emissive.unwrap_or([0.0; 3]);
            scene.materials.push(Material {
                name: m.name.clone(),
                color: m.diffuse.unwrap_or([0.7; 3]),
                reflectivity: if (3..=7).contains(&illum) { ks.iter().copied().fold(0.0, f32::max) } else { 0.0 },
                transparency: (1.0 - m.dissolve.unwrap_or(1.0)).clamp(0.0, 1.0),
                ior: m.optical_density.unwrap_or(1.0),
                emission: ke,
            });
        }
        for model in &models {
            let base = scene.positions.len() as u32;
            let mesh = &model.mesh;
            scene.positions.extend(mesh.positions.chunks_exact(3).map(|p| [p[0], p[1], p[2]]));
            let mat = mesh.material_id.map(|m| m as u32 + 1).unwrap_or(0);
            for t in mesh.indices.chunks_exact(3) {
                scene.triangles.push([base + t[0], base + t[1], base + t[2]]);
                scene.material_of.push(mat);
            }
        }
        Ok(scene)
    }
}
