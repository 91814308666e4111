//! Brute-force references: every ray against every triangle, with the same triangle test and
//! the same tie rule as the tracers, so a correct traversal agrees with them exactly.

use super::intersect::RayPre;
use super::ray::{Hit, Ray};
use sahbvh_kernels::TriangleMesh;

/// The closest hit of `ray` over all triangles of `mesh` (ties: lower triangle number).
pub fn closest_hit(mesh: &TriangleMesh, ray: &Ray) -> Hit {
    if ray.is_skip() {
        return Hit::MISS;
    }
    let pre = RayPre::new(ray);
    let mut best = Hit {
        t: ray.tmax,
        ..Hit::MISS
    };
    for tri in 0..mesh.triangle_count() {
        if let Some((t, u, v)) = pre.triangle(&mesh.triangle(tri), ray.tmin, best.t) {
            if Hit::beats(t, tri, &best) {
                best = Hit {
                    t,
                    triangle: tri,
                    u,
                    v,
                };
            }
        }
    }
    if best.is_hit() {
        best
    } else {
        Hit::MISS
    }
}

/// True when any triangle of `mesh` meets `ray` in its interval.
pub fn any_hit(mesh: &TriangleMesh, ray: &Ray) -> bool {
    if ray.is_skip() {
        return false;
    }
    let pre = RayPre::new(ray);
    (0..mesh.triangle_count()).any(|tri| {
        pre.triangle(&mesh.triangle(tri), ray.tmin, ray.tmax)
            .is_some()
    })
}
