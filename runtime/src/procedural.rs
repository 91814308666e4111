//! Seeded procedural scenes: a UV sphere, a random triangle soup, a height-field terrain, and
//! the scaling series of them that benchmarks sweep.
//!
//! A scene spec names one, wherever a SCENE path is accepted:
//!
//! ```text
//! GENERATOR:TRIANGLES[:seed=SEED]
//!   sphere:20000            UV sphere, radius 1 at the origin (no seed: nothing is random)
//!   soup:1000000:seed=7     random triangles in the unit cube
//!   terrain:65536           height field over a square grid
//! ```
//!
//! TRIANGLES takes an optional `K` or `M` suffix (x1024, x1048576: `soup:1M` is 1,048,576
//! triangles), at most [`MAX_TRIANGLES`]. SEED is a `u64`, [`DEFAULT_SEED`] when absent. A soup
//! has exactly TRIANGLES triangles; a sphere and a terrain are grids, so they have the largest
//! count at most TRIANGLES that a grid of near-square cells gives (exactly TRIANGLES whenever
//! TRIANGLES / 2 factors into two sides within 4x of each other, true of every even power of
//! two and the round numbers above).
//!
//! Every generator is bit-reproducible on every machine: random numbers come from
//! [`SeededRng`] (ChaCha8 keyed by the seed), converted to floats by shifts and one
//! multiplication; trigonometry goes through
//! `libm` (the platform's `sin`/`cos` may differ in the last bit between C libraries).

use crate::scene::{Material, Scene, SceneError};
use sahbvh_kernels::rng::SeededRng;
use std::fmt;
use std::str::FromStr;

/// The largest triangle count a spec may ask for (2^26, about 67M: a soup that size takes
/// about 3 GiB).
pub const MAX_TRIANGLES: u32 = 1 << 26;

/// The seed of a spec that names none.
pub const DEFAULT_SEED: u64 = 0;

/// The triangle counts of the scaling series: 1K to 4M in steps of 4x (powers of two, so every
/// generator hits them exactly).
pub const SCALING_SERIES: [u32; 7] = [
    1 << 10,
    1 << 12,
    1 << 14,
    1 << 16,
    1 << 18,
    1 << 20,
    1 << 22,
];

/// The procedural scene kinds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Generator {
    /// A UV sphere: latitude bands times longitude slices, a triangle fan at each pole.
    Sphere,
    /// Independent random triangles in the unit cube, each about as large as the mean spacing
    /// of their centres, so neighbours overlap (the hard case for any BVH).
    Soup,
    /// A height field (value noise, 5 octaves) over a square grid, two triangles per cell.
    Terrain,
}

impl Generator {
    /// Every generator, in the order the docs list them.
    pub const ALL: [Generator; 3] = [Generator::Sphere, Generator::Soup, Generator::Terrain];

    /// The name in a spec.
    pub fn name(self) -> &'static str {
        match self {
            Generator::Sphere => "sphere",
            Generator::Soup => "soup",
            Generator::Terrain => "terrain",
        }
    }

    fn from_name(name: &str) -> Option<Generator> {
        Generator::ALL.into_iter().find(|g| g.name() == name)
    }

    /// The fewest triangles it can make (a sphere needs 3 slices and 2 bands).
    pub fn minimum_triangles(self) -> u32 {
        match self {
            Generator::Sphere => 6,
            Generator::Soup => 1,
            Generator::Terrain => 2,
        }
    }

    fn is_random(self) -> bool {
        !matches!(self, Generator::Sphere)
    }
}

/// A procedural scene: generator, triangle count, seed. Parses from and prints as the spec
/// syntax of the [module documentation](self).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Spec {
    /// What to generate.
    pub generator: Generator,
    /// How many triangles (at most; exactly for a soup).
    pub triangles: u32,
    /// The seed of the random generators (ignored by the sphere).
    pub seed: u64,
}

const SYNTAX: &str =
    "expected GENERATOR:TRIANGLES[:seed=SEED] with GENERATOR one of sphere, soup, terrain \
                      (e.g. sphere:20000, soup:1000000:seed=7, terrain:65536)";

impl Spec {
    /// The spec `generator:triangles` with the default seed.
    pub fn new(generator: Generator, triangles: u32) -> Spec {
        Spec {
            generator,
            triangles,
            seed: DEFAULT_SEED,
        }
    }

    /// `Some(parse result)` when `s` starts with a generator name and a colon (so it is meant
    /// as a spec), `None` when it is something else (a path).
    pub fn parse_if_spec(s: &str) -> Option<Result<Spec, SceneError>> {
        let (head, _) = s.split_once(':')?;
        Generator::from_name(head)?;
        Some(s.parse())
    }

    /// Generates the scene.
    pub fn generate(&self) -> Scene {
        let mut scene = match self.generator {
            Generator::Sphere => sphere(
                self.triangles,
                [0.0; 3],
                1.0,
                Material::diffuse("sphere", [0.8; 3]),
            ),
            Generator::Soup => soup(self.triangles, self.seed),
            Generator::Terrain => terrain(self.triangles, self.seed),
        };
        scene.name = self.to_string();
        scene
    }
}

impl FromStr for Spec {
    type Err = SceneError;

    fn from_str(s: &str) -> Result<Spec, SceneError> {
        let bad = |message: String| SceneError::Spec {
            spec: s.to_owned(),
            message,
        };
        let mut parts = s.split(':');
        let head = parts.next().unwrap_or_default();
        let generator = Generator::from_name(head)
            .ok_or_else(|| bad(format!("unknown generator `{head}`; {SYNTAX}")))?;
        let count = parts
            .next()
            .ok_or_else(|| bad(format!("no triangle count; {SYNTAX}")))?;
        let triangles = sahbvh_kernels::config::parse_count(count).ok_or_else(|| {
            bad(format!(
                "`{count}` is not a triangle count (digits, optionally with K or M = x1024)"
            ))
        })?;
        let (min, max) = (generator.minimum_triangles(), MAX_TRIANGLES);
        if !(min..=max).contains(&triangles) {
            return Err(bad(format!(
                "{triangles} triangles: {} takes {min} to {max}",
                generator.name()
            )));
        }
        let mut spec = Spec::new(generator, triangles);
        let mut seen_seed = false;
        for option in parts {
            match option.split_once('=') {
                Some(("seed", v)) if generator.is_random() && !seen_seed => {
                    spec.seed = v
                        .parse()
                        .map_err(|_| bad(format!("seed `{v}` is not a u64")))?;
                    seen_seed = true;
                }
                Some(("seed", _)) if seen_seed => return Err(bad("seed given twice".into())),
                Some(("seed", _)) => {
                    return Err(bad(format!(
                        "{} is not random: it takes no seed",
                        generator.name()
                    )))
                }
                _ => {
                    return Err(bad(format!(
                        "unknown option `{option}` (the only option is seed=SEED)"
                    )))
                }
            }
        }
        Ok(spec)
    }
}

impl fmt::Display for Spec {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "{}:{}", self.generator.name(), self.triangles)?;
        if self.generator.is_random() && self.seed != DEFAULT_SEED {
            write!(f, ":seed={}", self.seed)?;
        }
        Ok(())
    }
}

/// The scaling series of `generator`: one spec per count of [`SCALING_SERIES`], default seed.
pub fn scaling_series(generator: Generator) -> Vec<Spec> {
    SCALING_SERIES
        .iter()
        .map(|&n| Spec::new(generator, n))
        .collect()
}

/// Sides `(a, b)` of the grid with the most cells at most `cells`, with `a <= b <= 4a` and
/// `b >= min_b`; among equals, `b / a` closest to `aspect`. `cells >= min_b`.
fn grid_for(cells: u32, aspect: f64, min_b: u32) -> (u32, u32) {
    let mut best = (1, min_b.max(1));
    let mut best_skew = f64::INFINITY;
    let mut a = (cells as f64).sqrt() as u32 + 1;
    while a >= 1 {
        let b = cells / a;
        if b >= a.max(min_b) && b <= 4 * a {
            let (product, best_product) = (a as u64 * b as u64, best.0 as u64 * best.1 as u64);
            let ratio = b as f64 / a as f64;
            let skew = (ratio / aspect).max(aspect / ratio);
            if product > best_product || (product == best_product && skew < best_skew) {
                best = (a, b);
                best_skew = skew;
            }
        }
        if (a as u64) * (a as u64) * 4 < cells as u64 {
            break; // below here b > 4a for every a
        }
        a -= 1;
    }
    best
}

/// A UV sphere of `slices` (>= 3) longitudes and `bands` (>= 2) latitude bands:
/// `2 * slices * (bands - 1)` triangles, wound counter-clockwise seen from outside, one
/// material. The poles are single vertices with a triangle fan each, so no triangle is
/// degenerate.
pub fn uv_sphere(
    slices: u32,
    bands: u32,
    center: [f32; 3],
    radius: f32,
    material: Material,
) -> Scene {
    let (slices, bands) = (slices.max(3), bands.max(2));
    let rings = bands - 1;
    let point = |theta: f64, phi: f64| {
        let (st, ct) = (libm::sin(theta), libm::cos(theta));
        let (sp, cp) = (libm::sin(phi), libm::cos(phi));
        let unit = [st * cp, ct, st * sp];
        [0, 1, 2].map(|k| center[k] + radius * unit[k] as f32)
    };
    let mut positions = vec![[center[0], center[1] + radius, center[2]]];
    for r in 1..=rings {
        let theta = std::f64::consts::PI * r as f64 / bands as f64;
        for s in 0..slices {
            positions.push(point(
                theta,
                std::f64::consts::TAU * s as f64 / slices as f64,
            ));
        }
    }
    let south = positions.len() as u32;
    positions.push([center[0], center[1] - radius, center[2]]);
    let at = |r: u32, s: u32| 1 + (r - 1) * slices + s % slices;
    let mut triangles = Vec::with_capacity(2 * (slices * rings) as usize);
    for s in 0..slices {
        triangles.push([0, at(1, s + 1), at(1, s)]);
    }
    for r in 1..rings {
        for s in 0..slices {
            let (a, b, c, d) = (at(r, s), at(r, s + 1), at(r + 1, s + 1), at(r + 1, s));
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
        }
    }
    for s in 0..slices {
        triangles.push([south, at(rings, s), at(rings, s + 1)]);
    }
    single_material(positions, triangles, material)
}

/// A UV sphere with at most `triangles` (>= 6) triangles, slices about twice the bands (see the
/// module documentation for when the count is exact).
pub fn sphere(triangles: u32, center: [f32; 3], radius: f32, material: Material) -> Scene {
    let (rings, slices) = grid_for((triangles / 2).max(3), 2.0, 3);
    uv_sphere(slices, rings + 1, center, radius, material)
}

/// `triangles` independent random triangles: each has a centre uniform in the unit cube and
/// vertices offset from it uniformly by up to half the mean centre spacing `triangles^(-1/3)`
/// on each axis. Three unshared vertices per triangle.
pub fn soup(triangles: u32, seed: u64) -> Scene {
    let mut u = SeededRng::new(seed);
    let size = libm::cbrt(1.0 / triangles.max(1) as f64) as f32;
    let mut positions = Vec::with_capacity(3 * triangles as usize);
    for _ in 0..triangles {
        let c = [u.unit_f32(), u.unit_f32(), u.unit_f32()];
        for _ in 0..3 {
            positions.push([0, 1, 2].map(|k| c[k] + (u.unit_f32() - 0.5) * size));
        }
    }
    let tris = (0..triangles)
        .map(|t| [3 * t, 3 * t + 1, 3 * t + 2])
        .collect();
    single_material(positions, tris, Material::diffuse("soup", [0.8; 3]))
}

/// A height field of at most `triangles` (>= 2) triangles: a grid of square cells over
/// `[0, 1]` in x and z (the longer side spans 1), two triangles per cell facing +y, heights
/// `y` in about `[0, 0.25]` from 5 octaves of value noise keyed by `seed`.
pub fn terrain(triangles: u32, seed: u64) -> Scene {
    let (w, h) = grid_for((triangles / 2).max(1), 1.0, 1);
    let noise = ValueNoise::new(seed, 5);
    let side = w.max(h) as f32;
    let mut positions = Vec::with_capacity(((w + 1) * (h + 1)) as usize);
    for j in 0..=h {
        for i in 0..=w {
            let (x, z) = (i as f32 / side, j as f32 / side);
            positions.push([x, 0.25 * noise.at(x, z), z]);
        }
    }
    let at = |i: u32, j: u32| j * (w + 1) + i;
    let mut tris = Vec::with_capacity(2 * (w * h) as usize);
    for j in 0..h {
        for i in 0..w {
            let (a, b, c, d) = (at(i, j), at(i + 1, j), at(i, j + 1), at(i + 1, j + 1));
            tris.push([a, c, b]);
            tris.push([b, c, d]);
        }
    }
    single_material(
        positions,
        tris,
        Material::diffuse("terrain", [0.45, 0.6, 0.35]),
    )
}

/// Fractal value noise on `[0, 1]^2`: octave `o` is a `(4 * 2^o + 1)^2` lattice of random
/// values, smoothstep-interpolated, with amplitude `2^-o`; the sum is scaled into `[0, 1)`.
/// Only `+`, `*` and exact conversions, so the result is the same on every machine.
struct ValueNoise {
    octaves: Vec<(u32, Vec<f32>)>,
    scale: f32,
}

impl ValueNoise {
    fn new(seed: u64, octaves: u32) -> ValueNoise {
        let mut u = SeededRng::new(seed);
        let octaves: Vec<(u32, Vec<f32>)> = (0..octaves)
            .map(|o| {
                let cells = 4 << o;
                let values = (0..(cells + 1) * (cells + 1))
                    .map(|_| u.unit_f32())
                    .collect();
                (cells, values)
            })
            .collect();
        let total: f32 = (0..octaves.len()).map(|o| 0.5f32.powi(o as i32)).sum();
        ValueNoise {
            octaves,
            scale: 1.0 / total,
        }
    }

    fn at(&self, x: f32, z: f32) -> f32 {
        let mut sum = 0.0;
        let mut amplitude = 1.0;
        for (cells, values) in &self.octaves {
            let n = *cells as f32;
            let (fx, fz) = (x.clamp(0.0, 1.0) * n, z.clamp(0.0, 1.0) * n);
            let (ix, iz) = ((fx as u32).min(cells - 1), (fz as u32).min(cells - 1));
            let smooth = |t: f32| t * t * (3.0 - 2.0 * t);
            let (tx, tz) = (smooth(fx - ix as f32), smooth(fz - iz as f32));
            let v = |i: u32, j: u32| values[(j * (cells + 1) + i) as usize];
            let lo = v(ix, iz) + (v(ix + 1, iz) - v(ix, iz)) * tx;
            let hi = v(ix, iz + 1) + (v(ix + 1, iz + 1) - v(ix, iz + 1)) * tx;
            sum += amplitude * (lo + (hi - lo) * tz);
            amplitude *= 0.5;
        }
        sum * self.scale
    }
}

fn single_material(
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    material: Material,
) -> Scene {
    Scene {
        name: material.name.clone(),
        material_of: vec![0; triangles.len()],
        positions,
        triangles,
        materials: vec![material],
        warnings: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn normal(s: &Scene, t: usize) -> [f32; 3] {
        let [a, b, c] = s.mesh().triangle(t as u32);
        let (u, v) = (
            [0, 1, 2].map(|k| b[k] - a[k]),
            [0, 1, 2].map(|k| c[k] - a[k]),
        );
        [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ]
    }

    #[test]
    fn spec_syntax() {
        let s: Spec = "soup:1000000:seed=7".parse().unwrap();
        assert_eq!(
            (s.generator, s.triangles, s.seed),
            (Generator::Soup, 1_000_000, 7)
        );
        assert_eq!("terrain:64K".parse::<Spec>().unwrap().triangles, 65536);
        assert_eq!(
            "sphere:20000".parse::<Spec>().unwrap().to_string(),
            "sphere:20000"
        );
        assert_eq!(
            "soup:10:seed=0".parse::<Spec>().unwrap().to_string(),
            "soup:10"
        );
        for (bad, why) in [
            ("soup", "no triangle count"),
            ("soup:", "is not a triangle count"),
            ("soup:-3", "is not a triangle count"),
            ("soup:0", "soup takes 1 to"),
            ("sphere:5", "sphere takes 6 to"),
            ("soup:99999999999", "is not a triangle count"),
            ("soup:67108865", "takes 1 to 67108864"),
            ("soup:10:seed=x", "is not a u64"),
            ("soup:10:seed=1:seed=2", "seed given twice"),
            ("sphere:100:seed=1", "takes no seed"),
            ("terrain:100:size=3", "unknown option"),
            ("cube:10", "unknown generator"),
        ] {
            let e = bad.parse::<Spec>().unwrap_err().to_string();
            assert!(
                e.contains(why) && e.starts_with(&format!("scene spec `{bad}`")),
                "{bad}: {e}"
            );
        }
        assert!(Spec::parse_if_spec("cube:10").is_none());
        assert!(Spec::parse_if_spec("scenes/soup.obj").is_none());
        assert!(Spec::parse_if_spec("soup:zz").unwrap().is_err());
    }

    #[test]
    fn counts_are_exact_on_the_series_and_at_most_n_elsewhere() {
        for g in Generator::ALL {
            for spec in scaling_series(g).into_iter().take(5) {
                assert_eq!(
                    spec.generate().triangle_count(),
                    spec.triangles as usize,
                    "{spec}"
                );
            }
            for n in [g.minimum_triangles(), 7, 99, 1001, 20000, 65536] {
                let s = Spec::new(g, n).generate();
                let got = s.triangle_count() as u32;
                assert!(
                    got <= n && got >= g.minimum_triangles(),
                    "{g:?} {n} -> {got}"
                );
                // No worse than one row of cells short.
                assert!(
                    n - got <= 2 * (n as f64).sqrt() as u32 + 2,
                    "{g:?} {n} -> {got}"
                );
                s.mesh().check().unwrap();
                assert_eq!(s.material_of.len(), s.triangle_count());
            }
        }
        assert_eq!(
            Spec::new(Generator::Sphere, 20000)
                .generate()
                .triangle_count(),
            20000
        );
        assert_eq!(
            Spec::new(Generator::Terrain, 65536)
                .generate()
                .triangle_count(),
            65536
        );
    }

    #[test]
    fn sphere_faces_outward_and_is_not_degenerate() {
        let s = uv_sphere(7, 5, [1.0, 2.0, 3.0], 0.5, Material::default_material());
        assert_eq!(s.triangle_count(), 2 * 7 * 4);
        assert_eq!(s.degenerate_triangles(), 0);
        for t in 0..s.triangle_count() {
            let tri = s.mesh().triangle(t as u32);
            let n = normal(&s, t);
            let out: f32 = (0..3)
                .map(|k| n[k] * ((tri[0][k] + tri[1][k] + tri[2][k]) / 3.0 - [1.0, 2.0, 3.0][k]))
                .sum();
            assert!(out > 0.0, "triangle {t} faces inward");
            for p in tri {
                let r = ((p[0] - 1.0).powi(2) + (p[1] - 2.0).powi(2) + (p[2] - 3.0).powi(2)).sqrt();
                assert!((r - 0.5).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn terrain_faces_up_within_bounds() {
        let s = terrain(2 * 30 * 40, 3);
        assert_eq!(s.triangle_count(), 2400);
        for t in 0..s.triangle_count() {
            assert!(normal(&s, t)[1] > 0.0);
        }
        let b = s.mesh().bounds();
        assert!(
            b.min[1] >= 0.0 && b.max[1] < 0.25 && b.max[1] > 0.1,
            "{b:?}"
        );
        assert_eq!(b.max[0].max(b.max[2]), 1.0);
    }

    #[test]
    fn seeded_and_reproducible() {
        let a = soup(1000, 7);
        assert_eq!(a.positions, soup(1000, 7).positions);
        assert_ne!(a.positions, soup(1000, 8).positions);
        assert_ne!(terrain(512, 1).positions, terrain(512, 2).positions);
        let b = a.mesh().bounds();
        let half = 0.5 * libm::cbrt(1.0 / 1000.0) as f32;
        assert!(b.min.iter().all(|&v| v >= -half) && b.max.iter().all(|&v| v < 1.0 + half));
    }

    /// FNV-1a over the bits of every coordinate.
    fn fingerprint(s: &Scene) -> u64 {
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        for v in s.positions.iter().flatten() {
            for byte in v.to_bits().to_le_bytes() {
                h = (h ^ byte as u64).wrapping_mul(0x100_0000_01b3);
            }
        }
        h
    }

    #[test]
    fn generators_are_pinned() {
        // Recorded once; a change of generator, key, float conversion or trigonometry (the
        // scenes of published numbers would silently change) fails here.
        let got = [
            fingerprint(&soup(1000, 7)),
            fingerprint(&terrain(1000, 7)),
            fingerprint(&sphere(1000, [0.0; 3], 1.0, Material::default_material())),
        ];
        assert_eq!(
            got,
            [
                0x01b7_5773_fcf6_63a9,
                0xce8e_9389_5fbe_5f78,
                0x3dff_9dd4_8d09_00b9
            ]
        );
    }

    #[test]
    fn grid_prefers_exact_then_aspect() {
        assert_eq!(grid_for(10000, 2.0, 3), (80, 125));
        assert_eq!(grid_for(32768, 1.0, 1), (128, 256));
        assert_eq!(grid_for(1, 1.0, 1), (1, 1));
        assert_eq!(grid_for(5, 1.0, 1), (2, 2));
        assert_eq!(grid_for(4, 2.0, 3), (1, 4));
        let (a, b) = grid_for(9973, 1.0, 1); // prime
        assert!(a * b <= 9973 && a * b > 9973 - 2 * 100);
    }
}
