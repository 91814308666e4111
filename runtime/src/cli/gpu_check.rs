//! `sahbvh gpu-check`: the real-GPU check in one process. It compares GPU and CPU trees on
//! every scene and on the numerical extremes, times cold and warm GPU builds (counters, upload,
//! per-stage timestamps, indirect-call validation off and on), runs a GPU frame loop and
//! measures GPU tracing, within a cap on the whole run. After every row it rewrites
//! `OUT/gpu-check.json` and `OUT/gpu-check.md`, so a run cut off at any point leaves a readable
//! report. Exits non-zero when a GPU tree differs from the CPU's or a part failed.
//!
//! The packaged `run.sh` (`benches/gpu-package/run.sh`) calls it on a machine with nothing
//! installed; see `docs/gpu-check.md`.

mod report;

use report::{
    max, median, min, AdapterReport, BuildRow, DiffRow, FrameRow, Report, StageRow, TraceRow,
    ValidationRow,
};
use sahbvh::gpu::{GpuBuilder, GpuContext, GpuOptions, Planning, TimingSource};
use sahbvh::motion::{Animation, MotionKind};
use sahbvh::render::{Camera, CameraOverrides, Lighting, SceneTracer, SceneView};
use sahbvh::trace::{Hit, Ray, RayTracer, TraceBvh};
use sahbvh::{Backend, BuildConfig, Bvh, Scene, TriangleMesh};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// Arguments of `sahbvh gpu-check`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Folder for gpu-check.md and gpu-check.json (created).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Folder searched (recursively) for .obj / .obj.gz scenes.
    #[arg(long, default_value = "../shared/scenes")]
    pub scenes_dir: PathBuf,
    /// Scenes to run, by folder name or file stem (`cornell-box,bunny`, `sponza` matches
    /// `sponza-dabrovic`); every scene found when absent.
    #[arg(long, value_delimiter = ',')]
    pub scenes: Vec<String>,
    /// Build configurations compared and timed (presets or `--config` strings; `;` between
    /// them, as `--config` strings contain commas).
    #[arg(long, value_delimiter = ';', default_value = "default;paper")]
    pub configs: Vec<String>,
    /// Planning modes compared and timed.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "host,gpu")]
    pub planning: Vec<Planning>,
    /// Warm builds timed per scene, config and planning mode.
    #[arg(long, default_value_t = 10)]
    pub warm: u32,
    /// Scenes of the frame loop (they must also be among the scenes found).
    #[arg(long, value_delimiter = ',', default_value = "sponza,dragon")]
    pub frame_scenes: Vec<String>,
    /// Frames of the frame loop, after one untimed warm-up frame.
    #[arg(long, default_value_t = 30)]
    pub frames: u32,
    /// Scenes of the tracing measurement.
    #[arg(long, value_delimiter = ',', default_value = "conference")]
    pub trace_scenes: Vec<String>,
    /// Image size of the frame loop and the tracing measurement, `WIDTHxHEIGHT`.
    #[arg(long, default_value = "1920x1080", value_parser = parse_size)]
    pub size: (u32, u32),
    /// Timed batches per ray set in the tracing measurement.
    #[arg(long, default_value_t = 5)]
    pub trace_batches: u32,
    /// Skip the numerical-extremes table.
    #[arg(long)]
    pub no_extremes: bool,
    /// Seconds the whole run may take; parts that would start later are skipped with a
    /// message.
    #[arg(long, default_value_t = 300.0)]
    pub limit_s: f64,
    /// `key=value` facts about the machine to record in the report (run.sh passes the Vulkan
    /// loader and ICD it found); repeatable.
    #[arg(long = "env")]
    pub environment: Vec<String>,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once('x')
        .ok_or_else(|| format!("`{s}`: expected WIDTHxHEIGHT, e.g. 1920x1080"))?;
    let parse = |v: &str| {
        v.parse::<u32>()
            .ok()
            .filter(|n| (1..=16_384).contains(n))
            .ok_or_else(|| format!("`{s}`: `{v}` is not a size in 1..=16384"))
    };
    Ok((parse(w)?, parse(h)?))
}

/// The state of a run: the clock, the figures, where they go.
struct Run {
    start: Instant,
    limit_s: f64,
    out: PathBuf,
    report: Report,
    /// Scenes loaded so far, by name.
    loaded: HashMap<String, Scene>,
}

impl Run {
    fn left_s(&self) -> f64 {
        self.limit_s - self.start.elapsed().as_secs_f64()
    }

    /// True (and a message recorded) when the cap is reached before `what`.
    fn out_of_time(&mut self, what: &str) -> bool {
        if self.left_s() > 0.0 {
            return false;
        }
        let msg = format!(
            "{what}: not run, the run's limit of {:.0} s (--limit-s) was reached",
            self.limit_s
        );
        println!("skipped: {msg}");
        self.report.skipped.push(msg);
        self.save();
        true
    }

    fn error(&mut self, msg: String) {
        println!("error: {msg}");
        self.report.errors.push(msg);
        self.save();
    }

    fn save(&mut self) {
        self.report.elapsed_s = self.start.elapsed().as_secs_f64();
        if let Err(e) = self.report.write(&self.out) {
            eprintln!(
                "error: cannot write the report into {}: {e}",
                self.out.display()
            );
        }
    }

    fn scene(&mut self, s: &SceneFile) -> Result<&Scene, String> {
        if !self.loaded.contains_key(&s.name) {
            let scene = Scene::load(&s.path.to_string_lossy()).map_err(|e| e.to_string())?;
            self.loaded.insert(s.name.clone(), scene);
        }
        Ok(&self.loaded[&s.name])
    }
}

/// A scene file and the name it is reported under (its folder's name).
#[derive(Clone, Debug)]
struct SceneFile {
    name: String,
    path: PathBuf,
    bytes: u64,
}

/// Every .obj / .obj.gz under `dir`, smallest first (a broken backend shows up on the quick
/// scenes).
fn find_scenes(dir: &Path) -> Result<Vec<SceneFile>, String> {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let entries =
            std::fs::read_dir(&d).map_err(|e| format!("cannot read {}: {e}", d.display()))?;
        for e in entries.flatten() {
            let path = e.path();
            let meta = std::fs::metadata(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            let file = path
                .file_name()
                .map_or(String::new(), |f| f.to_string_lossy().into_owned());
            if meta.is_dir() {
                stack.push(path);
            } else if file.ends_with(".obj") || file.ends_with(".obj.gz") {
                let name = if path.parent() == Some(dir) {
                    file.trim_end_matches(".gz")
                        .trim_end_matches(".obj")
                        .to_string()
                } else {
                    path.parent()
                        .and_then(|p| p.file_name())
                        .map_or(file.clone(), |f| f.to_string_lossy().into_owned())
                };
                found.push(SceneFile {
                    name,
                    path,
                    bytes: meta.len(),
                });
            }
        }
    }
    found.sort_by(|a, b| a.bytes.cmp(&b.bytes).then(a.name.cmp(&b.name)));
    Ok(found)
}

/// Whether `wanted` (a name from the command line) names `s`.
fn matches(s: &SceneFile, wanted: &str) -> bool {
    let stem = s
        .path
        .file_name()
        .map_or(String::new(), |f| f.to_string_lossy().into_owned());
    let stem = stem.trim_end_matches(".gz").trim_end_matches(".obj");
    s.name == wanted || stem == wanted || s.name.starts_with(&format!("{wanted}-"))
}

/// Runs `sahbvh gpu-check`.
pub fn run(a: Args) -> Result<ExitCode, Box<dyn std::error::Error>> {
    if a.limit_s.is_nan() || a.limit_s <= 0.0 {
        return Err(format!("--limit-s must be positive (got {})", a.limit_s).into());
    }
    if a.warm == 0 || a.frames == 0 || a.trace_batches == 0 {
        return Err("--warm, --frames and --trace-batches must be at least 1".into());
    }
    let start = Instant::now();
    let mut configs = Vec::new();
    for c in &a.configs {
        configs.push((
            c.clone(),
            BuildConfig::parse(c).map_err(|e| format!("--configs `{c}`: {e}"))?,
        ));
    }
    let mut environment = BTreeMap::new();
    for kv in &a.environment {
        let (k, v) = kv
            .split_once('=')
            .ok_or_else(|| format!("--env `{kv}`: expected key=value"))?;
        environment.insert(k.to_string(), v.to_string());
    }
    std::fs::create_dir_all(&a.out)
        .map_err(|e| format!("cannot create {}: {e}", a.out.display()))?;
    let all = find_scenes(&a.scenes_dir)
        .map_err(|e| format!("--scenes-dir {}: {e}", a.scenes_dir.display()))?;
    for w in a
        .scenes
        .iter()
        .chain(&a.frame_scenes)
        .chain(&a.trace_scenes)
    {
        if !all.iter().any(|s| matches(s, w)) {
            let names: Vec<&str> = all.iter().map(|s| s.name.as_str()).collect();
            return Err(format!(
                "no scene `{w}` under {} (found: {})",
                a.scenes_dir.display(),
                names.join(", ")
            )
            .into());
        }
    }
    let scenes: Vec<SceneFile> = all
        .iter()
        .filter(|s| a.scenes.is_empty() || a.scenes.iter().any(|w| matches(s, w)))
        .cloned()
        .collect();
    if scenes.is_empty() {
        return Err(format!("no .obj / .obj.gz scenes under {}", a.scenes_dir.display()).into());
    }

    let ctx = match GpuContext::new() {
        Ok(ctx) => ctx,
        Err(e) => {
            // The report still says what happened: a machine without a usable driver is a
            // result too.
            let none = AdapterReport {
                name: "no GPU adapter".into(),
                ..AdapterReport::default()
            };
            let mut report = Report::new(none, environment, a.limit_s);
            report.errors.push(format!("no GPU: {e}"));
            report.write(&a.out)?;
            return Err(e.into());
        }
    };
    let info = ctx.adapter_info().clone();
    let adapter = AdapterReport {
        name: info.name.clone(),
        backend: format!("{:?}", info.backend),
        driver: info.driver.clone(),
        driver_info: info.driver_info.clone(),
        device_type: format!("{:?}", info.device_type),
        vendor: info.vendor,
        device: info.device,
        timestamps: ctx.has_timestamps(),
    };
    println!("adapter: {} [{:?}]", ctx.description(), info.device_type);
    if info.device_type == sahbvh::gpu::wgpu::DeviceType::Cpu {
        println!("note: a software adapter; its times say nothing about GPU speed");
    }
    let names: Vec<&str> = scenes.iter().map(|s| s.name.as_str()).collect();
    println!(
        "scenes: {}; configs: {}; cap {:.0} s; report in {}",
        names.join(", "),
        a.configs.join(" / "),
        a.limit_s,
        a.out.display()
    );
    // Read while the device is open: dropping the last one unloads the library.
    if let Some(lib) = loaded_vulkan_loader() {
        println!("vulkan loader in use: {lib}");
        environment.insert("loader_in_use".into(), lib);
    }
    drop(ctx);
    let mut run = Run {
        start,
        limit_s: a.limit_s,
        out: a.out.clone(),
        report: Report::new(adapter, environment, a.limit_s),
        loaded: HashMap::new(),
    };
    run.save();

    diff_part(&mut run, &scenes, &configs, &a.planning);
    if a.no_extremes {
        run.report
            .skipped
            .push("1b. numerical extremes: --no-extremes".into());
    } else {
        extremes_part(&mut run, &configs);
    }
    build_part(&mut run, &scenes, &configs, &a.planning, a.warm);
    stage_part(&mut run, &scenes, &configs, a.warm);
    validation_part(&mut run, &scenes, &configs, a.warm);
    let pick = |wanted: &[String]| -> Vec<SceneFile> {
        all.iter()
            .filter(|s| wanted.iter().any(|w| matches(s, w)))
            .cloned()
            .collect()
    };
    frame_part(
        &mut run,
        &pick(&a.frame_scenes),
        &configs[0],
        a.size,
        a.frames,
    );
    trace_part(
        &mut run,
        &pick(&a.trace_scenes),
        &configs[0],
        a.size,
        a.trace_batches,
    );

    run.report.finished = true;
    run.save();
    println!(
        "done in {:.1} s: {}; {} skipped, {} errors; report in {}",
        start.elapsed().as_secs_f64(),
        if run.report.all_identical {
            "every GPU tree identical to the CPU's"
        } else {
            "SOME GPU TREES DIFFER FROM THE CPU'S"
        },
        run.report.skipped.len(),
        run.report.errors.len(),
        a.out.display()
    );
    Ok(
        if run.report.all_identical && run.report.errors.is_empty() {
            ExitCode::SUCCESS
        } else {
            ExitCode::FAILURE
        },
    )
}

/// The Vulkan loader this process has mapped (Linux), so the report says which one ran.
fn loaded_vulkan_loader() -> Option<String> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .find(|p| {
            Path::new(p)
                .file_name()
                .is_some_and(|f| f.to_string_lossy().starts_with("libvulkan.so"))
        })
        .map(str::to_string)
}

/// A builder on a device of its own, with `planning`, timestamps and wgpu's indirect-call
/// validation as given.
fn builder_with(
    planning: Planning,
    timestamps: bool,
    indirect_validation: bool,
) -> Result<GpuBuilder, String> {
    GpuBuilder::with_options(GpuOptions {
        timestamps,
        indirect_validation,
        planning,
    })
    .map_err(|e| e.to_string())
}

/// A builder for timed builds: no timestamps, no indirect-call validation.
fn builder(planning: Planning) -> Result<GpuBuilder, String> {
    builder_with(planning, false, false)
}

fn planning_name(p: Planning) -> &'static str {
    match p {
        Planning::Host => "host",
        Planning::Gpu => "gpu",
    }
}

/// Compares the GPU tree of `mesh` with `cpu`, the CPU's tree of it.
fn compare(
    name: &str,
    mesh: &TriangleMesh,
    config: &(String, BuildConfig),
    cpu: &Bvh,
    gpu: &mut GpuBuilder,
) -> Result<DiffRow, String> {
    gpu.build(mesh, &config.1).map_err(|e| e.to_string())?;
    let tree = gpu.read_back().map_err(|e| e.to_string())?;
    let identical = *cpu == tree;
    Ok(DiffRow {
        scene: name.to_string(),
        triangles: mesh.triangle_count(),
        config: config.0.clone(),
        planning: planning_name(gpu.planning()).into(),
        identical,
        nodes: tree.nodes.len(),
        cpu_digest: cpu.digest(),
        gpu_digest: tree.digest(),
        first_difference: (!identical).then(|| first_difference(cpu, &tree)),
    })
}

/// The CPU backend's tree of `mesh`.
fn cpu_tree(mesh: &TriangleMesh, config: &BuildConfig) -> Result<Bvh, String> {
    Ok(sahbvh::backend::build_cpu(mesh, config)
        .map_err(|e| e.to_string())?
        .bvh)
}

/// Where two trees of one scene first differ: the node, its path and both versions.
fn first_difference(cpu: &Bvh, gpu: &Bvh) -> String {
    use super::diff::describe;
    let nodes = cpu.nodes.len().max(gpu.nodes.len());
    if let Some(i) = (0..nodes).find(|&i| cpu.nodes.get(i) != gpu.nodes.get(i)) {
        let tree = if i < cpu.nodes.len() { cpu } else { gpu };
        let path = tree.path_to(i as u32);
        return format!(
            "node {i} (path {}): cpu {}; gpu {}",
            if path.is_empty() { "root" } else { &path },
            describe(cpu.nodes.get(i)),
            describe(gpu.nodes.get(i))
        );
    }
    let i = (0..cpu.prim_indices.len().max(gpu.prim_indices.len()))
        .find(|&i| cpu.prim_indices.get(i) != gpu.prim_indices.get(i))
        .unwrap_or(0);
    format!(
        "nodes equal; prim_indices[{i}]: cpu {:?}, gpu {:?}",
        cpu.prim_indices.get(i),
        gpu.prim_indices.get(i)
    )
}

fn record_diff(run: &mut Run, row: DiffRow, extremes: bool) {
    println!(
        "diff {} [{}, {} planning]: {}",
        row.scene,
        row.config,
        row.planning,
        if row.identical {
            format!("identical, {} nodes, digest {}", row.nodes, row.gpu_digest)
        } else {
            format!(
                "DIFFERENT: {}",
                row.first_difference.as_deref().unwrap_or("")
            )
        }
    );
    run.report.all_identical &= row.identical;
    if extremes {
        run.report.extremes.push(row);
    } else {
        run.report.diff.push(row);
    }
    run.save();
}

/// Part 1: the GPU tree against the CPU tree on every scene, config and planning mode (the
/// CPU tree built once per scene and config).
fn diff_part(
    run: &mut Run,
    scenes: &[SceneFile],
    configs: &[(String, BuildConfig)],
    planning: &[Planning],
) {
    let mut builders = Vec::new();
    for &p in planning {
        match builder(p) {
            Ok(b) => builders.push(b),
            Err(e) => return run.error(format!("1. diff, {} planning: {e}", planning_name(p))),
        }
    }
    for config in configs {
        for s in scenes {
            let what = format!("1. diff {} [{}] and the rest of part 1", s.name, config.0);
            if run.out_of_time(&what) {
                return;
            }
            let scene = match run.scene(s) {
                Ok(scene) => scene.clone(),
                Err(e) => {
                    run.error(format!("1. diff {}: {e}", s.name));
                    continue;
                }
            };
            let mesh = scene.mesh();
            let cpu = match cpu_tree(&mesh, &config.1) {
                Ok(t) => t,
                Err(e) => {
                    run.error(format!("1. diff {} [{}], CPU build: {e}", s.name, config.0));
                    continue;
                }
            };
            for gpu in &mut builders {
                match compare(&s.name, &mesh, config, &cpu, gpu) {
                    Ok(row) => record_diff(run, row, false),
                    Err(e) => run.error(format!(
                        "1. diff {} [{}, {} planning]: {e}",
                        s.name,
                        config.0,
                        planning_name(gpu.planning())
                    )),
                }
            }
        }
    }
}

/// A generated scene: name, vertex positions, triangles.
type Extreme = (&'static str, Vec<[f32; 3]>, Vec<[u32; 3]>);

/// The numerical extremes of part 1b: a random soup scaled to subnormal, tiny, huge and
/// nearly-overflowing coordinates, moved far from the origin, and one triangle repeated.
fn extreme_scenes() -> Vec<Extreme> {
    let soup = sahbvh::procedural::soup(10_000, 1);
    let scaled = |s: f64, offset: f64| -> Vec<[f32; 3]> {
        soup.positions
            .iter()
            .map(|p| p.map(|c| (c as f64 * s + offset) as f32))
            .collect()
    };
    vec![
        // Every coordinate below f32::MIN_POSITIVE: a driver that flushes subnormals to zero
        // sees a point.
        (
            "soup_subnormal_1e-39",
            scaled(1e-39, 0.0),
            soup.triangles.clone(),
        ),
        (
            "soup_tiny_1e-30",
            scaled(1e-30, 0.0),
            soup.triangles.clone(),
        ),
        ("soup_huge_1e30", scaled(1e30, 0.0), soup.triangles.clone()),
        (
            "soup_max_div_4",
            scaled(f32::MAX as f64 / 4.0, 0.0),
            soup.triangles.clone(),
        ),
        ("soup_far_1e6", scaled(1.0, 1e6), soup.triangles.clone()),
        (
            "copies_10k",
            vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            vec![[0, 1, 2]; 10_000],
        ),
    ]
}

/// Part 1b: the numerical extremes, host planning, every config.
fn extremes_part(run: &mut Run, configs: &[(String, BuildConfig)]) {
    if run.out_of_time("1b. numerical extremes") {
        return;
    }
    let mut gpu = match builder(Planning::Host) {
        Ok(b) => b,
        Err(e) => return run.error(format!("1b. numerical extremes: {e}")),
    };
    for (name, positions, triangles) in extreme_scenes() {
        let mesh = TriangleMesh::new(&positions, &triangles);
        for config in configs {
            if run.out_of_time(&format!("1b. extremes {name} [{}] and the rest", config.0)) {
                return;
            }
            let row = cpu_tree(&mesh, &config.1)
                .and_then(|cpu| compare(name, &mesh, config, &cpu, &mut gpu));
            match row {
                Ok(row) => record_diff(run, row, true),
                Err(e) => run.error(format!("1b. extremes {name} [{}]: {e}", config.0)),
            }
        }
    }
}

/// Part 2: per scene, config and planning mode, a fresh builder's cold build and `warm` more.
fn build_part(
    run: &mut Run,
    scenes: &[SceneFile],
    configs: &[(String, BuildConfig)],
    planning: &[Planning],
    warm: u32,
) {
    for s in scenes {
        for config in configs {
            for &p in planning {
                let what = format!(
                    "2. builds {} [{}, {} planning] and the rest of part 2",
                    s.name,
                    config.0,
                    planning_name(p)
                );
                if run.out_of_time(&what) {
                    return;
                }
                let limit = run.start + std::time::Duration::from_secs_f64(run.limit_s);
                let row = run
                    .scene(s)
                    .and_then(|scene| time_builds(&s.name, &scene.mesh(), config, p, warm, limit));
                match row {
                    Ok(row) => {
                        println!(
                            "build {} [{}, {} planning]: cold {:.2} ms + {:.1} ms compiling {} kernels; warm median {:.3} ms, min {:.3} ms ({} builds); {} levels, {} dispatches, {} submits, {} host waits",
                            row.scene, row.config, row.planning, row.cold_ms, row.compile_ms,
                            row.kernels_compiled, row.warm_median_ms, row.warm_min_ms,
                            row.warm_builds, row.levels, row.dispatches, row.submits, row.host_waits
                        );
                        run.report.builds.push(row);
                        run.save();
                    }
                    Err(e) => run.error(format!(
                        "2. builds {} [{}, {} planning]: {e}",
                        s.name,
                        config.0,
                        planning_name(p)
                    )),
                }
            }
        }
    }
}

/// A fresh builder's first build and up to `warm` more (fewer when `limit` comes first).
fn time_builds(
    name: &str,
    mesh: &TriangleMesh,
    config: &(String, BuildConfig),
    planning: Planning,
    warm: u32,
    limit: Instant,
) -> Result<BuildRow, String> {
    let t = Instant::now();
    let mut gpu = builder(planning)?;
    let device_ms = t.elapsed().as_secs_f64() * 1e3;
    let cold = gpu.build(mesh, &config.1).map_err(|e| e.to_string())?;
    let compiled = gpu.compiled_variants();
    let compile_ms: f64 = compiled.iter().map(|(_, ms)| ms).sum();
    let kernels_compiled = compiled.len();
    let (mut ms, mut upload) = (Vec::new(), Vec::new());
    let mut last = cold.clone();
    for _ in 0..warm {
        if Instant::now() >= limit && !ms.is_empty() {
            break;
        }
        let b = gpu.build(mesh, &config.1).map_err(|e| e.to_string())?;
        ms.push(b.build_ms);
        upload.push(b.upload_ms);
        last = b;
    }
    let warm_median_ms = median(&ms);
    let counters = last.counters;
    Ok(BuildRow {
        scene: name.to_string(),
        triangles: mesh.triangle_count(),
        config: config.0.clone(),
        planning: planning_name(planning).into(),
        device_ms,
        kernels_compiled,
        compile_ms,
        cold_ms: cold.build_ms,
        warm_builds: ms.len(),
        warm_median_ms,
        warm_min_ms: min(&ms),
        upload_median_ms: median(&upload),
        mtris_per_s: mesh.triangle_count() as f64 / warm_median_ms / 1e3,
        levels: counters.levels,
        dispatches: counters.dispatches,
        submits: counters.submits,
        host_waits: counters.host_waits,
    })
}

/// Part 2b: per scene and config, host planning, up to 3 warm builds with timestamps on.
fn stage_part(run: &mut Run, scenes: &[SceneFile], configs: &[(String, BuildConfig)], warm: u32) {
    let builds_wanted = warm.min(3);
    let mut gpu = match builder_with(Planning::Host, true, false) {
        Ok(b) => b,
        Err(e) => return run.error(format!("2b. stage timestamps: {e}")),
    };
    for s in scenes {
        for config in configs {
            if run.out_of_time(&format!(
                "2b. stages {} [{}] and the rest",
                s.name, config.0
            )) {
                return;
            }
            let row = run.scene(s).and_then(|scene| {
                let mesh = scene.mesh();
                // The first build compiles kernels and allocates; not one of the measured.
                gpu.build(&mesh, &config.1).map_err(|e| e.to_string())?;
                let mut builds = Vec::new();
                for _ in 0..builds_wanted {
                    builds.push(gpu.build(&mesh, &config.1).map_err(|e| e.to_string())?);
                }
                builds.sort_by(|a, b| a.build_ms.total_cmp(&b.build_ms));
                let b = &builds[builds.len() / 2];
                Ok(StageRow {
                    scene: s.name.clone(),
                    config: config.0.clone(),
                    planning: "host".into(),
                    builds: builds.len(),
                    source: match b.timings.source {
                        TimingSource::GpuTimestamps => "gpu_timestamps",
                        TimingSource::HostWall => "host_wall",
                    }
                    .into(),
                    stage_ms: b
                        .timings
                        .gpu_ms
                        .iter()
                        .map(|(st, ms)| (st.name().to_string(), *ms))
                        .collect(),
                    gpu_total_ms: b.timings.gpu_total_ms(),
                    wall_ms: b.build_ms,
                })
            });
            match row {
                Ok(row) => {
                    println!(
                        "stages {} [{}]: GPU total {:.3} ms ({}), wall {:.3} ms",
                        row.scene, row.config, row.gpu_total_ms, row.source, row.wall_ms
                    );
                    run.report.stages.push(row);
                    run.save();
                }
                Err(e) => run.error(format!("2b. stages {} [{}]: {e}", s.name, config.0)),
            }
        }
    }
}

/// Part 3: per scene, warm GPU-planned builds (the ones with indirect dispatches) with wgpu's
/// indirect-call validation off and on, first config; one builder per setting, alternating
/// build by build so that both see the same machine.
fn validation_part(
    run: &mut Run,
    scenes: &[SceneFile],
    configs: &[(String, BuildConfig)],
    warm: u32,
) {
    let config = &configs[0];
    let mut pair = Vec::new();
    for on in [false, true] {
        match builder_with(Planning::Gpu, false, on) {
            Ok(b) => pair.push(b),
            Err(e) => return run.error(format!("3. indirect validation {on}: {e}")),
        }
    }
    for s in scenes {
        if run.out_of_time(&format!("3. indirect validation {} and the rest", s.name)) {
            return;
        }
        let limit = run.start + std::time::Duration::from_secs_f64(run.limit_s);
        let row = run.scene(s).and_then(|scene| {
            let mesh = scene.mesh();
            let mut ms = [Vec::new(), Vec::new()];
            for (k, gpu) in pair.iter_mut().enumerate() {
                // Compiles and allocates; not measured.
                gpu.build(&mesh, &config.1).map_err(|e| e.to_string())?;
                ms[k].clear();
            }
            for _ in 0..warm {
                if Instant::now() >= limit && !ms[1].is_empty() {
                    break;
                }
                for (k, gpu) in pair.iter_mut().enumerate() {
                    ms[k].push(
                        gpu.build(&mesh, &config.1)
                            .map_err(|e| e.to_string())?
                            .build_ms,
                    );
                }
            }
            let (off, on) = (median(&ms[0]), median(&ms[1]));
            Ok(ValidationRow {
                scene: s.name.clone(),
                config: config.0.clone(),
                planning: "gpu".into(),
                builds: ms[0].len(),
                off_median_ms: off,
                on_median_ms: on,
                ratio: on / off,
            })
        });
        match row {
            Ok(row) => {
                println!(
                    "indirect validation {} [{}]: off {:.3} ms, on {:.3} ms ({:.3}x)",
                    row.scene, row.config, row.off_median_ms, row.on_median_ms, row.ratio
                );
                run.report.indirect_validation.push(row);
                run.save();
            }
            Err(e) => run.error(format!("3. indirect validation {}: {e}", s.name)),
        }
    }
}

/// Shadow rays from the hits of `rays` towards `light` (skip rays for misses); how many are real.
fn shadow_rays(rays: &[Ray], hits: &[Hit], light: [f32; 3], out: &mut Vec<Ray>) -> usize {
    out.clear();
    let mut n = 0;
    for (r, h) in rays.iter().zip(hits) {
        if !h.is_hit() {
            out.push(Ray::SKIP);
            continue;
        }
        let p: [f32; 3] = std::array::from_fn(|a| r.origin[a] + r.dir[a] * h.t);
        let to: [f32; 3] = std::array::from_fn(|a| light[a] - p[a]);
        // The segment to the light, trimmed at both ends so that neither the surface hit nor
        // geometry at the light counts.
        out.push(Ray {
            origin: p,
            tmin: 1e-3,
            dir: to,
            tmax: 1.0 - 1e-3,
        });
        n += 1;
    }
    n
}

/// The camera's primary rays through every pixel centre, row by row.
fn primary_rays(camera: &Camera, (w, h): (u32, u32)) -> Vec<Ray> {
    let cam = camera.rays(w, h);
    (0..h)
        .flat_map(|y| (0..w).map(move |x| cam.ray(x as f32 + 0.5, y as f32 + 0.5)))
        .collect()
}

/// A GPU tracer with the tree of `scene` at rest, its camera and its key light.
fn framed(
    scene: &Scene,
    config: &BuildConfig,
    size: (u32, u32),
) -> Result<(SceneTracer, Camera, [f32; 3]), String> {
    let mut tracer = SceneTracer::new(Backend::Gpu, config).map_err(|e| e.to_string())?;
    let mesh = scene.mesh();
    tracer.build(&mesh).map_err(|e| e.to_string())?;
    let view = SceneView::probe(&mut tracer, &mesh).map_err(|e| e.to_string())?;
    let camera = Camera::frame(
        &view,
        size.0 as f32 / size.1 as f32,
        &CameraOverrides::default(),
    );
    let lighting = Lighting::for_scene(scene, &view, camera.eye);
    let light = lighting.lights.first().map_or(camera.eye, |l| l.position);
    Ok((tracer, camera, light))
}

/// Part 4: a wave over each frame scene, rebuilt from scratch and traced every frame.
fn frame_part(
    run: &mut Run,
    scenes: &[SceneFile],
    config: &(String, BuildConfig),
    size: (u32, u32),
    frames: u32,
) {
    for s in scenes {
        if run.out_of_time(&format!("4. frame loop {} and the rest", s.name)) {
            return;
        }
        let limit = run.start + std::time::Duration::from_secs_f64(run.limit_s);
        let row = run
            .scene(s)
            .cloned()
            .and_then(|scene| frame_loop(&s.name, &scene, config, size, frames, limit));
        match row {
            Ok(row) => {
                println!(
                    "frames {} at {}x{} ({} BVH): {} frames, median {:.2} ms (build {:.2}, collapse {:.2}, primary {:.2}, shadow {:.2}), worst {:.2} ms",
                    row.scene, row.width, row.height, row.trace_bvh, row.frames, row.frame_median_ms,
                    row.build_median_ms, row.collapse_median_ms, row.primary_median_ms, row.shadow_median_ms, row.frame_worst_ms
                );
                run.report.frames.push(row);
                run.save();
            }
            Err(e) => run.error(format!("4. frame loop {}: {e}", s.name)),
        }
    }
}

fn frame_loop(
    name: &str,
    scene: &Scene,
    config: &(String, BuildConfig),
    size: (u32, u32),
    frames: u32,
    limit: Instant,
) -> Result<FrameRow, String> {
    let mut anim = Animation::new(scene, MotionKind::Wave, frames);
    let rest = anim.rest_scene();
    let (mut tracer, camera, light) = framed(&rest, &config.1, size)?;
    let primary = primary_rays(&camera, size);
    let mut hits = vec![Hit::MISS; primary.len()];
    let mut shadow = Vec::with_capacity(primary.len());
    let mut occluded = vec![false; primary.len()];
    let (mut build, mut collapse, mut prim, mut shad, mut total) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let e = |e: &dyn std::fmt::Display| e.to_string();
    for f in 0..frames {
        if Instant::now() >= limit && !total.is_empty() {
            break;
        }
        // Moving the vertices is the application's work, not the frame's: not timed.
        let mesh = anim.frame(f).mesh();
        let t0 = Instant::now();
        build.push(tracer.build(&mesh).map_err(|x| e(&x))?);
        // The wide layouts' collapse runs inside `build`, on the GPU, after the build proper.
        collapse.push(tracer.collapse().map_or(0.0, |(_, ms)| ms));
        let t1 = Instant::now();
        tracer
            .closest_hits(&primary, &mut hits)
            .map_err(|x| e(&x))?;
        let t2 = Instant::now();
        shadow_rays(&primary, &hits, light, &mut shadow);
        tracer.occluded(&shadow, &mut occluded).map_err(|x| e(&x))?;
        let t3 = Instant::now();
        prim.push((t2 - t1).as_secs_f64() * 1e3);
        shad.push((t3 - t2).as_secs_f64() * 1e3);
        total.push((t3 - t0).as_secs_f64() * 1e3);
    }
    Ok(FrameRow {
        scene: name.to_string(),
        triangles: scene.triangles.len() as u32,
        config: config.0.clone(),
        width: size.0,
        height: size.1,
        frames: total.len(),
        trace_bvh: tracer.trace_bvh().name().into(),
        collapse_median_ms: median(&collapse),
        build_median_ms: median(&build),
        build_worst_ms: max(&build),
        primary_median_ms: median(&prim),
        shadow_median_ms: median(&shad),
        frame_median_ms: median(&total),
        frame_worst_ms: max(&total),
    })
}

/// Random rays: origins uniform in `bounds`, directions uniform on the sphere (fixed seed).
fn incoherent_rays(mesh: &TriangleMesh, n: usize) -> Vec<Ray> {
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for p in mesh.positions {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let mut rng = sahbvh_kernels::rng::SeededRng::new(0x5eed);
    let mut next = move || rng.unit_f32();
    (0..n)
        .map(|_| {
            let origin = std::array::from_fn(|a| lo[a] + (hi[a] - lo[a]) * next());
            let z = 2.0 * next() - 1.0;
            let phi = std::f32::consts::TAU * next();
            let r = (1.0 - z * z).max(0.0).sqrt();
            Ray::new(origin, [r * phi.cos(), r * phi.sin(), z])
        })
        .collect()
}

/// Part 5: Mrays/s of primary, shadow and incoherent rays on each trace scene.
fn trace_part(
    run: &mut Run,
    scenes: &[SceneFile],
    config: &(String, BuildConfig),
    size: (u32, u32),
    batches: u32,
) {
    for s in scenes {
        if run.out_of_time(&format!("5. tracing {} and the rest", s.name)) {
            return;
        }
        let rows = run.scene(s).cloned().and_then(|scene| {
            let (mut tracer, camera, light) = framed(&scene, &config.1, size)?;
            let primary = primary_rays(&camera, size);
            let mut hits = vec![Hit::MISS; primary.len()];
            let mut shadow = Vec::new();
            let mut occluded = vec![false; primary.len()];
            let random = incoherent_rays(&scene.mesh(), primary.len());
            let e = |e: sahbvh::trace::TraceError| e.to_string();
            // One untimed pass of each kind (the buffers are sized on first use).
            tracer.closest_hits(&primary, &mut hits).map_err(e)?;
            let shadow_count = shadow_rays(&primary, &hits, light, &mut shadow);
            let mut rows = Vec::new();
            // Every layout on the same rays (the shadow rays of the first one's hits: all
            // layouts find the same hits), so the binary/wide trade is read off one run.
            for layout in TraceBvh::ALL {
                tracer.set_trace_bvh(layout).map_err(|x| x.to_string())?;
                tracer.build(&scene.mesh()).map_err(|x| x.to_string())?;
                tracer.closest_hits(&primary, &mut hits).map_err(e)?;
                tracer.occluded(&shadow, &mut occluded).map_err(e)?;
                tracer.closest_hits(&random, &mut hits).map_err(e)?;
                for kind in ["primary", "shadow", "incoherent"] {
                    let mut ms = Vec::new();
                    for _ in 0..batches {
                        let t = Instant::now();
                        match kind {
                            "primary" => tracer.closest_hits(&primary, &mut hits).map_err(e)?,
                            "shadow" => tracer.occluded(&shadow, &mut occluded).map_err(e)?,
                            _ => tracer.closest_hits(&random, &mut hits).map_err(e)?,
                        }
                        ms.push(t.elapsed().as_secs_f64() * 1e3);
                    }
                    let rays = if kind == "shadow" {
                        shadow_count
                    } else {
                        primary.len()
                    };
                    let m = median(&ms);
                    rows.push(TraceRow {
                        scene: s.name.clone(),
                        triangles: scene.triangles.len() as u32,
                        config: config.0.clone(),
                        trace_bvh: layout.name().into(),
                        rays_kind: kind.into(),
                        rays,
                        batches: ms.len(),
                        median_ms: m,
                        mrays_per_s: rays as f64 / m / 1e3,
                    });
                }
            }
            Ok(rows)
        });
        match rows {
            Ok(rows) => {
                for r in &rows {
                    println!(
                        "trace {} {} {}: {} rays in {:.2} ms, {:.1} Mrays/s",
                        r.scene, r.trace_bvh, r.rays_kind, r.rays, r.median_ms, r.mrays_per_s
                    );
                }
                run.report.tracing.extend(rows);
                run.save();
            }
            Err(e) => run.error(format!("5. tracing {}: {e}", s.name)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sahbvh::GpuNode;

    #[test]
    fn sizes_parse_and_bad_ones_are_named() {
        assert_eq!(parse_size("1920x1080"), Ok((1920, 1080)));
        assert!(parse_size("1920").unwrap_err().contains("WIDTHxHEIGHT"));
        assert!(parse_size("0x10").unwrap_err().contains("`0`"));
    }

    #[test]
    fn scene_names_match_folder_stem_and_prefix() {
        let s = SceneFile {
            name: "sponza-dabrovic".into(),
            path: "x/sponza-dabrovic/sponza.obj.gz".into(),
            bytes: 1,
        };
        assert!(matches(&s, "sponza-dabrovic"));
        assert!(matches(&s, "sponza"));
        assert!(!matches(&s, "spon"));
        assert!(!matches(&s, "bunny"));
    }

    #[test]
    fn first_difference_names_the_node_and_both_versions() {
        let leaf = |count| GpuNode {
            min: [0.0; 3],
            child_or_first: 0,
            max: [1.0; 3],
            count,
        };
        let a = Bvh {
            nodes: vec![leaf(2)],
            prim_indices: vec![0, 1],
        };
        let b = Bvh {
            nodes: vec![leaf(3)],
            prim_indices: vec![0, 1, 2],
        };
        let d = first_difference(&a, &b);
        assert!(d.starts_with("node 0 (path root)"), "{d}");
        assert!(
            d.contains("cpu leaf of 2") && d.contains("gpu leaf of 3"),
            "{d}"
        );
        let c = Bvh {
            nodes: vec![leaf(2)],
            prim_indices: vec![1, 0],
        };
        assert!(first_difference(&a, &c).contains("prim_indices[0]"));
    }

    #[test]
    fn shadow_rays_skip_misses_and_end_before_the_light() {
        let rays = [Ray::new([0.0; 3], [0.0, 0.0, 1.0]); 2];
        let hits = [
            Hit {
                t: 2.0,
                triangle: 0,
                u: 0.0,
                v: 0.0,
            },
            Hit::MISS,
        ];
        let mut out = Vec::new();
        assert_eq!(shadow_rays(&rays, &hits, [0.0, 4.0, 2.0], &mut out), 1);
        assert_eq!(out[0].origin, [0.0, 0.0, 2.0]);
        assert_eq!(out[0].dir, [0.0, 4.0, 0.0]);
        assert!(out[0].tmax < 1.0 && out[0].tmin > 0.0);
        assert!(out[1].is_skip());
    }
}
