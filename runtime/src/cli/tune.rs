//! `sahbvh tune`: builds every combination of the given parameters on one scene, ranks them,
//! and prints the winner as a `--config` string.
//!
//! ```text
//! sahbvh tune conference.obj.gz --bins 4,8,16,32 --refine 0,2 --medium 128,256,512 --large 8K,32K,128K
//! sahbvh tune conference.obj.gz --bins 16 --leaf 1,2,4 --max-leaf 4,8,16
//! sahbvh tune sponza.obj.gz --bins 16 --refine 1,2 --refine-from 128,160,256,1K
//! ```
//!
//! `--medium` is where the medium tier starts (`small_below`), `--large` where the large tier
//! starts (`large_above`); counts take `K`/`M` suffixes (powers of 1024). Every build is
//! timed after a warm-up; the ranking is by the median build time (`--objective build`) or by
//! build plus the tracing time of a 1024x768 Whitted frame with the `render` command's camera
//! and lights (`--objective frame`, shading excluded). Tree quality (SAH, `Bvh::stats` with the
//! config's K_T, K_I) is printed beside, so the trade stays visible.

use indicatif::{ProgressBar, ProgressStyle};
use sahbvh::kernels::config::parse_count;
use sahbvh::render::{Camera, CameraOverrides, Lighting, RenderSettings, Renderer, SceneView};
use sahbvh::trace::Tracer;
use sahbvh::{Backend, BuildConfig, Scene};
use std::process::ExitCode;
use std::time::Instant;

/// What the ranking minimises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Objective {
    /// Median build time.
    Build,
    /// Build time plus the tracing time of a 1024x768 Whitted frame (the `render` camera).
    Frame,
}

/// Arguments of `sahbvh tune`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scene: an `.obj`/`.obj.gz` file, a generator spec (`soup:100000`), or `default`.
    #[arg(default_value = "default")]
    pub scene: String,
    /// Backend that builds.
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: Backend,
    /// Bin counts to try.
    #[arg(long, value_delimiter = ',', default_value = "4,8,16,32")]
    pub bins: Vec<String>,
    /// Leaf sizes to try (`leaf`: nodes of at most this many triangles are always leaves;
    /// applied as `leaf=N` is, keeping the base config's leaf rule).
    #[arg(long, value_delimiter = ',', default_value = "4")]
    pub leaf: Vec<String>,
    /// Largest leaves to try (`max_leaf`: up to this size the SAH decides whether a node is a
    /// leaf; equal to the leaf size, the paper's fixed rule). Absent: the base config's.
    #[arg(long, value_delimiter = ',')]
    pub max_leaf: Vec<String>,
    /// Refinement rounds to try (0 is the paper's split search; bin counts that cannot be
    /// refined are skipped, and named, for rounds above 0).
    #[arg(long, value_delimiter = ',', default_value = "0,2")]
    pub refine: Vec<String>,
    /// Smallest nodes that get the refinement rounds (`refine_from`), values to try. Absent:
    /// the base config's.
    #[arg(long, value_delimiter = ',')]
    pub refine_from: Vec<String>,
    /// Where the medium tier starts (`small_below`), values to try.
    #[arg(long, value_delimiter = ',', default_value = "256")]
    pub medium: Vec<String>,
    /// Where the large tier starts (`large_above`), values to try.
    #[arg(long, value_delimiter = ',', default_value = "32K")]
    pub large: Vec<String>,
    /// Base configuration for every other field (a config string, as `--config` takes).
    #[arg(long, default_value = "default")]
    pub config: String,
    /// What to minimise.
    #[arg(long, value_enum, default_value = "build")]
    pub objective: Objective,
    /// Timed builds per combination (after one warm-up).
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
}

/// One measured combination.
struct Trial {
    config: BuildConfig,
    build_ms: f64,
    sah: f64,
    /// Tracing time of one frame (objective `frame` only).
    trace_ms: Option<f64>,
}

impl Trial {
    /// What the objective minimises.
    fn score(&self) -> f64 {
        self.build_ms + self.trace_ms.unwrap_or(0.0)
    }
}

/// Tracing time of one 1024x768 Whitted frame (1 sample per pixel, depth 5, the `render`
/// command's camera and lights) over `bvh`: all ray batches, shading excluded, median of
/// `repeats` frames after one warm-up frame.
fn frame_trace_ms(
    scene: &Scene,
    bvh: &sahbvh::Bvh,
    backend: Backend,
    repeats: usize,
) -> Result<f64, Box<dyn std::error::Error>> {
    let mesh = scene.mesh();
    let mut tracer = Tracer::new(backend, bvh, &mesh)?;
    let view = SceneView::probe(&mut tracer, &mesh)?;
    let camera = Camera::frame(&view, 1024.0 / 768.0, &CameraOverrides::default());
    let lighting = Lighting::for_scene(scene, &view, camera.eye);
    let mut renderer = Renderer::new(RenderSettings {
        width: 1024,
        height: 768,
        ..RenderSettings::default()
    });
    renderer.render(scene, &mut tracer, &camera, &lighting)?;
    let mut times = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        times.push(
            renderer
                .render(scene, &mut tracer, &camera, &lighting)?
                .trace_ms,
        );
    }
    Ok(median(times))
}

fn counts(flag: &str, values: &[String]) -> Result<Vec<u32>, String> {
    values
        .iter()
        .map(|v| {
            parse_count(v).ok_or_else(|| format!("--{flag}: `{v}` is not a count (e.g. 256, 32K)"))
        })
        .collect()
}

/// The values of a flag that may be absent: `[None]` (the base config's value) when it is.
fn optional_counts(flag: &str, values: &[String]) -> Result<Vec<Option<u32>>, String> {
    if values.is_empty() {
        return Ok(vec![None]);
    }
    Ok(counts(flag, values)?.into_iter().map(Some).collect())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Runs `sahbvh tune`.
pub fn run(a: Args) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let base = BuildConfig::parse(&a.config)?;
    let bins = counts("bins", &a.bins)?;
    let leaves = counts("leaf", &a.leaf)?;
    let max_leaves = optional_counts("max-leaf", &a.max_leaf)?;
    let refines = counts("refine", &a.refine)?;
    let refine_froms = optional_counts("refine-from", &a.refine_from)?;
    let mediums = counts("medium", &a.medium)?;
    let larges = counts("large", &a.large)?;
    let scene = Scene::load(&a.scene)?;
    for w in &scene.warnings {
        eprintln!("warning: {w}");
    }
    let mesh = scene.mesh();
    mesh.check().map_err(|e| format!("{}: {e}", a.scene))?;

    // Every combination that is a valid config; the invalid ones are named, not silently lost.
    let mut combos = Vec::new();
    for &b in &bins {
        for &r in &refines {
            for &f in &refine_froms {
                for &l in &leaves {
                    for &x in &max_leaves {
                        for &m in &mediums {
                            for &g in &larges {
                                let with_leaf = base.with_leaf_size(l);
                                let c = BuildConfig {
                                    bins: b,
                                    refine: r,
                                    refine_from: f.unwrap_or(base.refine_from),
                                    max_leaf: x.unwrap_or(with_leaf.max_leaf),
                                    small_below: m,
                                    large_above: g,
                                    ..with_leaf
                                };
                                match c.validate() {
                                    Ok(()) => combos.push(c),
                                    Err(e) => eprintln!("skipping {}: {e}", c.to_config_string()),
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    if combos.is_empty() {
        return Err("no valid combination to try".into());
    }
    eprintln!(
        "tuning {} combinations on {} ({} triangles), backend {:?}, {} warm-up + {} timed builds each",
        combos.len(),
        scene.name,
        mesh.triangle_count(),
        a.backend,
        1,
        a.repeats.max(1)
    );
    let bar = ProgressBar::new(combos.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} {msg} [{elapsed} < {eta}]")
            .map_err(|e| e.to_string())?,
    );
    let start = Instant::now();
    let mut trials = Vec::with_capacity(combos.len());
    for config in combos {
        bar.set_message(format!(
            "bins={} refine={} refine_from={} leaf={} max_leaf={} medium={} large={}",
            config.bins,
            config.refine,
            config.refine_from,
            config.leaf_size,
            config.max_leaf,
            config.small_below,
            config.large_above
        ));
        // The GPU backend compiles each kernel variant lazily on its first build: the warm-up
        // pays for that, the timed builds do not.
        let warm = sahbvh::build(&mesh, &config, a.backend)?;
        let sah = warm.bvh.stats(config.k_t as f64, config.k_i as f64).sah;
        let mut times = Vec::with_capacity(a.repeats.max(1));
        for _ in 0..a.repeats.max(1) {
            times.push(sahbvh::build(&mesh, &config, a.backend)?.build_ms);
        }
        let trace_ms = match a.objective {
            Objective::Build => None,
            Objective::Frame => Some(frame_trace_ms(
                &scene,
                &warm.bvh,
                a.backend,
                a.repeats.max(1),
            )?),
        };
        trials.push(Trial {
            config,
            build_ms: median(times),
            sah,
            trace_ms,
        });
        bar.inc(1);
    }
    bar.finish_and_clear();
    trials.sort_by(|x, y| x.score().total_cmp(&y.score()));
    let best_sah = trials.iter().map(|t| t.sah).fold(f64::INFINITY, f64::min);
    println!(
        "{} on {} ({} triangles), {:.1} s, ranked by {}:\n",
        a.backend_name(),
        scene.name,
        mesh.triangle_count(),
        start.elapsed().as_secs_f64(),
        match a.objective {
            Objective::Build => "median build time (objective: build)",
            Objective::Frame => "build + trace time of a 1024x768 Whitted frame (objective: frame)",
        }
    );
    let frame = a.objective == Objective::Frame;
    print!("| rank | bins | refine | refine from | leaf | max leaf | medium from | large from | build ms | Mtris/s | SAH | SAH vs best |");
    println!("{}", if frame { " trace ms | frame ms |" } else { "" });
    print!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    println!("{}", if frame { "---:|---:|" } else { "" });
    for (i, t) in trials.iter().enumerate() {
        print!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {:.2} | {:.2} | {:.3} | {:+.1}% |",
            i + 1,
            t.config.bins,
            t.config.refine,
            t.config.refine_from,
            t.config.leaf_size,
            t.config.max_leaf,
            t.config.small_below,
            t.config.large_above,
            t.build_ms,
            mesh.triangle_count() as f64 / t.build_ms / 1e3,
            t.sah,
            100.0 * (t.sah / best_sah - 1.0)
        );
        match t.trace_ms {
            Some(tr) => println!(" {tr:.2} | {:.2} |", t.score()),
            None => println!(),
        }
    }
    let winner = &trials[0];
    println!(
        "\nwinner: --config \"{}\"",
        winner.config.to_config_string()
    );
    Ok(ExitCode::SUCCESS)
}

impl Args {
    fn backend_name(&self) -> &'static str {
        match self.backend {
            Backend::Cpu => "cpu",
            Backend::Gpu => "gpu",
            Backend::Auto => "auto",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_take_suffixes_and_name_bad_values() {
        assert_eq!(
            counts("large", &["8K".into(), "128K".into()]).unwrap(),
            vec![8192, 131072]
        );
        let e = counts("bins", &["x".into()]).unwrap_err();
        assert!(e.contains("--bins") && e.contains("`x`"), "{e}");
    }

    #[test]
    fn median_of_even_and_odd() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
    }
}
