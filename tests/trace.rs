//! The tracers against brute force: every ray's closest hit must be the very hit a loop over
//! all triangles finds (same triangle, same distance bits: both use the same triangle test and
//! the same tie rule), and any-hit must agree with "some triangle is hit".

use sahbvh::render::fixtures;
use sahbvh::trace::{brute, CpuTracer, Hit, Ray, RayTracer};
use sahbvh::{BuildConfig, Scene};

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

/// Checks the CPU tracer against brute force on `rays`; returns how many rays hit.
fn check_against_brute_force(scene: &Scene, rays: &[Ray]) -> usize {
    let mesh = scene.mesh();
    let (bvh, _) = sahbvh_cpu::build(&mesh, &BuildConfig::paper()).expect("build");
    bvh.validate(&mesh, BuildConfig::paper().leaf_size)
        .expect("valid tree");
    let mut tracer = CpuTracer::new(&bvh, &mesh);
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
            "{}: ray {i} {r:?}: tracer {:?}, brute force {want:?}",
            scene.name,
            hits[i]
        );
        assert_eq!(
            occluded[i],
            brute::any_hit(&mesh, r),
            "{}: any-hit of ray {i} {r:?}",
            scene.name
        );
        hit_count += want.is_hit() as usize;
    }
    hit_count
}

#[test]
fn cpu_tracer_matches_brute_force_on_fixtures() {
    for (scene, seed) in [(fixtures::cornell_box(), 1), (fixtures::sphere_field(3), 2)] {
        let rays = rays_for(&scene, 6000, seed);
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
    let rays = rays_for(&scene, 4000, 3);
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
    let rays = rays_for(&scene, 3000, 4);
    assert!(check_against_brute_force(&scene, &rays) > 100);
    // Straight down onto the doubled quad: the lower-numbered copy wins.
    let mesh = scene.mesh();
    let (bvh, _) = sahbvh_cpu::build(&mesh, &BuildConfig::paper()).unwrap();
    let tracer = CpuTracer::new(&bvh, &mesh);
    let h = tracer.closest_hit(&Ray::new([0.7, 1.0, 0.2], [0.0, -1.0, 0.0]));
    assert_eq!((h.triangle, h.t), (0, 1.0));
    // A ray lying in the plane of the scene hits nothing (and does not panic on a flat root).
    assert!(!tracer
        .closest_hit(&Ray::new([-1.0, 0.0, 0.5], [1.0, 0.0, 0.0]))
        .is_hit());
}

#[test]
fn closed_mesh_does_not_leak() {
    // Rays from inside a closed sphere, aimed at its vertices and edges, must all hit it.
    let scene = fixtures::sphere_field(1);
    let mesh = scene.mesh();
    let (bvh, _) = sahbvh_cpu::build(&mesh, &BuildConfig::paper()).unwrap();
    let tracer = CpuTracer::new(&bvh, &mesh);
    let centre = [0.0f32, 0.6, 0.0];
    let mut aimed = 0;
    for (t, tri) in scene.triangles.iter().enumerate().skip(2) {
        let v = tri.map(|k| scene.positions[k as usize]);
        for target in [v[0], std::array::from_fn(|a| 0.5 * (v[0][a] + v[1][a]))] {
            let r = Ray::new(centre, std::array::from_fn(|a| target[a] - centre[a]));
            assert!(
                tracer.closest_hit(&r).is_hit(),
                "leak through triangle {t} at {target:?}"
            );
            aimed += 1;
        }
    }
    assert!(aimed > 500);
}
