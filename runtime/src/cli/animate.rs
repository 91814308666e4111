//! `sahbvh animate`: a fully dynamic scene, rebuilt from scratch and rendered every frame.

use super::args::{CameraArgs, ConfigArgs};
use super::render::load_scene;
use indicatif::{ProgressBar, ProgressStyle};
use sahbvh::motion::{Animation, MotionKind};
use sahbvh::render::{Camera, Lighting, RenderSettings, Renderer, SceneTracer, SceneView};
use sahbvh::trace::RayTracer;
use sahbvh::Backend;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Arguments of `sahbvh animate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The scene: an .obj or .obj.gz file, a generator spec (sphere:20000, terrain:65536) or
    /// `default` (the bundled Cornell box, also used when SCENE is absent).
    pub scene: Option<String>,
    /// How the scene moves.
    #[arg(long, value_enum, default_value = "wave")]
    pub motion: MotionKind,
    /// Number of frames.
    #[arg(long, default_value_t = 60)]
    pub frames: u32,
    /// Folder for the frames (`frame_0000.png`, ...; `animation.gif` with `--gif`).
    #[arg(long, short, default_value = "frames")]
    pub out: PathBuf,
    /// Which backend builds and traces (`auto`: a hardware GPU when there is one, else the CPU).
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: Backend,
    /// Also write an animated GIF of all frames.
    #[arg(long)]
    pub gif: bool,
    /// Do not write PNG frames (timing only, or the GIF only).
    #[arg(long)]
    pub no_png: bool,
    /// Check every frame's tree with `Bvh::validate` (slow on big scenes; not counted in the
    /// frame times).
    #[arg(long)]
    pub validate: bool,
    /// Image width in pixels.
    #[arg(long, default_value_t = 320)]
    pub width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = 240)]
    pub height: u32,
    /// Camera rays per pixel.
    #[arg(long, default_value_t = 1)]
    pub spp: u32,
    /// Deepest mirror/refraction bounce.
    #[arg(long, default_value_t = 5)]
    pub depth: u32,
    /// The camera (framed from the scene at rest when not given).
    #[command(flatten)]
    pub camera: CameraArgs,
    /// Which tree the tracer traverses: `binary` (the build's canonical tree), `wide4` or
    /// `wide8` (the default; both collapsed from it after each build, on the GPU for the GPU
    /// tracer).
    #[arg(long, value_enum)]
    pub trace_bvh: Option<sahbvh::trace::TraceBvh>,
    /// The build parameters.
    #[command(flatten)]
    pub build: ConfigArgs,
}

/// Times of one frame, in milliseconds.
struct FrameTimes {
    /// The from-scratch BVH build.
    build: f64,
    /// The tracer's share of the render (all ray batches).
    trace: f64,
    /// Moving the vertices, the build and the whole render (normals, shading, image); writing
    /// PNG/GIF files excluded.
    total: f64,
}

/// Runs `sahbvh animate`.
pub fn run(a: Args) -> Result<ExitCode, Box<dyn std::error::Error>> {
    if a.frames == 0 || a.width == 0 || a.height == 0 || a.spp == 0 {
        return Err("--frames, --width, --height and --spp must be positive".into());
    }
    let config = a.build.resolve()?;
    let scene = load_scene(a.scene.as_deref())?;
    let mut anim = Animation::new(&scene, a.motion, a.frames);
    if !a.no_png || a.gif {
        std::fs::create_dir_all(&a.out)
            .map_err(|e| format!("cannot create {}: {e}", a.out.display()))?;
    }

    // Camera and lights from the scene at rest, fixed for the whole animation.
    let rest = anim.rest_scene();
    let mut tracer = SceneTracer::new(a.backend, &config)?;
    if let Some(layout) = a.trace_bvh {
        tracer.set_trace_bvh(layout)?;
    }
    tracer.build(&rest.mesh())?;
    let view = SceneView::probe(&mut tracer, &rest.mesh())?;
    let overrides = a.camera.overrides();
    let camera = Camera::frame(&view, a.width as f32 / a.height as f32, &overrides);
    let lighting = Lighting::for_scene(&rest, &view, camera.eye);
    let mut renderer = Renderer::new(RenderSettings {
        width: a.width,
        height: a.height,
        spp: a.spp,
        max_depth: a.depth,
        ..RenderSettings::default()
    });
    println!(
        "animate  {} ({} triangles), {:?} motion, {} frames at {}x{}, build on {}, trace on {}",
        scene.name,
        rest.triangles.len(),
        a.motion,
        a.frames,
        a.width,
        a.height,
        tracer.build_backend(),
        tracer.describe()
    );

    let mut gif = if a.gif {
        let path = a.out.join("animation.gif");
        let f = std::fs::File::create(&path)
            .map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        let mut enc =
            image::codecs::gif::GifEncoder::new_with_speed(std::io::BufWriter::new(f), 10);
        enc.set_repeat(image::codecs::gif::Repeat::Infinite)?;
        Some((enc, path))
    } else {
        None
    };
    let bar = ProgressBar::new(a.frames as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames, {msg} [{elapsed} / ~{eta}]")
            .expect("valid template"),
    );
    let mut times = Vec::with_capacity(a.frames as usize);
    for f in 0..a.frames {
        let start = Instant::now();
        let frame_scene = anim.frame(f);
        let mesh = frame_scene.mesh();
        let build_ms = tracer.build(&mesh)?;
        let mut check_ms = 0.0;
        if a.validate {
            let check = Instant::now();
            tracer
                .tree()?
                .validate(&mesh, config.max_leaf)
                .map_err(|e| format!("frame {f}: {e}"))?;
            check_ms = check.elapsed().as_secs_f64() * 1e3;
        }
        let stats = renderer.render(frame_scene, &mut tracer, &camera, &lighting)?;
        // The frame: motion, build, render (validation is not part of it).
        let total = start.elapsed().as_secs_f64() * 1e3 - check_ms;
        times.push(FrameTimes {
            build: build_ms,
            trace: stats.trace_ms,
            total,
        });
        if !a.no_png {
            let path = a.out.join(format!("frame_{f:04}.png"));
            renderer
                .image()
                .save(&path)
                .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        }
        if let Some((enc, _)) = gif.as_mut() {
            let rgba = image::DynamicImage::ImageRgb8(renderer.image()).into_rgba8();
            enc.encode_frame(image::Frame::from_parts(
                rgba,
                0,
                0,
                image::Delay::from_numer_denom_ms(1000, 30),
            ))?;
        }
        bar.set_message(format!(
            "{build_ms:.0} ms build, {:.0} ms trace",
            stats.trace_ms
        ));
        bar.inc(1);
    }
    bar.finish_and_clear();
    if let Some((enc, path)) = gif {
        drop(enc); // flushes the file
        println!("wrote    {}", path.display());
    }
    if !a.no_png {
        println!("wrote    {} frames to {}", a.frames, a.out.display());
    }
    print_table(&times);
    Ok(ExitCode::SUCCESS)
}

/// The per-frame table and its summary (median and worst).
fn print_table(times: &[FrameTimes]) {
    println!(
        "{:>6} {:>10} {:>10} {:>10} {:>8}",
        "frame", "build ms", "trace ms", "total ms", "FPS"
    );
    for (f, t) in times.iter().enumerate() {
        println!(
            "{f:>6} {:>10.2} {:>10.2} {:>10.2} {:>8.2}",
            t.build,
            t.trace,
            t.total,
            1e3 / t.total
        );
    }
    let stat = |get: fn(&FrameTimes) -> f64| {
        let mut v: Vec<f64> = times.iter().map(get).collect();
        v.sort_by(f64::total_cmp);
        (v[v.len() / 2], v[v.len() - 1])
    };
    let (bm, bw) = stat(|t| t.build);
    let (tm, tw) = stat(|t| t.trace);
    let (om, ow) = stat(|t| t.total);
    println!(
        "{:>6} {bm:>10.2} {tm:>10.2} {om:>10.2} {:>8.2}",
        "median",
        1e3 / om
    );
    println!(
        "{:>6} {bw:>10.2} {tw:>10.2} {ow:>10.2} {:>8.2}",
        "worst",
        1e3 / ow
    );
}
