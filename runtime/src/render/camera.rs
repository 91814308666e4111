//! The pinhole camera, and how it frames a scene by itself.
//!
//! Framing looks at the scene first: rays shot horizontally from a few points around the
//! centre of the scene's box tell a room (from most points nearly every ray meets a surface facing it: walls
//! all around, as in conference, Sponza, Sibenik) from an object (rays from inside a closed
//! mesh meet back faces; from beside it they escape: bunny, dragon) and from an open box (the
//! rays through the open side escape: the Cornell box). A room is seen from inside, along its
//! longer horizontal axis; anything else from outside, from the side where rays escaped (the
//! front, `+z`, when none did), at the distance that fits its whole box in the picture. `+y`
//! is up, as in the OBJ scenes.

use crate::trace::{Hit, Ray, RayTracer, TraceError};
use glam::Vec3;
use sahbvh_kernels::{Aabb, TriangleMesh};

/// Camera settings the user fixed (`--eye`, `--target`, `--fov`); `None` fields are framed
/// automatically.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CameraOverrides {
    /// Eye position.
    pub eye: Option<[f32; 3]>,
    /// Point looked at.
    pub target: Option<[f32; 3]>,
    /// Vertical field of view in degrees.
    pub fov_deg: Option<f32>,
}

/// An eye position and the point it looks at.
pub type EyeAndTarget = ([f32; 3], [f32; 3]);

/// What the probe rays found out about a scene's shape.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneView {
    /// The scene's box.
    pub bounds: Aabb,
    /// Surfaces facing the probe points all around: a room, seen from inside.
    pub closed: bool,
    /// Unit horizontal axis vector from the centre towards the side where probe rays escaped
    /// (`+z` when none did): the camera's side for a scene seen from outside.
    pub open_side: [f32; 3],
    /// Median fraction, over the probe points, of probe rays that met a surface facing them.
    pub enclosure: f32,
    /// Rays straight up from most probe points meet a ceiling facing them (a room or an open
    /// box, not an object or a landscape).
    pub roofed: bool,
    /// For a room: an eye position with free space around it, near one end of the longer
    /// horizontal axis, and the point at the other end it looks at.
    pub room_eye: Option<EyeAndTarget>,
}

/// Probe directions per elevation (at -10, 0 and +10 degrees).
const PROBE_DIRECTIONS: usize = 72;
/// A room: from the median probe point, more than this fraction of rays meets a surface
/// facing it.
const ROOM_ENCLOSURE: f32 = 0.85;

impl SceneView {
    /// Probes the scene `mesh` behind `tracer`.
    pub fn probe(tracer: &mut dyn RayTracer, mesh: &TriangleMesh) -> Result<SceneView, TraceError> {
        let bounds = mesh.bounds();
        let (lo, hi) = (Vec3::from(bounds.min), Vec3::from(bounds.max));
        let (centre, ext) = ((lo + hi) * 0.5, (hi - lo).max(Vec3::splat(1e-6)));
        let origins = [
            centre,
            centre + Vec3::X * ext.x * 0.25,
            centre - Vec3::X * ext.x * 0.25,
            centre + Vec3::Z * ext.z * 0.25,
            centre - Vec3::Z * ext.z * 0.25,
        ];
        let dirs: Vec<Vec3> = [-10f32, 0.0, 10.0]
            .iter()
            .flat_map(|&elev| {
                (0..PROBE_DIRECTIONS).map(move |i| {
                    let (a, e) = (
                        std::f32::consts::TAU * i as f32 / PROBE_DIRECTIONS as f32,
                        elev.to_radians(),
                    );
                    Vec3::new(a.cos() * e.cos(), e.sin(), a.sin() * e.cos())
                })
            })
            .collect();
        let mut rays: Vec<Ray> = origins
            .iter()
            .flat_map(|&o| dirs.iter().map(move |&d| Ray::new(o.into(), d.into())))
            .collect();
        rays.extend(origins.iter().map(|&o| Ray::new(o.into(), [0.0, 1.0, 0.0])));
        let mut hits = vec![Hit::MISS; rays.len()];
        tracer.closest_hits(&rays, &mut hits)?;
        let facing = |r: &Ray, h: &Hit| {
            let [a, b, c] = mesh.triangle(h.triangle).map(Vec3::from);
            (b - a).cross(c - a).dot(Vec3::from(r.dir)) < 0.0
        };
        let per_origin = dirs.len();
        let mut fractions: Vec<f32> = (0..origins.len())
            .map(|k| {
                let range = k * per_origin..(k + 1) * per_origin;
                let front = rays[range.clone()]
                    .iter()
                    .zip(&hits[range])
                    .filter(|(r, h)| h.is_hit() && facing(r, h))
                    .count();
                front as f32 / per_origin as f32
            })
            .collect();
        // The median: a probe point inside a pillar or a piece of furniture (which sees back
        // faces) does not decide.
        fractions.sort_by(f32::total_cmp);
        let enclosure = fractions[origins.len() / 2];
        // Where rays from the centre escape, snapped to the nearest horizontal axis.
        let escape: Vec3 = dirs
            .iter()
            .zip(&hits[..per_origin])
            .filter(|(_, h)| !h.is_hit())
            .map(|(d, _)| *d)
            .sum();
        let open_side = if escape.x.abs() + escape.z.abs() < 1e-3 {
            Vec3::Z
        } else if escape.x.abs() > escape.z.abs() {
            Vec3::X * escape.x.signum()
        } else {
            Vec3::Z * escape.z.signum()
        };
        let up_hits = &hits[origins.len() * per_origin..];
        let up_rays = &rays[origins.len() * per_origin..];
        let roofed = up_rays
            .iter()
            .zip(up_hits)
            .filter(|(r, h)| h.is_hit() && facing(r, h))
            .count()
            * 2
            > origins.len();
        let closed = enclosure > ROOM_ENCLOSURE;
        let room_eye = if closed {
            room_eye(tracer, mesh, lo, ext, &dirs)?
        } else {
            None
        };
        Ok(SceneView {
            bounds,
            closed,
            open_side: open_side.into(),
            enclosure,
            roofed,
            room_eye,
        })
    }

    /// True for an open box (surfaces face the centre on most sides and above, one side is
    /// open): seen head-on, like the Cornell box. Objects are seen from a little above, flat
    /// scenes (landscapes) from higher up.
    pub fn is_open_box(&self) -> bool {
        !self.closed && self.roofed && self.enclosure > 0.5
    }
}

/// Finds a free eye position in a room: candidates between one end of the longer horizontal
/// axis and the centre (two thirds of the way out first), at a few heights; the first from which the probe rays meet surfaces
/// facing them (not the inside of a pillar or a cupboard: at most 10% back faces) no closer
/// than 3% of the box diagonal (at most 2% of the rays), and whose view ahead is mostly open,
/// wins. The eye looks along the axis at the far end, a little downwards.
fn room_eye(
    tracer: &mut dyn RayTracer,
    mesh: &TriangleMesh,
    lo: Vec3,
    ext: Vec3,
    dirs: &[Vec3],
) -> Result<Option<EyeAndTarget>, TraceError> {
    let long = if ext.x >= ext.z { Vec3::X } else { Vec3::Z };
    let centre = lo + ext * 0.5;
    let half = (ext * long).max_element() * 0.5;
    let clearance = ext.length() * 0.03;
    let mut candidates = Vec::new();
    for along in [0.65f32, 0.8, 0.5, 0.35, 0.2, 0.0] {
        for height in [0.3f32, 0.4, 0.25, 0.5] {
            candidates
                .push(centre - long * half * along + Vec3::Y * (lo.y + height * ext.y - centre.y));
        }
    }
    // Around the eye: the horizontal probe directions; ahead: a fan over the middle of the view.
    let side = long.cross(Vec3::Y);
    let ahead: Vec<Vec3> = (0..5)
        .flat_map(|i| {
            (0..3).map(move |j| {
                (long + side * (i as f32 - 2.0) * 0.18 - Vec3::Y * (j as f32 * 0.04)).normalize()
            })
        })
        .collect();
    let per = dirs.len() + ahead.len();
    let rays: Vec<Ray> = candidates
        .iter()
        .flat_map(|&o| {
            dirs.iter()
                .chain(&ahead)
                .map(move |&d| Ray::new(o.into(), d.into()))
        })
        .collect();
    let mut hits = vec![Hit::MISS; rays.len()];
    tracer.closest_hits(&rays, &mut hits)?;
    for (k, eye) in candidates.iter().enumerate() {
        let (around, view) = (
            k * per..k * per + dirs.len(),
            k * per + dirs.len()..(k + 1) * per,
        );
        // Most of the view reaches at least a quarter of the room's length: no wall in the face.
        let open_ahead = hits[view]
            .iter()
            .filter(|h| !h.is_hit() || h.t >= 0.5 * half)
            .count();
        if open_ahead * 5 < ahead.len() * 3 {
            continue;
        }
        // Real scenes are not perfectly wound: allow a few back faces, and a few close surfaces.
        let (mut back, mut close) = (0, 0);
        for (r, h) in rays[around.clone()].iter().zip(&hits[around]) {
            if h.is_hit() {
                let [a, b, c] = mesh.triangle(h.triangle).map(Vec3::from);
                back += ((b - a).cross(c - a).dot(Vec3::from(r.dir)) >= 0.0) as usize;
                close += (h.t < clearance) as usize;
            }
        }
        let free = back * 10 <= dirs.len() && close * 50 <= dirs.len();
        if free {
            let along_eye = (*eye - centre).dot(long);
            let target = centre - long * along_eye + Vec3::Y * (eye.y - centre.y - 0.08 * ext.y);
            return Ok(Some(((*eye).into(), target.into())));
        }
    }
    Ok(None)
}

/// A pinhole camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Eye position.
    pub eye: [f32; 3],
    /// Point looked at.
    pub target: [f32; 3],
    /// Up direction (need not be orthogonal to the view).
    pub up: [f32; 3],
    /// Vertical field of view in degrees.
    pub fov_deg: f32,
}

impl Camera {
    /// The automatic camera for `view` at aspect ratio `aspect` (width / height), with the
    /// user's overrides applied.
    pub fn frame(view: &SceneView, aspect: f32, overrides: &CameraOverrides) -> Camera {
        let (lo, hi) = (Vec3::from(view.bounds.min), Vec3::from(view.bounds.max));
        let (centre, ext) = ((lo + hi) * 0.5, hi - lo);
        let fov_deg = overrides
            .fov_deg
            .unwrap_or(if view.closed { 65.0 } else { 40.0 });
        let (eye, target) = if let (true, Some((eye, target))) = (view.closed, view.room_eye) {
            (Vec3::from(eye), Vec3::from(target))
        } else if view.closed {
            // No free spot found: the centre, looking along the longer axis.
            let long = if ext.x >= ext.z { Vec3::X } else { Vec3::Z };
            (centre, centre + long * (ext * long).max_element() * 0.5)
        } else {
            let side = Vec3::from(view.open_side);
            let flat = ext.y < 0.3 * ext.x.max(ext.z);
            let dir = if view.is_open_box() {
                side
            } else {
                (side + Vec3::Y * if flat { 0.8 } else { 0.35 }).normalize()
            };
            let dist = fit_distance(&view.bounds, centre, dir, fov_deg, aspect);
            (centre + dir * dist, centre)
        };
        let eye = overrides.eye.map(Vec3::from).unwrap_or(eye);
        let target = overrides
            .target
            .map(Vec3::from)
            .unwrap_or(if overrides.eye.is_some() {
                centre
            } else {
                target
            });
        let view_dir = (target - eye).normalize_or_zero();
        let up = if view_dir.cross(Vec3::Y).length_squared() < 1e-6 {
            Vec3::Z
        } else {
            Vec3::Y
        };
        Camera {
            eye: eye.into(),
            target: target.into(),
            up: up.into(),
            fov_deg,
        }
    }

    /// A generator of primary rays for a `width` x `height` image.
    pub fn rays(&self, width: u32, height: u32) -> CameraRays {
        let eye = Vec3::from(self.eye);
        let forward = (Vec3::from(self.target) - eye).normalize_or(Vec3::NEG_Z);
        let right = forward.cross(Vec3::from(self.up)).normalize_or(Vec3::X);
        let up = right.cross(forward);
        let half_h = (self.fov_deg.to_radians() * 0.5).tan();
        let half_w = half_h * width as f32 / height as f32;
        CameraRays {
            eye,
            forward,
            right: right * half_w,
            up: up * half_h,
            width: width as f32,
            height: height as f32,
        }
    }
}

/// Primary rays of one image size: [`CameraRays::ray`] maps a film position to a unit ray.
#[derive(Clone, Copy, Debug)]
pub struct CameraRays {
    eye: Vec3,
    forward: Vec3,
    right: Vec3,
    up: Vec3,
    width: f32,
    height: f32,
}

impl CameraRays {
    /// The ray through film position `(x, y)` in pixels (`(0, 0)` is the top-left corner of the
    /// top-left pixel; its centre is `(0.5, 0.5)`).
    #[inline]
    pub fn ray(&self, x: f32, y: f32) -> Ray {
        let sx = 2.0 * x / self.width - 1.0;
        let sy = 1.0 - 2.0 * y / self.height;
        let d = (self.forward + self.right * sx + self.up * sy).normalize();
        Ray::new(self.eye.into(), d.into())
    }
}

/// Distance from `centre` along `dir` at which every corner of `bounds` is in the frustum.
fn fit_distance(bounds: &Aabb, centre: Vec3, dir: Vec3, fov_deg: f32, aspect: f32) -> f32 {
    let forward = -dir;
    let up0 = if forward.cross(Vec3::Y).length_squared() < 1e-6 {
        Vec3::Z
    } else {
        Vec3::Y
    };
    let right = forward.cross(up0).normalize();
    let up = right.cross(forward);
    let tan_y = (fov_deg.to_radians() * 0.5).tan();
    let tan_x = tan_y * aspect;
    let mut dist = 0.0f32;
    for i in 0..8 {
        let c = Vec3::from(bounds.corner(i)) - centre;
        // Depth of the corner seen from an eye at distance d is d + z.
        let z = c.dot(forward);
        dist = dist
            .max(c.dot(right).abs() / tan_x - z)
            .max(c.dot(up).abs() / tan_y - z);
    }
    // A little margin, and never inside the box.
    (dist * 1.08).max((Vec3::from(bounds.max) - Vec3::from(bounds.min)).length() * 0.1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rays_go_through_the_target_and_corners_fit() {
        let bounds = Aabb {
            min: [-1.0, 0.0, -2.0],
            max: [3.0, 1.0, 0.5],
        };
        let view = SceneView {
            bounds,
            closed: false,
            open_side: [0.0, 0.0, 1.0],
            enclosure: 0.0,
            roofed: false,
            room_eye: None,
        };
        let cam = Camera::frame(&view, 4.0 / 3.0, &CameraOverrides::default());
        let r = cam.rays(64, 48).ray(32.0, 24.0);
        let to_target = (Vec3::from(cam.target) - Vec3::from(cam.eye)).normalize();
        assert!(Vec3::from(r.dir).dot(to_target) > 0.99999);
        // Every box corner projects inside the image.
        let rays = cam.rays(64, 48);
        let (f, rt, up) = (rays.forward, rays.right, rays.up);
        for i in 0..8 {
            let c = Vec3::from(bounds.corner(i)) - Vec3::from(cam.eye);
            let z = c.dot(f);
            assert!(z > 0.0);
            assert!((c.dot(rt) / rt.length_squared() / z).abs() <= 1.0);
            assert!((c.dot(up) / up.length_squared() / z).abs() <= 1.0);
        }
        // Overrides win; an eye alone looks at the centre.
        let o = CameraOverrides {
            eye: Some([0.0, 10.0, 0.0]),
            target: None,
            fov_deg: Some(30.0),
        };
        let cam = Camera::frame(&view, 1.0, &o);
        assert_eq!(
            (cam.eye, cam.target, cam.fov_deg),
            ([0.0, 10.0, 0.0], [1.0, 0.5, -0.75], 30.0)
        );
        // Looking straight down picks another up vector (no NaN rays).
        assert!(cam
            .rays(8, 8)
            .ray(4.0, 4.0)
            .dir
            .iter()
            .all(|x| x.is_finite()));
    }
}
