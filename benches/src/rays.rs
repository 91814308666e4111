//! The ray sets every tracer runs: primary rays of a pinhole camera, shadow rays from their
//! hits to a point light, and random incoherent rays. The same rays go to every tracer.

use crate::builders::Tracer;
use rayon::prelude::*;
use sahbvh_kernels::Aabb;

/// A ray: origin, unit direction, and the farthest distance that counts as a hit.
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    /// Origin.
    pub origin: [f32; 3],
    /// Unit direction.
    pub dir: [f32; 3],
    /// Hits beyond this distance do not count.
    pub tmax: f32,
}

/// The three ray sets of one scene.
pub struct RaySets {
    /// One ray per pixel, row by row.
    pub primary: Vec<Ray>,
    /// One ray per primary hit, towards the light, ending just before it.
    pub shadow: Vec<Ray>,
    /// Origins uniform in the scene box, directions uniform on the sphere (seeded).
    pub random: Vec<Ray>,
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalize(a: [f32; 3]) -> [f32; 3] {
    let l = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    [a[0] / l, a[1] / l, a[2] / l]
}

/// Where the camera and the light sit for a scene box: the eye inside the box near an upper
/// corner, looking at the centre, which frames both interiors (conference, sponza, sibenik)
/// and single objects (bunny, dragon) without per-scene tuning; the light near the top centre.
fn camera_and_light(b: &Aabb) -> ([f32; 3], [f32; 3], [f32; 3]) {
    let c: [f32; 3] = std::array::from_fn(|a| 0.5 * (b.min[a] + b.max[a]));
    let e: [f32; 3] = std::array::from_fn(|a| b.max[a] - b.min[a]);
    let eye = [c[0] + 0.4 * e[0], c[1] + 0.2 * e[1], c[2] + 0.4 * e[2]];
    let light = [c[0], c[1] + 0.45 * e[1], c[2]];
    (eye, c, light)
}

/// Primary rays of a `width` x `height` image with a 60 degree vertical field of view.
pub fn primary(b: &Aabb, width: u32, height: u32) -> Vec<Ray> {
    let (eye, target, _) = camera_and_light(b);
    let forward = normalize(sub(target, eye));
    let right = normalize(cross(forward, [0.0, 1.0, 0.0]));
    let up = cross(right, forward);
    let tan = (30.0f32).to_radians().tan();
    let aspect = width as f32 / height as f32;
    let mut rays = Vec::with_capacity((width * height) as usize);
    for y in 0..height {
        for x in 0..width {
            let u = (2.0 * (x as f32 + 0.5) / width as f32 - 1.0) * tan * aspect;
            let v = (1.0 - 2.0 * (y as f32 + 0.5) / height as f32) * tan;
            let d = std::array::from_fn(|a| forward[a] + u * right[a] + v * up[a]);
            rays.push(Ray {
                origin: eye,
                dir: normalize(d),
                tmax: f32::INFINITY,
            });
        }
    }
    rays
}

/// Shadow rays from the hit points of `primary` (distances from `reference`, a tracer whose
/// hits define the set) towards the light. Each starts a hair off the surface, towards the
/// eye, and ends just before the light.
pub fn shadow(b: &Aabb, primary: &[Ray], reference: &dyn Tracer) -> Vec<Ray> {
    let (_, _, light) = camera_and_light(b);
    let diag = {
        let e = sub(b.max, b.min);
        (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt()
    };
    let eps = 1e-4 * diag;
    primary
        .par_iter()
        .filter_map(|r| {
            let t = reference.closest(r)?;
            let p: [f32; 3] = std::array::from_fn(|a| r.origin[a] + (t - eps) * r.dir[a]);
            let to = sub(light, p);
            let len = (to[0] * to[0] + to[1] * to[1] + to[2] * to[2]).sqrt();
            (len > 2.0 * eps).then(|| Ray {
                origin: p,
                dir: normalize(to),
                tmax: len - eps,
            })
        })
        .collect()
}

/// `n` random rays: origins uniform in the box, directions uniform on the sphere.
pub fn random(b: &Aabb, n: usize, seed: u64) -> Vec<Ray> {
    let mut rng = sahbvh_kernels::rng::SeededRng::new(seed);
    let mut next = move || rng.unit_f32();
    (0..n)
        .map(|_| {
            let origin = std::array::from_fn(|a| b.min[a] + next() * (b.max[a] - b.min[a]));
            let z = 2.0 * next() - 1.0;
            let phi = std::f32::consts::TAU * next();
            let r = (1.0 - z * z).max(0.0).sqrt();
            Ray {
                origin,
                dir: [r * phi.cos(), r * phi.sin(), z],
                tmax: f32::INFINITY,
            }
        })
        .collect()
}

impl RaySets {
    /// All three sets for a scene box; `reference` traces the primary rays to place the
    /// shadow rays.
    pub fn new(b: &Aabb, image: (u32, u32), reference: &dyn Tracer) -> RaySets {
        let primary = primary(b, image.0, image.1);
        let shadow = shadow(b, &primary, reference);
        let random = random(b, primary.len(), 0x5eed);
        RaySets {
            primary,
            shadow,
            random,
        }
    }
}

/// Two-sided Möller–Trumbore: the distance to the triangle `v` along `r`, if in `(0, tmax)`.
/// The tracers of peers whose traversal takes a user intersection callback (`bvh`, `parry3d`)
/// all use this one, so they differ only in traversal.
#[inline]
pub fn intersect_triangle(r: &Ray, v: &[[f32; 3]; 3], tmax: f32) -> Option<f32> {
    let e1 = sub(v[1], v[0]);
    let e2 = sub(v[2], v[0]);
    let p = cross(r.dir, e2);
    let det = e1[0] * p[0] + e1[1] * p[1] + e1[2] * p[2];
    if det == 0.0 {
        return None;
    }
    let inv = 1.0 / det;
    let s = sub(r.origin, v[0]);
    let u = (s[0] * p[0] + s[1] * p[1] + s[2] * p[2]) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = cross(s, e1);
    let w = (r.dir[0] * q[0] + r.dir[1] * q[1] + r.dir[2] * q[2]) * inv;
    if w < 0.0 || u + w > 1.0 {
        return None;
    }
    let t = (e2[0] * q[0] + e2[1] * q[1] + e2[2] * q[2]) * inv;
    (t > 0.0 && t < tmax).then_some(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primary_rays_are_unit_and_centred() {
        let b = Aabb {
            min: [-1.0; 3],
            max: [1.0; 3],
        };
        let rays = primary(&b, 8, 6);
        assert_eq!(rays.len(), 48);
        for r in &rays {
            let l = r.dir.iter().map(|x| x * x).sum::<f32>();
            assert!((l - 1.0).abs() < 1e-5);
        }
        // The image centre looks at the box centre: the middle rays point from the eye to 0.
        let (eye, target, _) = camera_and_light(&b);
        let f = normalize(sub(target, eye));
        let mid = rays[3 * 8 + 4].dir;
        assert!(mid.iter().zip(f).map(|(a, b)| a * b).sum::<f32>() > 0.98);
    }

    #[test]
    fn random_rays_start_inside_the_box() {
        let b = Aabb {
            min: [0.0, 1.0, 2.0],
            max: [1.0, 3.0, 5.0],
        };
        for r in random(&b, 1000, 1) {
            assert!((0..3).all(|a| r.origin[a] >= b.min[a] && r.origin[a] <= b.max[a]));
        }
    }
}
