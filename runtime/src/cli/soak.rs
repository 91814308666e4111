//! `sahbvh soak`: rebuilds a moving scene on one kept builder for a given time and watches the
//! trees and the memory.
//!
//! A frame loop rebuilds for hours; this command shows that doing so keeps every tree valid
//! and the process's memory flat. Builds run in phases of `--resize-every` builds that cycle
//! through four triangle counts: the scene's own `n`, `n/2`, `3n/2` (the scene plus a shifted
//! copy of its first half, so the builder must grow past its first size) and `n/3`. The first
//! build of every phase is checked against a fresh builder's tree; every `--validate-every`-th
//! build is validated. The memory is sampled after every build: the resident set size, and
//! where the C allocator reports it (glibc) the heap in use, the bytes of every block the
//! process holds allocated. The first cycle is the warm-up (every size has been allocated
//! once); the peak of the second cycle is the post-warm-up level, and the peak of everything
//! after it must stay within `--max-growth` percent of that level. The check is made on the
//! heap in use where there is one: a leak raises it, while the resident size also counts the
//! freed memory each of glibc's per-thread arenas keeps for reuse, which rises in steps to a
//! plateau as work stealing gives each thread its turn at the largest allocations (a
//! 10-minute dragon soak measured it; see docs/robustness.md). Without heap figures the resident
//! size is checked. Peaks over whole cycles are compared, not single samples, since either
//! figure swings with the phase size. On the GPU the builder's buffer bytes must not grow after
//! the warm-up at all. The run always ends on a full-size build.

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
    /// Largest allowed growth of the memory (the heap in use where the allocator reports it,
    /// else the resident size) from the post-warm-up level to the end, in percent.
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

/// The heap in use: bytes of the blocks this process holds allocated from the C allocator (the
/// Rust allocator's too, which is `malloc`), small and mmapped ones, from glibc's `mallinfo2`.
/// Unlike the resident size it leaves out the freed memory the allocator keeps for reuse.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[allow(unsafe_code)]
fn heap_bytes() -> Option<u64> {
    // SAFETY: `mallinfo2` takes no arguments and returns a plain struct by value; glibc reads
    // its statistics under each arena's lock, so any thread may call it at any time.
    let info = unsafe { libc::mallinfo2() };
    Some((info.uordblks + info.hblkhd) as u64)
}

/// No heap figures outside glibc: the memory check falls back to the resident size.
#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn heap_bytes() -> Option<u64> {
    None
}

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
    /// The CPU backend keeps no builder object; its last tree is held like the GPU's. The pool
    /// builds the reference trees.
    Cpu {
        last: Option<Bvh>,
        reference: rayon::ThreadPool,
    },
    Gpu(Box<GpuBuilder>),
}

impl Kept {
    fn build(&mut self, mesh: &TriangleMesh, config: &BuildConfig) -> Result<(), sahbvh::Error> {
        match self {
            Kept::Cpu { last, .. } => {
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
            Kept::Cpu { last, .. } => Ok(last.clone().expect("built before read")),
            Kept::Gpu(gpu) => Ok(gpu.read_back()?),
        }
    }

    /// The tree of a builder that shares nothing with the kept one: on the GPU a new builder
    /// on the same device (its own kernels and buffers); on the CPU the reference pool, whose
    /// threads (and their scratch memory) are not the kept pool's. One reference pool serves
    /// the whole run: a new pool per check would start new threads every phase, and glibc
    /// gives new threads further malloc arenas (up to eight per core), each keeping its freed
    /// memory, which the soak would then measure as growth.
    fn fresh_tree(&self, mesh: &TriangleMesh, config: &BuildConfig) -> Result<Bvh, String> {
        match self {
            Kept::Cpu { reference, .. } => reference
                .install(|| sahbvh_cpu::build(mesh, config))
                .map(|(bvh, _)| bvh)
                .map_err(|e| e.to_string()),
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
            Kept::Cpu { .. } => None,
            Kept::Gpu(gpu) => Some(gpu.buffer_bytes()),
        }
    }

    /// How often the kept GPU builder compiled a kernel variant and allocated its buffers:
    /// both should stop after the warm-up, or every build pays for them again.
    fn gpu_setups(&self) -> Option<(usize, u64)> {
        match self {
            Kept::Cpu { .. } => None,
            Kept::Gpu(gpu) => Some((gpu.compiled_variants().len(), gpu.buffer_generation())),
        }
    }

    fn describe(&self) -> String {
        match self {
            Kept::Cpu { .. } => {
                format!("cpu (rayon, {} threads)", rayon::current_num_threads())
            }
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
        SoakBackend::Cpu => Kept::Cpu {
            last: None,
            reference: rayon::ThreadPoolBuilder::new()
                .num_threads(rayon::current_num_threads())
                .thread_name(|i| format!("soak-reference-{i}"))
                .build()
                .map_err(|e| format!("cannot start the reference rayon pool: {e}"))?,
        },
        SoakBackend::Gpu => Kept::Gpu(Box::new(GpuBuilder::new()?)),
    };
    // After the device is up: the driver's own start-up memory is not the builds'.
    let rss_start = rss_bytes()?;
    let heap_start = heap_bytes();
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
    // Where the time goes: the kept builder's builds, the fresh builders' trees, and reading
    // back and validating (a slow adapter makes the split worth knowing).
    let (mut build_s, mut fresh_s, mut validate_s) = (0.0f64, 0.0f64, 0.0f64);
    let mut rss_peak = rss_start;
    // Peak per cycle of four phases: cycle 0 is the warm-up, cycle 1 the post-warm-up level.
    let mut rss_cycles: Vec<u64> = Vec::new();
    let mut heap_cycles: Vec<u64> = Vec::new();
    let mut gpu_start: Option<u64> = None;
    let mut gpu_warm: Option<u64> = None;
    let mut last_progress = start;
    let (rss_end, heap_end) = loop {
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
        let t = Instant::now();
        kept.build(&mesh, &config)?;
        build_s += t.elapsed().as_secs_f64();
        builds += 1;
        let check_fresh = phase_start && !finishing;
        if check_fresh || builds.is_multiple_of(a.validate_every) || finishing {
            let t = Instant::now();
            let tree = kept.tree()?;
            validated += 1;
            if let Err(e) = tree.validate(&mesh, config.max_leaf) {
                invalid += 1;
                if invalid <= REPORTED_FAILURES {
                    eprintln!(
                        "build {builds} ({size:?}, {} triangles): invalid tree: {e}",
                        mesh.triangle_count()
                    );
                }
            }
            validate_s += t.elapsed().as_secs_f64();
            if check_fresh {
                phase_checks += 1;
                let t = Instant::now();
                let fresh = kept.fresh_tree(&mesh, &config)?;
                fresh_s += t.elapsed().as_secs_f64();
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
        let heap = heap_bytes();
        rss_peak = rss_peak.max(rss);
        if gpu_start.is_none() {
            gpu_start = kept.buffer_bytes();
        }
        let cycle = phase / CYCLE.len();
        if rss_cycles.len() <= cycle {
            rss_cycles.resize(cycle + 1, 0);
            heap_cycles.resize(cycle + 1, 0);
        }
        rss_cycles[cycle] = rss_cycles[cycle].max(rss);
        heap_cycles[cycle] = heap_cycles[cycle].max(heap.unwrap_or(0));
        if cycle == 1 {
            gpu_warm = gpu_warm.or(kept.buffer_bytes());
        }
        if !a.json && last_progress.elapsed().as_secs_f64() >= 10.0 {
            last_progress = Instant::now();
            eprintln!(
                "  {:>6.0} s  {builds} builds  rss {:.1} MiB{}{}",
                start.elapsed().as_secs_f64(),
                mib(rss),
                heap.map(|h| format!("  heap {:.1} MiB", mib(h)))
                    .unwrap_or_default(),
                kept.buffer_bytes()
                    .map(|b| format!("  gpu buffers {:.1} MiB", mib(b)))
                    .unwrap_or_default()
            );
        }
        if finishing {
            break (rss, heap);
        }
    };
    let seconds = start.elapsed().as_secs_f64();
    let gpu_end = kept.buffer_bytes();

    // The post-warm-up level and the peak after it, of either figure; judged only with at
    // least three cycles begun (warm-up, level, later).
    let levels = |cycles: &[u64]| {
        (cycles.len() >= 3).then(|| (cycles[1], cycles[2..].iter().copied().max().unwrap_or(0)))
    };
    let growth = |(w, l): (u64, u64)| 100.0 * (l as f64 - w as f64) / w as f64;
    let rss_levels = levels(&rss_cycles);
    let heap_levels = heap_start.and(levels(&heap_cycles));
    let measure = if heap_start.is_some() { "heap" } else { "rss" };
    let checked = if heap_start.is_some() {
        heap_levels
    } else {
        rss_levels
    };
    let memory_ok =
        checked.is_none_or(|(w, l)| mib(l) <= mib(w) * (1.0 + a.max_growth / 100.0) + a.slack_mib);
    let gpu_ok = match (gpu_warm, gpu_end) {
        (Some(w), Some(e)) => e <= w,
        _ => true,
    };
    let ok = invalid == 0 && mismatched == 0 && memory_ok && gpu_ok;
    let cycles_mib = |cycles: &[u64]| cycles.iter().map(|&b| mib(b)).collect::<Vec<f64>>();

    if a.json {
        let mut report = serde_json::json!({
            "scene": anim.rest_scene().name,
            "triangles": n,
            "backend": kept.describe(),
            "motion": a.motion,
            "seconds": seconds,
            "builds": builds,
            "builds_per_s": builds as f64 / seconds,
            "build_seconds": build_s,
            "fresh_check_seconds": fresh_s,
            "validate_seconds": validate_s,
            "validated": validated,
            "invalid_trees": invalid,
            "phase_checks": phase_checks,
            "mismatched_trees": mismatched,
            "memory_checked": checked.is_some(),
            "memory_measure": measure,
            "rss_start_mib": mib(rss_start),
            "rss_warm_mib": rss_levels.map(|(w, _)| mib(w)),
            "rss_late_peak_mib": rss_levels.map(|(_, l)| mib(l)),
            "rss_end_mib": mib(rss_end),
            "rss_peak_mib": mib(rss_peak),
            "rss_growth_pct": rss_levels.map(growth),
            "rss_cycle_peaks_mib": cycles_mib(&rss_cycles),
            "ok": ok,
        });
        if let (Some(s), Some(e)) = (heap_start, heap_end) {
            report["heap_start_mib"] = mib(s).into();
            report["heap_warm_mib"] = heap_levels.map(|(w, _)| mib(w)).into();
            report["heap_late_peak_mib"] = heap_levels.map(|(_, l)| mib(l)).into();
            report["heap_end_mib"] = mib(e).into();
            report["heap_growth_pct"] = heap_levels.map(growth).into();
            report["heap_cycle_peaks_mib"] = cycles_mib(&heap_cycles).into();
        }
        if let (Some(s), Some(e)) = (gpu_start, gpu_end) {
            report["gpu_buffer_bytes_start"] = s.into();
            report["gpu_buffer_bytes_warm"] = gpu_warm.into();
            report["gpu_buffer_bytes_end"] = e.into();
        }
        if let Some((compiled, allocations)) = kept.gpu_setups() {
            report["gpu_kernels_compiled"] = compiled.into();
            report["gpu_buffer_allocations"] = allocations.into();
        }
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "builds   {builds} in {seconds:.1} s ({:.2} builds/s, checks included): {build_s:.1} s building, {fresh_s:.1} s fresh-builder checks, {validate_s:.1} s reading back and validating",
            builds as f64 / seconds
        );
        println!(
            "trees    {validated} validated, {invalid} invalid; {phase_checks} phase starts checked against a fresh builder, {mismatched} differ"
        );
        let levels_line = |name: &str,
                           start: u64,
                           end: u64,
                           levels: Option<(u64, u64)>,
                           judged: bool| {
            println!(
                "{name:<8} start {:.1} MiB, end {:.1} MiB; cycle peaks: post-warm-up {}, later {}{}",
                mib(start),
                mib(end),
                levels.map_or("-".to_string(), |(w, _)| format!("{:.1} MiB", mib(w))),
                levels.map_or("-".to_string(), |(_, l)| format!("{:.1} MiB", mib(l))),
                match (levels, judged) {
                    (Some(l), true) => format!(
                        " ({:+.1}%, at most +{}% + {} MiB allowed)",
                        growth(l),
                        a.max_growth,
                        a.slack_mib
                    ),
                    (Some(l), false) => format!(" ({:+.1}%, not judged)", growth(l)),
                    (None, _) => String::new(),
                }
            );
        };
        levels_line("rss", rss_start, rss_end, rss_levels, measure == "rss");
        println!("         peak {:.1} MiB", mib(rss_peak));
        if let (Some(s), Some(e)) = (heap_start, heap_end) {
            levels_line("heap", s, e, heap_levels, true);
        }
        if let (Some(s), Some(e)) = (gpu_start, gpu_end) {
            println!(
                "gpu      buffers {s} bytes after the first build, {} after warm-up, {e} at the end",
                gpu_warm.map_or("-".to_string(), |w| w.to_string())
            );
        }
        if let Some((compiled, allocations)) = kept.gpu_setups() {
            println!(
                "         the kept builder compiled {compiled} kernel variants and allocated its buffers {allocations} times"
            );
        }
        if checked.is_none() {
            println!(
                "note     memory growth not checked: that takes more than {} builds (three cycles of four phases of --resize-every {})",
                2 * CYCLE.len() as u64 * a.resize_every,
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
