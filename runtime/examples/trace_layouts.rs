//! The trace layouts side by side on one scene, one thread, in Mrays/s per CPU-second of the
//! process: a figure that survives a loaded machine better than wall-clock rates.
//!
//! ```text
//! cargo run --release -p sahbvh --example trace_layouts -- ../shared/scenes/conference/conference.obj.gz binary wide4 wide8
//! ```
//!
//! Rays: 256x192 primary rays of a camera inside the box near an upper corner, their shadow rays
//! towards a light near the top centre, and as many random rays; every layout traces the very
//! same rays, twelve passes per set, the layouts alternating over four rounds. Linux only (reads
//! `/proc/self/stat`).

use sahbvh::trace::{CpuTracer, Ray, TraceBvh};
use std::process::ExitCode;
use std::time::Instant;

/// User plus system CPU time of the process, in clock ticks (1/100 s on Linux).
fn cpu_ticks() -> Result<u64, String> {
    let stat = std::fs::read_to_string("/proc/self/stat").map_err(|e| format!("/proc: {e}"))?;
    let fields: Vec<&str> = stat
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    let field = |i: usize| -> Result<u64, String> {
        fields
            .get(i)
            .and_then(|f| f.parse().ok())
            .ok_or_else(|| "unreadable /proc/self/stat".to_string())
    };
    Ok(field(11)? + field(12)?)
}

fn normalize(a: [f32; 3]) -> [f32; 3] {
    let l = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    a.map(|x| x / l)
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), String> {
    let mut args = std::env::args().skip(1);
    let path = args
        .next()
        .ok_or("usage: trace_layouts SCENE [binary|wide4|wide8 ...]")?;
    let mut layouts: Vec<TraceBvh> = args.map(|a| a.parse()).collect::<Result<_, _>>()?;
    if layouts.is_empty() {
        layouts = TraceBvh::ALL.to_vec();
    }
    let scene = sahbvh::Scene::load(&path).map_err(|e| e.to_string())?;
    let mesh = scene.mesh();
    let (bvh, _) =
        sahbvh_cpu::build(&mesh, &sahbvh::BuildConfig::default()).map_err(|e| e.to_string())?;
    let b = mesh.bounds();
    let c: [f32; 3] = std::array::from_fn(|a| 0.5 * (b.min[a] + b.max[a]));
    let e: [f32; 3] = std::array::from_fn(|a| b.max[a] - b.min[a]);
    let eye = [c[0] + 0.4 * e[0], c[1] + 0.2 * e[1], c[2] + 0.4 * e[2]];
    let light = [c[0], c[1] + 0.45 * e[1], c[2]];
    let (w, h) = (256u32, 192u32);
    let forward = normalize(std::array::from_fn(|a| c[a] - eye[a]));
    let right = normalize(cross(forward, [0.0, 1.0, 0.0]));
    let up = cross(right, forward);
    let tan = 30f32.to_radians().tan();
    let mut primary = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let u = (2.0 * (x as f32 + 0.5) / w as f32 - 1.0) * tan * (w as f32 / h as f32);
            let v = (1.0 - 2.0 * (y as f32 + 0.5) / h as f32) * tan;
            let d = std::array::from_fn(|a| forward[a] + u * right[a] + v * up[a]);
            primary.push(Ray::new(eye, normalize(d)));
        }
    }
    let reference = CpuTracer::with_layout(&bvh, &mesh, TraceBvh::Binary);
    let shadow: Vec<Ray> = primary
        .iter()
        .filter_map(|p| {
            let hit = reference.closest_hit(p);
            hit.is_hit().then(|| {
                let q = p.at(hit.t * 0.9999);
                Ray::segment(q, std::array::from_fn(|a| light[a] - q[a]), 0.999)
            })
        })
        .collect();
    let mut state = 0x1234u64;
    let mut unit = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    let random: Vec<Ray> = (0..primary.len())
        .map(|_| {
            let o = std::array::from_fn(|a| b.min[a] + unit() * e[a]);
            Ray::new(o, std::array::from_fn(|_| unit() * 2.0 - 1.0))
        })
        .collect();

    const PASSES: usize = 12;
    const ROUNDS: usize = 4;
    let tracers: Vec<CpuTracer> = layouts
        .iter()
        .map(|&l| CpuTracer::with_layout(&bvh, &mesh, l))
        .collect();
    for (l, t) in layouts.iter().zip(&tracers) {
        let mut t = t.clone();
        let mut best = f64::MAX;
        for _ in 0..10 {
            let start = Instant::now();
            t.update(&bvh, &mesh);
            best = best.min(start.elapsed().as_secs_f64() * 1e3);
        }
        println!("{l:7} tracer setup (collapse for the wide layouts): {best:.2} ms, best of 10");
    }
    let mut ticks = vec![[0u64; 3]; tracers.len()];
    for _ in 0..ROUNDS {
        for (i, t) in tracers.iter().enumerate() {
            let mut found = 0usize;
            let t0 = cpu_ticks()?;
            for _ in 0..PASSES {
                found += primary.iter().filter(|r| t.closest_hit(r).is_hit()).count();
            }
            let t1 = cpu_ticks()?;
            for _ in 0..PASSES {
                found += shadow.iter().filter(|r| t.any_hit(r)).count();
            }
            let t2 = cpu_ticks()?;
            for _ in 0..PASSES {
                found += random.iter().filter(|r| t.closest_hit(r).is_hit()).count();
            }
            let t3 = cpu_ticks()?;
            std::hint::black_box(found);
            ticks[i][0] += t1 - t0;
            ticks[i][1] += t2 - t1;
            ticks[i][2] += t3 - t2;
        }
    }
    let rate =
        |rays: usize, t: u64| (rays * PASSES * ROUNDS) as f64 / (t.max(1) as f64 / 100.0) / 1e6;
    for (i, l) in layouts.iter().enumerate() {
        println!(
            "{l:7} primary {:.2}  shadow {:.2}  incoherent {:.2}  Mrays/s per CPU-second",
            rate(primary.len(), ticks[i][0]),
            rate(shadow.len(), ticks[i][1]),
            rate(random.len(), ticks[i][2])
        );
    }
    Ok(())
}
