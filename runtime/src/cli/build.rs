//! `sahbvh build`: load a scene, build its BVH, print the figures (or JSON), optionally dump
//! the tree.

use super::args::{ConfigArgs, GpuArgs};
use sahbvh::{Backend, BuildConfig, Bvh, Scene, SceneSource};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// Arguments of `sahbvh build`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The scene: an .obj or .obj.gz file, a generator spec (sphere:20000, soup:1000000:seed=7,
    /// terrain:65536) or `default`. Without it: the bundled Cornell box with a mirror and a glass
    /// sphere.
    pub scene: Option<String>,
    /// Where to build: the CPU (rayon), a GPU (wgpu, any adapter), or a hardware GPU when one
    /// is found and the CPU otherwise (a software adapter such as lavapipe is slower than the
    /// CPU). Both give the same tree.
    #[arg(long, value_enum, default_value_t = Backend::Auto)]
    pub backend: Backend,
    /// The build parameters.
    #[command(flatten)]
    pub build: ConfigArgs,
    /// How a GPU build runs.
    #[command(flatten)]
    pub gpu: GpuArgs,
    /// Who plans a GPU build's levels: the GPU (indirect dispatch, a round trip per batch of
    /// levels) or the host (one round trip per level, for debugging). Both give the same tree.
    #[arg(long, value_enum, default_value_t = sahbvh::gpu::Planning::Gpu)]
    pub planning: sahbvh::gpu::Planning,
    /// Which builder: the paper's binned SAH (CPU or GPU), or the full-sweep SAH reference (CPU
    /// only; its tree is not the binned one, but is built and reported the same way).
    #[arg(long, value_enum, default_value_t = Builder::Binned)]
    pub builder: Builder,
    /// Write the tree as sahbvh-tree-v1 JSON to this file.
    #[arg(long, value_name = "PATH")]
    pub dump_tree: Option<PathBuf>,
    /// Print one JSON object on stdout instead of the text report.
    #[arg(long)]
    pub json: bool,
    /// Build this many times and report the median time; every build must give the same tree.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub repeat: u32,
}

/// The tree builders `--builder` chooses from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Builder {
    /// Binned SAH, the paper's schedule (`sahbvh::build`).
    Binned,
    /// Full-sweep SAH over every object split (`sahbvh_cpu::sweep::build`).
    Sweep,
}

/// The SAH cost's model, said wherever a cost is printed.
fn cost_model(config: &BuildConfig) -> String {
    format!(
        "K_T={}, K_I={}, normalised by root area",
        config.k_t, config.k_i
    )
}

/// Runs `sahbvh build`.
pub fn run(a: Args) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let config = a.build.resolve()?;
    if a.builder == Builder::Sweep && a.backend == Backend::Gpu {
        return Err("the sweep builder runs on the CPU only (use --backend cpu or auto)".into());
    }

    let source: SceneSource = a.scene.as_deref().unwrap_or("default").parse()?;
    let load_start = Instant::now();
    let scene = source.load()?;
    let load_ms = ms_since(load_start);
    let mesh = scene.mesh();

    let mut runs = Vec::with_capacity(a.repeat as usize);
    let mut tree: Option<Bvh> = None;
    let (mut backend, mut threads) = (String::new(), 0);
    let (mut counters, mut upload_ms, mut timings) = (Default::default(), None, None);
    let options = a.gpu.options(a.planning);
    for run in 0..a.repeat {
        let (bvh, build_ms) = match a.builder {
            Builder::Binned => {
                let report = sahbvh::backend::build_with(&mesh, &config, a.backend, options)?;
                (backend, threads) = (report.backend, report.threads);
                (counters, upload_ms, timings) =
                    (report.counters, report.upload_ms, report.gpu_timings);
                (report.bvh, report.build_ms)
            }
            Builder::Sweep => {
                let start = Instant::now();
                let bvh = sahbvh_cpu::sweep::build(&mesh, &config).map_err(sahbvh::Error::from)?;
                (backend, threads) = ("cpu (rayon)".to_owned(), rayon::current_num_threads());
                (bvh, ms_since(start))
            }
        };
        runs.push(build_ms);
        match &tree {
            Some(first) if *first != bvh => {
                return Err(format!(
                    "build {} gave a different tree than build 1 (digest {} vs {})",
                    run + 1,
                    bvh.digest(),
                    first.digest()
                )
                .into());
            }
            Some(_) => {}
            None => tree = Some(bvh),
        }
    }
    let bvh = tree.expect("--repeat is at least 1");
    bvh.validate(&mesh, config.max_leaf)?;
    if let Some(path) = &a.dump_tree {
        dump_tree(&bvh, path)?;
    }

    let stats = bvh.stats(config.k_t as f64, config.k_i as f64);
    let mut sorted = runs.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let mtris = scene.triangle_count() as f64 / median / 1e3;
    let degenerate = scene.degenerate_triangles();
    let builder = match a.builder {
        Builder::Binned => "binned",
        Builder::Sweep => "sweep",
    };
    if a.json {
        let mut report = serde_json::json!({
            "scene": scene.name,
            "source": source.to_string(),
            "builder": builder,
            "backend": backend,
            "threads": threads,
            "config": config.to_config_string(),
            "triangles": scene.triangle_count(),
            "degenerate_triangles": degenerate,
            "materials": scene.materials.len(),
            "nodes": stats.nodes,
            "leaves": stats.leaves,
            "depth": stats.depth,
            "max_leaf_size": stats.max_leaf_size,
            "sah": stats.sah,
            "sah_cost_model": cost_model(&config),
            "build_ms": median,
            "build_ms_runs": runs,
            "load_ms": load_ms,
            "mtris_per_s": mtris,
            "digest": bvh.digest(),
            "breadth_first_digest": bvh.breadth_first().digest(),
        });
        if a.builder == Builder::Binned {
            report["levels"] = counters.levels.into();
        }
        // The counters of the last build (every build of a scene counts the same).
        if let Some(upload_ms) = upload_ms {
            report["dispatches"] = counters.dispatches.into();
            report["submits"] = counters.submits.into();
            report["host_waits"] = counters.host_waits.into();
            report["upload_ms"] = upload_ms.into();
        }
        if let Some(t) = timings.as_ref().filter(|t| !t.gpu_ms.is_empty()) {
            report["gpu_stage_ms"] = t
                .gpu_ms
                .iter()
                .map(|(s, ms)| (s.name().to_owned(), serde_json::Value::from(*ms)))
                .collect::<serde_json::Map<_, _>>()
                .into();
        }
        println!("{report}");
    } else {
        print_report(&scene, &source, load_ms, degenerate);
        println!(
            "builder     {builder} SAH on {backend}{}, config {}",
            match threads {
                0 => String::new(),
                n => format!(", {n} threads"),
            },
            config.to_config_string()
        );
        println!(
            "tree        {} nodes, {} leaves, depth {}, largest leaf {}, digest {}",
            stats.nodes,
            stats.leaves,
            stats.depth,
            stats.max_leaf_size,
            bvh.digest()
        );
        println!("SAH cost    {:.4} ({})", stats.sah, cost_model(&config));
        let spread = if runs.len() > 1 {
            format!(
                " (median of {} builds; min {:.3} ms, max {:.3} ms)",
                runs.len(),
                sorted[0],
                sorted[sorted.len() - 1]
            )
        } else {
            String::new()
        };
        println!("build time  {median:.3} ms, {mtris:.2} Mtris/s{spread}");
        if a.builder == Builder::Binned {
            println!("{}", schedule_line(&counters, upload_ms));
        }
        if let Some(t) = timings.as_ref().filter(|t| !t.gpu_ms.is_empty()) {
            println!("{t}");
        }
        if let Some(path) = &a.dump_tree {
            println!("tree dump   {}", path.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The counters of a build in one line (GPU figures only for a GPU build).
pub(crate) fn schedule_line(
    c: &sahbvh::kernels::ScheduleCounters,
    upload_ms: Option<f64>,
) -> String {
    match upload_ms {
        Some(ms) => format!(
            "schedule    {} levels, {} dispatches, {} submits, {} host waits; upload {ms:.3} ms",
            c.levels, c.dispatches, c.submits, c.host_waits
        ),
        None => format!("schedule    {} levels", c.levels),
    }
}

fn print_report(scene: &Scene, source: &SceneSource, load_ms: f64, degenerate: usize) {
    let origin = match source {
        SceneSource::Bundled => " (bundled default)".to_owned(),
        SceneSource::File(p) => format!(" ({})", p.display()),
        SceneSource::Procedural(_) => String::new(),
    };
    println!(
        "scene       {}{origin}: {} triangles ({degenerate} degenerate, kept), {} materials, loaded in {load_ms:.1} ms",
        scene.name,
        scene.triangle_count(),
        scene.materials.len()
    );
}

fn dump_tree(bvh: &Bvh, path: &Path) -> Result<(), String> {
    let fail = |e: std::io::Error| format!("{}: cannot write the tree dump: {e}", path.display());
    let mut out = std::io::BufWriter::new(std::fs::File::create(path).map_err(fail)?);
    serde_json::to_writer(&mut out, &bvh.to_json()).map_err(|e| fail(e.into()))?;
    out.write_all(b"\n").map_err(fail)?;
    out.flush().map_err(fail)
}

fn ms_since(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}
