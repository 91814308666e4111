//! Motions for fully dynamic scenes: every vertex may move every frame, so the tree is rebuilt
//! from scratch each frame (refitting would not do: explosion changes which triangles are
//! neighbours).
//!
//! | motion | what moves |
//! |---|---|
//! | [`MotionKind::Wave`] | every vertex bobs up and down on a travelling wave over the ground plan |
//! | [`MotionKind::Explode`] | every triangle flies off along its normal, spinning about its own axis, falling |
//! | [`MotionKind::Twist`] | the scene twists about its vertical axis, the top against the bottom, back and forth |
//!
//! A frame's positions depend only on the rest pose and the frame index (nothing accumulates),
//! so frame `f` is the same whether it is computed first or after a thousand others. Wave and
//! twist are periodic over the animation's frame count, so they loop.

use crate::scene::Scene;
use glam::{Quat, Vec3};
use rayon::prelude::*;
use std::f32::consts::TAU;

/// Which motion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum MotionKind {
    /// A travelling wave lifts and lowers every vertex.
    Wave,
    /// Triangles fly apart along their normals with spin and gravity.
    Explode,
    /// Twist about the vertical axis through the centre, top against bottom.
    Twist,
}

/// Per-triangle constants of the explosion.
#[derive(Clone, Copy, Debug)]
struct Shard {
    centre: Vec3,
    /// Velocity (along the normal).
    velocity: Vec3,
    axis: Vec3,
    /// Spin in radians over the whole animation.
    spin: f32,
}

/// An animated scene: the rest pose and the scene whose positions each frame rewrites.
#[derive(Clone, Debug)]
pub struct Animation {
    kind: MotionKind,
    frames: u32,
    rest: Vec<[f32; 3]>,
    scene: Scene,
    centre: Vec3,
    extent: Vec3,
    shards: Vec<Shard>,
}

/// Height of the wave, as a fraction of the scene's diagonal.
const WAVE_AMPLITUDE: f32 = 0.02;
/// Wavelengths across the longer horizontal side of the scene.
const WAVES_ACROSS: f32 = 2.5;
/// Largest twist of the top against the bottom, in radians.
const TWIST_ANGLE: f32 = 0.6;
/// Distance a shard flies over the animation, as a fraction of the scene's diagonal.
const EXPLODE_REACH: f32 = 0.35;

impl Animation {
    /// Prepares `kind` over `frames` frames (at least 1) for `scene`. Explosion turns the scene
    /// into a triangle soup first (each triangle gets its own vertices); triangle numbers and
    /// materials stay the same.
    pub fn new(scene: &Scene, kind: MotionKind, frames: u32) -> Animation {
        let mut scene = scene.clone();
        if kind == MotionKind::Explode {
            let positions: Vec<[f32; 3]> = scene
                .triangles
                .iter()
                .flat_map(|t| t.map(|i| scene.positions[i as usize]))
                .collect();
            scene.triangles = (0..scene.triangles.len() as u32)
                .map(|t| [3 * t, 3 * t + 1, 3 * t + 2])
                .collect();
            scene.positions = positions;
        }
        let b = scene.mesh().bounds();
        let (lo, hi) = if b.is_empty() {
            (Vec3::ZERO, Vec3::ZERO)
        } else {
            (Vec3::from(b.min), Vec3::from(b.max))
        };
        let (centre, extent) = ((lo + hi) * 0.5, (hi - lo).max(Vec3::splat(1e-6)));
        let diag = extent.length();
        let shards = if kind == MotionKind::Explode {
            scene
                .triangles
                .par_iter()
                .enumerate()
                .map(|(t, tri)| {
                    let [a, b, c] = tri.map(|i| Vec3::from(scene.positions[i as usize]));
                    let h = |k: u32| unit_hash(t as u32, k);
                    let random_dir =
                        Vec3::new(h(1) - 0.5, h(2) - 0.5, h(3) - 0.5).normalize_or(Vec3::Y);
                    let normal = (b - a).cross(c - a).normalize_or(random_dir);
                    Shard {
                        centre: (a + b + c) / 3.0,
                        velocity: normal * (diag * EXPLODE_REACH * (0.5 + h(4))),
                        axis: random_dir,
                        spin: TAU * (0.25 + 0.75 * h(5)),
                    }
                })
                .collect()
        } else {
            Vec::new()
        };
        Animation {
            kind,
            frames: frames.max(1),
            rest: scene.positions.clone(),
            scene,
            centre,
            extent,
            shards,
        }
    }

    /// The motion.
    pub fn kind(&self) -> MotionKind {
        self.kind
    }

    /// Frames in the animation.
    pub fn frames(&self) -> u32 {
        self.frames
    }

    /// The scene at rest (frame positions before any motion; a soup for explosion).
    pub fn rest_scene(&self) -> Scene {
        Scene {
            positions: self.rest.clone(),
            ..self.scene.clone()
        }
    }

    /// Moves the scene to frame `frame` (rewriting its positions in place) and returns it.
    pub fn frame(&mut self, frame: u32) -> &Scene {
        let phase = (frame % self.frames) as f32 / self.frames as f32;
        let (centre, extent) = (self.centre, self.extent);
        let positions = &mut self.scene.positions;
        match self.kind {
            MotionKind::Wave => {
                let amp = WAVE_AMPLITUDE * extent.length();
                let k = TAU * WAVES_ACROSS / extent.x.max(extent.z);
                positions.par_iter_mut().zip(&self.rest).for_each(|(p, r)| {
                    let (x, z) = (r[0] - centre.x, r[2] - centre.z);
                    let lift =
                        amp * (k * x - TAU * phase).sin() * (k * 0.7 * z + TAU * phase).cos();
                    *p = [r[0], r[1] + lift, r[2]];
                });
            }
            MotionKind::Twist => {
                let swing = TWIST_ANGLE * (TAU * phase).sin();
                let (bottom, height) = (centre.y - extent.y * 0.5, extent.y);
                positions.par_iter_mut().zip(&self.rest).for_each(|(p, r)| {
                    let s = ((r[1] - bottom) / height - 0.5) * 2.0;
                    let (sin, cos) = (swing * s).sin_cos();
                    let (x, z) = (r[0] - centre.x, r[2] - centre.z);
                    *p = [
                        centre.x + cos * x - sin * z,
                        r[1],
                        centre.z + sin * x + cos * z,
                    ];
                });
            }
            MotionKind::Explode => {
                // Not periodic: from rest at frame 0 to full reach at the last frame.
                let t = if self.frames > 1 {
                    frame.min(self.frames - 1) as f32 / (self.frames - 1) as f32
                } else {
                    0.0
                };
                let gravity = Vec3::NEG_Y * (extent.length() * EXPLODE_REACH * 0.8);
                positions
                    .par_chunks_mut(3)
                    .zip(self.rest.par_chunks(3))
                    .zip(&self.shards)
                    .for_each(|((p, r), s)| {
                        let spin = Quat::from_axis_angle(s.axis, s.spin * t);
                        let moved = s.centre + s.velocity * t + gravity * (t * t);
                        for (q, rv) in p.iter_mut().zip(r) {
                            *q = (moved + spin * (Vec3::from(*rv) - s.centre)).into();
                        }
                    });
            }
        }
        &self.scene
    }
}

/// A hash of `(index, salt)` mapped to `[0, 1)`: deterministic per triangle on every machine.
fn unit_hash(index: u32, salt: u32) -> f32 {
    // SplitMix64 finaliser.
    let mut z = ((index as u64) << 32 | salt as u64).wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 40) as f32 / (1u64 << 24) as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::fixtures;

    #[test]
    fn frames_are_deterministic_and_everything_moves() {
        let scene = fixtures::sphere_field(2);
        for kind in [MotionKind::Wave, MotionKind::Explode, MotionKind::Twist] {
            let mut a = Animation::new(&scene, kind, 12);
            let rest = a.frame(0).positions.clone();
            let f5 = a.frame(5).positions.clone();
            let f7 = a.frame(7).positions.clone();
            // Same frame again, after others: identical bits.
            assert_eq!(a.frame(5).positions, f5, "{kind:?}");
            let moved = f5.iter().zip(&rest).filter(|(p, r)| p != r).count();
            assert!(
                moved as f32 > 0.9 * rest.len() as f32,
                "{kind:?}: only {moved} of {} vertices moved",
                rest.len()
            );
            assert_ne!(f5, f7);
            a.frame(5).mesh().check().unwrap();
            assert_eq!(a.frame(3).triangles.len(), scene.triangles.len());
            assert_eq!(a.frame(3).material_of, scene.material_of);
        }
    }

    #[test]
    fn explosion_keeps_each_triangle_rigid() {
        let scene = fixtures::cornell_box();
        let mut a = Animation::new(&scene, MotionKind::Explode, 10);
        let rest = a.rest_scene();
        let before: Vec<f32> = rest
            .triangles
            .iter()
            .map(|t| edge(&rest.positions, t))
            .collect();
        let s = a.frame(9);
        for (t, len) in s.triangles.iter().zip(before) {
            assert!((edge(&s.positions, t) - len).abs() <= 1e-4 * len.max(1.0));
        }
    }

    fn edge(p: &[[f32; 3]], t: &[u32; 3]) -> f32 {
        (Vec3::from(p[t[0] as usize]) - Vec3::from(p[t[1] as usize])).length()
    }
}
