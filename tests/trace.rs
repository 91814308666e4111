//! The tracers (CPU, and GPU where there is an adapter) against brute force: every ray's closest hit must be the very hit a loop over
//! all triangles finds (same triangle, same distance bits: both use the same triangle test and
//! the same tie rule), and any-hit must agree with "some triangle is hit".

use sahbvh::gpu::{GpuBuilder, GpuContext};
use sahbvh::render::fixtures;
use sahbvh::trace::{brute, CpuTracer, GpuTracer, Hit, Ray, RayTracer, TraceBvh};
use sahbvh::{BuildConfig, Scene};
use std::sync::{Mutex, OnceLock};

/// A small deterministic generator (tests must not depend on a crate's RNG stream).
struct Lcg(u64);
impl Lcg {
    fn unit(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }
}

/// Rays of every awkward kind for `scene`: random origins in and around the box, random
/// directions, axis-aligned directions (zero components, both signed zeros), rays aimed
/// exactly at vertices and at points on edges, short segments.
fn rays_for(scene: &Scene, n: usize, seed: u64) -> Vec<Ray> {
    let b = scene.mesh().bounds();
    let mut g = Lcg(seed);
    let ext: Vec<f32> = (0..3).map(|a| b.max[a] - b.min[a]).collect();
    let mut rays = Vec::with_capacity(n);
    for i in 0..n {
        let o: [f32; 3] =
            std::array::from_fn(|a| g.range(b.min[a] - 0.3 * ext[a], b.max[a] + 0.3 * ext[a]));
        let ray = match i % 6 {
            0 | 1 => {
                let d = [g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0)];
                Ray::new(o, d)
            }
            2 => {
                // Axis-aligned: two zero components, of either sign.
                let axis = (g.unit() * 3.0) as usize % 3;
                let z = if g.unit() < 0.5 { 0.0 } else { -0.0 };
                let mut d = [z, z, z];
                d[axis] = if g.unit() < 0.5 { 1.0 } else { -1.0 };
                Ray::new(o, d)
            }
            3 | 4 => {
                // At a vertex (3) or a point on an edge (4) of a random triangle.
                let t = (g.unit() * scene.triangles.len() as f32) as usize % scene.triangles.len();
                let v = scene.triangles[t].map(|k| scene.positions[k as usize]);
                let s = if i % 6 == 3 { 0.0 } else { g.unit() };
                let p: [f32; 3] = std::array::from_fn(|a| v[0][a] + s * (v[1][a] - v[0][a]));
                Ray::new(o, std::array::from_fn(|a| p[a] - o[a]))
            }
            _ => {
                let d = [g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0)];
                Ray::segment(o, d, g.range(0.0, 2.0))
            }
        };
        rays.push(ray);
    }
    rays
}

/// Runs of rays that share an origin, as a camera's do, which the wide layouts trace in
/// packets: per run, 24 rays from one point towards a random triangle, aimed at its vertices,
/// at points on its edges and around it (so runs also break where a direction's sign flips).
fn camera_runs(scene: &Scene, runs: usize, seed: u64) -> Vec<Ray> {
    let b = scene.mesh().bounds();
    let mut g = Lcg(seed);
    let ext: Vec<f32> = (0..3).map(|a| b.max[a] - b.min[a]).collect();
    let mut rays = Vec::with_capacity(24 * runs);
    for _ in 0..runs {
        let o: [f32; 3] =
            std::array::from_fn(|a| g.range(b.min[a] - 0.3 * ext[a], b.max[a] + 0.3 * ext[a]));
        let t = (g.unit() * scene.triangles.len() as f32) as usize % scene.triangles.len();
        let v = scene.triangles[t].map(|k| scene.positions[k as usize]);
        for j in 0..24 {
            let p: [f32; 3] = match j % 3 {
                0 => v[j / 3 % 3],
                1 => {
                    let s = g.unit();
                    std::array::from_fn(|a| v[0][a] + s * (v[1][a] - v[0][a]))
                }
                _ => std::array::from_fn(|a| v[0][a] + g.range(-0.05, 0.05) * ext[a]),
            };
            rays.push(Ray::new(o, std::array::from_fn(|a| p[a] - o[a])));
        }
    }
    rays
}

/// Runs of shadow-like rays, which the wide layouts trace in any-hit packets where the CPU has
/// AVX: per run, 24 segments from points of a random triangle (its vertices, its edges, its
/// inside) and around it to one point in or near the box.
fn shadow_runs(scene: &Scene, runs: usize, seed: u64) -> Vec<Ray> {
    let b = scene.mesh().bounds();
    let mut g = Lcg(seed);
    let ext: Vec<f32> = (0..3).map(|a| b.max[a] - b.min[a]).collect();
    let mut rays = Vec::with_capacity(24 * runs);
    for _ in 0..runs {
        let light: [f32; 3] =
            std::array::from_fn(|a| g.range(b.min[a] - 0.2 * ext[a], b.max[a] + 0.2 * ext[a]));
        let t = (g.unit() * scene.triangles.len() as f32) as usize % scene.triangles.len();
        let v = scene.triangles[t].map(|k| scene.positions[k as usize]);
        for j in 0..24 {
            let (s, r) = (g.unit(), g.unit());
            let p: [f32; 3] = match j % 4 {
                0 => v[j / 4 % 3],
                1 => std::array::from_fn(|a| v[0][a] + s * (v[2][a] - v[0][a])),
                2 => std::array::from_fn(|a| {
                    v[0][a] + s * (v[1][a] - v[0][a]) + (1.0 - s) * r * (v[2][a] - v[0][a])
                }),
                _ => std::array::from_fn(|a| v[1][a] + g.range(-0.05, 0.05) * ext[a]),
            };
            let d = std::array::from_fn(|a| light[a] - p[a]);
            rays.push(Ray::segment(p, d, if j % 2 == 0 { 1.0 } else { 0.999 }));
        }
    }
    rays
}

/// Checks the CPU tracer over every layout (binary, 4- and 8-wide) against brute force on
/// `rays`, with the paper's leaves of 4, with leaves of 8 (two triangle packs per leaf) and
/// with the `frame` preset's leaves of 16 (four packs); returns how many rays hit.
fn check_against_brute_force(scene: &Scene, rays: &[Ray]) -> usize {
    let mut hit_count = 0;
    let paper = BuildConfig::paper();
    for config in [paper, paper.with_leaf_size(8), BuildConfig::frame()] {
        for layout in TraceBvh::ALL {
            hit_count = check_layout(scene, rays, &config, layout);
        }
    }
    hit_count
}

fn check_layout(scene: &Scene, rays: &[Ray], config: &BuildConfig, layout: TraceBvh) -> usize {
    let mesh = scene.mesh();
    let (bvh, _) = sahbvh_cpu::build(&mesh, config).expect("build");
    bvh.validate(&mesh, config.max_leaf).expect("valid tree");
    let mut tracer = CpuTracer::with_layout(&bvh, &mesh, layout);
    assert_eq!(tracer.layout(), layout);
    let mut hits = vec![Hit::MISS; rays.len()];
    tracer.closest_hits(rays, &mut hits).unwrap();
    let mut occluded = vec![false; rays.len()];
    tracer.occluded(rays, &mut occluded).unwrap();
    let mut hit_count = 0;
    for (i, r) in rays.iter().enumerate() {
        let want = brute::closest_hit(&mesh, r);
        assert_eq!(
            (hits[i].triangle, hits[i].t.to_bits()),
            (want.triangle, want.t.to_bits()),
            "{} ({layout}, leaf {}): ray {i} {r:?}: tracer {:?}, brute force {want:?}",
            scene.name,
            config.leaf_size,
            hits[i]
        );
        assert_eq!(
            (hits[i].u.to_bits(), hits[i].v.to_bits()),
            (want.u.to_bits(), want.v.to_bits()),
            "{} ({layout}): barycentrics of ray {i}",
            scene.name
        );
        assert_eq!(
            occluded[i],
            brute::any_hit(&mesh, r),
            "{} ({layout}): any-hit of ray {i} {r:?}",
            scene.name
        );
        hit_count += want.is_hit() as usize;
    }
    hit_count
}

#[test]
fn cpu_tracer_matches_brute_force_on_fixtures() {
    for (scene, seed) in [(fixtures::cornell_box(), 1), (fixtures::sphere_field(3), 2)] {
        let mut rays = rays_for(&scene, 6000, seed);
        rays.extend(camera_runs(&scene, 100, seed));
        rays.extend(shadow_runs(&scene, 100, seed));
        let hits = check_against_brute_force(&scene, &rays);
        // The check is only worth something when rays do hit.
        assert!(
            hits > rays.len() / 4,
            "{}: only {hits} of {} rays hit",
            scene.name,
            rays.len()
        );
    }
}

#[test]
fn cpu_tracer_matches_brute_force_on_a_random_soup() {
    let mut g = Lcg(99);
    let mut scene = Scene {
        name: "soup".into(),
        ..Scene::default()
    };
    for t in 0..3000u32 {
        let c = [g.range(-5.0, 5.0), g.range(-5.0, 5.0), g.range(-5.0, 5.0)];
        for _ in 0..3 {
            scene.positions.push([
                c[0] + g.range(-0.4, 0.4),
                c[1] + g.range(-0.4, 0.4),
                c[2] + g.range(-0.4, 0.4),
            ]);
        }
        scene.triangles.push([3 * t, 3 * t + 1, 3 * t + 2]);
        scene.material_of.push(0);
    }
    let mut rays = rays_for(&scene, 4000, 3);
    rays.extend(camera_runs(&scene, 100, 4));
    rays.extend(shadow_runs(&scene, 100, 5));
    assert!(check_against_brute_force(&scene, &rays) > 1000);
}

#[test]
fn ties_and_degenerate_scenes() {
    // Two identical quads (coincident triangles: exact ties broken by the lower number), a
    // zero-area triangle, a flat scene (the root box has zero height).
    let mut scene = Scene {
        name: "flat".into(),
        ..Scene::default()
    };
    let quad = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [1.0, 0.0, 1.0],
        [0.0, 0.0, 1.0],
    ];
    for copy in 0..2 {
        scene.positions.extend(quad);
        let b = 4 * copy;
        scene
            .triangles
            .extend([[b, b + 1, b + 2], [b, b + 2, b + 3]]);
    }
    scene
        .positions
        .extend([[0.5, 0.0, 0.5], [0.5, 0.0, 0.5], [0.6, 0.0, 0.6]]);
    scene.triangles.push([8, 9, 10]);
    scene.material_of = vec![0; scene.triangles.len()];
    let mut rays = rays_for(&scene, 3000, 4);
    rays.extend(camera_runs(&scene, 60, 5));
    rays.extend(shadow_runs(&scene, 60, 6));
    assert!(check_against_brute_force(&scene, &rays) > 100);
    // Straight down onto the doubled quad: the lower-numbered copy wins.
    let mesh = scene.mesh();
    let (bvh, _) = sahbvh_cpu::build(&mesh, &BuildConfig::paper()).unwrap();
    for layout in TraceBvh::ALL {
        let tracer = CpuTracer::with_layout(&bvh, &mesh, layout);
        let h = tracer.closest_hit(&Ray::new([0.7, 1.0, 0.2], [0.0, -1.0, 0.0]));
        assert_eq!((h.triangle, h.t), (0, 1.0), "{layout}");
        // A ray lying in the plane of the scene hits nothing (and does not panic on a flat root).
        assert!(!tracer
            .closest_hit(&Ray::new([-1.0, 0.0, 0.5], [1.0, 0.0, 0.0]))
            .is_hit());
    }
}

#[test]
fn coincident_stacks_tie_in_packets() {
    // Twenty copies of one quad: no split separates them, so they fill several leaves of one
    // box, and a packet of camera rays meets ties across leaves and packs (the lowest number
    // wins, as for one ray alone); shadow runs end exactly on the quad, at the end of their
    // interval, or just before it.
    let mut scene = Scene {
        name: "stack".into(),
        ..Scene::default()
    };
    for copy in 0..20u32 {
        scene.positions.extend([
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 0.0, 1.0],
            [0.0, 0.0, 1.0],
        ]);
        let b = 4 * copy;
        scene
            .triangles
            .extend([[b, b + 1, b + 2], [b, b + 2, b + 3]]);
    }
    scene.material_of = vec![0; scene.triangles.len()];
    let mut rays = shadow_runs(&scene, 40, 8);
    for run in 0..12 {
        // A camera above the quad (its runs share the origin), aimed at points of the quad.
        let o = [0.1 * run as f32, 0.5 + 0.1 * run as f32, 0.3];
        rays.extend((0..16).map(|j| {
            let p = [0.03 + 0.06 * j as f32, 0.0, 0.2 + 0.05 * run as f32];
            Ray::new(o, std::array::from_fn(|a| p[a] - o[a]))
        }));
    }
    for (i, end) in [1.0f32, 1.0 - 1e-6, 1.0 + 1e-6].into_iter().enumerate() {
        rays.extend((0..16).map(|j| {
            let o = [0.05 + 0.055 * j as f32, 1.0, 0.1 + 0.2 * i as f32];
            Ray::segment(o, [0.01 * j as f32, -1.0, 0.02], end)
        }));
    }
    assert!(check_against_brute_force(&scene, &rays) > 200);
}

#[test]
fn closed_mesh_does_not_leak() {
    // Rays from inside a closed sphere, aimed at its vertices and edges, must all hit it.
    let scene = fixtures::sphere_field(1);
    let mesh = scene.mesh();
    let (bvh, _) = sahbvh_cpu::build(&mesh, &BuildConfig::paper()).unwrap();
    let centre = [0.0f32, 0.6, 0.0];
    let mut aimed = 0;
    for layout in TraceBvh::ALL {
        let tracer = CpuTracer::with_layout(&bvh, &mesh, layout);
        for (t, tri) in scene.triangles.iter().enumerate().skip(2) {
            let v = tri.map(|k| scene.positions[k as usize]);
            for target in [v[0], std::array::from_fn(|a| 0.5 * (v[0][a] + v[1][a]))] {
                let r = Ray::new(centre, std::array::from_fn(|a| target[a] - centre[a]));
                assert!(
                    tracer.closest_hit(&r).is_hit(),
                    "{layout}: leak through triangle {t} at {target:?}"
                );
                aimed += 1;
            }
        }
    }
    assert!(aimed > 1500);
}

/// Runs `f` on a shared GPU tracer; skips (loudly) without an adapter, and fails instead under
/// `SAHBVH_REQUIRE_GPU=1`.
pub(crate) fn with_gpu_tracer(test: &str, f: impl FnOnce(&mut GpuTracer, &GpuContext)) {
    static GPU: OnceLock<Mutex<Result<(GpuTracer, GpuContext), String>>> = OnceLock::new();
    let shared = GPU.get_or_init(|| {
        Mutex::new(
            GpuContext::new()
                .map_err(|e| e.to_string())
                .and_then(|ctx| {
                    GpuTracer::new(&ctx)
                        .map(|t| (t, ctx))
                        .map_err(|e| e.to_string())
                }),
        )
    });
    let mut guard = shared.lock().unwrap_or_else(|p| p.into_inner());
    match guard.as_mut() {
        Ok((tracer, ctx)) => f(tracer, ctx),
        Err(e) => sahbvh_tests::skip_without_gpu(test, e),
    }
}

/// True on lavapipe/llvmpipe, whose float division is correctly rounded: there the GPU tracer
/// must equal the CPU tracer bit for bit (except where an edge function is exactly zero in f32:
/// the CPU refines it in f64, WGSL has no f64), not only up to ties.
fn exact_division(ctx: &GpuContext) -> bool {
    ctx.adapter_info().name.contains("llvmpipe")
}

/// The GPU tracer over `layout` against brute force (same triangle, or the same distance within
/// 1e-6 where two triangles tie) and against the CPU tracer over the same layout (bit for bit
/// where division is exact, see [`exact_division`]).
fn check_gpu(
    tracer: &mut GpuTracer,
    ctx: &GpuContext,
    scene: &Scene,
    rays: &[Ray],
    layout: TraceBvh,
) {
    let mesh = scene.mesh();
    let (bvh, _) = sahbvh_cpu::build(&mesh, &BuildConfig::paper()).unwrap();
    tracer.set_layout(layout);
    tracer.set_tree(&bvh, &mesh).unwrap();
    assert_eq!(tracer.layout(), layout);
    assert!(tracer.describe().contains(layout.name()));
    let mut hits = vec![Hit::MISS; rays.len()];
    tracer.closest_hits(rays, &mut hits).unwrap();
    let mut occluded = vec![false; rays.len()];
    tracer.occluded(rays, &mut occluded).unwrap();
    let cpu = CpuTracer::with_layout(&bvh, &mesh, layout);
    let mut exact = 0;
    for (i, r) in rays.iter().enumerate() {
        let want = brute::closest_hit(&mesh, r);
        let tie =
            want.is_hit() && hits[i].is_hit() && (hits[i].t - want.t).abs() <= 1e-6 * want.t.abs();
        assert!(
            hits[i].triangle == want.triangle || tie,
            "{} ({layout}): ray {i} {r:?}: GPU {:?}, brute force {want:?}",
            scene.name,
            hits[i]
        );
        assert_eq!(
            occluded[i],
            brute::any_hit(&mesh, r),
            "{} ({layout}): GPU any-hit of ray {i} {r:?}",
            scene.name
        );
        let c = cpu.closest_hit(r);
        let same = (c.triangle, c.t.to_bits(), c.u.to_bits(), c.v.to_bits())
            == (
                hits[i].triangle,
                hits[i].t.to_bits(),
                hits[i].u.to_bits(),
                hits[i].v.to_bits(),
            );
        exact += same as usize;
        if !same && exact_division(ctx) {
            // Rays aimed exactly at a vertex or an edge (kinds 3 and 4 of `rays_for`) may make
            // an edge function exactly 0 in f32, which the CPU refines in f64 and WGSL cannot.
            assert!(
                matches!(i % 6, 3 | 4),
                "{} ({layout}): ray {i} {r:?}: GPU {:?} differs from CPU {c:?} on {}",
                scene.name,
                hits[i],
                ctx.description()
            );
        }
    }
    eprintln!(
        "{} ({layout}): GPU = CPU bit for bit on {exact} of {} rays ({})",
        scene.name,
        rays.len(),
        ctx.description()
    );
}

#[test]
fn gpu_tracer_matches_brute_force_and_the_cpu() {
    with_gpu_tracer(
        "gpu_tracer_matches_brute_force_and_the_cpu",
        |tracer, ctx| {
            for (scene, seed) in [
                (fixtures::cornell_box(), 11),
                (fixtures::sphere_field(2), 12),
            ] {
                let rays = rays_for(&scene, 3000, seed);
                for layout in TraceBvh::ALL {
                    check_gpu(tracer, ctx, &scene, &rays, layout);
                }
            }
        },
    );
}

#[test]
fn gpu_tracer_traces_the_builders_resident_tree() {
    with_gpu_tracer(
        "gpu_tracer_traces_the_builders_resident_tree",
        |tracer, ctx| {
            let scene = fixtures::sphere_field(3);
            let mesh = scene.mesh();
            let mut builder = GpuBuilder::with_context(ctx.clone());
            let outcome = builder.build(&mesh, &BuildConfig::paper()).unwrap();
            let rays = rays_for(&scene, 2000, 13);
            let (bvh, _) = sahbvh_cpu::build(&mesh, &BuildConfig::paper()).unwrap();
            let cpu = CpuTracer::new(&bvh, &mesh);
            for layout in TraceBvh::ALL {
                tracer.set_layout(layout);
                tracer
                    .set_resident_tree(&builder.tree().unwrap(), outcome.schedule.levels)
                    .unwrap();
                let mut hits = vec![Hit::MISS; rays.len()];
                tracer.closest_hits(&rays, &mut hits).unwrap();
                let differing: Vec<usize> = (0..rays.len())
                    .filter(|&i| cpu.closest_hit(&rays[i]).triangle != hits[i].triangle)
                    .collect();
                if exact_division(ctx) {
                    // Only rays aimed exactly at vertices or edges may differ (see `check_gpu`).
                    assert!(
                        differing.iter().all(|i| matches!(i % 6, 3 | 4)),
                        "{differing:?}"
                    );
                }
                let differing = differing.len();
                assert!(
                    differing * 100 <= rays.len(),
                    "{layout}: {differing} of {} rays hit another triangle",
                    rays.len()
                );
            }
        },
    );
}

/// The GPU collapse writes the host reference's wide tree bit for bit, from an uploaded tree
/// and from the tree the GPU builder leaves on the GPU, 4- and 8-wide.
#[test]
fn gpu_collapse_matches_the_host_reference() {
    use sahbvh::trace::gpu_wide::wide_lanes;
    with_gpu_tracer("gpu_collapse_matches_the_host_reference", |tracer, ctx| {
        let soup = sahbvh::procedural::soup(2000, 5);
        let (deep_scene, deep_bvh) = chain(60);
        let mut trees = Vec::new();
        for scene in [fixtures::cornell_box(), soup, fixtures::sphere_field(2)] {
            let mesh = scene.mesh();
            let paper = BuildConfig::paper();
            for config in [paper.with_leaf_size(1), paper, BuildConfig::frame()] {
                let (bvh, _) = sahbvh_cpu::build(&mesh, &config).unwrap();
                trees.push((scene.clone(), bvh));
            }
        }
        trees.push((deep_scene, deep_bvh));
        for (scene, bvh) in &trees {
            let mesh = scene.mesh();
            for (layout, width) in [(TraceBvh::Wide4, 4), (TraceBvh::Wide8, 8)] {
                let want = wide_lanes(bvh, width).unwrap();
                tracer.set_layout(layout);
                tracer.set_tree(bvh, &mesh).unwrap();
                let got = tracer.read_traced_nodes(want.len()).unwrap();
                assert!(
                    got == want,
                    "{} ({layout}): the GPU collapse differs from the host reference",
                    scene.name
                );
                assert!(tracer.collapse_ms() > 0.0);
            }
        }
        // The builder's resident tree (the frame loop's path: no read-back before tracing).
        let scene = fixtures::sphere_field(3);
        let mesh = scene.mesh();
        let mut builder = GpuBuilder::with_context(ctx.clone());
        let outcome = builder.build(&mesh, &BuildConfig::default()).unwrap();
        let bvh = builder.read_back().unwrap();
        for (layout, width) in [(TraceBvh::Wide4, 4), (TraceBvh::Wide8, 8)] {
            tracer.set_layout(layout);
            tracer
                .set_resident_tree(&builder.tree().unwrap(), outcome.schedule.levels)
                .unwrap();
            let want = wide_lanes(&bvh, width).unwrap();
            // Wide nodes: one per inner lane (the CPU test of the collapse checks the same).
            let wide_nodes = want.iter().filter(|n| n.count == 0).count();
            let inner = bvh.nodes.iter().filter(|n| n.count == 0).count();
            eprintln!("{layout}: {wide_nodes} wide nodes for {inner} binary inner nodes");
            assert!(
                wide_nodes * 3 < inner * 2,
                "{layout}: {wide_nodes} wide nodes for {inner}"
            );
            assert!(
                tracer.read_traced_nodes(want.len()).unwrap() == want,
                "{layout}: the GPU collapse of the resident tree differs from the host reference"
            );
        }
        // Told too few levels, the collapse finds out on the GPU and runs again with more.
        tracer.set_layout(TraceBvh::Wide4);
        tracer
            .set_resident_tree(&builder.tree().unwrap(), 1)
            .unwrap();
        let want = wide_lanes(&bvh, 4).unwrap();
        assert!(
            tracer.read_traced_nodes(want.len()).unwrap() == want,
            "a collapse told of one level only differs from the host reference"
        );
        // The binary layout traces the tree as it was built.
        tracer.set_layout(TraceBvh::Binary);
        tracer.set_tree(&bvh, &mesh).unwrap();
        assert_eq!(tracer.collapse_ms(), 0.0);
        assert!(tracer.read_traced_nodes(bvh.nodes.len()).unwrap() == bvh.nodes);
    });
}

/// The rays of a frame of `scene`: primary rays through a `w` x `h` image from a point in front
/// of the scene, shadow rays from their hits (on `cpu`) to a light above it, and incoherent
/// rays (random origins in the box, random directions).
fn frame_rays(scene: &Scene, cpu: &CpuTracer, (w, h): (u32, u32)) -> Vec<(&'static str, Vec<Ray>)> {
    let b = scene.mesh().bounds();
    let c: [f32; 3] = std::array::from_fn(|a| 0.5 * (b.min[a] + b.max[a]));
    let ext: [f32; 3] = std::array::from_fn(|a| b.max[a] - b.min[a]);
    let size = ext.iter().fold(0.0f32, |m, &e| m.max(e));
    let eye = [c[0] + 0.1 * size, c[1] + 0.2 * size, c[2] + 1.6 * size];
    let primary: Vec<Ray> = (0..h)
        .flat_map(|y| {
            (0..w).map(move |x| {
                let u = (x as f32 + 0.5) / w as f32 - 0.5;
                let v = 0.5 - (y as f32 + 0.5) / h as f32;
                let target = [c[0] + u * size, c[1] + v * size, c[2]];
                Ray::new(eye, std::array::from_fn(|a| target[a] - eye[a]))
            })
        })
        .collect();
    let light = [c[0] - 0.3 * size, b.max[1] + 0.5 * size, c[2] + 0.4 * size];
    let shadow: Vec<Ray> = primary
        .iter()
        .filter_map(|r| {
            let hit = cpu.closest_hit(r);
            hit.is_hit().then(|| {
                let p: [f32; 3] = std::array::from_fn(|a| r.origin[a] + r.dir[a] * hit.t);
                Ray {
                    origin: p,
                    tmin: 1e-3,
                    dir: std::array::from_fn(|a| light[a] - p[a]),
                    tmax: 1.0 - 1e-3,
                }
            })
        })
        .collect();
    let mut g = Lcg(0x1ce);
    let incoherent = (0..w * h)
        .map(|_| {
            let o = std::array::from_fn(|a| g.range(b.min[a], b.max[a]));
            Ray::new(
                o,
                [g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0)],
            )
        })
        .collect();
    vec![
        ("primary", primary),
        ("shadow", shadow),
        ("incoherent", incoherent),
    ]
}

/// The GPU tracer over every layout against the CPU tracer on the rays of a frame (primary,
/// shadow, incoherent; closest and occluded) of the Cornell box, the bunny and a random soup:
/// the same hits, bit for bit where division is exact, except rays on shared edges (an edge
/// function exactly zero in f32, which the CPU refines in f64), which must still hit an
/// equally near triangle.
#[test]
fn gpu_layouts_match_the_cpu_on_frame_rays() {
    let mut scenes = vec![fixtures::cornell_box(), sahbvh::procedural::soup(5000, 9)];
    if let Some(path) = sahbvh_tests::shared_scene_file("bunny on the GPU", "bunny/bunny.obj.gz") {
        scenes.push(sahbvh::scene::load_obj_file(&path).unwrap());
    }
    with_gpu_tracer("gpu_layouts_match_the_cpu_on_frame_rays", |tracer, ctx| {
        for scene in &scenes {
            let mesh = scene.mesh();
            let (bvh, _) = sahbvh_cpu::build(&mesh, &BuildConfig::default()).unwrap();
            let reference = CpuTracer::with_layout(&bvh, &mesh, TraceBvh::Binary);
            let sets = frame_rays(scene, &reference, (64, 48));
            for layout in TraceBvh::ALL {
                tracer.set_layout(layout);
                tracer.set_tree(&bvh, &mesh).unwrap();
                let cpu = CpuTracer::with_layout(&bvh, &mesh, layout);
                for (kind, rays) in &sets {
                    let mut hits = vec![Hit::MISS; rays.len()];
                    tracer.closest_hits(rays, &mut hits).unwrap();
                    let mut occluded = vec![false; rays.len()];
                    tracer.occluded(rays, &mut occluded).unwrap();
                    let (mut edge, mut hit_count) = (0, 0);
                    for (i, r) in rays.iter().enumerate() {
                        let c = cpu.closest_hit(r);
                        hit_count += c.is_hit() as usize;
                        let g = hits[i];
                        let bits =
                            |h: &Hit| (h.triangle, h.t.to_bits(), h.u.to_bits(), h.v.to_bits());
                        let blocked = cpu.any_hit(r);
                        if bits(&g) == bits(&c) && occluded[i] == blocked {
                            continue;
                        }
                        // Not the same: only a ray grazing an edge (counted, and rare), and
                        // still a right answer: the same triangle, or one as near.
                        let near =
                            g.is_hit() && c.is_hit() && (g.t - c.t).abs() <= 1e-5 * c.t.abs();
                        assert!(
                            g.triangle == c.triangle || near,
                            "{} {kind} ({layout}): ray {i} {r:?}: GPU {g:?}, CPU {c:?}",
                            scene.name
                        );
                        edge += 1;
                    }
                    assert!(
                        edge * 200 <= rays.len(),
                        "{} {kind} ({layout}): {edge} of {} rays differ from the CPU",
                        scene.name,
                        rays.len()
                    );
                    assert!(
                        hit_count * 10 > rays.len(),
                        "{} {kind}: only {hit_count} of {} rays hit",
                        scene.name,
                        rays.len()
                    );
                    eprintln!(
                        "{} {kind} ({layout}): {} rays, {hit_count} hit, {edge} differ from the CPU in the last bits ({})",
                        scene.name,
                        rays.len(),
                        ctx.description()
                    );
                }
            }
        }
    });
}

/// A canonical tree of `depth` levels: every inner node has a leaf (one triangle) on the left
/// and the rest of the chain on the right.
fn chain(depth: u32) -> (Scene, sahbvh::Bvh) {
    let mut scene = Scene {
        name: format!("chain-{depth}"),
        ..Scene::default()
    };
    for i in 0..=depth {
        let x = i as f32;
        let b = scene.positions.len() as u32;
        scene
            .positions
            .extend([[x, 0.0, 0.0], [x + 0.5, 0.0, 0.0], [x, 0.5, 0.0]]);
        scene.triangles.push([b, b + 1, b + 2]);
        scene.material_of.push(0);
    }
    let mesh = scene.mesh();
    let mut nodes = Vec::new();
    // Node 2k is inner (the root for k = 0), with children 2k + 1 (leaf of triangle k) and
    // 2k + 2; the last one is the leaf of the last triangle.
    let mut boxes = Vec::new();
    for k in 0..=depth {
        let mut b = sahbvh_kernels::Aabb::EMPTY;
        for t in k..=depth {
            b.merge(&mesh.triangle_aabb(t));
        }
        boxes.push(b);
    }
    for k in 0..depth {
        let inner = boxes[k as usize];
        nodes.push(sahbvh::GpuNode {
            min: inner.min,
            child_or_first: 2 * k + 1,
            max: inner.max,
            count: 0,
        });
        let leaf = mesh.triangle_aabb(k);
        nodes.push(sahbvh::GpuNode {
            min: leaf.min,
            child_or_first: k,
            max: leaf.max,
            count: 1,
        });
    }
    let last = mesh.triangle_aabb(depth);
    nodes.push(sahbvh::GpuNode {
        min: last.min,
        child_or_first: depth,
        max: last.max,
        count: 1,
    });
    // Children of node 2k are 2k+1 (the leaf) and 2k+2 (the next inner node): fix the order of
    // pushes above (inner, leaf) into canonical (leaf at 2k+1, inner at 2k+2).
    let mut canonical = vec![nodes[0]];
    for k in 0..depth as usize {
        canonical.push(nodes[2 * k + 1]);
        canonical.push(if k + 1 < depth as usize {
            nodes[2 * k + 2]
        } else {
            *nodes.last().unwrap()
        });
    }
    let bvh = sahbvh::Bvh {
        nodes: canonical,
        prim_indices: (0..=depth).collect(),
    };
    bvh.validate(&mesh, 1)
        .expect("the chain is a canonical tree");
    (scene, bvh)
}

#[test]
fn deep_trees_use_a_heap_stack_on_the_cpu_and_are_refused_on_the_gpu() {
    // 400 levels: deeper than the wide tracers' inline stacks too (a chain collapses to a
    // wide tree of a third or a seventh of its depth).
    let (scene, bvh) = chain(400);
    let mesh = scene.mesh();
    for layout in TraceBvh::ALL {
        let cpu = CpuTracer::with_layout(&bvh, &mesh, layout);
        // Rays along the chain visit every level; others hit single triangles.
        let mut rays = vec![
            Ray::new([-1.0, 0.1, 0.0], [1.0, 0.0, 0.0]),
            Ray::new([400.1, 0.1, -1.0], [0.0, 0.0, 1.0]),
        ];
        rays.extend(rays_for(&scene, 500, 14));
        for r in &rays {
            let want = brute::closest_hit(&mesh, r);
            assert_eq!(
                cpu.closest_hit(r).triangle,
                want.triangle,
                "{layout}: {r:?}"
            );
            assert_eq!(cpu.any_hit(r), want.is_hit(), "{layout}: {r:?}");
        }
        assert_eq!(
            cpu.closest_hit(&Ray::new([40.1, 0.1, -1.0], [0.0, 0.0, 1.0]))
                .triangle,
            40
        );
    }
    with_gpu_tracer("deep_trees_are_refused_on_the_gpu", |tracer, _| {
        let e = tracer.set_tree(&bvh, &mesh).unwrap_err().to_string();
        assert!(
            e.contains("400 levels deep, above the GPU tracer's stack of 64"),
            "{e}"
        );
        let (shallow_scene, shallow) = chain(60);
        tracer.set_tree(&shallow, &shallow_scene.mesh()).unwrap();
        let mut h = [Hit::MISS];
        tracer
            .closest_hits(&[Ray::new([59.1, 0.1, -1.0], [0.0, 0.0, 1.0])], &mut h)
            .unwrap();
        assert_eq!(h[0].triangle, 59);
    });
}

#[test]
fn scene_tracer_layouts_give_the_same_hits() {
    use sahbvh::render::SceneTracer;
    let scene = fixtures::cornell_box();
    let mesh = scene.mesh();
    let rays = rays_for(&scene, 3000, 21);
    let mut reference: Option<Vec<Hit>> = None;
    for layout in TraceBvh::ALL {
        let mut tracer = SceneTracer::new(sahbvh::Backend::Cpu, &BuildConfig::default()).unwrap();
        tracer.set_trace_bvh(layout).unwrap();
        tracer.build(&mesh).unwrap();
        match tracer.collapse() {
            None => assert_eq!(layout, TraceBvh::Binary),
            Some((l, ms)) => assert!(l == layout && ms >= 0.0, "{l} {ms}"),
        }
        assert!(
            tracer.describe().contains(layout.name()),
            "{}",
            tracer.describe()
        );
        let mut hits = vec![Hit::MISS; rays.len()];
        tracer.closest_hits(&rays, &mut hits).unwrap();
        assert!(hits.iter().filter(|h| h.is_hit()).count() > 1000);
        match &reference {
            None => reference = Some(hits),
            Some(r) => assert!(r == &hits, "{layout} differs from binary"),
        }
    }
    // Layout names read back, and a wrong one is refused with the accepted names.
    for layout in TraceBvh::ALL {
        assert_eq!(layout.name().parse::<TraceBvh>(), Ok(layout));
    }
    let e = "wide16".parse::<TraceBvh>().unwrap_err();
    assert!(e.contains("binary, wide4, wide8"), "{e}");
}

/// The GPU frame loop's tracer (`SceneTracer` on the GPU: the builder's resident tree,
/// collapsed on the GPU) takes every layout, reports the collapse, and finds the CPU tracer's
/// hits on the rays of a frame.
#[test]
fn gpu_scene_tracer_takes_every_layout() {
    use sahbvh::render::SceneTracer;
    let mut tracer = match SceneTracer::new(sahbvh::Backend::Gpu, &BuildConfig::default()) {
        Ok(t) => t,
        Err(e) => {
            return sahbvh_tests::skip_without_gpu(
                "gpu_scene_tracer_takes_every_layout",
                &e.to_string(),
            )
        }
    };
    let scene = fixtures::cornell_box();
    let mesh = scene.mesh();
    let (bvh, _) = sahbvh_cpu::build(&mesh, &BuildConfig::default()).unwrap();
    let cpu = CpuTracer::new(&bvh, &mesh);
    let sets = frame_rays(&scene, &cpu, (48, 36));
    // The default is the CPU's default, wide8.
    assert_eq!(tracer.trace_bvh(), TraceBvh::Wide8);
    for layout in TraceBvh::ALL {
        tracer.set_trace_bvh(layout).unwrap();
        tracer.build(&mesh).unwrap();
        match tracer.collapse() {
            None => assert_eq!(layout, TraceBvh::Binary),
            Some((l, ms)) => assert!(l == layout && ms > 0.0, "{l} {ms}"),
        }
        assert!(tracer.describe().contains(layout.name()));
        for (kind, rays) in &sets {
            let mut hits = vec![Hit::MISS; rays.len()];
            tracer.closest_hits(rays, &mut hits).unwrap();
            let mut occluded = vec![false; rays.len()];
            tracer.occluded(rays, &mut occluded).unwrap();
            let differing = (0..rays.len())
                .filter(|&i| {
                    let c = cpu.closest_hit(&rays[i]);
                    (c.triangle, c.t.to_bits()) != (hits[i].triangle, hits[i].t.to_bits())
                        || cpu.any_hit(&rays[i]) != occluded[i]
                })
                .count();
            assert!(
                differing * 200 <= rays.len(),
                "{kind} ({layout}): {differing} of {} rays differ from the CPU",
                rays.len()
            );
        }
    }
}
