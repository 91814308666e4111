//! Point lights and the sky: what Whitted shading lights a scene with when the user gives none.
//!
//! A scene with emissive materials (MTL `Ke`, like the Cornell box's ceiling light) gets a
//! point light just in front of each emitter, on the side facing the scene's centre, with the
//! emitter's colour. Without emitters a room gets two lights well under its ceiling, and anything
//! else a key light above the camera's side and a dim fill light from the other side.

use super::camera::SceneView;
use crate::scene::Scene;
use glam::Vec3;

/// A point light.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointLight {
    /// Position.
    pub position: [f32; 3],
    /// Radiant intensity per channel: irradiance at distance `d` facing the light is
    /// `intensity / d^2`.
    pub intensity: [f32; 3],
}

/// Everything that lights a frame besides the scene's own emission.
#[derive(Clone, Debug, PartialEq)]
pub struct Lighting {
    /// Point lights, each with a shadow ray per shaded point.
    pub lights: Vec<PointLight>,
    /// Ambient radiance every diffuse surface reflects unshadowed (Whitted's ambient term),
    /// so that shadows are dark but not black.
    pub ambient: [f32; 3],
    /// Radiance of rays that leave the scene, at the horizon.
    pub sky_horizon: [f32; 3],
    /// Radiance of rays that leave the scene, straight up (blended by the direction's `y`).
    pub sky_zenith: [f32; 3],
}

/// Most point lights placed for emitters (the largest emitters win).
const MAX_EMITTER_LIGHTS: usize = 8;
/// Widely spread emitters of one material are grouped by the cells of this grid (per axis)
/// over the scene's box.
const EMITTER_GRID: f32 = 4.0;

impl Lighting {
    /// The default lighting of `scene`, whose shape `view` describes; `eye` is the camera
    /// position (the key light of an object sits on the camera's side).
    pub fn for_scene(scene: &Scene, view: &SceneView, eye: [f32; 3]) -> Lighting {
        let (lo, hi) = (Vec3::from(view.bounds.min), Vec3::from(view.bounds.max));
        let (centre, ext) = ((lo + hi) * 0.5, (hi - lo).max(Vec3::splat(1e-6)));
        let radius = ext.length() * 0.5;
        let mut lights = emitter_lights(scene, lo, ext, centre, radius);
        if lights.is_empty() {
            lights = if view.closed {
                let long = if ext.x >= ext.z { Vec3::X } else { Vec3::Z };
                let half = (ext * long).max_element() * 0.5;
                // Well under the ceiling, so that the ceiling is not burnt out around them.
                let y = Vec3::Y * (lo.y + 0.7 * ext.y - centre.y);
                // Each light brightens the floor below it to about 0.8.
                let i = 0.8 * (0.7 * ext.y).powi(2);
                [-0.5f32, 0.5]
                    .iter()
                    .map(|&s| PointLight {
                        position: (centre + long * half * s + y).into(),
                        intensity: [i; 3],
                    })
                    .collect()
            } else {
                let to_eye = (Vec3::from(eye) - centre).normalize_or(Vec3::Z);
                let right = to_eye.cross(Vec3::Y).normalize_or(Vec3::X);
                let key = centre + (to_eye * 1.2 - right * 0.9 + Vec3::Y * 1.6) * radius;
                let fill = centre + (to_eye * 1.0 + right * 1.4 + Vec3::Y * 0.4) * radius;
                let i = |p: Vec3, s: f32| [s * (p - centre).length_squared(); 3];
                vec![
                    PointLight {
                        position: key.into(),
                        intensity: i(key, 0.75),
                    },
                    PointLight {
                        position: fill.into(),
                        intensity: i(fill, 0.2),
                    },
                ]
            };
        }
        Lighting {
            lights,
            ambient: [0.10; 3],
            sky_horizon: [0.32, 0.38, 0.50],
            sky_zenith: [0.10, 0.20, 0.48],
        }
    }

    /// Radiance of a ray leaving the scene in unit direction `dir`.
    #[inline]
    pub fn sky(&self, dir: [f32; 3]) -> [f32; 3] {
        let s = dir[1].clamp(0.0, 1.0);
        std::array::from_fn(|c| {
            self.sky_horizon[c] + (self.sky_zenith[c] - self.sky_horizon[c]) * s
        })
    }
}

/// One light per group of emissive triangles (same material, same coarse cell), placed in
/// front of the group's area-weighted centre.
fn emitter_lights(
    scene: &Scene,
    lo: Vec3,
    ext: Vec3,
    centre: Vec3,
    radius: f32,
) -> Vec<PointLight> {
    use std::collections::BTreeMap;
    // Emissive triangles: (material, area, centre, area-weighted normal x 2).
    let mut emitters: Vec<(u32, f32, Vec3, Vec3)> = Vec::new();
    for (t, tri) in scene.triangles.iter().enumerate() {
        let m = scene.material_of.get(t).copied().unwrap_or(0);
        let Some(mat) = scene.materials.get(m as usize) else {
            continue;
        };
        if mat.emission.iter().all(|&e| e <= 0.0) {
            continue;
        }
        let [a, b, c] = tri.map(|i| Vec3::from(scene.positions[i as usize]));
        let n2 = (b - a).cross(c - a);
        let area = n2.length() * 0.5;
        if area > 0.0 {
            emitters.push((m, area, (a + b + c) / 3.0, n2));
        }
    }
    // One group per material; a material whose emitters spread over more than a quarter of the
    // scene (rows of ceiling lamps) is split by the cells of a coarse grid.
    let mut extent: BTreeMap<u32, (Vec3, Vec3)> = BTreeMap::new();
    for &(m, _, mid, _) in &emitters {
        let e = extent.entry(m).or_insert((mid, mid));
        *e = (e.0.min(mid), e.1.max(mid));
    }
    let mut groups: BTreeMap<(u32, [u32; 3]), (f32, Vec3, Vec3)> = BTreeMap::new();
    for &(m, area, mid, n2) in &emitters {
        let (elo, ehi) = extent[&m];
        let cell = if (ehi - elo).length() > 0.5 * radius {
            let c = ((mid - lo) / ext * EMITTER_GRID)
                .floor()
                .clamp(Vec3::ZERO, Vec3::splat(EMITTER_GRID - 1.0));
            [c.x as u32, c.y as u32, c.z as u32]
        } else {
            [0; 3]
        };
        let g = groups
            .entry((m, cell))
            .or_insert((0.0, Vec3::ZERO, Vec3::ZERO));
        g.0 += area;
        g.1 += mid * area;
        g.2 += n2;
    }
    let mut found: Vec<(f32, PointLight)> = groups
        .into_iter()
        .map(|((m, _), (area, weighted, normal))| {
            let at = weighted / area;
            // Emit towards the scene: flip the normal to the centre's side.
            let mut n = normal.normalize_or(Vec3::NEG_Y);
            if n.dot(centre - at) < 0.0 {
                n = -n;
            }
            let position = at + n * radius * 0.03;
            let e = Vec3::from(scene.materials[m as usize].emission);
            // The emitter's colour at a brightness that lights the scene's far side to about 1.
            let colour = e / e.max_element();
            let reach = (radius * 1.2).powi(2);
            (
                area,
                PointLight {
                    position: position.into(),
                    intensity: (colour * reach).into(),
                },
            )
        })
        .collect();
    found.sort_by(|a, b| b.0.total_cmp(&a.0));
    found.truncate(MAX_EMITTER_LIGHTS);
    let k = found.len().max(1) as f32;
    found
        .into_iter()
        .map(|(_, mut l)| {
            l.intensity = l.intensity.map(|x| x / k.sqrt());
            l
        })
        .collect()
}
