//! The benchmark run: which builders on which scenes, how often, and what is recorded.

use crate::builders::{Builder, Built, Family, FrameLoop, Tracer, COHERENT_RUN};
use crate::ours::Ours;
use crate::peers;
use crate::rays::{Ray, RaySets};
use crate::scenes::{self, BenchScene};
use crate::timing::{measure, measure_paired, median, Paired, Repeats, Timing};
use crate::Args;
use rayon::prelude::*;
use sahbvh_kernels::{BuildConfig, TreeStats};
use std::time::Instant;

/// How much a run does.
#[derive(Clone, Copy, Debug)]
pub struct Plan {
    /// Repeats of cheap builds.
    pub repeats: Repeats,
    /// Repeats of the slow builders (full sweep, Embree high, obvhs slow_build).
    pub sweep_repeats: Repeats,
    /// Image traced for the primary and shadow rays.
    pub image: (u32, u32),
    /// All tier-threshold combinations (else four around the paper's).
    pub all_tiers: bool,
    /// Real scenes to run when `--only` is not given.
    pub scenes: &'static [&'static str],
    /// Triangle counts of the procedural series.
    pub series: &'static [u32],
    /// Repeats in the series.
    pub series_repeats: Repeats,
    /// True for `--full`.
    pub full: bool,
}

impl Plan {
    /// Pairs of the alternating measurements (builds, traces, frames against Embree): as many
    /// as the measured runs of a row on each side, and one more so that the median is a pair.
    pub fn pairs(&self) -> usize {
        2 * self.repeats.measured + 1
    }

    /// The `--quick` or `--full` plan.
    pub fn from_args(a: &Args) -> Plan {
        if a.full {
            Plan {
                repeats: Repeats {
                    warmup: 1,
                    measured: 5,
                },
                sweep_repeats: Repeats {
                    warmup: 0,
                    measured: 3,
                },
                image: (512, 384),
                all_tiers: true,
                scenes: &["sponza", "bunny", "sibenik", "conference", "dragon"],
                series: &[1 << 14, 1 << 16, 1 << 18, 1 << 20, 1 << 22],
                series_repeats: Repeats {
                    warmup: 1,
                    measured: 3,
                },
                full: true,
            }
        } else {
            Plan {
                repeats: Repeats {
                    warmup: 1,
                    measured: 3,
                },
                sweep_repeats: Repeats {
                    warmup: 0,
                    measured: 1,
                },
                image: (256, 192),
                all_tiers: false,
                scenes: &["sponza", "conference"],
                series: &[1 << 14, 1 << 16, 1 << 18],
                series_repeats: Repeats {
                    warmup: 0,
                    measured: 2,
                },
                full: false,
            }
        }
    }
}

/// Trace speed of one tree, in millions of rays per second.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct TraceRow {
    /// Primary rays: all threads, one thread.
    pub primary: [f64; 2],
    /// Shadow rays: all threads, one thread.
    pub shadow: [f64; 2],
    /// Random rays: all threads, one thread.
    pub random: [f64; 2],
    /// Primary rays that hit something.
    pub primary_hits: usize,
    /// Tracer setup after the build (ours: the triangles copied into leaf order), ms.
    pub setup_ms: f64,
    /// Build plus tracer setup plus the primary and shadow rays of a 1024x768 frame at the all-thread rates.
    pub frame_ms: f64,
}

/// One builder on one scene.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Row {
    /// Scene name.
    pub scene: String,
    /// Scene triangles.
    pub triangles: usize,
    /// Builder name.
    pub builder: String,
    /// Who wrote it.
    #[serde(skip)]
    pub family: Family,
    /// Our default configuration's row.
    pub is_default: bool,
    /// The layout our tracer traversed (`None` for the peers).
    #[serde(skip)]
    pub trace_bvh: Option<sahbvh::trace::TraceBvh>,
    /// Threads its build used.
    pub threads: usize,
    /// Build time.
    pub timing: Timing,
    /// Peak heap bytes during one build, when the allocator sees them.
    pub peak_bytes: Option<usize>,
    /// Tree figures through `Bvh::stats(1, 1)`, when the structure is public.
    pub stats: Option<TreeStats>,
    /// Trace speed, when the bench drives its traversal.
    pub trace: Option<TraceRow>,
}

impl Row {
    /// Millions of triangles per second at the median.
    pub fn mtris_per_s(&self) -> f64 {
        self.triangles as f64 / self.timing.median_ms / 1e3
    }
    /// The SAH cost, when known.
    pub fn sah(&self) -> Option<f64> {
        self.stats.as_ref().map(|s| s.sah)
    }
}

/// A build time in the procedural series.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ScalingRow {
    /// Builder name.
    pub builder: String,
    /// Who wrote it.
    #[serde(skip)]
    pub family: Family,
    /// Triangles.
    pub triangles: usize,
    /// Build time.
    pub timing: Timing,
}

/// Everything one run measured.
pub struct Results {
    /// Per real scene, per builder.
    pub rows: Vec<Row>,
    /// The procedural series.
    pub scaling: Vec<ScalingRow>,
    /// What ran and what was skipped, in words.
    pub notes: Vec<String>,
    /// The plan.
    pub plan: Plan,
    /// Wall time of the whole run.
    pub wall_s: f64,
    /// The 1-minute load average when the run started.
    pub load_before: Option<f64>,
    /// Our GPU backend per scene, when a hardware adapter exists.
    pub gpu: Vec<crate::gpu::GpuRow>,
    /// The GPU adapter used, or why there are no GPU rows.
    pub gpu_adapter: String,
    /// Per scene, our default config's build against Embree's medium builder, timed in
    /// alternation.
    pub paired: Vec<PairedRow>,
    /// Per scene, our tracer over the default config's tree against Embree's scene, traced in
    /// alternation.
    pub paired_trace: Vec<PairedTraceRow>,
    /// Per scene, whole frames (build, tracer setup, [`FRAME`] primary and shadow rays) of our
    /// default config and of the frame preset against Embree's scene, each library's frame loop
    /// ([`Builder::frame_loop`]) timed in alternation.
    pub paired_frame: Vec<PairedFrameRow>,
}

/// The image of the frame target: one primary ray per pixel, one shadow ray per primary hit.
pub const FRAME: (u32, u32) = (1024, 768);

/// Two tracers on one scene's ray sets, all threads, each set traced in alternation
/// ([`measure_paired`]); the ratios are of times, so `1 / median_ratio` is `a`'s speed over
/// `b`'s.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PairedTraceRow {
    /// Scene name.
    pub scene: String,
    /// The first tracer's row label (the ratio's numerator).
    pub a: String,
    /// The second tracer's row label.
    pub b: String,
    /// Primary rays, handed over in runs of a camera's rays (each library's packets where it has
    /// them: [`Tracer::closest_coherent`]).
    pub primary: Paired,
    /// Primary rays handed over one by one ([`Tracer::closest`]).
    pub primary_single: Paired,
    /// Shadow rays, handed over in runs ([`Tracer::occluded_coherent`]).
    pub shadow: Paired,
    /// Shadow rays handed over one by one ([`Tracer::occluded`]).
    pub shadow_single: Paired,
    /// Random rays.
    pub random: Paired,
}

/// The label of Embree's scene rows (its own BVH and traversal).
pub const EMBREE_SCENE: &str = "embree scene (BVH4/8, medium)";

/// The label of the `frame` preset's rows (its frames are also timed against Embree's scene).
pub fn frame_preset_name() -> String {
    Ours::Binned(BuildConfig::frame()).name()
}

/// Two frame loops' whole frames on one scene, timed in alternation ([`frame_paired`]).
#[derive(Clone, Debug, serde::Serialize)]
pub struct PairedFrameRow {
    /// Scene name.
    pub scene: String,
    /// Our builder's row label (the ratio's numerator).
    pub a: String,
    /// The other frame loop's row label.
    pub b: String,
    /// The whole frames and their ratio.
    pub paired: Paired,
    /// `a`'s frames by part, and `b`'s.
    pub parts: [FrameParts; 2],
}

/// One frame loop's frames by part, each the median over the measured frames (the unmeasured
/// first frame left out), in milliseconds: where one library's frame gains or loses on another's.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct FrameParts {
    /// The rebuild: the build and the tracer's setup.
    pub rebuild_ms: f64,
    /// Of the rebuild, the tracer's setup apart from the build (our collapse; Embree's build
    /// makes its own tracing layout, so it has none).
    pub setup_ms: Option<f64>,
    /// The primary rays.
    pub primary_ms: f64,
    /// The shadow rays.
    pub shadow_ms: f64,
}

impl FrameParts {
    /// The medians of the parts timed frame by frame (`[rebuild, setup, primary, shadow]`; a NaN
    /// setup where the frame loop has none), the first frame left out.
    fn of(frames: &[[f64; 4]]) -> FrameParts {
        let median_of = |i: usize| {
            let mut v: Vec<f64> = frames.iter().skip(1).map(|f| f[i]).collect();
            v.sort_by(f64::total_cmp);
            median(&v)
        };
        let setup = median_of(1);
        FrameParts {
            rebuild_ms: median_of(0),
            setup_ms: (!setup.is_nan()).then_some(setup),
            primary_ms: median_of(2),
            shadow_ms: median_of(3),
        }
    }
}

impl std::fmt::Display for FrameParts {
    /// `rebuild 61.4 ms (setup 3.6), primary 23.4, shadow 17.2`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "rebuild {:.1} ms", self.rebuild_ms)?;
        if let Some(s) = self.setup_ms {
            write!(f, " (setup {s:.1})")?;
        }
        write!(
            f,
            ", primary {:.1}, shadow {:.1}",
            self.primary_ms, self.shadow_ms
        )
    }
}

/// Two builders' build times on one scene, measured in alternation ([`measure_paired`]).
#[derive(Clone, Debug, serde::Serialize)]
pub struct PairedRow {
    /// Scene name.
    pub scene: String,
    /// The first builder (the ratio's numerator).
    pub a: String,
    /// The second builder.
    pub b: String,
    /// The timings and their ratio.
    pub paired: Paired,
}

/// The label of Embree's medium-quality builder's rows.
pub const EMBREE_MEDIUM: &str = "embree rtcBuildBVH medium";

/// A builder run inside a one-thread rayon pool (the single-thread figure of our builder).
struct OneThread {
    inner: Ours,
    pool: rayon::ThreadPool,
}

impl Builder for OneThread {
    fn name(&self) -> String {
        format!("{} (1 thread)", self.inner.name())
    }
    fn family(&self) -> Family {
        self.inner.family()
    }
    fn threads(&self) -> usize {
        1
    }
    fn largest_leaf_to_validate(&self) -> Option<u32> {
        self.inner.largest_leaf_to_validate()
    }
    fn worth_tracing(&self) -> bool {
        false
    }
    fn build(&self, input: &(dyn std::any::Any + Send + Sync)) -> Box<dyn Built> {
        self.pool.install(|| self.inner.build(input))
    }
    fn prepare(&self, scene: &BenchScene) -> Box<dyn std::any::Any + Send + Sync> {
        self.inner.prepare(scene)
    }
}

fn one_thread(inner: Ours) -> Box<dyn Builder> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool");
    Box::new(OneThread { inner, pool })
}

/// Our configurations: the bin, leaf and tier sweeps around the paper's config, the other
/// builders, and the paper's config on one thread.
pub fn our_builders(plan: &Plan) -> Vec<Box<dyn Builder>> {
    let p = BuildConfig::paper();
    let mut v: Vec<Box<dyn Builder>> = Vec::new();
    for bins in [4, 8, 16, 32, 64] {
        v.push(Box::new(Ours::Binned(BuildConfig { bins, ..p })));
    }
    for leaf_size in [1, 2, 8] {
        v.push(Box::new(Ours::Binned(p.with_leaf_size(leaf_size))));
    }
    // Refinement rounds on the paper's leaves.
    for refine in 1..=sahbvh::kernels::rules::MAX_REFINE {
        v.push(Box::new(Ours::Binned(BuildConfig { refine, ..p })));
    }
    // SAH leaves (max_leaf): without refinement, with the default's two rounds (the default
    // config; and from 1024 triangles, the refinement's build-time trade) and the quality
    // preset.
    let sah_leaves = BuildConfig {
        leaf_size: 2,
        max_leaf: 8,
        ..p
    };
    v.push(Box::new(Ours::Binned(sah_leaves)));
    v.push(Box::new(Ours::Binned(BuildConfig::default())));
    v.push(Box::new(Ours::Binned(BuildConfig {
        refine_from: 1024,
        ..BuildConfig::default()
    })));
    v.push(Box::new(Ours::Binned(BuildConfig::quality())));
    // The preset for scenes rebuilt every frame: its row, and its frames against Embree's.
    v.push(Box::new(Ours::Binned(BuildConfig::frame())));
    let tiers: Vec<(u32, u32)> = if plan.all_tiers {
        [128, 256, 512]
            .iter()
            .flat_map(|&s| [8192, 32768, 131072].map(move |l| (s, l)))
            .filter(|&t| t != (p.small_below, p.large_above))
            .collect()
    } else {
        vec![(128, 32768), (512, 32768), (256, 8192), (256, 131072)]
    };
    for (small_below, large_above) in tiers {
        v.push(Box::new(Ours::Binned(BuildConfig {
            small_below,
            large_above,
            ..p
        })));
    }
    // The wide-BVH trade on the default tree: the other layouts than the default one.
    for layout in sahbvh::trace::TraceBvh::ALL {
        if layout != sahbvh::trace::TraceBvh::default() {
            v.push(Box::new(crate::ours::Layout {
                inner: Ours::Binned(BuildConfig::default()),
                layout,
            }));
        }
    }
    v.push(one_thread(Ours::Binned(p)));
    v.push(Box::new(Ours::Sweep(p)));
    // The full sweep with the default's leaf rule: the reference of its quality target.
    v.push(Box::new(Ours::Sweep(BuildConfig::default())));
    v.push(Box::new(Ours::Lbvh(p)));
    v.push(Box::new(Ours::Hybrid(
        p,
        sahbvh_cpu::hybrid::DEFAULT_CUTOFF,
    )));
    v
}

/// The peers, in the order of the tables.
pub fn peer_builders() -> Vec<Box<dyn Builder>> {
    let mut v: Vec<Box<dyn Builder>> = Vec::new();
    for o in peers::obvhs::Obvhs::presets() {
        v.push(Box::new(o));
    }
    v.push(Box::new(peers::bvh_rs::BvhRs));
    v.push(Box::new(peers::parry::Parry(
        parry3d::partitioning::BvhBuildStrategy::Binned,
    )));
    v.push(Box::new(peers::parry::Parry(
        parry3d::partitioning::BvhBuildStrategy::Ploc,
    )));
    v.extend(peers::embree::builders());
    v
}

/// Mrays/s of `trace`, which traces `n` rays on the current rayon pool: one untimed pass
/// (caches, pool start-up), then the median of three.
fn traced_per_s(n: usize, trace: &dyn Fn() -> usize) -> f64 {
    if n == 0 {
        return 0.0;
    }
    let (t, _) = measure(
        Repeats {
            warmup: 1,
            measured: 3,
        },
        trace,
    );
    n as f64 / t.median_ms / 1e3
}

/// How many of `rays` `f` holds for, the rays traced on all threads of the current pool.
fn count_rays(rays: &[Ray], f: &(dyn Fn(&Ray) -> bool + Sync)) -> usize {
    rays.par_iter().with_min_len(256).filter(|r| f(r)).count()
}

/// How many of a camera's `rays` hit, handed to `tracer` in runs of [`COHERENT_RUN`] in image
/// order ([`Tracer::closest_coherent`]) on all threads of the current pool.
fn count_coherent(rays: &[Ray], tracer: &dyn Tracer) -> usize {
    rays.par_chunks(COHERENT_RUN)
        .map(|run| tracer.closest_coherent(run))
        .sum()
}

/// How many of the shadow rays `rays` are occluded, handed to `tracer` in runs of
/// [`COHERENT_RUN`] in image order ([`Tracer::occluded_coherent`]) on all threads.
fn count_coherent_occluded(rays: &[Ray], tracer: &dyn Tracer) -> usize {
    rays.par_chunks(COHERENT_RUN)
        .map(|run| tracer.occluded_coherent(run))
        .sum()
}

/// The inputs of two builders, prepared once (untimed); they outlive every tree built from
/// them, as Embree's scene shares their buffers.
type Inputs = [Box<dyn std::any::Any + Send + Sync>; 2];

/// Traces the three sets with `tracer` on all threads and on one.
fn trace(
    tracer: &dyn Tracer,
    sets: &RaySets,
    build_ms: f64,
    setup_ms: f64,
    one: &rayon::ThreadPool,
) -> TraceRow {
    // All threads, then one.
    let both = |n: usize, trace: &(dyn Fn() -> usize + Sync)| {
        [
            traced_per_s(n, trace),
            one.install(|| traced_per_s(n, trace)),
        ]
    };
    let closest = |r: &Ray| tracer.closest(r).is_some();
    let primary = both(sets.primary.len(), &|| {
        count_coherent(&sets.primary, tracer)
    });
    let shadow = both(sets.shadow.len(), &|| {
        count_coherent_occluded(&sets.shadow, tracer)
    });
    let random = both(sets.random.len(), &|| count_rays(&sets.random, &closest));
    let primary_hits = count_coherent(&sets.primary, tracer);
    // The runs and the one-ray calls should see the same scene.
    let one_by_one = count_rays(&sets.primary, &closest);
    if one_by_one != primary_hits {
        eprintln!(
            "  note: {primary_hits} primary hits in runs, {one_by_one} one by one ({} rays)",
            sets.primary.len()
        );
    }
    // A 1024x768 frame: one primary ray per pixel and one shadow ray per primary hit, at the
    // measured hit rate.
    let pixels = 1024.0 * 768.0;
    let shadow_per_pixel = sets.shadow.len() as f64 / sets.primary.len() as f64;
    let frame_ms = build_ms
        + setup_ms
        + 1e-3 * pixels / primary[0]
        + 1e-3 * pixels * shadow_per_pixel / shadow[0].max(1e-9);
    TraceRow {
        primary,
        shadow,
        random,
        primary_hits,
        setup_ms,
        frame_ms,
    }
}

fn run_builder(
    b: &dyn Builder,
    scene: &BenchScene,
    repeats: Repeats,
) -> (Timing, Option<usize>, Box<dyn Built>) {
    let input = b.prepare(scene);
    // Builds run one at a time and each result is dropped before the next starts, so the
    // peak over the runs is the peak of one build (its result included).
    let ((timing, built), peak) =
        crate::alloc::peak_during(|| measure(repeats, || b.build(input.as_ref())));
    let built = if b.name().starts_with("embree scene") {
        // The scene shares the prepared buffers: keep them alive as long as the scene.
        Box::new(KeepAlive {
            built,
            _input: input,
        }) as Box<dyn Built>
    } else {
        built
    };
    (timing, b.heap_counted().then_some(peak), built)
}

/// Builds with `a` and `b` once (untimed) and traces each ray set on all threads with one and
/// the other in turn, `pairs` times; `None` when either has no tracer.
fn trace_paired(
    [a, b]: [&dyn Builder; 2],
    [ia, ib]: &Inputs,
    scene: &BenchScene,
    sets: &RaySets,
    pairs: usize,
) -> Option<PairedTraceRow> {
    let (built_a, built_b) = (a.build(ia.as_ref()), b.build(ib.as_ref()));
    let (ta, tb) = (built_a.tracer(scene)?, built_b.tracer(scene)?);
    let closest_a = |r: &Ray| ta.closest(r).is_some();
    let closest_b = |r: &Ray| tb.closest(r).is_some();
    let occluded_a = |r: &Ray| ta.occluded(r);
    let occluded_b = |r: &Ray| tb.occluded(r);
    let row = PairedTraceRow {
        scene: scene.name.clone(),
        a: a.name(),
        b: b.name(),
        primary: measure_paired(
            pairs,
            || count_coherent(&sets.primary, ta.as_ref()),
            || count_coherent(&sets.primary, tb.as_ref()),
        ),
        primary_single: measure_paired(
            pairs,
            || count_rays(&sets.primary, &closest_a),
            || count_rays(&sets.primary, &closest_b),
        ),
        shadow: measure_paired(
            pairs,
            || count_coherent_occluded(&sets.shadow, ta.as_ref()),
            || count_coherent_occluded(&sets.shadow, tb.as_ref()),
        ),
        shadow_single: measure_paired(
            pairs,
            || count_rays(&sets.shadow, &occluded_a),
            || count_rays(&sets.shadow, &occluded_b),
        ),
        random: measure_paired(
            pairs,
            || count_rays(&sets.random, &closest_a),
            || count_rays(&sets.random, &closest_b),
        ),
    };
    Some(row)
}

/// Times whole frames of each builder's frame loop ([`Builder::frame_loop`]) in turn, `pairs`
/// times: the build, the tracer's setup (our collapse), and the primary and shadow rays of
/// `sets` on all threads; each frame's parts are timed too.
fn frame_paired(
    [a, b]: [&dyn Builder; 2],
    [ia, ib]: &Inputs,
    sets: &RaySets,
    pairs: usize,
) -> (Paired, [FrameParts; 2]) {
    let frames = |builder: &dyn Builder, input| {
        builder
            .frame_loop(input)
            .unwrap_or_else(|| panic!("{} has no frame loop", builder.name()))
    };
    let (mut fa, mut fb) = (frames(a, ia.as_ref()), frames(b, ib.as_ref()));
    let (mut parts_a, mut parts_b) = (Vec::new(), Vec::new());
    let frame = |frames: &mut Box<dyn FrameLoop + '_>, parts: &mut Vec<[f64; 4]>| {
        let since = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
        let start = Instant::now();
        frames.rebuild();
        let rebuild = since(start);
        let t = frames.tracer();
        let start = Instant::now();
        std::hint::black_box(count_coherent(&sets.primary, t));
        let primary = since(start);
        let start = Instant::now();
        std::hint::black_box(count_coherent_occluded(&sets.shadow, t));
        let shadow = since(start);
        let setup = frames.setup_ms().unwrap_or(f64::NAN);
        parts.push([rebuild, setup, primary, shadow]);
    };
    let paired = measure_paired(
        pairs,
        || frame(&mut fa, &mut parts_a),
        || frame(&mut fb, &mut parts_b),
    );
    (paired, [FrameParts::of(&parts_a), FrameParts::of(&parts_b)])
}

/// A built tree together with input buffers it borrows (Embree's shared geometry buffers).
struct KeepAlive {
    built: Box<dyn Built>,
    _input: Box<dyn std::any::Any + Send + Sync>,
}

impl Built for KeepAlive {
    fn canonical(&self) -> Option<sahbvh_kernels::Bvh> {
        self.built.canonical()
    }
    fn tracer<'a>(&'a self, _scene: &BenchScene) -> Option<Box<dyn Tracer + 'a>> {
        self.built.tracer(_scene)
    }
}

/// Runs everything the arguments ask for.
pub fn run(args: &Args) -> Result<(), String> {
    let start = Instant::now();
    let load_before = crate::report::load_average();
    let plan = Plan::from_args(args);
    let mut notes = Vec::new();
    let only: Vec<String> = if args.only.is_empty() {
        plan.scenes.iter().map(|s| s.to_string()).collect()
    } else {
        args.only.clone()
    };
    if let Some(why) = peers::embree::missing() {
        notes.push(format!("Embree rows missing: {why}."));
    }
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| e.to_string())?;
    let mut rows = Vec::new();
    let mut paired = Vec::new();
    let mut paired_trace = Vec::new();
    let mut paired_frame = Vec::new();
    let mut gpu_rows = Vec::new();
    let mut adapter = crate::gpu::open();
    let gpu_adapter = match &adapter {
        crate::gpu::Adapter::Hardware(d, _) => d.clone(),
        crate::gpu::Adapter::Missing(why) => why.clone(),
    };
    for name in &only {
        let Some(scene) = scenes::load_real(&args.scenes, std::slice::from_ref(name)).pop() else {
            notes.push(format!(
                "scene {name} skipped: not found under {}",
                args.scenes.display()
            ));
            continue;
        };
        scene
            .mesh()
            .check()
            .map_err(|e| format!("scene {name}: {e}"))?;
        eprintln!("== {} ({} triangles)", scene.name, scene.triangle_count());
        let mut builders = our_builders(&plan);
        if !args.no_peers {
            builders.extend(peer_builders());
        }
        builders.retain(|b| selected(b.as_ref(), &args.builders));
        if let crate::gpu::Adapter::Hardware(_, builder) = &mut adapter {
            match crate::gpu::run(builder, &scene, plan.repeats) {
                Ok(row) => {
                    eprintln!(
                        "  {:<40} {:>9.2} ms  identical to CPU: {}",
                        "GPU bins=16,leaf=4", row.timing.median_ms, row.identical
                    );
                    gpu_rows.push(row);
                }
                Err(e) => notes.push(format!("GPU build of {} failed: {e}", scene.name)),
            }
        }
        // The shadow rays start where the primary rays hit: placed once per scene with our
        // tracer over the paper-config tree, then the same rays go to every tracer.
        let bounds = scene.mesh().bounds();
        let reference = Ours::Binned(BuildConfig::paper()).build_mesh(&scene.mesh());
        let reference =
            crate::ours::OurTracer(sahbvh::trace::CpuTracer::new(&reference, &scene.mesh()));
        let sets = RaySets::new(&bounds, plan.image, &reference);
        // The frames timed in alternation are the frame of the target, 1024x768.
        let default = builders.iter().find(|b| b.is_default());
        let frame_preset_name = frame_preset_name();
        let frame_preset = builders.iter().find(|b| b.name() == frame_preset_name);
        let embree_scene = builders.iter().find(|b| b.name() == EMBREE_SCENE);
        let frame_sets = ((default.is_some() || frame_preset.is_some()) && embree_scene.is_some())
            .then(|| RaySets::new(&bounds, FRAME, &reference));
        drop(reference);
        for b in &builders {
            let t0 = Instant::now();
            let repeats = if b.is_slow() {
                plan.sweep_repeats
            } else {
                plan.repeats
            };
            let (timing, peak_bytes, built) = run_builder(b.as_ref(), &scene, repeats);
            let mut stats = None;
            if let Some(bvh) = built.canonical() {
                // Our trees must be valid canonical trees; a broken one fails the run.
                if let Some(leaf) = b.largest_leaf_to_validate() {
                    bvh.validate(&scene.mesh(), leaf)
                        .map_err(|e| format!("{} on {}: {e}", b.name(), scene.name))?;
                }
                stats = Some(bvh.stats(1.0, 1.0));
            }
            let trace = if b.worth_tracing() {
                let t0 = Instant::now();
                built.tracer(&scene).map(|t| {
                    let setup_ms = t0.elapsed().as_secs_f64() * 1e3;
                    trace(t.as_ref(), &sets, timing.median_ms, setup_ms, &one)
                })
            } else {
                None
            };
            eprintln!(
                "  {:<40} {:>9.2} ms  sah {:>8}  {:.1}s",
                b.name(),
                timing.median_ms,
                stats
                    .as_ref()
                    .map_or("-".into(), |s| format!("{:.2}", s.sah)),
                t0.elapsed().as_secs_f64()
            );
            rows.push(Row {
                scene: scene.name.clone(),
                triangles: scene.triangle_count(),
                builder: b.name(),
                family: b.family(),
                is_default: b.is_default(),
                trace_bvh: b.trace_bvh(),
                threads: b.threads(),
                timing,
                peak_bytes,
                stats,
                trace,
            });
        }
        // The default against Embree medium once more, in alternation: the rows above ran
        // minutes apart, and this machine's speed drifts by more than their difference.
        let embree = builders.iter().find(|b| b.name() == EMBREE_MEDIUM);
        if let (Some(a), Some(b)) = (default, embree) {
            let (ia, ib) = (a.prepare(&scene), b.prepare(&scene));
            let p = measure_paired(
                plan.pairs(),
                || a.build(ia.as_ref()),
                || b.build(ib.as_ref()),
            );
            eprintln!(
                "  {} / {}, alternating: {:.3}x ({} pairs)",
                a.name(),
                b.name(),
                p.median_ratio,
                p.pairs
            );
            paired.push(PairedRow {
                scene: scene.name.clone(),
                a: a.name(),
                b: b.name(),
                paired: p,
            });
        }
        // Whole frames, build to shadow rays, of our default config and of the frame preset,
        // each alternating with Embree's scene.
        if let (Some(b), Some(frame_sets)) = (embree_scene, &frame_sets) {
            for a in [default, frame_preset].into_iter().flatten() {
                let builders = [a.as_ref(), b.as_ref()];
                let inputs = builders.map(|b| b.prepare(&scene));
                let (p, parts) = frame_paired(builders, &inputs, frame_sets, plan.pairs());
                eprintln!(
                    "  {} / {}, frames alternating: {:.1} vs {:.1} ms, {:.3}x ({} pairs); {} vs {}",
                    a.name(),
                    b.name(),
                    p.a_median_ms,
                    p.b_median_ms,
                    p.median_ratio,
                    p.pairs,
                    parts[0],
                    parts[1],
                );
                paired_frame.push(PairedFrameRow {
                    scene: scene.name.clone(),
                    a: a.name(),
                    b: b.name(),
                    paired: p,
                    parts,
                });
            }
        }
        // The same for tracing: our default tree and Embree's scene, every ray set traced by
        // one and the other in turn.
        if let (Some(a), Some(b)) = (default, embree_scene) {
            let pairs = plan.pairs();
            let builders = [a.as_ref(), b.as_ref()];
            let inputs = builders.map(|b| b.prepare(&scene));
            if let Some(row) = trace_paired(builders, &inputs, &scene, &sets, pairs) {
                eprintln!(
                    "  {} / {}, tracing alternating: primary {:.3}x (one by one {:.3}x), shadow {:.3}x (one by one {:.3}x), random {:.3}x its speed ({pairs} pairs)",
                    row.a,
                    row.b,
                    1.0 / row.primary.median_ratio,
                    1.0 / row.primary_single.median_ratio,
                    1.0 / row.shadow.median_ratio,
                    1.0 / row.shadow_single.median_ratio,
                    1.0 / row.random.median_ratio,
                );
                paired_trace.push(row);
            }
        }
    }
    let scaling = if args.no_scaling {
        Vec::new()
    } else {
        scaling(&plan, args.no_peers)
    };
    let results = Results {
        rows,
        scaling,
        notes,
        plan,
        wall_s: start.elapsed().as_secs_f64(),
        load_before,
        gpu: gpu_rows,
        gpu_adapter,
        paired,
        paired_trace,
        paired_frame,
    };
    if let Some(path) = &args.json {
        let json = serde_json::to_string_pretty(&json_rows(&results.rows))
            .map_err(|e| format!("JSON rows: {e}"))?;
        std::fs::write(path, json + "\n").map_err(|e| format!("{}: {e}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    let md = crate::report::markdown(&results, args);
    match &args.out {
        Some(path) => {
            let dir = path
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(std::path::Path::new("."));
            std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
            crate::plots::write_all(&results, dir)
                .map_err(|e| format!("plots in {}: {e}", dir.display()))?;
            // Real-GPU figures pasted into the old file survive the rewrite.
            let previous = std::fs::read_to_string(path).ok();
            let md = crate::report::with_kept_section(&md, previous.as_deref());
            std::fs::write(path, &md).map_err(|e| format!("{}: {e}", path.display()))?;
            eprintln!(
                "wrote {} and its plots ({:.0} s)",
                path.display(),
                results.wall_s
            );
        }
        None => println!("{md}"),
    }
    Ok(())
}

/// Whether `b` is one of the rows `--builders` asks for (all when the list is empty): an item
/// names its library, `default` for our default configuration, or a part of its label.
fn selected(b: &dyn Builder, items: &[String]) -> bool {
    items.is_empty()
        || items.iter().any(|item| {
            let item = item.trim();
            let library = b.family().library();
            if ["sahbvh", "embree", "obvhs", "bvh", "parry3d"].contains(&item) {
                item == library
            } else if item == "default" {
                b.is_default()
            } else if item == "frame" {
                b.name() == frame_preset_name()
            } else {
                b.name().contains(item)
            }
        })
}

/// One row of `--json`: the table's figures under names tools can read.
#[derive(serde::Serialize)]
struct JsonRow<'a> {
    scene: &'a str,
    library: &'static str,
    builder: &'a str,
    is_default: bool,
    threads: usize,
    build_ms: f64,
    sah: Option<f64>,
    trace_bvh: Option<String>,
    setup_ms: Option<f64>,
    primary_mrays: Option<f64>,
    shadow_mrays: Option<f64>,
    incoherent_mrays: Option<f64>,
    frame_ms: Option<f64>,
}

fn json_rows(rows: &[Row]) -> Vec<JsonRow<'_>> {
    rows.iter()
        .map(|r| JsonRow {
            scene: &r.scene,
            library: r.family.library(),
            builder: &r.builder,
            is_default: r.is_default,
            threads: r.threads,
            build_ms: r.timing.median_ms,
            sah: r.sah(),
            trace_bvh: r.trace.and(r.trace_bvh).map(|l| l.to_string()),
            setup_ms: r.trace.map(|t| t.setup_ms),
            primary_mrays: r.trace.map(|t| t.primary[0]),
            shadow_mrays: r.trace.map(|t| t.shadow[0]),
            incoherent_mrays: r.trace.map(|t| t.random[0]),
            frame_ms: r.trace.map(|t| t.frame_ms),
        })
        .collect()
}

/// The procedural series: build time against triangle count, per backend.
fn scaling(plan: &Plan, no_peers: bool) -> Vec<ScalingRow> {
    let p = BuildConfig::paper();
    let mut builders: Vec<Box<dyn Builder>> = vec![
        Box::new(Ours::Binned(p)),
        Box::new(Ours::Lbvh(p)),
        Box::new(Ours::Hybrid(p, sahbvh_cpu::hybrid::DEFAULT_CUTOFF)),
    ];
    if !no_peers {
        let mut o = peers::obvhs::Obvhs::presets();
        builders.push(Box::new(o.remove(3)));
        builders.push(Box::new(o.remove(0)));
        builders.push(Box::new(peers::bvh_rs::BvhRs));
        builders.push(Box::new(peers::parry::Parry(
            parry3d::partitioning::BvhBuildStrategy::Binned,
        )));
        builders.extend(
            peers::embree::builders()
                .into_iter()
                .filter(|b| b.name().ends_with("medium")),
        );
    }
    let mut out = Vec::new();
    for &n in plan.series {
        let scene = scenes::soup(n);
        eprintln!("== {} (series)", scene.name);
        for b in &builders {
            let input = b.prepare(&scene);
            let (timing, built) = measure(plan.series_repeats, || b.build(input.as_ref()));
            drop(built);
            eprintln!("  {:<40} {:>9.2} ms", b.name(), timing.median_ms);
            out.push(ScalingRow {
                builder: b.name(),
                family: b.family(),
                triangles: n as usize,
                timing,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every frame of a builder's frame loop traces what a fresh build of the same input
    /// traces, ray for ray: the frame target times the same trees as the rows.
    fn frames_trace_as_fresh_builds(builder: &dyn Builder) {
        let scene = scenes::soup(4000);
        let input = builder.prepare(&scene);
        let fresh = builder.build(input.as_ref());
        let fresh = fresh.tracer(&scene).expect("a traced builder");
        let sets = RaySets::new(&scene.mesh().bounds(), (48, 32), fresh.as_ref());
        let mut frames = builder
            .frame_loop(input.as_ref())
            .unwrap_or_else(|| panic!("{} has a frame loop", builder.name()));
        for frame in 0..3 {
            frames.rebuild();
            let t = frames.tracer();
            for r in sets.primary.iter().chain(&sets.random) {
                let bits = |d: Option<f32>| d.map(f32::to_bits);
                assert_eq!(bits(t.closest(r)), bits(fresh.closest(r)), "frame {frame}");
            }
            for r in &sets.shadow {
                assert_eq!(t.occluded(r), fresh.occluded(r), "frame {frame}");
            }
            let coherent: usize = sets
                .primary
                .chunks(COHERENT_RUN)
                .map(|c| t.closest_coherent(c))
                .sum();
            let expected: usize = sets
                .primary
                .chunks(COHERENT_RUN)
                .map(|c| fresh.closest_coherent(c))
                .sum();
            assert_eq!(coherent, expected, "frame {frame}");
        }
    }

    #[test]
    fn our_frame_loops_trace_as_fresh_builds() {
        for config in [BuildConfig::default(), BuildConfig::frame()] {
            frames_trace_as_fresh_builds(&Ours::Binned(config));
        }
    }

    #[test]
    fn embree_scene_frame_loop_traces_as_fresh_scenes() {
        let Some(scene) = peer_builders()
            .into_iter()
            .find(|b| b.name() == EMBREE_SCENE)
        else {
            eprintln!("Embree not linked: its frame loop is not tested");
            return;
        };
        frames_trace_as_fresh_builds(scene.as_ref());
    }
}
