//! `sahbvh diff`: builds a scene on both backends and compares the trees bit for bit.

use super::args::{ConfigArgs, GpuArgs};
use sahbvh::gpu::{GpuBuilder, Planning, StageTimings, TimedStage, TimingSource};
use sahbvh::kernels::rules;
use sahbvh::kernels::{Aabb, Bin, NodeRecord, PrimRef, SplitDecision};
use sahbvh::{BuildConfig, Bvh, GpuNode, Scene, TriangleMesh};
use std::process::ExitCode;

/// Arguments of `sahbvh diff`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The scenes: .obj or .obj.gz files, generator specs (sphere:20000, soup:100000:seed=7,
    /// terrain:65536) or `default`. Without any: the bundled default scene.
    pub scenes: Vec<String>,
    /// The build parameters.
    #[command(flatten)]
    pub build: ConfigArgs,
    /// How the GPU build runs.
    #[command(flatten)]
    pub gpu: GpuArgs,
    /// After the comparison, time this many more builds on each backend (kernels already
    /// compiled, buffers already allocated) and report the median.
    #[arg(long, default_value_t = 0)]
    pub repeat: u32,
    /// Print only the summary table, a row as each scene finishes (and any difference found).
    #[arg(long)]
    pub quiet: bool,
    /// Who plans the GPU build's levels: the GPU (indirect dispatch, a submission per batch of
    /// levels) or the host (one round trip per level; the split decisions of a differing node
    /// are shown).
    #[arg(long, value_enum, default_value_t = Planning::Gpu)]
    pub planning: Planning,
    /// Also print each backend's schedule counters (levels; for the GPU dispatches, submits,
    /// host waits and the upload time) and list the kernel variants compiled, with their
    /// compile times.
    #[arg(long)]
    pub verbose: bool,
}

/// One scene's outcome, for the summary table.
struct Row {
    scene: String,
    triangles: u32,
    identical: bool,
    cpu_ms: f64,
    gpu_ms: f64,
    timings: Option<StageTimings>,
    /// Why the scene could not be compared.
    error: Option<String>,
}

/// Runs `sahbvh diff`: per scene prints `identical` with the node count and tree hash, or the
/// first differing node; with several scenes (or `--repeat`) a summary table. Exits non-zero
/// when any pair of trees differs.
pub fn run(a: Args) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let config = a.build.resolve()?;
    println!("config {}", config.to_config_string());
    let mut gpu = GpuBuilder::with_options(a.gpu.options(a.planning))?;
    println!(
        "gpu: {}, {:?} planning",
        gpu.context().description(),
        a.planning
    );
    let scenes = if a.scenes.is_empty() {
        vec!["default".to_string()]
    } else {
        a.scenes
    };
    let mut rows = Vec::new();
    if a.quiet {
        print_header();
    }
    for scene in &scenes {
        // One scene failing to load or build does not stop the others.
        let row = diff_scene(scene, &config, &mut gpu, a.repeat, a.quiet, a.verbose);
        let row = row.unwrap_or_else(|e| {
            if !a.quiet {
                println!("error: {e}");
            }
            Row {
                scene: short_name(scene),
                triangles: 0,
                identical: false,
                cpu_ms: f64::NAN,
                gpu_ms: f64::NAN,
                timings: None,
                error: Some(e.to_string()),
            }
        });
        if a.quiet {
            print_row(&row);
            std::io::Write::flush(&mut std::io::stdout())?;
        }
        rows.push(row);
    }
    if a.quiet {
        print_footer(&rows);
    } else if rows.len() > 1 || a.repeat > 0 {
        println!();
        print_header();
        rows.iter().for_each(print_row);
        print_footer(&rows);
    }
    if a.verbose {
        println!("kernels compiled:");
        for (key, ms) in gpu.compiled_variants() {
            println!("  {key} ({ms:.1} ms)");
        }
    }
    Ok(if rows.iter().all(|r| r.identical) {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// The file name of a scene path (the whole spec for generated scenes).
fn short_name(scene: &str) -> String {
    scene.rsplit('/').next().unwrap_or(scene).to_string()
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

fn print_header() {
    let stages: Vec<&str> = TimedStage::ALL.iter().map(|s| s.name()).collect();
    println!(
        "| scene | triangles | GPU build ms | {} | host planning ms | CPU build ms | identical |",
        stages.join(" | ")
    );
    println!(
        "|---|---:|---:|{}---:|---:|---|",
        "---:|".repeat(stages.len())
    );
}

fn print_row(r: &Row) {
    let per_stage: Vec<String> = TimedStage::ALL
        .iter()
        .map(|s| {
            r.timings
                .as_ref()
                .and_then(|t| t.stage_ms(*s))
                .map_or("-".into(), |ms| format!("{ms:.2}"))
        })
        .collect();
    let planning = r
        .timings
        .as_ref()
        .map_or("-".into(), |t| format!("{:.2}", t.host_planning_ms));
    let verdict = match (&r.error, r.identical) {
        (Some(e), _) => format!("ERROR: {e}"),
        (None, true) => "yes".into(),
        (None, false) => "NO".into(),
    };
    println!(
        "| {} | {} | {:.2} | {} | {planning} | {:.2} | {verdict} |",
        r.scene,
        r.triangles,
        r.gpu_ms,
        per_stage.join(" | "),
        r.cpu_ms,
    );
}

fn print_footer(rows: &[Row]) {
    let source = match rows
        .iter()
        .find_map(|r| r.timings.as_ref())
        .map(|t| t.source)
    {
        Some(TimingSource::HostWall) => {
            "GPU stages not timed (--timestamps off or no timestamp queries)"
        }
        _ => "GPU stage ms from timestamps",
    };
    println!("({source}; GPU build ms is host wall time: uploads, every level, summary read-backs; medians)");
}

fn diff_scene(
    scene: &str,
    config: &BuildConfig,
    gpu: &mut GpuBuilder,
    repeat: u32,
    quiet: bool,
    verbose: bool,
) -> Result<Row, Box<dyn std::error::Error>> {
    let say = |line: String| {
        if !quiet {
            println!("{line}");
        }
    };
    let loaded = Scene::load(scene)?;
    let mesh = loaded.mesh();
    mesh.check()?;
    say(String::new());
    say(format!(
        "scene {scene} ({} triangles)",
        mesh.triangle_count()
    ));
    let cpu = sahbvh::backend::build_cpu(&mesh, config)?;
    say(format!(
        "cpu: {} threads, {:.2} ms",
        cpu.threads, cpu.build_ms
    ));
    if verbose {
        say(format!(
            "cpu {}",
            super::build::schedule_line(&cpu.counters, None)
        ));
    }
    gpu.set_record_decisions(true);
    let outcome = gpu.build(&mesh, config)?;
    let gpu_tree = gpu.read_back()?;
    say(format!(
        "gpu: {:.2} ms; {}",
        outcome.build_ms, outcome.timings
    ));
    if verbose {
        say(format!(
            "gpu {}",
            super::build::schedule_line(&outcome.counters, Some(outcome.upload_ms))
        ));
    }
    let identical = cpu.bvh == gpu_tree;
    if identical {
        say(format!(
            "identical: {} nodes, digest {}",
            gpu_tree.nodes.len(),
            gpu_tree.digest()
        ));
    } else {
        println!("scene {scene}:");
        report_difference(&cpu.bvh, &gpu_tree, gpu, &mesh, config);
    }
    let (mut cpu_ms, mut gpu_ms, mut timings) = (
        vec![cpu.build_ms],
        vec![outcome.build_ms],
        vec![outcome.timings],
    );
    if repeat > 0 {
        gpu.set_record_decisions(false);
        (cpu_ms, gpu_ms, timings) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..repeat {
            cpu_ms.push(sahbvh::backend::build_cpu(&mesh, config)?.build_ms);
            let o = gpu.build(&mesh, config)?;
            gpu_ms.push(o.build_ms);
            timings.push(o.timings);
        }
    }
    // The stage times of the run with the median GPU time.
    let gpu_median = median(gpu_ms.clone());
    let at = gpu_ms
        .iter()
        .position(|ms| *ms == gpu_median)
        .expect("the median is a sample");
    Ok(Row {
        scene: short_name(scene),
        triangles: mesh.triangle_count(),
        identical,
        cpu_ms: median(cpu_ms),
        gpu_ms: gpu_median,
        timings: Some(timings.swap_remove(at)),
        error: None,
    })
}

/// Prints where two trees of the same scene first differ.
fn report_difference(
    cpu_tree: &Bvh,
    gpu_tree: &Bvh,
    gpu: &GpuBuilder,
    mesh: &TriangleMesh,
    config: &BuildConfig,
) {
    println!(
        "DIFFERENT: cpu {} nodes (digest {}), gpu {} nodes (digest {})",
        cpu_tree.nodes.len(),
        cpu_tree.digest(),
        gpu_tree.nodes.len(),
        gpu_tree.digest()
    );
    match gpu_tree.validate(mesh, config.max_leaf) {
        Ok(()) => println!("the gpu tree is a valid tree of the scene"),
        Err(e) => println!("the gpu tree is not a valid tree of the scene: {e}"),
    }
    // Boxes can agree while triangle sets do not: the first node whose triangles differ is
    // where the trees really diverge.
    let (cpu_sets, gpu_sets) = (subtree_counts(cpu_tree), subtree_counts(gpu_tree));
    if let Some(i) = (0..cpu_sets.len().min(gpu_sets.len())).find(|&i| cpu_sets[i] != gpu_sets[i]) {
        println!(
            "first node with different triangles: {i} (path {}): cpu {} triangles, gpu {}",
            display_path(&cpu_tree.path_to(i as u32)),
            cpu_sets[i],
            gpu_sets[i]
        );
    }
    let first = (0..cpu_tree.nodes.len().max(gpu_tree.nodes.len()))
        .find(|&i| cpu_tree.nodes.get(i) != gpu_tree.nodes.get(i));
    match first {
        Some(i) => {
            let i = i as u32;
            let path = if (i as usize) < cpu_tree.nodes.len() {
                cpu_tree.path_to(i)
            } else {
                gpu_tree.path_to(i)
            };
            println!(
                "first differing node {i} (path from the root: {})",
                display_path(&path)
            );
            println!("  cpu: {}", describe(cpu_tree.nodes.get(i as usize)));
            println!("  gpu: {}", describe(gpu_tree.nodes.get(i as usize)));
            // A node differs because of its own box or because its parent split differently.
            let parent = parent_of(cpu_tree, i);
            if let Some(p) = parent {
                for (name, t) in [("cpu", cpu_tree), ("gpu", gpu_tree)] {
                    let c = t.nodes[p as usize].child_or_first as usize;
                    println!(
                        "  {name} children of {p}: {c} = {}; {} = {}",
                        describe(t.nodes.get(c)),
                        c + 1,
                        describe(t.nodes.get(c + 1))
                    );
                }
            }
            for (what, node) in [("node", Some(i)), ("parent", parent)] {
                let Some(node) = node else { continue };
                if let Some(d) = rules_decision(cpu_tree, mesh, node, config) {
                    println!(
                        "  {what} {node} split by the rules on the cpu tree: {}",
                        show_decision(&d)
                    );
                }
                match gpu.recorded_decision(node) {
                    Some(d) => println!("  {what} {node} split on the gpu: {}", show_decision(&d)),
                    None if gpu.planning() == Planning::Gpu => println!(
                        "  {what} {node} split on the gpu: not recorded (--planning host records \
                         every split decision)"
                    ),
                    None => {
                        println!("  {what} {node} split on the gpu: not recorded (not split there)")
                    }
                }
            }
        }
        None => {
            let i = (0..cpu_tree.prim_indices.len())
                .find(|&i| cpu_tree.prim_indices.get(i) != gpu_tree.prim_indices.get(i))
                .unwrap_or(0);
            let leaf = cpu_tree.nodes.iter().position(|n| {
                n.is_leaf() && (n.child_or_first..n.child_or_first + n.count).contains(&(i as u32))
            });
            println!(
                "nodes equal; prim_indices differ first at {i}: cpu {:?}, gpu {:?} (leaf {})",
                cpu_tree.prim_indices.get(i),
                gpu_tree.prim_indices.get(i),
                leaf.map_or("?".into(), |l| format!(
                    "{l}, path {}",
                    display_path(&cpu_tree.path_to(l as u32))
                ))
            );
        }
    }
}

/// Triangles below every node.
fn subtree_counts(bvh: &Bvh) -> Vec<u32> {
    let mut counts: Vec<u32> = bvh.nodes.iter().map(|n| n.count).collect();
    // Children have higher indices than their parents (canonical order).
    for i in (0..bvh.nodes.len()).rev() {
        let n = &bvh.nodes[i];
        if !n.is_leaf() {
            let c = n.child_or_first as usize;
            counts[i] =
                counts.get(c).copied().unwrap_or(0) + counts.get(c + 1).copied().unwrap_or(0);
        }
    }
    counts
}

fn display_path(p: &str) -> &str {
    if p.is_empty() {
        "root"
    } else {
        p
    }
}

/// One node of a tree as the difference reports print it.
pub(crate) fn describe(n: Option<&GpuNode>) -> String {
    match n {
        None => "absent".into(),
        Some(n) if n.is_leaf() => format!(
            "leaf of {} triangles from prim_indices[{}], box {:?}..{:?}",
            n.count, n.child_or_first, n.min, n.max
        ),
        Some(n) => format!(
            "inner, children {} and {}, box {:?}..{:?}",
            n.child_or_first,
            n.child_or_first + 1,
            n.min,
            n.max
        ),
    }
}

fn show_decision(d: &SplitDecision) -> String {
    if d.axis == SplitDecision::INDEX_BIT {
        format!("index-bit fallback on bit {}", d.split)
    } else {
        format!(
            "axis {}, after bin {} of round {} ({} left, {} right)",
            ["x", "y", "z"][d.axis as usize],
            d.split,
            d.round,
            d.left_count,
            d.right_count
        )
    }
}

fn parent_of(bvh: &Bvh, i: u32) -> Option<u32> {
    bvh.nodes
        .iter()
        .position(|n| !n.is_leaf() && (n.child_or_first == i || n.child_or_first + 1 == i))
        .map(|p| p as u32)
}

/// The split the rules choose for inner node `node` of `bvh`, recomputed from the triangles
/// below it exactly as the executors' steps do (record bounds, binning and split search, round
/// 0 and the refinement rounds).
fn rules_decision(
    bvh: &Bvh,
    mesh: &TriangleMesh,
    node: u32,
    config: &BuildConfig,
) -> Option<SplitDecision> {
    let n = bvh.nodes.get(node as usize)?;
    if n.is_leaf() {
        return None;
    }
    let mut stack = vec![node];
    let mut refs = Vec::new();
    while let Some(x) = stack.pop() {
        let m = &bvh.nodes[x as usize];
        if m.is_leaf() {
            for &t in
                &bvh.prim_indices[m.child_or_first as usize..(m.child_or_first + m.count) as usize]
            {
                refs.push(PrimRef::new(t, &mesh.triangle_aabb(t)));
            }
        } else {
            stack.extend([m.child_or_first, m.child_or_first + 1]);
        }
    }
    let mut rec = NodeRecord::empty(node, 0, refs.len() as u32);
    for r in &refs {
        rec.add_ref(r);
    }
    // Round 0, then the refinement rounds of a node of at least `refine_from` triangles.
    let count = refs.len() as u32;
    let refined = config.refine > 0 && count >= config.refine_from;
    let fractions = rules::bin_fractions(config.bins);
    let mut search = rules::SplitSearch::new(config.bins, refined).within(config.refine_within);
    let b = config.bins as usize;
    let mut index_bits = 0;
    for r in &refs {
        index_bits |= r.triangle ^ rec.min_triangle;
    }
    let rounds = if refined { config.refine } else { 0 };
    for _ in 0..=rounds {
        let binning = search.binning(&rec.centroid_bounds(), &fractions);
        let mut bins = vec![Bin::EMPTY; 3 * b];
        for r in &refs {
            let bb: Aabb = r.aabb();
            for (axis, k) in binning.bins_of(&bb).into_iter().enumerate() {
                bins[axis * b + k as usize].add(&bb);
            }
        }
        search.add_round(&bins, &rec.tri_bounds(), count);
    }
    Some(search.decision(count, index_bits))
}
