//! `sahbvh soak`: rebuilds a moving scene on one kept builder for a given time and watches the
//! trees and the memory.
//!
//! A frame loop rebuilds for hours; this command shows that doing so keeps every tree valid
//! and the process's memory flat. Builds run in phases of `--resize-every` builds that cycle
//! through four triangle counts: the scene's own `n`, `n/2`, `3n/2` (the scene plus a shifted
//! copy of its first half, so the builder must grow past its first size) and `n/3`. The first
//! build of every phase is checked against a fresh builder's tree; every `--validate-every`-th
//! build is validated. The resident memory is sampled after every build. The first cycle is
//! the warm-up (every size has been allocated once); the peak of the second cycle is the
//! post-warm-up level, and the peak of everything after it must stay within `--max-growth`
//! percent of that level. Peaks over whole cycles are compared, not single samples: the
//! allocator returns large blocks to the system as the sizes change, so one sample swings by a
//! few MiB either way, while a leak raises every later cycle's peak. On the GPU the builder's
//! buffer bytes must not grow after the warm-up at all. The run always ends on a full-size
//! build.

use super::args::ConfigArgs;
use super::render::load_scene;
use sahbvh::gpu::GpuBuilder;
use sahbvh::motion::{Animation, MotionKind};
use sahbvh::{BuildConfig, Bvh, TriangleMesh};
use std::process::ExitCode;
use std::time::Instant;

/// Which backend the soak keeps a builder of.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SoakBackend {
    /// The rayon CPU executor (its state between builds: the rayon pool).
    Cpu,
    /// One `GpuBuilder` on any adapter, software ones included (device, kernels and buffers
    /// kept between builds).
    Gpu,
}

/// Arguments of `sahbvh soak`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The scene: an .obj or .obj.gz file, a generator spec (sphere:20000, terrain:65536) or
    /// `default` (the bundled Cornell box, also used when SCENE is absent).
    pub scene: Option<String>,
    /// Which backend builds.
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: SoakBackend,
    /// How long to keep rebuilding, in seconds (the run then ends with one full-size build).
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    /// Stop after this many builds even if time is left (the last one full-size).
    #[arg(long)]
    pub max_builds: Option<u64>,
    /// How the vertices move between builds.
    #[arg(long, value_enum, default_value = "wave")]
    pub motion: MotionKind,
    /// Builds per phase; phases cycle through n, n/2, 3n/2 and n/3 triangles.
    #[arg(long, default_value_t = 200)]
    pub resize_every: u64,
    /// Validate every this many builds (the first build of every phase always is).
    #[arg(long, default_value_t = 25)]
    pub validate_every: u64,
    /// Largest allowed growth of the resident memory from the post-warm-up level to the end,
    /// in percent.
    #[arg(long, default_value_t = 5.0)]
    pub max_growth: f64,
    /// Growth in MiB allowed on top of `--max-growth`: the allocator's own swing, which on a
    /// scene of a few MiB is larger than any percentage of it.
    #[arg(long, default_value_t = 4.0)]
    pub slack_mib: f64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// The build parameters.
    #[command(flatten)]
    pub build: ConfigArgs,
}

/// The triangle count of a phase.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Size {
    /// The scene's own triangles.
    Full,
    /// The first half.
    Half,
    /// The scene plus a shifted copy of its first half.
    Grown,
    /// The first third.
    Third,
}

/// The phase cycle.
const CYCLE: [Size; 4] = [Size::Full, Size::Half, Size::Grown, Size::Third];

/// Frames of the motion's period.
const MOTION_FRAMES: u32 = 240;

/// Invalid trees whose message is printed; later ones are only counted.
const REPORTED_FAILURES: u64 = 5;

/// Resident set size of this process, in bytes, from `/proc/self/status`.
fn rss_bytes() -> Result<u64, String> {
    let status = std::fs::read_to_string("/proc/self/status")
        .map_err(|e| format!("soak reads its memory from /proc/self/status (Linux): {e}"))?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().strip_suffix("kB"))
        .and_then(|v| v.trim().parse::<u64>().ok())
        .map(|kib| kib * 1024)
        .ok_or_else(|| "no VmRSS line in /proc/self/status".into())
}

fn mib(bytes: u64) -> f64 {
    bytes as f64 / (1024.0 * 1024.0)
}

/// The kept builder.
enum Kept {
    /// The CPU backend keeps no builder object; its last tree is held like the GPU's.
    Cpu(Option<Bvh>),
    Gpu(Box<GpuBuilder>),
}

impl Kept {
    fn build(&mut self, mesh: &TriangleMesh, config: &BuildConfig) -> Result<(), sahbvh::Error> {
        match self {
            Kept::Cpu(last) => {
                // Dropped first so that two trees never coexist, as on the GPU.
                *last = None;
                *last = Some(sahbvh_cpu::build(mesh, config)?.0);
            }
            Kept::Gpu(gpu) => {
                gpu.build(mesh, config)?;
            }
        }
        Ok(())
    }

    fn tree(&self) -> Result<Bvh, sahbvh::Error> {
        match self {
            Kept::Cpu(last) => Ok(last.clone().expect("built before read")),
            Kept::Gpu(gpu) => Ok(gpu.read_back()?),
        }
    }

    /// The tree of a builder that has never built before: on the GPU a new builder on the
    /// same device (its own kernels and buffers); on the CPU a new rayon pool of as many
    /// threads, so the kept pool's threads and their scratch memory play no part.
    fn fresh_tree(&self, mesh: &TriangleMesh, config: &BuildConfig) -> Result<Bvh, String> {
        match self {
            Kept::Cpu(_) => {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(rayon::current_num_threads())
                    .build()
                    .map_err(|e| format!("cannot start a rayon pool: {e}"))?;
                pool.install(|| sahbvh_cpu::build(mesh, config))
                    .map(|(bvh, _)| bvh)
                    .map_err(|e| e.to_string())
            }
            Kept::Gpu(gpu) => {
                let ctx = gpu.context();
                let mut fresh = GpuBuilder::from_device(ctx.device().clone(), ctx.queue().clone());
                fresh.build(mesh, config).map_err(|e| e.to_string())?;
                fresh.read_back().map_err(|e| e.to_string())
            }
        }
    }

    fn buffer_bytes(&self) -> Option<u64> {
        match self {
            Kept::Cpu(_) => None,
            Kept::Gpu(gpu) => Some(gpu.buffer_bytes()),
        }
    }

    fn describe(&self) -> String {
        match self {
            Kept::Cpu(_) => format!("cpu (rayon, {} threads)", rayon::current_num_threads()),
            Kept::Gpu(gpu) => format!("gpu: {}", gpu.context().description()),
        }
    }
}

/// Runs `sahbvh soak`.
pub fn run(a: Args) -> Result<ExitCode, Box<dyn std::error::Error>> {
    if !(a.seconds.is_finite() && a.seconds >= 0.0) {
        return Err(format!("--seconds must be a finite number >= 0 (got {})", a.seconds).into());
    }
    if a.resize_every == 0 || a.validate_every == 0 || a.max_builds == Some(0) {
        return Err("--resize-every, --validate-every and --max-builds must be positive".into());
    }
    if !(a.max_growth.is_finite()
        && a.max_growth >= 0.0
        && a.slack_mib.is_finite()
        && a.slack_mib >= 0.0)
    {
        return Err(format!(
            "--max-growth and --slack-mib must be finite and >= 0 (got {} and {})",
            a.max_growth, a.slack_mib
        )
        .into());
    }
    let config = a.build.resolve()?;
    let scene = load_scene(a.scene.as_deref())?;
    let n = scene.triangles.len();
    if n < 3 {
        return Err(format!(
            "soak needs a scene of at least 3 triangles (it builds n/3 of them); {} has {n}",
            scene.name
        )
        .into());
    }
    let mut anim = Animation::new(&scene, a.motion, MOTION_FRAMES);
    let rest = anim.rest_scene();
    rest.mesh().check()?;
    // The grown scene: every vertex twice (the copy shifted by half the scene's width, so the
    // copies overlap only partly) and the first half of the triangles again on the copy.
    let vertex_count = rest.positions.len() as u32;
    let grown_triangles: Vec<[u32; 3]> = rest
        .triangles
        .iter()
        .copied()
        .chain(
            rest.triangles[..n / 2]
                .iter()
                .map(|t| t.map(|i| i + vertex_count)),
        )
        .collect();
    let b = rest.mesh().bounds();
    let shift = 0.5 * (b.max[0] - b.min[0]).max(f32::MIN_POSITIVE);
    let mut grown_positions: Vec<[f32; 3]> = Vec::with_capacity(2 * rest.positions.len());
    drop(rest);

    let mut kept = match a.backend {
        SoakBackend::Cpu => Kept::Cpu(None),
        SoakBackend::Gpu => Kept::Gpu(Box::new(GpuBuilder::new()?)),
    };
    // After the device is up: the driver's own start-up memory is not the builds'.
    let rss_start = rss_bytes()?;
    if !a.json {
        println!(
            "soak     {} ({n} triangles), {:?} motion, {} s on {}, config {}",
            scene.name,
            a.motion,
            a.seconds,
            kept.describe(),
            config.to_config_string()
        );
        println!(
            "         phases of {} builds: n, n/2, 3n/2, n/3 triangles; validation every {} builds",
            a.resize_every, a.validate_every
        );
    }
    drop(scene);

    let start = Instant::now();
    let mut builds: u64 = 0;
    let mut validated: u64 = 0;
    let mut invalid: u64 = 0;
    let mut mismatched: u64 = 0;
    let mut phase_checks: u64 = 0;
    let mut rss_peak = rss_start;
    // Peaks of the first cycle after the warm-up, and of everything after that cycle.
    let mut rss_warm: Option<u64> = None;
    let mut rss_late: Option<u64> = None;
    let mut gpu_start: Option<u64> = None;
    let mut gpu_warm: Option<u64> = None;
    let mut last_progress = start;
    let rss_end = loop {
        let finishing = start.elapsed().as_secs_f64() >= a.seconds
            || a.max_builds.is_some_and(|m| builds + 1 >= m);
        let phase = (builds / a.resize_every) as usize;
        let phase_start = builds.is_multiple_of(a.resize_every);
        let size = if finishing {
            Size::Full
        } else {
            CYCLE[phase % CYCLE.len()]
        };
        let moved = anim.frame(builds as u32 % MOTION_FRAMES);
        let mesh = match size {
            Size::Full => moved.mesh(),
            Size::Half => TriangleMesh::new(&moved.positions, &moved.triangles[..n / 2]),
            Size::Third => TriangleMesh::new(&moved.positions, &moved.triangles[..n / 3]),
            Size::Grown => {
                grown_positions.clear();
                grown_positions.extend_from_slice(&moved.positions);
                grown_positions.extend(moved.positions.iter().map(|p| [p[0] + shift, p[1], p[2]]));
                TriangleMesh::new(&grown_positions, &grown_triangles)
            }
        };
        kept.build(&mesh, &config)?;
        builds += 1;
        let check_fresh = phase_start && !finishing;
        if check_fresh || builds.is_multiple_of(a.validate_every) || finishing {
            let tree = kept.tree()?;
            validated += 1;
            if let Err(e) = tree.validate(&mesh, config.leaf_size) {
                invalid += 1;
                if invalid <= REPORTED_FAILURES {
                    eprintln!(
                        "build {builds} ({size:?}, {} triangles): invalid tree: {e}",
                        mesh.triangle_count()
                    );
                }
            }
            if check_fresh {
                phase_checks += 1;
                let fresh = kept.fresh_tree(&mesh, &config)?;
                if fresh != tree {
                    mismatched += 1;
                    if mismatched <= REPORTED_FAILURES {
                        eprintln!(
                            "build {builds} ({size:?}, {} triangles): the kept builder's tree {} differs from a fresh builder's {}",
                            mesh.triangle_count(),
                            tree.digest(),
                            fresh.digest()
                        );
                    }
                }
            }
        }
        let rss = rss_bytes()?;
        rss_peak = rss_peak.max(rss);
        if gpu_start.is_none() {
            gpu_start = kept.buffer_bytes();
        }
        match phase / CYCLE.len() {
            0 => {}
            1 => {
                rss_warm = Some(rss_warm.unwrap_or(0).max(rss));
                gpu_warm = gpu_warm.or(kept.buffer_bytes());
            }
            _ => rss_late = Some(rss_late.unwrap_or(0).max(rss)),
        }
        if !a.json && last_progress.elapsed().as_secs_f64() >= 10.0 {
            last_progress = Instant::now();
            eprintln!(
                "  {:>6.0} s  {builds} builds  rss {:.1} MiB{}",
                start.elapsed().as_secs_f64(),
                mib(rss),
                kept.buffer_bytes()
                    .map(|b| format!("  gpu buffers {:.1} MiB", mib(b)))
                    .unwrap_or_default()
            );
        }
        if finishing {
            break rss;
        }
    };
    let seconds = start.elapsed().as_secs_f64();
    let gpu_end = kept.buffer_bytes();

    let growth_pct = rss_warm
        .zip(rss_late)
        .map(|(w, l)| 100.0 * (l as f64 - w as f64) / w as f64);
    let rss_ok = rss_warm
        .zip(rss_late)
        .is_none_or(|(w, l)| mib(l) <= mib(w) * (1.0 + a.max_growth / 100.0) + a.slack_mib);
    let gpu_ok = match (gpu_warm, gpu_end) {
        (Some(w), Some(e)) => e <= w,
        _ => true,
    };
    let ok = invalid == 0 && mismatched == 0 && rss_ok && gpu_ok;

    if a.json {
        let mut report = serde_json::json!({
            "scene": anim.rest_scene().name,
            "triangles": n,
            "backend": kept.describe(),
            "motion": a.motion,
            "seconds": seconds,
            "builds": builds,
            "builds_per_s": builds as f64 / seconds,
            "validated": validated,
            "invalid_trees": invalid,
            "phase_checks": phase_checks,
            "mismatched_trees": mismatched,
            "memory_checked": growth_pct.is_some(),
            "rss_start_mib": mib(rss_start),
            "rss_warm_mib": rss_warm.map(mib),
            "rss_late_peak_mib": rss_late.map(mib),
            "rss_end_mib": mib(rss_end),
            "rss_peak_mib": mib(rss_peak),
            "rss_growth_pct": growth_pct,
            "ok": ok,
        });
        if let (Some(s), Some(e)) = (gpu_start, gpu_end) {
            report["gpu_buffer_bytes_start"] = s.into();
            report["gpu_buffer_bytes_warm"] = gpu_warm.into();
            report["gpu_buffer_bytes_end"] = e.into();
        }
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "builds   {builds} in {seconds:.1} s ({:.2} builds/s, checks included)",
            builds as f64 / seconds
        );
        println!(
            "trees    {validated} validated, {invalid} invalid; {phase_checks} phase starts checked against a fresh builder, {mismatched} differ"
        );
        let level = |v: Option<u64>| v.map_or("-".to_string(), |b| format!("{:.1} MiB", mib(b)));
        println!(
            "rss      start {:.1} MiB, end {:.1} MiB, peak {:.1} MiB",
            mib(rss_start),
            mib(rss_end),
            mib(rss_peak)
        );
        println!(
            "         cycle peaks: post-warm-up {}, later {}{}",
            level(rss_warm),
            level(rss_late),
            growth_pct
                .map(|g| format!(
                    " ({g:+.1}%, at most +{}% + {} MiB allowed)",
                    a.max_growth, a.slack_mib
                ))
                .unwrap_or_default()
        );
        if let (Some(s), Some(e)) = (gpu_start, gpu_end) {
            println!(
                "gpu      buffers {s} bytes after the first build, {} after warm-up, {e} at the end",
                gpu_warm.map_or("-".to_string(), |w| w.to_string())
            );
        }
        if growth_pct.is_none() {
            println!(
                "note     memory growth not checked: that takes more than {} builds (three cycles of four phases of --resize-every {})",
                3 * CYCLE.len() as u64 * a.resize_every,
                a.resize_every
            );
        }
        println!("result   {}", if ok { "ok" } else { "FAILED" });
    }
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
