//! Whitted ray tracing of a scene into an image.
//!
//! | module | what it is |
//! |---|---|
//! | [`camera`] | [`Camera`], automatic framing from probe rays, user overrides |
//! | [`lights`] | point lights (under emitters, or placed from the bounds), ambient, sky |
//! | [`whitted`] | shading: diffuse + highlight from lights, mirrors, Fresnel refraction |
//! | [`normals`] | smooth shading normals with a crease angle |
//! | [`pipeline`] | [`SceneTracer`]: build + trace on one backend, reused frame after frame |
//! | [`image`] | tone mapping, sRGB, image comparison |
//! | [`fixtures`] | small scenes built in code (a Cornell-like box with spheres) |
//!
//! The renderer works in generations ("wavefronts"): all camera rays are traced in one batch,
//! shaded, and the shadow, mirror and refraction rays they spawn are traced as the next
//! batches, until the depth limit. Any [`RayTracer`] does the tracing (CPU or GPU); shading is
//! the same code for both, so their images differ only where their hits do. Every buffer lives
//! in the [`Renderer`] and is reused from frame to frame.

pub mod camera;
pub mod fixtures;
pub mod image;
pub mod lights;
pub mod normals;
pub mod pipeline;
pub mod whitted;

pub use camera::{Camera, CameraOverrides, SceneView};
pub use lights::{Lighting, PointLight};
pub use pipeline::{FrameError, SceneTracer};

use crate::scene::Scene;
use crate::trace::{Hit, HitRecord, Ray, RayTracer, TraceError};
use normals::ShadingNormals;
use rayon::prelude::*;
use std::time::Instant;
use whitted::{PathState, ShadeContext, ShadeOutput};

/// Rays one shading job handles.
const SHADE_CHUNK: usize = 2048;

/// Image size, sampling and recursion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderSettings {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Camera rays per pixel (1: through the pixel centre; more: a fixed R2 pattern).
    pub spp: u32,
    /// Deepest bounce followed (mirror/refraction generations after the camera rays).
    pub max_depth: u32,
    /// Exposure multiplier applied before tone mapping.
    pub exposure: f32,
    /// Keep the camera rays and their closest hits (for `--hits`).
    pub keep_primary_hits: bool,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            width: 640,
            height: 480,
            spp: 1,
            max_depth: 5,
            exposure: 1.0,
            keep_primary_hits: false,
        }
    }
}

/// Counts and times of one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RenderStats {
    /// Camera rays traced.
    pub primary_rays: u64,
    /// All rays traced: camera, shadow, mirror, refraction.
    pub total_rays: u64,
    /// Shadow rays among them.
    pub shadow_rays: u64,
    /// Time the tracer spent on the camera rays.
    pub primary_trace_ms: f64,
    /// Time the tracer spent on all batches.
    pub trace_ms: f64,
    /// Time spent shading, generating rays, normals and the final image.
    pub shade_ms: f64,
    /// Wall time of the whole frame.
    pub total_ms: f64,
}

impl RenderStats {
    /// Camera rays per second of tracing, in millions.
    pub fn primary_mrays_per_s(&self) -> f64 {
        self.primary_rays as f64 / (self.primary_trace_ms * 1e3).max(1e-9)
    }
    /// All rays per second of tracing, in millions.
    pub fn total_mrays_per_s(&self) -> f64 {
        self.total_rays as f64 / (self.trace_ms * 1e3).max(1e-9)
    }
}

/// A reusable Whitted renderer: holds the image and every ray, hit and shading buffer.
#[derive(Default)]
pub struct Renderer {
    settings: RenderSettings,
    normals: ShadingNormals,
    rays: Vec<Ray>,
    paths: Vec<PathState>,
    hits: Vec<Hit>,
    next_rays: Vec<Ray>,
    next_paths: Vec<PathState>,
    shadow_rays: Vec<Ray>,
    shadow_gain: Vec<(u32, [f32; 3])>,
    occluded: Vec<bool>,
    radiance: Vec<[f32; 3]>,
    rgb8: Vec<u8>,
    primary: Vec<HitRecord>,
}

impl Renderer {
    /// A renderer for images of `settings`.
    pub fn new(settings: RenderSettings) -> Renderer {
        Renderer {
            settings,
            ..Renderer::default()
        }
    }

    /// The settings.
    pub fn settings(&self) -> &RenderSettings {
        &self.settings
    }

    /// Renders `scene` (whose tree `tracer` traces) seen by `camera` under `lighting`.
    pub fn render(
        &mut self,
        scene: &Scene,
        tracer: &mut dyn RayTracer,
        camera: &Camera,
        lighting: &Lighting,
    ) -> Result<RenderStats, TraceError> {
        let start = Instant::now();
        let s = self.settings;
        let (w, h, spp) = (s.width as usize, s.height as usize, s.spp.max(1) as usize);
        let mut stats = RenderStats::default();
        self.normals.compute(&scene.positions, &scene.triangles);
        self.radiance.clear();
        self.radiance.resize(w * h, [0.0; 3]);

        let cam = camera.rays(s.width, s.height);
        self.rays.clear();
        self.rays
            .par_extend((0..w * h * spp).into_par_iter().map(|i| {
                let (pixel, sample) = (i / spp, i % spp);
                let (jx, jy) = sample_offset(sample, spp);
                cam.ray((pixel % w) as f32 + jx, (pixel / w) as f32 + jy)
            }));
        self.paths.clear();
        self.paths.extend((0..w * h * spp).map(|i| PathState {
            pixel: (i / spp) as u32,
            depth: 0,
            weight: [1.0 / spp as f32; 3],
        }));

        let ctx = ShadeContext {
            scene,
            normals: &self.normals.corner,
            lighting,
            max_depth: s.max_depth,
        };
        let mut generation = 0;
        while !self.rays.is_empty() {
            self.hits.clear();
            self.hits.resize(self.rays.len(), Hit::MISS);
            let t = Instant::now();
            tracer.closest_hits(&self.rays, &mut self.hits)?;
            let ms = t.elapsed().as_secs_f64() * 1e3;
            stats.trace_ms += ms;
            let traced = self.rays.len() as u64;
            stats.total_rays += traced;
            if generation == 0 {
                stats.primary_rays = traced;
                stats.primary_trace_ms = ms;
                self.primary.clear();
                if s.keep_primary_hits {
                    self.primary.extend(
                        self.rays
                            .iter()
                            .zip(&self.hits)
                            .map(|(r, h)| HitRecord::new(r, h)),
                    );
                }
            }

            // Shade in parallel chunks; merge their outputs in chunk order, so the image does
            // not depend on thread timing.
            let outputs: Vec<ShadeOutput> = self
                .rays
                .par_chunks(SHADE_CHUNK)
                .zip(self.hits.par_chunks(SHADE_CHUNK))
                .zip(self.paths.par_chunks(SHADE_CHUNK))
                .map(|((rays, hits), paths)| {
                    let mut out = ShadeOutput::default();
                    for ((r, hit), p) in rays.iter().zip(hits).zip(paths) {
                        ctx.shade(r, hit, p, &mut out);
                    }
                    out
                })
                .collect();
            self.next_rays.clear();
            self.next_paths.clear();
            self.shadow_rays.clear();
            self.shadow_gain.clear();
            for out in outputs {
                for (pixel, c) in out.direct {
                    add(&mut self.radiance[pixel as usize], c);
                }
                self.shadow_rays.extend(out.shadow_rays);
                self.shadow_gain.extend(out.shadow_gain);
                self.next_rays.extend(out.next_rays);
                self.next_paths.extend(out.next_paths);
            }
            if !self.shadow_rays.is_empty() {
                self.occluded.clear();
                self.occluded.resize(self.shadow_rays.len(), false);
                let t = Instant::now();
                tracer.occluded(&self.shadow_rays, &mut self.occluded)?;
                stats.trace_ms += t.elapsed().as_secs_f64() * 1e3;
                stats.total_rays += self.shadow_rays.len() as u64;
                stats.shadow_rays += self.shadow_rays.len() as u64;
                for (&(pixel, c), &blocked) in self.shadow_gain.iter().zip(&self.occluded) {
                    if !blocked {
                        add(&mut self.radiance[pixel as usize], c);
                    }
                }
            }
            std::mem::swap(&mut self.rays, &mut self.next_rays);
            std::mem::swap(&mut self.paths, &mut self.next_paths);
            generation += 1;
        }

        let exposure = s.exposure;
        self.rgb8.clear();
        self.rgb8.par_extend(
            self.radiance
                .par_iter()
                .flat_map_iter(|c| c.map(|x| image::to_srgb8(x, exposure))),
        );
        stats.total_ms = start.elapsed().as_secs_f64() * 1e3;
        stats.shade_ms = stats.total_ms - stats.trace_ms;
        Ok(stats)
    }

    /// The last frame as 8-bit sRGB, row by row, 3 bytes a pixel.
    pub fn rgb8(&self) -> &[u8] {
        &self.rgb8
    }

    /// The last frame's linear radiance per pixel (before exposure and tone mapping).
    pub fn radiance(&self) -> &[[f32; 3]] {
        &self.radiance
    }

    /// The last frame as an image (a copy); feature `png`.
    #[cfg(feature = "png")]
    pub fn image(&self) -> ::image::RgbImage {
        ::image::RgbImage::from_raw(self.settings.width, self.settings.height, self.rgb8.clone())
            .expect("buffer has width * height * 3 bytes")
    }

    /// Camera rays of the last frame and their closest hits, pixel by pixel (row-major, samples
    /// of a pixel together), when [`RenderSettings::keep_primary_hits`] is set.
    pub fn primary_hits(&self) -> &[HitRecord] {
        &self.primary
    }
}

#[inline]
fn add(acc: &mut [f32; 3], c: [f32; 3]) {
    for k in 0..3 {
        acc[k] += c[k];
    }
}

/// Offset of sample `i` of `n` within its pixel: the centre for one sample, else the R2
/// low-discrepancy sequence (Roberts 2018), deterministic and well spread for any `n`.
fn sample_offset(i: usize, n: usize) -> (f32, f32) {
    if n == 1 {
        return (0.5, 0.5);
    }
    const A1: f64 = 0.754_877_666_246_692_7;
    const A2: f64 = 0.569_840_290_998_053_3;
    (
        ((0.5 + A1 * i as f64) % 1.0) as f32,
        ((0.5 + A2 * i as f64) % 1.0) as f32,
    )
}
