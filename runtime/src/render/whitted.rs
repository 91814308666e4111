//! Whitted shading: what one hit contributes, and which rays it spawns.
//!
//! T. Whitted, "An Improved Illumination Model for Shaded Display", CACM 23(6), 1980: at each
//! hit, local diffuse (plus a highlight) from point lights that a shadow ray sees, an ambient
//! term, and recursively a mirror ray and a refracted ray, weighted here by the material's
//! reflectivity and transparency and, for transparent surfaces, the exact Fresnel reflectance of
//! a dielectric.

use super::lights::Lighting;
use crate::scene::{Material, Scene};
use crate::trace::{Hit, Ray};
use glam::Vec3;

/// A branch whose weight fell below this (in every channel) is not followed: it could change a
/// pixel by less than a quarter of an 8-bit step.
pub const MIN_WEIGHT: f32 = 1e-3;

/// Blinn-Phong exponent of the highlight on mirrors and glass.
const HIGHLIGHT_EXPONENT: i32 = 64;

/// Where a ray's contribution goes and how much of it counts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathState {
    /// Pixel index (`y * width + x`).
    pub pixel: u32,
    /// Bounces so far (0 for a camera ray).
    pub depth: u32,
    /// Product of the reflectances along the path.
    pub weight: [f32; 3],
}

/// What shading one ray produced; the renderer traces the new rays in the next batch.
#[derive(Default)]
pub struct ShadeOutput {
    /// Radiance already known (emission, sky, ambient), per pixel.
    pub direct: Vec<(u32, [f32; 3])>,
    /// Shadow rays, and what each adds to its pixel when nothing blocks it.
    pub shadow_rays: Vec<Ray>,
    /// See `shadow_rays`.
    pub shadow_gain: Vec<(u32, [f32; 3])>,
    /// Reflected and refracted rays.
    pub next_rays: Vec<Ray>,
    /// See `next_rays`.
    pub next_paths: Vec<PathState>,
}

/// The scene data shading reads.
pub struct ShadeContext<'a> {
    /// The scene (positions, triangles, materials).
    pub scene: &'a Scene,
    /// Per-corner shading normals (see [`super::normals`]).
    pub normals: &'a [[[f32; 3]; 3]],
    /// Lights, ambient, sky.
    pub lighting: &'a Lighting,
    /// Deepest bounce followed (0: primary rays only).
    pub max_depth: u32,
}

/// The material of triangles without one (grey, diffuse).
static DEFAULT_MATERIAL: Material = Material {
    name: String::new(),
    color: [0.7, 0.7, 0.7],
    reflectivity: 0.0,
    transparency: 0.0,
    ior: 1.0,
    emission: [0.0; 3],
};

impl ShadeContext<'_> {
    fn material(&self, triangle: u32) -> &Material {
        self.scene
            .material_of
            .get(triangle as usize)
            .and_then(|&m| self.scene.materials.get(m as usize))
            .unwrap_or(&DEFAULT_MATERIAL)
    }

    /// Shades `ray` (whose closest hit is `hit`) for `path`, appending to `out`.
    pub fn shade(&self, ray: &Ray, hit: &Hit, path: &PathState, out: &mut ShadeOutput) {
        let w = Vec3::from(path.weight);
        let d = Vec3::from(ray.dir).normalize();
        if !hit.is_hit() {
            out.direct.push((
                path.pixel,
                (w * Vec3::from(self.lighting.sky(d.into()))).into(),
            ));
            return;
        }
        let tri = hit.triangle;
        let [i0, i1, i2] = self.scene.triangles[tri as usize];
        let [v0, v1, v2] = [i0, i1, i2].map(|i| Vec3::from(self.scene.positions[i as usize]));
        let b0 = 1.0 - hit.u - hit.v;
        // The hit point from barycentrics is within a few ulps of the surface; `o + t d` is not.
        let p = v0 * b0 + v1 * hit.u + v2 * hit.v;
        let ng = (v1 - v0).cross(v2 - v0).normalize_or(-d);
        let front = ng.dot(d) < 0.0;
        let n_geo = if front { ng } else { -ng };
        let [n0, n1, n2] = self
            .normals
            .get(tri as usize)
            .copied()
            .unwrap_or([ng.into(); 3])
            .map(Vec3::from);
        let ns = (n0 * b0 + n1 * hit.u + n2 * hit.v).normalize_or(ng);
        let mut n_sh = if front { ns } else { -ns };
        if n_sh.dot(n_geo) <= 0.0 {
            n_sh = n_geo;
        }

        let m = self.material(tri);
        let emission = Vec3::from(m.emission);
        let reflectivity = m.reflectivity.clamp(0.0, 1.0);
        let transparency = m.transparency.clamp(0.0, 1.0 - reflectivity);
        let kd = (1.0 - reflectivity - transparency).max(0.0);
        let albedo = Vec3::from(m.color);
        let mut direct = w * emission;
        let p_out = offset_ray(p, n_geo);
        let tmin = self_hit_tmin(p, [v0, v1, v2]);
        if kd > 0.0 || reflectivity + transparency > 0.0 {
            direct += w * kd * albedo * Vec3::from(self.lighting.ambient);
            let diffuse = w * kd * albedo;
            let shine = w * (reflectivity + transparency);
            for light in &self.lighting.lights {
                let to_light = Vec3::from(light.position) - p_out;
                let dist2 = to_light.length_squared();
                if dist2.is_nan() || dist2 <= 0.0 {
                    continue;
                }
                let dist = dist2.sqrt();
                let l = to_light / dist;
                let cos = n_sh.dot(l);
                // The geometric test keeps light from leaking through a surface whose
                // interpolated normal leans towards a light behind it.
                if cos <= 0.0 || n_geo.dot(l) <= 0.0 {
                    continue;
                }
                let intensity = Vec3::from(light.intensity) / dist2;
                let h = (l - d).normalize_or_zero();
                let highlight = n_sh.dot(h).max(0.0).powi(HIGHLIGHT_EXPONENT);
                let gain = intensity * (diffuse * cos + shine * highlight);
                if gain.max_element() <= 0.0 {
                    continue;
                }
                out.shadow_rays.push(Ray {
                    tmin,
                    ..Ray::segment(p_out.into(), l.into(), dist)
                });
                out.shadow_gain.push((path.pixel, gain.into()));
            }
        }
        if direct != Vec3::ZERO {
            out.direct.push((path.pixel, direct.into()));
        }
        if path.depth >= self.max_depth {
            return;
        }
        let mut mirror = reflectivity;
        if transparency > 0.0 {
            let eta = if front {
                1.0 / m.ior.max(1e-3)
            } else {
                m.ior.max(1e-3)
            };
            let cos_i = (-d.dot(n_sh)).clamp(0.0, 1.0);
            let sin2_t = eta * eta * (1.0 - cos_i * cos_i);
            if sin2_t >= 1.0 {
                mirror += transparency; // total internal reflection
            } else {
                let cos_t = (1.0 - sin2_t).sqrt();
                let f = fresnel_dielectric(cos_i, cos_t, eta);
                mirror += transparency * f;
                let t_dir = (d * eta + n_sh * (eta * cos_i - cos_t)).normalize_or_zero();
                if t_dir.dot(n_geo) < 0.0 {
                    self.spawn(
                        out,
                        Ray {
                            tmin,
                            ..Ray::new(offset_ray(p, -n_geo).into(), t_dir.into())
                        },
                        w * (transparency * (1.0 - f)),
                        path,
                    );
                }
            }
        }
        if mirror > 0.0 {
            let mut r = d - n_sh * (2.0 * d.dot(n_sh));
            if r.dot(n_geo) <= 0.0 {
                r = d - n_geo * (2.0 * d.dot(n_geo));
            }
            let r = r.normalize_or_zero();
            self.spawn(
                out,
                Ray {
                    tmin,
                    ..Ray::new(p_out.into(), r.into())
                },
                w * mirror,
                path,
            );
        }
    }

    fn spawn(&self, out: &mut ShadeOutput, ray: Ray, weight: Vec3, path: &PathState) {
        if weight.max_element() < MIN_WEIGHT || ray.dir == [0.0; 3] {
            return;
        }
        out.next_rays.push(ray);
        out.next_paths.push(PathState {
            pixel: path.pixel,
            depth: path.depth + 1,
            weight: weight.into(),
        });
    }
}

/// Relative bound, in units of `f32::EPSILON` times the largest vertex-to-origin distance, on how
/// far from 0 the watertight test may put the distance to the triangle a ray starts on.
const SELF_HIT_EPSILONS: f32 = 32.0;

/// The `tmin` of rays leaving a hit at `p` on the triangle `v`: beyond the rounding error of
/// the intersection test itself on that triangle.
///
/// The Wächter-Binder offset moves the origin off the surface by ulps of the origin's own
/// coordinates, which beats the error of the hit point; but the triangle test's distance has an
/// absolute error proportional to the distance from the origin to the triangle's vertices (it
/// subtracts the origin from each vertex). For a large triangle (the conference room's floor is
/// one triangle 2,600 units across) that error exceeds the offset, and shadow rays hit the very
/// floor they start on: speckled shadow acne. Starting the interval past that error bound
/// removes it, at the price of ignoring occluders closer than `~4e-6` times the triangle's size.
pub fn self_hit_tmin(p: Vec3, v: [Vec3; 3]) -> f32 {
    let reach = v
        .iter()
        .map(|q| (*q - p).abs().max_element())
        .fold(0.0f32, f32::max);
    SELF_HIT_EPSILONS * f32::EPSILON * reach
}

/// Unpolarised Fresnel reflectance of a dielectric interface; `eta` = n_incident / n_transmitted,
/// cosines of the incident and transmitted angles.
pub fn fresnel_dielectric(cos_i: f32, cos_t: f32, eta: f32) -> f32 {
    let rs = (eta * cos_i - cos_t) / (eta * cos_i + cos_t);
    let rp = (cos_i - eta * cos_t) / (cos_i + eta * cos_t);
    (0.5 * (rs * rs + rp * rp)).clamp(0.0, 1.0)
}

/// Moves a surface point off the surface along `n` for a new ray's origin, by a number of ulps
/// that scales with the coordinates, so the new ray does not hit the surface it starts on
/// (Wächter and Binder, "A Fast and Robust Method for Avoiding Self-Intersection", Ray Tracing
/// Gems, ch. 6, 2019). Near the origin, where ulps are tiny, a fixed small offset is used.
pub fn offset_ray(p: Vec3, n: Vec3) -> Vec3 {
    const ORIGIN: f32 = 1.0 / 32.0;
    const FLOAT_SCALE: f32 = 1.0 / 65536.0;
    const INT_SCALE: f32 = 256.0;
    let p = p.to_array();
    let n = n.to_array();
    Vec3::from(std::array::from_fn(|a| {
        let of = (INT_SCALE * n[a]) as i32;
        let moved =
            f32::from_bits(
                (p[a].to_bits() as i32).wrapping_add(if p[a] < 0.0 { -of } else { of }) as u32,
            );
        if p[a].abs() < ORIGIN {
            p[a] + FLOAT_SCALE * n[a]
        } else {
            moved
        }
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fresnel_limits() {
        // Normal incidence air -> glass: ((1 - 1.5) / (1 + 1.5))^2 = 0.04.
        let eta = 1.0 / 1.5;
        assert!((fresnel_dielectric(1.0, 1.0, eta) - 0.04).abs() < 1e-6);
        // Grazing incidence reflects everything.
        let cos_i = 1e-4f32;
        let cos_t = (1.0 - eta * eta * (1.0 - cos_i * cos_i)).sqrt();
        assert!(fresnel_dielectric(cos_i, cos_t, eta) > 0.99);
    }

    #[test]
    fn offset_moves_to_the_normal_side_at_every_scale() {
        for &s in &[1e-3f32, 0.1, 1.0, 37.0, 1e4, 3e6] {
            for &sign in &[1.0f32, -1.0] {
                let p = Vec3::new(s * sign, -s * 0.5, s * 2.0);
                let n = Vec3::new(0.6, -0.8, 0.0);
                let q = offset_ray(p, n);
                let moved = q - p;
                assert!(moved.dot(n) > 0.0, "p {p} moved {moved}");
                // A few ulps to a few thousand: far below any feature of a scene.
                assert!(moved.length() <= s.max(1.0) * 1e-3, "p {p} moved {moved}");
            }
        }
    }
}
