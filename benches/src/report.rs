//! The markdown report: tables, ratios against the peers, targets, the paper's table, and a
//! short reading of the trade, all computed from the run's numbers.

use crate::builders::Family;
use crate::run::{Results, Row};
use crate::Args;
use std::fmt::Write;

/// `69451` -> `69K`, `4000000` -> `4M` (powers of 1000, for labels).
pub fn count_label(n: usize) -> String {
    if n >= 1_000_000 && n.is_multiple_of(1_000_000) {
        format!("{}M", n / 1_000_000)
    } else if n >= 1000 {
        format!("{}K", (n + 500) / 1000)
    } else {
        n.to_string()
    }
}

/// `32768` -> `32K`, `4194304` -> `4M` (powers of 1024, as `BuildConfig::parse` reads them).
pub fn pow2_label(n: u32) -> String {
    if n >= 1 << 20 && n.is_multiple_of(1 << 20) {
        format!("{}M", n >> 20)
    } else if n >= 1024 && n.is_multiple_of(1024) {
        format!("{}K", n / 1024)
    } else {
        n.to_string()
    }
}

/// Today's date (UTC) as `YYYY-MM-DD`, from the system clock.
pub fn today() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs()) as i64;
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = secs.div_euclid(86_400) + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}")
}

/// The 1-minute load average (Linux), to show how busy the shared machine was.
pub fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// CPU model and core count from `lscpu` (or the thread count when `lscpu` is missing).
pub fn machine() -> String {
    let out = std::process::Command::new("lscpu")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok());
    let field = |name: &str| {
        out.as_deref()?
            .lines()
            .find(|l| l.trim_start().starts_with(name))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
    };
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    match field("Model name") {
        Some(model) => format!(
            "{model}, {} CPUs ({} cores per socket, {} threads per core), rayon threads: {threads}",
            field("CPU(s)").unwrap_or_default(),
            field("Core(s) per socket").unwrap_or_default(),
            field("Thread(s) per core").unwrap_or_default(),
        ),
        None => format!("unknown CPU (no lscpu), {threads} hardware threads"),
    }
}

fn opt<T>(v: Option<T>, f: impl Fn(T) -> String) -> String {
    v.map_or_else(|| "–".into(), f)
}

/// The row of our paper configuration on a scene.
pub fn paper_row<'a>(rows: &'a [Row], scene: &str) -> Option<&'a Row> {
    rows.iter()
        .find(|r| r.scene == scene && r.family == Family::Ours && r.builder == "bins=16,leaf=4")
}

fn scene_table(out: &mut String, rows: &[&Row]) {
    let traced = rows.iter().any(|r| r.trace.is_some());
    out.push_str("| builder | threads | build ms: median (min–max) | Mtris/s | peak heap MiB | SAH | nodes | leaves | depth |");
    if traced {
        out.push_str(" primary Mrays/s (all / 1 thr) | shadow | random | frame ms |");
    }
    out.push('\n');
    out.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    if traced {
        out.push_str("---:|---:|---:|---:|");
    }
    out.push('\n');
    for r in rows {
        let s = r.stats.as_ref();
        let _ = write!(
            out,
            "| {} | {} | {:.1} ({:.1}–{:.1}) | {:.2} | {} | {} | {} | {} | {} |",
            r.builder,
            r.threads,
            r.timing.median_ms,
            r.timing.min_ms,
            r.timing.max_ms,
            r.mtris_per_s(),
            opt(r.peak_bytes, |b| format!(
                "{:.1}",
                b as f64 / (1 << 20) as f64
            )),
            opt(s, |s| format!("{:.2}", s.sah)),
            opt(s, |s| s.nodes.to_string()),
            opt(s, |s| s.leaves.to_string()),
            opt(s, |s| s.depth.to_string()),
        );
        if traced {
            let _ = match &r.trace {
                Some(t) => write!(
                    out,
                    " {:.2} / {:.2} | {:.2} / {:.2} | {:.2} / {:.2} | {:.1} |",
                    t.primary[0],
                    t.primary[1],
                    t.shadow[0],
                    t.shadow[1],
                    t.random[0],
                    t.random[1],
                    t.frame_ms
                ),
                None => write!(out, " – | – | – | – |"),
            };
        }
        out.push('\n');
    }
}

fn pct(new: f64, base: f64) -> f64 {
    100.0 * (new - base) / base
}

/// The whole report.
pub fn markdown(res: &Results, args: &Args) -> String {
    let mut out = String::new();
    let mode = if res.plan.full { "--full" } else { "--quick" };
    let _ = writeln!(out, "# sahbvh benchmark results\n");
    let _ = writeln!(
        out,
        "Generated by `cargo run --release -p sahbvh-benches -- --scenes {} {mode} --out {}` \
         (do not edit by hand; rerun the command). Run took {:.0} s.\n",
        args.scenes.display(),
        args.out
            .as_ref()
            .map_or("<stdout>".into(), |p| p.display().to_string()),
        res.wall_s
    );
    let _ = writeln!(out, "- date: {}", today());
    let _ = writeln!(out, "- machine: {}", machine());
    let _ = writeln!(
        out,
        "- machine load (1-minute load average) at the start and the end of the run: {} and {} — this \
         machine is shared; a load above its core count means the timings include waiting for a core",
        opt(res.load_before, |l| format!("{l:.1}")),
        opt(load_average(), |l| format!("{l:.1}"))
    );
    let _ = writeln!(out, "- GPU adapter: {}", res.gpu_adapter);
    let _ = writeln!(
        out,
        "- build timing: {} warm-up + {} measured runs per entry (slow ones: full sweep, obvhs slow_build, \
         Embree high: {}), median and min–max; peak heap: the most live heap bytes above the start during one \
         build, result included (a counting wrapper of Rust's global allocator; Embree allocates outside it: –)",
        res.plan.repeats.warmup,
        res.plan.repeats.measured,
        res.plan.sweep_repeats.measured
    );
    let _ = writeln!(
        out,
        "- SAH: ONE function for every tree, `Bvh::stats(k_t = 1, k_i = 1)`: (sum over inner nodes of SA(n) \
         + sum over leaves of SA(n) * triangles(n)) / SA(root). Every peer tree is converted to our canonical \
         form first (`Bvh::from_tree` over its public node structure); trees with spatial splits \
         (obvhs slow_build, Embree high) count duplicated references. Embree's scene BVH is private: no SAH."
    );
    let _ = writeln!(
        out,
        "- tracing: {}x{} primary rays (pinhole, 60° fov, eye inside the box near an upper corner, looking at the \
         centre), one shadow ray per primary hit towards a point light below the top centre, as many random rays \
         (origin uniform in the box, direction uniform); each library's own traversal; `bvh` and `parry3d` \
         intersect triangles with the bench's one Möller–Trumbore, obvhs and Embree with their own. Frame ms = \
         build + primary and shadow rays of a 1024x768 frame at the all-thread rates.",
        res.plan.image.0, res.plan.image.1
    );
    let _ = writeln!(
        out,
        "- our tracer: `sahbvh::trace::CpuTracer` (rayon, ordered traversal, watertight triangle test) over \
         the 8-wide BVH collapsed from each tree (SIMD box tests, triangles four to a pack in leaf order); \
         its setup (the collapse) is added to our frame time. The rows `..., binary trace` and \
         `..., wide4 trace` trace the default config's tree through the binary and the 4-wide layout. Rows \
         whose tree equals another's (tier thresholds, one thread) are not traced again."
    );
    let _ = writeln!(
        out,
        "- inputs: every library gets the triangles in the form its API takes (prepared untimed); whatever it \
         derives from them (boxes, Morton codes) is timed. Ours: `sahbvh_cpu::build(mesh, config)` including \
         the mesh check and reference creation."
    );
    for n in &res.notes {
        let _ = writeln!(out, "- note: {n}");
    }
    out.push('\n');

    let mut scenes: Vec<&str> = Vec::new();
    for r in &res.rows {
        if !scenes.contains(&r.scene.as_str()) {
            scenes.push(&r.scene);
        }
    }

    // Targets, first: they are what the numbers are for.
    let _ = writeln!(out, "## Targets (measured in this run)\n");
    targets(&mut out, res);

    let _ = writeln!(out, "\n## Per scene\n");
    for s in &scenes {
        let rows: Vec<&Row> = res.rows.iter().filter(|r| r.scene == *s).collect();
        let _ = writeln!(out, "### {s} ({} triangles)\n", rows[0].triangles);
        scene_table(&mut out, &rows);
        let _ = writeln!(out, "\n![build time vs SAH, {s}](pareto-{s}.svg)\n");
        ratios(&mut out, res, s);
    }

    if !res.gpu.is_empty() {
        gpu_table(&mut out, res);
    }

    let _ = writeln!(out, "## Reading the trade\n");
    reading(&mut out, res, &scenes);

    let _ = writeln!(out, "\n## Scaling (procedural soup series)\n");
    if res.scaling.is_empty() {
        let _ = writeln!(out, "Not run (`--no-scaling`).");
    } else {
        scaling_table(&mut out, res);
        let _ = writeln!(out, "\n![build time vs triangles](scaling.svg)\n");
    }

    let _ = writeln!(out, "## The paper's table beside ours\n");
    paper(&mut out, res);
    out
}

fn ratios(out: &mut String, res: &Results, scene: &str) {
    let Some(ours) = paper_row(&res.rows, scene) else {
        return;
    };
    let peers: Vec<&Row> = res
        .rows
        .iter()
        .filter(|r| r.scene == scene && r.family.is_peer())
        .collect();
    if peers.is_empty() {
        return;
    }
    let _ = writeln!(
        out,
        "Ours (bins=16, leaf=4) / peer: build time ratio (< 1: we build faster), SAH ratio (< 1: our tree is \
         cheaper).\n\n| peer | build ours/peer | SAH ours/peer |\n|---|---:|---:|"
    );
    for p in peers {
        let _ = writeln!(
            out,
            "| {} | {:.2} | {} |",
            p.builder,
            ours.timing.median_ms / p.timing.median_ms,
            opt(ours.sah().zip(p.sah()), |(a, b)| format!("{:.3}", a / b))
        );
    }
    out.push('\n');
}

/// The row of the default config (the paper's plus two refinement rounds) on `scene`.
fn default_row<'a>(rows: &'a [Row], scene: &str) -> Option<&'a Row> {
    rows.iter().find(|r| {
        r.scene == scene && r.family == Family::Ours && r.builder == "bins=16,leaf=4,refine=2"
    })
}

/// The quality target: the default config's SAH within 3% of the full sweep's, per scene.
fn quality_target(out: &mut String, res: &Results) {
    for scene in ["bunny", "sponza", "sibenik", "conference"] {
        let sweep = res
            .rows
            .iter()
            .find(|r| r.scene == scene && r.builder.starts_with("full sweep SAH, leaf=4"));
        let (Some(d), Some(p), Some(w)) = (
            default_row(&res.rows, scene),
            paper_row(&res.rows, scene),
            sweep,
        ) else {
            continue;
        };
        let (Some(ds), Some(ps), Some(ws)) = (d.sah(), p.sah(), w.sah()) else {
            continue;
        };
        let _ = writeln!(
            out,
            "- Quality target on {scene}, default config (refine=2) SAH / full sweep SAH <= 1.03: **{:.4}** — {} \
             (paper config {:.4}; default build {:.1} ms vs paper {:.1} ms, {:.2}x).",
            ds / ws,
            if ds / ws <= 1.03 { "met" } else { "NOT met" },
            ps / ws,
            d.timing.median_ms,
            p.timing.median_ms,
            d.timing.median_ms / p.timing.median_ms
        );
    }
}

fn targets(out: &mut String, res: &Results) {
    quality_target(out, res);
    let scene = "conference";
    let Some(ours) = paper_row(&res.rows, scene) else {
        let _ = writeln!(out, "Conference was not in this run: no target check.");
        return;
    };
    let best_ours = res
        .rows
        .iter()
        .filter(|r| r.scene == scene && r.family == Family::Ours && r.threads > 1)
        .min_by(|a, b| a.timing.median_ms.total_cmp(&b.timing.median_ms))
        .unwrap_or(ours);
    let _ = writeln!(
        out,
        "- Build-speed target, CPU binned build of conference (bins=16, leaf=4) with {} threads >= 6 Mtris/s: \
         **{:.2} Mtris/s** ({:.1} ms) — {}. Fastest binned configuration: {} at {:.2} Mtris/s.",
        ours.threads,
        ours.mtris_per_s(),
        ours.timing.median_ms,
        if ours.mtris_per_s() >= 6.0 { "met" } else { "NOT met" },
        best_ours.builder,
        best_ours.mtris_per_s()
    );
    if let Some(d) = default_row(&res.rows, scene) {
        let _ = writeln!(
            out,
            "- The same with the default config (refine=2): **{:.2} Mtris/s** ({:.1} ms) — {}.",
            d.mtris_per_s(),
            d.timing.median_ms,
            if d.mtris_per_s() >= 6.0 {
                "met"
            } else {
                "NOT met"
            }
        );
    }
    let peer = |name: &str| {
        res.rows
            .iter()
            .find(|r| r.scene == scene && r.builder == name)
    };
    match peer("embree rtcBuildBVH medium") {
        Some(e) => {
            let faster = ours.timing.median_ms < e.timing.median_ms;
            let no_worse = ours.sah().zip(e.sah()).is_some_and(|(a, b)| a <= b);
            let _ = writeln!(
                out,
                "- Faster than Embree's medium-quality builder at no worse SAH: ours {:.1} ms, SAH {} vs Embree {:.1} ms, \
                 SAH {} — {}.",
                ours.timing.median_ms,
                opt(ours.sah(), |s| format!("{s:.2}")),
                e.timing.median_ms,
                opt(e.sah(), |s| format!("{s:.2}")),
                if faster && no_worse { "met" } else { "NOT met" }
            );
        }
        None => {
            let _ = writeln!(out, "- Embree comparison: Embree was not in this run.");
        }
    }
    // Rust peers at equal or better SAH than ours.
    let ours_sah = ours.sah().unwrap_or(f64::INFINITY);
    let rust: Vec<&Row> = res
        .rows
        .iter()
        .filter(|r| {
            r.scene == scene && matches!(r.family, Family::Obvhs | Family::BvhRs | Family::Parry)
        })
        .collect();
    for p in rust {
        let Some(ps) = p.sah() else { continue };
        let verdict = if ps <= ours_sah * 1.0 {
            if ours.timing.median_ms < p.timing.median_ms {
                "we build faster (target met)".to_string()
            } else {
                "its tree is at least as good AND it builds faster (target NOT met)".to_string()
            }
        } else if p.timing.median_ms < ours.timing.median_ms {
            "builds faster with a worse tree (not in our quality class)".to_string()
        } else {
            "slower and worse".to_string()
        };
        let _ = writeln!(
            out,
            "- vs {}: {:.1} ms, SAH {:.2} (ours {:.1} ms, {:.2}): {verdict}.",
            p.builder, p.timing.median_ms, ps, ours.timing.median_ms, ours_sah
        );
    }
    tracing_target(out, res, scene, ours);
}

/// Our tracer against each Rust peer whose tree is in our quality class (SAH within 10% of
/// ours either way), per ray kind, on all threads.
fn tracing_target(out: &mut String, res: &Results, scene: &str, ours: &Row) {
    let (Some(ot), Some(os)) = (ours.trace, ours.sah()) else {
        let _ = writeln!(
            out,
            "- Tracing: our paper-config tree was not traced in this run."
        );
        return;
    };
    let peers: Vec<&Row> = res
        .rows
        .iter()
        .filter(|r| {
            r.scene == scene && matches!(r.family, Family::Obvhs | Family::BvhRs | Family::Parry)
        })
        .filter(|r| r.trace.is_some() && r.sah().is_some_and(|s| (s / os - 1.0).abs() <= 0.10))
        .collect();
    if peers.is_empty() {
        let _ = writeln!(
            out,
            "- Tracing: no traced Rust peer has a tree within 10% of our SAH ({os:.2})."
        );
        return;
    }
    for p in peers {
        let pt = p.trace.expect("filtered");
        let kinds = [
            ("primary", ot.primary[0], pt.primary[0]),
            ("shadow", ot.shadow[0], pt.shadow[0]),
            ("random", ot.random[0], pt.random[0]),
        ];
        let wins = kinds.iter().filter(|k| k.1 > k.2).count();
        let detail: Vec<String> = kinds
            .iter()
            .map(|k| format!("{} {:.2} vs {:.2}", k.0, k.1, k.2))
            .collect();
        let _ = writeln!(
            out,
            "- Tracing vs {} (SAH {:.2}, same class as ours {os:.2}), Mrays/s all threads, ours vs theirs: {} — {}.",
            p.builder,
            p.sah().unwrap_or(f64::NAN),
            detail.join(", "),
            if wins == 3 { "faster on all three (target met)".to_string() } else { format!("faster on {wins} of 3 (target NOT met)") }
        );
    }
}

fn reading(out: &mut String, res: &Results, scenes: &[&str]) {
    for s in scenes {
        let Some(base) = paper_row(&res.rows, s) else {
            continue;
        };
        let (Some(bsah), bms) = (base.sah(), base.timing.median_ms) else {
            continue;
        };
        let mut parts = Vec::new();
        for bins in [4, 8, 32, 64] {
            let name = format!("bins={bins},leaf=4");
            if let Some(r) = res.rows.iter().find(|r| r.scene == *s && r.builder == name) {
                let (dsah, dms) = (
                    pct(r.sah().unwrap_or(bsah), bsah),
                    pct(r.timing.median_ms, bms),
                );
                parts.push(format!(
                    "{bins} bins: SAH {dsah:+.1}%, build time {dms:+.1}%"
                ));
            }
        }
        let mut line = format!("- {s}, against 16 bins: {}", parts.join("; "));
        for (label, prefix) in [
            ("the full sweep", "full sweep"),
            ("the LBVH", "LBVH"),
            ("the hybrid", "hybrid"),
        ] {
            if let Some(r) = res
                .rows
                .iter()
                .find(|r| r.scene == *s && r.builder.starts_with(prefix))
            {
                let _ = write!(
                    line,
                    "; {label}: SAH {:+.1}%, build time {:+.1}%",
                    pct(r.sah().unwrap_or(bsah), bsah),
                    pct(r.timing.median_ms, bms)
                );
            }
        }
        let _ = writeln!(out, "{line}.");
    }
}

fn gpu_table(out: &mut String, res: &Results) {
    let _ = writeln!(
        out,
        "## GPU backend ({})\n\nbins=16, leaf=4; build ms is host wall time (uploads, every level, summary \
         read-backs; kernel compilation in the warm-up); stages from GPU timestamps, summed over levels.\n",
        res.gpu_adapter
    );
    let stages = sahbvh::gpu::TimedStage::ALL;
    let _ = write!(
        out,
        "| scene | triangles | build ms: median (min–max) | Mtris/s |"
    );
    for s in stages {
        let _ = write!(out, " {} ms |", s.name());
    }
    let _ = writeln!(out, " host planning ms | tree identical to CPU |");
    let _ = write!(out, "|---|---:|---:|---:|");
    for _ in stages {
        out.push_str("---:|");
    }
    out.push_str("---:|---|\n");
    for r in &res.gpu {
        let _ = write!(
            out,
            "| {} | {} | {:.2} ({:.2}–{:.2}) | {:.2} |",
            r.scene,
            r.triangles,
            r.timing.median_ms,
            r.timing.min_ms,
            r.timing.max_ms,
            r.triangles as f64 / r.timing.median_ms / 1e3
        );
        for s in stages {
            let _ = write!(
                out,
                " {} |",
                opt(r.stages.stage_ms(s), |v| format!("{v:.2}"))
            );
        }
        let _ = writeln!(
            out,
            " {:.2} | {} |",
            r.stages.host_planning_ms,
            if r.identical { "yes" } else { "NO" }
        );
    }
    out.push('\n');
}

fn scaling_table(out: &mut String, res: &Results) {
    let mut sizes: Vec<usize> = res.scaling.iter().map(|r| r.triangles).collect();
    sizes.dedup();
    let mut names: Vec<&str> = Vec::new();
    for r in &res.scaling {
        if !names.contains(&r.builder.as_str()) {
            names.push(&r.builder);
        }
    }
    let _ = write!(
        out,
        "Build ms (median) of `sahbvh::procedural::soup(n)` (default seed; K = 1024, M = 1024²).\n\n| builder |"
    );
    for n in &sizes {
        let _ = write!(out, " {} |", pow2_label(*n as u32));
    }
    let _ = write!(out, "\n|---|");
    for _ in &sizes {
        out.push_str("---:|");
    }
    out.push('\n');
    for name in names {
        let _ = write!(out, "| {name} |");
        for n in &sizes {
            let v = res
                .scaling
                .iter()
                .find(|r| r.builder == name && r.triangles == *n);
            let _ = write!(
                out,
                " {} |",
                opt(v, |r| format!("{:.1}", r.timing.median_ms))
            );
        }
        out.push('\n');
    }
}

fn paper(out: &mut String, res: &Results) {
    let _ = writeln!(
        out,
        "The paper (GTX 480, OpenCL; build time, then trace frame rate) next to this run (CPU, this machine, \
         bins=16, leaf=4 — the paper's parameters). Different hardware and, for Conference, a different \
         version of the model (the paper's has 284K triangles, ours 331K): read the orders of magnitude, not \
         the ratios.\n\n| scene | triangles | Lauterbach 2009 (GPU) | Wald 2012 (MIC) | paper (GPU) | sahbvh CPU, this run |\n|---|---|---|---|---|---|"
    );
    let ours = |s: &str| {
        paper_row(&res.rows, s).map_or("not in this run".into(), |r| {
            format!(
                "{:.0} ms ({} threads, {} tris)",
                r.timing.median_ms,
                r.threads,
                count_label(r.triangles)
            )
        })
    };
    let _ = writeln!(out, "| Fairy Forest | 174K | 488 ms, 21.7 FPS | 31 ms, 29 FPS | 40 ms, 25 FPS | not available (scene not shipped) |");
    let _ = writeln!(
        out,
        "| Conference | 284K | 477 ms, 24.5 FPS | 42 ms, 46 FPS | 68 ms, 36 FPS | {} |",
        ours("conference")
    );
    let _ = writeln!(
        out,
        "| Welsh dragon | 2.2M | – | – | 362 ms, 19.6 FPS | Stanford dragon 871K: {} |",
        ours("dragon")
    );
    let _ = writeln!(
        out,
        "| Cathedral | 3.2M | – | – | 697 ms, 14 FPS | Sibenik 75K: {} |",
        ours("sibenik")
    );
}

/// The line of `RESULTS.md` after which the figures are carried by hand (runs of the packaged
/// real-GPU check on machines this benchmark does not run on): a rerun keeps all of it.
pub const KEPT_MARKER: &str = "<!-- real-GPU figures: kept across benchmark reruns -->";

/// The section a new `RESULTS.md` starts its hand-carried part with.
const KEPT_INTRO: &str = "## Real-GPU figures\n\n\
Pasted from `gpu-check.md` of the packaged real-GPU check (`benches/gpu-pack.sh DIR` on a \
development machine, then `DIR/run.sh OUTDIR` on the GPU machine; see `docs/gpu-check.md`), \
newest first, each under its heading naming the card, the driver and the date. Everything from \
the marker line above on is kept when the benchmark rewrites this file.\n";

/// `generated` followed by the hand-carried part of `previous` (the file being replaced): from
/// [`KEPT_MARKER`] to its end, or a fresh marker and introduction when it has none.
pub fn with_kept_section(generated: &str, previous: Option<&str>) -> String {
    let kept = previous
        .and_then(|p| p.find(KEPT_MARKER).map(|at| p[at..].to_string()))
        .unwrap_or_else(|| format!("{KEPT_MARKER}\n{KEPT_INTRO}"));
    format!("{}\n\n{kept}", generated.trim_end())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rerun_keeps_the_hand_carried_section_word_for_word() {
        let first = with_kept_section("# results\nold figures\n", None);
        assert!(first.starts_with("# results\nold figures\n\n"));
        assert!(first.contains(KEPT_MARKER) && first.contains("## Real-GPU figures"));
        let pasted = format!("{first}\n### GPU check: NVIDIA H100, 2026-12-16\n| a | b |\n");
        let second = with_kept_section("# results\nnew figures\n", Some(&pasted));
        assert!(second.starts_with("# results\nnew figures\n\n"));
        assert!(!second.contains("old figures"));
        let tail = &pasted[pasted.find(KEPT_MARKER).unwrap()..];
        assert!(second.ends_with(tail), "{second}");
        assert_eq!(second.matches(KEPT_MARKER).count(), 1);
    }

    #[test]
    fn labels() {
        assert_eq!(count_label(69_451), "69K");
        assert_eq!(count_label(4_000_000), "4M");
        assert_eq!(count_label(36), "36");
        assert_eq!(pow2_label(32768), "32K");
        assert_eq!(pow2_label(300), "300");
        assert_eq!(pow2_label(1 << 22), "4M");
    }

    #[test]
    fn date_is_iso() {
        let d = today();
        assert_eq!(d.len(), 10);
        assert!(d.starts_with("20"));
    }
}
