//! The figures of `sahbvh gpu-check`, and the two files they are written to after every row:
//! `gpu-check.json` (machine-readable) and `gpu-check.md` (one table per part, ready to paste
//! into `benches/RESULTS.md`). Each write replaces the file atomically, so a run stopped at any
//! moment leaves the last complete version of both.

use sahbvh::gpu::TimedStage;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Name of the JSON format, checked by readers.
pub const FORMAT: &str = "sahbvh-gpu-check-v2";

/// The adapter the check ran on.
#[derive(Clone, Debug, Default, Serialize)]
pub struct AdapterReport {
    /// The card, as the driver names it.
    pub name: String,
    /// The graphics API wgpu drives it with.
    pub backend: String,
    /// The driver's name.
    pub driver: String,
    /// The driver's version string.
    pub driver_info: String,
    /// Discrete, integrated, virtual, CPU (software) or other.
    pub device_type: String,
    /// PCI vendor id.
    pub vendor: u32,
    /// PCI device id.
    pub device: u32,
    /// Whether GPU timestamp queries are available (per-stage times).
    pub timestamps: bool,
}

/// One comparison of the GPU tree with the CPU tree.
#[derive(Clone, Debug, Serialize)]
pub struct DiffRow {
    /// Scene name.
    pub scene: String,
    /// Triangles in the scene.
    pub triangles: u32,
    /// Build parameters, as `--config` takes them.
    pub config: String,
    /// Who planned the GPU build's levels.
    pub planning: String,
    /// True when both trees are the same, bit for bit.
    pub identical: bool,
    /// Nodes of the GPU tree.
    pub nodes: usize,
    /// Digest of the CPU tree.
    pub cpu_digest: String,
    /// Digest of the GPU tree.
    pub gpu_digest: String,
    /// Where the trees first differ, in words (None when identical).
    pub first_difference: Option<String>,
}

/// Cold and warm GPU builds of one scene on one builder.
#[derive(Clone, Debug, Serialize)]
pub struct BuildRow {
    /// Scene name.
    pub scene: String,
    /// Triangles in the scene.
    pub triangles: u32,
    /// Build parameters.
    pub config: String,
    /// Who planned the levels.
    pub planning: String,
    /// Opening the adapter and device, ms.
    pub device_ms: f64,
    /// Kernel variants the first build compiled.
    pub kernels_compiled: usize,
    /// Their compilation (WGSL rendering, naga, driver pipeline creation), ms.
    pub compile_ms: f64,
    /// The first build on a fresh builder, kernel compilation excluded (buffer allocation and
    /// first-use costs of the driver included), ms.
    pub cold_ms: f64,
    /// Warm builds timed (kernels compiled, buffers allocated).
    pub warm_builds: usize,
    /// Median warm build, host wall time (the scene upload excluded), ms.
    pub warm_median_ms: f64,
    /// Fastest warm build, ms.
    pub warm_min_ms: f64,
    /// Median warm scene upload, ms: host time handing the positions (and the indices, when
    /// they changed) to the queue; not part of the build times.
    pub upload_median_ms: f64,
    /// Million triangles per second at the median warm build.
    pub mtris_per_s: f64,
    /// Tree levels of the build.
    pub levels: u32,
    /// Compute dispatches of one build.
    pub dispatches: u32,
    /// Queue submissions of one build.
    pub submits: u32,
    /// Times one build waited on the GPU from the host.
    pub host_waits: u32,
}

/// Per-stage GPU time of one scene, from timestamp queries.
#[derive(Clone, Debug, Serialize)]
pub struct StageRow {
    /// Scene name.
    pub scene: String,
    /// Build parameters.
    pub config: String,
    /// Who planned the levels.
    pub planning: String,
    /// Builds measured (the stage times are of the build with the median wall time).
    pub builds: usize,
    /// `gpu_timestamps`, or `host_wall` when the adapter has no timestamp queries.
    pub source: String,
    /// GPU ms per stage.
    pub stage_ms: BTreeMap<String, f64>,
    /// Sum of the stages, ms.
    pub gpu_total_ms: f64,
    /// Host wall time of that build, ms.
    pub wall_ms: f64,
}

/// A warm build with wgpu's indirect-call validation off and on.
#[derive(Clone, Debug, Serialize)]
pub struct ValidationRow {
    /// Scene name.
    pub scene: String,
    /// Build parameters.
    pub config: String,
    /// Who planned the levels (indirect dispatch exists only with GPU planning).
    pub planning: String,
    /// Warm builds per setting.
    pub builds: usize,
    /// Median warm build without the validation, ms.
    pub off_median_ms: f64,
    /// Median warm build with it, ms.
    pub on_median_ms: f64,
    /// `on / off`.
    pub ratio: f64,
}

/// A GPU frame loop: rebuild from scratch, primary rays, shadow rays, every frame.
#[derive(Clone, Debug, Serialize)]
pub struct FrameRow {
    /// Scene name.
    pub scene: String,
    /// Triangles in the scene.
    pub triangles: u32,
    /// Build parameters.
    pub config: String,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Frames timed.
    pub frames: usize,
    /// The layout traced (`binary`, `wide4`, `wide8`: the default).
    pub trace_bvh: String,
    /// Median ms of the wide layout's collapse on the GPU (0 for `binary`); part of the frame,
    /// not of the build.
    pub collapse_median_ms: f64,
    /// Median build ms.
    pub build_median_ms: f64,
    /// Slowest build ms.
    pub build_worst_ms: f64,
    /// Median primary-ray trace ms (rays up, hits down included).
    pub primary_median_ms: f64,
    /// Median shadow-ray trace ms.
    pub shadow_median_ms: f64,
    /// Median frame: build + primary + shadow rays, ms.
    pub frame_median_ms: f64,
    /// Slowest frame, ms.
    pub frame_worst_ms: f64,
}

/// GPU tracing speed of one ray set.
#[derive(Clone, Debug, Serialize)]
pub struct TraceRow {
    /// Scene name.
    pub scene: String,
    /// Triangles in the scene.
    pub triangles: u32,
    /// Build parameters of the traced tree.
    pub config: String,
    /// The layout traced: `binary`, `wide4` or `wide8`.
    pub trace_bvh: String,
    /// `primary`, `shadow` or `incoherent`.
    pub rays_kind: String,
    /// Rays traced per batch (skipped placeholder rays not counted).
    pub rays: usize,
    /// Batches timed.
    pub batches: usize,
    /// Median batch ms (rays up, results down included).
    pub median_ms: f64,
    /// Million rays per second at the median.
    pub mrays_per_s: f64,
}

/// Everything one run measured so far.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// [`FORMAT`].
    pub format: &'static str,
    /// UTC date and time the run started, `YYYY-MM-DD HH:MM`.
    pub started_utc: String,
    /// The adapter.
    pub adapter: AdapterReport,
    /// What the package found on the machine (loader, ICD, ...), as `run.sh` passed it.
    pub environment: BTreeMap<String, String>,
    /// The cap on the whole run, seconds.
    pub limit_s: f64,
    /// Seconds since the start at the last write.
    pub elapsed_s: f64,
    /// True once every part ran (or was skipped with a message).
    pub finished: bool,
    /// False as soon as one GPU tree differs from its CPU tree.
    pub all_identical: bool,
    /// What was not run, and why.
    pub skipped: Vec<String>,
    /// What failed (a scene that cannot be loaded, a device error, ...).
    pub errors: Vec<String>,
    /// Part 1: every scene, every config and planning mode.
    pub diff: Vec<DiffRow>,
    /// Part 1b: the numerical extremes.
    pub extremes: Vec<DiffRow>,
    /// Part 2: cold and warm builds.
    pub builds: Vec<BuildRow>,
    /// Part 2: per-stage timestamps.
    pub stages: Vec<StageRow>,
    /// Part 3: indirect-call validation off and on.
    pub indirect_validation: Vec<ValidationRow>,
    /// Part 4: the frame loop.
    pub frames: Vec<FrameRow>,
    /// Part 5: tracing speed.
    pub tracing: Vec<TraceRow>,
}

impl Report {
    /// An empty report of a run that starts now.
    pub fn new(
        adapter: AdapterReport,
        environment: BTreeMap<String, String>,
        limit_s: f64,
    ) -> Report {
        Report {
            format: FORMAT,
            started_utc: utc_now(),
            adapter,
            environment,
            limit_s,
            elapsed_s: 0.0,
            finished: false,
            all_identical: true,
            skipped: Vec::new(),
            errors: Vec::new(),
            diff: Vec::new(),
            extremes: Vec::new(),
            builds: Vec::new(),
            stages: Vec::new(),
            indirect_validation: Vec::new(),
            frames: Vec::new(),
            tracing: Vec::new(),
        }
    }

    /// Writes `gpu-check.json` and `gpu-check.md` into `dir`.
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        let json = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        replace(&dir.join("gpu-check.json"), &json)?;
        replace(&dir.join("gpu-check.md"), &self.markdown())
    }

    /// The report as Markdown: a heading naming the card and driver, then one table per part.
    pub fn markdown(&self) -> String {
        let mut m = String::new();
        let a = &self.adapter;
        let _ = writeln!(
            m,
            "### GPU check: {} ({}, driver {} {}), {} UTC\n",
            a.name, a.backend, a.driver, a.driver_info, self.started_utc
        );
        let _ = writeln!(
            m,
            "Measured by `sahbvh gpu-check` (packaged by `benches/gpu-pack.sh`, see \
             `docs/gpu-check.md`). Device type {}, \
             PCI {:04x}:{:04x}, timestamp queries {}. Run cap {:.0} s, {:.1} s used{}.",
            a.device_type,
            a.vendor,
            a.device,
            if a.timestamps { "yes" } else { "no" },
            self.limit_s,
            self.elapsed_s,
            if self.finished {
                ""
            } else {
                ", STOPPED BEFORE THE END"
            }
        );
        if !self.environment.is_empty() {
            let env: Vec<String> = self
                .environment
                .iter()
                .map(|(k, v)| format!("{k} `{v}`"))
                .collect();
            let _ = writeln!(m, "Environment: {}.", env.join(", "));
        }
        let _ = writeln!(
            m,
            "\nAll trees identical to the CPU's: **{}**.\n",
            if self.all_identical { "yes" } else { "NO" }
        );
        self.diff_tables(&mut m);
        self.build_tables(&mut m);
        self.frame_tables(&mut m);
        for (title, lines) in [("Skipped", &self.skipped), ("Errors", &self.errors)] {
            if !lines.is_empty() {
                let _ = writeln!(m, "#### {title}\n");
                for l in lines {
                    let _ = writeln!(m, "- {l}");
                }
                m.push('\n');
            }
        }
        m
    }

    fn diff_tables(&self, m: &mut String) {
        for (title, rows) in [
            ("1. Same tree as the CPU (shared scenes)", &self.diff),
            (
                "1b. Same tree as the CPU (numerical extremes; a driver that flushes subnormals \
                 may differ on the subnormal case)",
                &self.extremes,
            ),
        ] {
            if rows.is_empty() {
                continue;
            }
            let _ = writeln!(m, "#### {title}\n");
            let _ = writeln!(
                m,
                "| scene | triangles | config | planning | identical | nodes | digest | first difference |\n|---|---:|---|---|---|---:|---|---|"
            );
            for r in rows {
                let _ = writeln!(
                    m,
                    "| {} | {} | {} | {} | {} | {} | {} | {} |",
                    r.scene,
                    r.triangles,
                    r.config,
                    r.planning,
                    if r.identical { "yes" } else { "**NO**" },
                    r.nodes,
                    r.gpu_digest,
                    r.first_difference.as_deref().unwrap_or("-")
                );
            }
            m.push('\n');
        }
    }

    fn build_tables(&self, m: &mut String) {
        if !self.builds.is_empty() {
            let _ = writeln!(
                m,
                "#### 2. GPU build: cold and warm (host wall ms, scene upload apart; warm = same kept builder; no timestamps)\n"
            );
            let _ = writeln!(
                m,
                "| scene | triangles | config | planning | device ms | kernels | compile ms | cold ms | warm n | warm median | warm min | Mtris/s | upload ms | levels | dispatches | submits | host waits |\n|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
            );
            for r in &self.builds {
                let _ = writeln!(
                    m,
                    "| {} | {} | {} | {} | {:.1} | {} | {:.1} | {:.2} | {} | {:.3} | {:.3} | {:.2} | {:.3} | {} | {} | {} | {} |",
                    r.scene,
                    r.triangles,
                    r.config,
                    r.planning,
                    r.device_ms,
                    r.kernels_compiled,
                    r.compile_ms,
                    r.cold_ms,
                    r.warm_builds,
                    r.warm_median_ms,
                    r.warm_min_ms,
                    r.mtris_per_s,
                    r.upload_median_ms,
                    r.levels,
                    r.dispatches,
                    r.submits,
                    r.host_waits
                );
            }
            m.push('\n');
        }
        if !self.stages.is_empty() {
            let names: Vec<&str> = TimedStage::ALL
                .iter()
                .map(|s| s.name())
                .filter(|n| self.stages.iter().any(|r| r.stage_ms.contains_key(*n)))
                .collect();
            let _ = writeln!(
                m,
                "#### 2b. GPU ms per stage (separate run, timestamps on; the build with the median wall time)\n"
            );
            let _ = writeln!(
                m,
                "| scene | config | planning | source | {} | GPU total | wall ms |\n|---|---|---|---|{}---:|---:|",
                names.join(" | "),
                "---:|".repeat(names.len())
            );
            for r in &self.stages {
                let per: Vec<String> = names
                    .iter()
                    .map(|n| r.stage_ms.get(*n).map_or("-".into(), |v| format!("{v:.3}")))
                    .collect();
                let _ = writeln!(
                    m,
                    "| {} | {} | {} | {} | {} | {:.3} | {:.3} |",
                    r.scene,
                    r.config,
                    r.planning,
                    r.source,
                    per.join(" | "),
                    r.gpu_total_ms,
                    r.wall_ms
                );
            }
            m.push('\n');
        }
        if !self.indirect_validation.is_empty() {
            let _ = writeln!(
                m,
                "#### 3. Warm build with wgpu's indirect-call validation off and on (median ms)\n"
            );
            let _ = writeln!(
                m,
                "| scene | config | planning | builds | off | on | on / off |\n|---|---|---|---:|---:|---:|---:|"
            );
            for r in &self.indirect_validation {
                let _ = writeln!(
                    m,
                    "| {} | {} | {} | {} | {:.3} | {:.3} | {:.3} |",
                    r.scene,
                    r.config,
                    r.planning,
                    r.builds,
                    r.off_median_ms,
                    r.on_median_ms,
                    r.ratio
                );
            }
            m.push('\n');
        }
    }

    fn frame_tables(&self, m: &mut String) {
        if !self.frames.is_empty() {
            let _ = writeln!(
                m,
                "#### 4. GPU frame loop (wave motion; per frame: rebuild from scratch, primary rays, shadow rays; ms)\n"
            );
            let _ = writeln!(
                m,
                "| scene | triangles | config | BVH | size | frames | build median | build worst | collapse median | primary median | shadow median | frame median | frame worst | FPS median |\n|---|---:|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
            );
            for r in &self.frames {
                let _ = writeln!(
                    m,
                    "| {} | {} | {} | {} | {}x{} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} |",
                    r.scene,
                    r.triangles,
                    r.config,
                    r.trace_bvh,
                    r.width,
                    r.height,
                    r.frames,
                    r.build_median_ms,
                    r.build_worst_ms,
                    r.collapse_median_ms,
                    r.primary_median_ms,
                    r.shadow_median_ms,
                    r.frame_median_ms,
                    r.frame_worst_ms,
                    1e3 / r.frame_median_ms
                );
            }
            m.push('\n');
        }
        if !self.tracing.is_empty() {
            let _ = writeln!(
                m,
                "#### 5. GPU tracing (closest hit for primary and incoherent rays, any hit for shadow rays; rays up and results down included)\n"
            );
            let _ = writeln!(
                m,
                "| scene | triangles | config | BVH | rays | count | batches | median ms | Mrays/s |\n|---|---:|---|---|---|---:|---:|---:|---:|"
            );
            for r in &self.tracing {
                let _ = writeln!(
                    m,
                    "| {} | {} | {} | {} | {} | {} | {} | {:.2} | {:.1} |",
                    r.scene,
                    r.triangles,
                    r.config,
                    r.trace_bvh,
                    r.rays_kind,
                    r.rays,
                    r.batches,
                    r.median_ms,
                    r.mrays_per_s
                );
            }
            m.push('\n');
        }
    }
}

/// Writes `text` to `path` through a temporary file and a rename.
fn replace(path: &Path, text: &str) -> std::io::Result<()> {
    let mut tmp = PathBuf::from(path);
    tmp.set_extension("tmp");
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

/// The current UTC time as `YYYY-MM-DD HH:MM`.
fn utc_now() -> String {
    jiff::Timestamp::now()
        .strftime("%Y-%m-%d %H:%M")
        .to_string()
}

/// The median of `xs` (the upper one of an even count); NaN when empty.
pub fn median(xs: &[f64]) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The smallest of `xs`; NaN when empty.
pub fn min(xs: &[f64]) -> f64 {
    xs.iter().copied().reduce(f64::min).unwrap_or(f64::NAN)
}

/// The largest of `xs`; NaN when empty.
pub fn max(xs: &[f64]) -> f64 {
    xs.iter().copied().reduce(f64::max).unwrap_or(f64::NAN)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_takes_the_upper_middle_and_min_max_the_ends() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 3.0);
        assert!(median(&[]).is_nan());
        assert_eq!(min(&[3.0, 1.0, 2.0]), 1.0);
        assert_eq!(max(&[3.0, 1.0, 2.0]), 3.0);
    }

    #[test]
    fn utc_now_is_a_plausible_date() {
        let s = utc_now();
        assert_eq!(s.len(), 16, "{s}");
        let year: i32 = s[..4].parse().unwrap();
        assert!((2024..2200).contains(&year), "{s}");
    }
}
