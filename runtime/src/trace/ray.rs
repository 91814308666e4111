//! Rays, hits, and the `--hits` file record.

use bytemuck::{Pod, Zeroable};

/// A ray with its parametric interval `[tmin, tmax]`. 32 bytes, the same layout as the WGSL
/// `Ray` struct of the trace kernel (each `vec3` paired with a scalar).
///
/// | bytes | field | meaning |
/// |---|---|---|
/// | 0..12 | `origin` | start point |
/// | 12..16 | `tmin` | nearest accepted hit distance (inclusive) |
/// | 16..28 | `dir` | direction; need not be normalised, must not be zero (a zero direction hits nothing) |
/// | 28..32 | `tmax` | farthest accepted hit distance (inclusive); `tmax < tmin` marks a ray to skip |
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct Ray {
    /// Start point.
    pub origin: [f32; 3],
    /// Nearest accepted hit distance, in units of `dir`.
    pub tmin: f32,
    /// Direction.
    pub dir: [f32; 3],
    /// Farthest accepted hit distance, in units of `dir`.
    pub tmax: f32,
}
const _: () = assert!(std::mem::size_of::<Ray>() == 32);

impl Ray {
    /// A ray over `[0, inf]`.
    pub fn new(origin: [f32; 3], dir: [f32; 3]) -> Ray {
        Ray {
            origin,
            tmin: 0.0,
            dir,
            tmax: f32::INFINITY,
        }
    }

    /// A ray over `[0, tmax]` (a shadow ray towards a point at distance `tmax`).
    pub fn segment(origin: [f32; 3], dir: [f32; 3], tmax: f32) -> Ray {
        Ray {
            origin,
            tmin: 0.0,
            dir,
            tmax,
        }
    }

    /// A placeholder that every tracer skips (empty interval): keeps ray arrays dense.
    pub const SKIP: Ray = Ray {
        origin: [0.0; 3],
        tmin: 1.0,
        dir: [0.0, 0.0, 1.0],
        tmax: -1.0,
    };

    /// True when the interval is empty, so that the ray is not traced (nor counted).
    #[inline]
    pub fn is_skip(&self) -> bool {
        self.tmin.is_nan() || self.tmax.is_nan() || self.tmin > self.tmax
    }

    /// The point at distance `t`.
    #[inline]
    pub fn at(&self, t: f32) -> [f32; 3] {
        std::array::from_fn(|a| self.origin[a] + t * self.dir[a])
    }
}

/// The closest hit of a ray. 16 bytes, the same layout as the WGSL `Hit` struct.
///
/// `u` and `v` are the barycentric weights of the triangle's second and third vertex (the first
/// has `1 - u - v`), so the hit point is `(1-u-v) v0 + u v1 + v v2`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct Hit {
    /// Hit distance in units of the ray direction; `+inf` for a miss.
    pub t: f32,
    /// Triangle number, or [`Hit::NO_TRIANGLE`].
    pub triangle: u32,
    /// Barycentric weight of vertex 1.
    pub u: f32,
    /// Barycentric weight of vertex 2.
    pub v: f32,
}
const _: () = assert!(std::mem::size_of::<Hit>() == 16);

impl Hit {
    /// Triangle number of a miss.
    pub const NO_TRIANGLE: u32 = u32::MAX;

    /// No hit.
    pub const MISS: Hit = Hit {
        t: f32::INFINITY,
        triangle: Hit::NO_TRIANGLE,
        u: 0.0,
        v: 0.0,
    };

    /// True when the ray hit a triangle.
    #[inline]
    pub fn is_hit(&self) -> bool {
        self.triangle != Hit::NO_TRIANGLE
    }

    /// The order in which hits win: nearer first, and among hits at the very same distance the
    /// lower triangle number. A total order on `(t, triangle)`, so the closest hit of a ray is
    /// the same whatever order a tracer visits triangles in (CPU, GPU, brute force).
    #[inline]
    pub fn beats(t: f32, triangle: u32, best: &Hit) -> bool {
        t < best.t || (t == best.t && triangle < best.triangle)
    }
}

/// Magic bytes at the start of a `--hits` file.
pub const HITS_MAGIC: &[u8; 8] = b"SAHHITS1";

/// One record of a `--hits` file: a primary ray and its closest hit. 32 bytes, little-endian.
///
/// File format: the 8 bytes [`HITS_MAGIC`], a `u32` ray count, then one record per ray.
///
/// | bytes | field | meaning |
/// |---|---|---|
/// | 0..12 | `origin` | ray origin, `f32` x3 |
/// | 12..24 | `dir` | ray direction, `f32` x3 (unit length for camera rays) |
/// | 24..28 | `triangle` | triangle number of the closest hit, `0xFFFFFFFF` for a miss |
/// | 28..32 | `t` | hit distance along `dir`; `+inf` for a miss |
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct HitRecord {
    /// Ray origin.
    pub origin: [f32; 3],
    /// Ray direction.
    pub dir: [f32; 3],
    /// Triangle number of the closest hit, [`Hit::NO_TRIANGLE`] for a miss.
    pub triangle: u32,
    /// Hit distance.
    pub t: f32,
}
const _: () = assert!(std::mem::size_of::<HitRecord>() == 32);

impl HitRecord {
    /// The record of `ray` and its closest hit.
    pub fn new(ray: &Ray, hit: &Hit) -> HitRecord {
        HitRecord {
            origin: ray.origin,
            dir: ray.dir,
            triangle: hit.triangle,
            t: hit.t,
        }
    }
}

/// Writes a `--hits` file: magic, count, records (little-endian on every machine).
pub fn write_hits(mut w: impl std::io::Write, records: &[HitRecord]) -> std::io::Result<()> {
    let count = u32::try_from(records.len()).map_err(|_| {
        std::io::Error::other(format!(
            "{} rays do not fit the u32 count of a hits file",
            records.len()
        ))
    })?;
    w.write_all(HITS_MAGIC)?;
    w.write_all(&count.to_le_bytes())?;
    if cfg!(target_endian = "little") {
        w.write_all(bytemuck::cast_slice(records))?;
    } else {
        for r in records {
            let words: [u32; 8] = bytemuck::cast(*r);
            for x in words {
                w.write_all(&x.to_le_bytes())?;
            }
        }
    }
    w.flush()
}

/// Reads a `--hits` file back (for tests and checkers); the error says what is wrong.
pub fn read_hits(bytes: &[u8]) -> Result<Vec<HitRecord>, String> {
    if bytes.len() < 12 || &bytes[..8] != HITS_MAGIC {
        return Err("not a hits file: missing SAHHITS1 magic".into());
    }
    let count = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes")) as usize;
    let body = &bytes[12..];
    if body.len() != count * 32 {
        return Err(format!(
            "hits file: {count} records announced, {} bytes of records present",
            body.len()
        ));
    }
    Ok(body
        .chunks_exact(32)
        .map(|c| {
            let words: [u32; 8] = std::array::from_fn(|i| {
                u32::from_le_bytes(c[4 * i..4 * i + 4].try_into().expect("4 bytes"))
            });
            bytemuck::cast(words)
        })
        .collect())
}
