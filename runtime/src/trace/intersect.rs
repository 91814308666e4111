//! The two geometric tests of traversal: a robust ray/box slab test and the watertight
//! ray/triangle test of Woop, Benthin and Wald, "Watertight Ray/Triangle Intersection",
//! JCGT 2(1), 2013.
//!
//! Both are written so that the WGSL kernel (`kernel-src/templates/trace.wgsl.tera`) can mirror
//! them line by line.

use super::ray::Ray;

/// `gamma(3) = 3u / (1 - 3u)` with `u = 2^-24`: the relative error bound of the three rounded
/// operations behind a slab distance (Pharr, Jakob, Humphreys, PBRT 3rd ed., 3.9.2).
const GAMMA3: f32 = 3.0 * (f32::EPSILON * 0.5) / (1.0 - 3.0 * (f32::EPSILON * 0.5));

/// Factor applied to a box's exit distance and to the current closest-hit distance before they
/// are compared with an entry distance: it widens every box by more than the rounding error of
/// the slab test, so a triangle that touches its leaf's box only on the boundary is never
/// culled (Ize, "Robust BVH Ray Traversal", JCGT 2(2), 2013), and a box whose entry distance
/// rounds a little past an equally distant hit is still entered, which keeps ties exact.
pub const SLAB_SLACK: f32 = 1.0 + 2.0 * GAMMA3;

/// The axis of a direction's largest component, ties to the lower axis: the sheared space's
/// `kz` of the watertight test (the WGSL kernel uses the same rule).
#[inline(always)]
pub(crate) fn major_axis(d: [f32; 3]) -> usize {
    largest(d.map(f32::abs))
}

/// [`major_axis`] of the direction whose components' magnitudes are `ad`.
#[inline(always)]
pub(crate) fn largest(ad: [f32; 3]) -> usize {
    if ad[0] >= ad[1] && ad[0] >= ad[2] {
        0
    } else if ad[1] >= ad[2] {
        1
    } else {
        2
    }
}

/// What the slab test and the triangle test precompute once per ray.
#[derive(Clone, Copy, Debug)]
pub struct RayPre {
    /// Ray origin.
    pub origin: [f32; 3],
    /// `1 / dir` per axis: `+inf` or `-inf` for a `+0` or `-0` component (IEEE division).
    pub inv_dir: [f32; 3],
    /// Per axis: the word of an 8-word box (`min` at 0..3, `max` at 4..7) where the ray enters
    /// the slab: `max` when the direction's sign bit is set (so `-0` counts as negative).
    pub entry_word: [usize; 3],
    /// Per axis: the word where the ray leaves the slab.
    pub exit_word: [usize; 3],
    /// Axis of the largest direction component (the "z" of the sheared ray space).
    pub kz: usize,
    /// The two other axes, ordered so that the winding of a triangle is kept.
    pub kx: usize,
    /// See `kx`.
    pub ky: usize,
    /// Shear constants `dir[kx]/dir[kz]`, `dir[ky]/dir[kz]`, `1/dir[kz]`.
    pub shear: [f32; 3],
}

impl RayPre {
    /// Precomputes the per-ray constants of `ray`.
    #[inline]
    pub fn new(ray: &Ray) -> RayPre {
        let d = ray.dir;
        let inv_dir = [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]];
        let neg = [
            d[0].is_sign_negative(),
            d[1].is_sign_negative(),
            d[2].is_sign_negative(),
        ];
        let entry_word = std::array::from_fn(|a| if neg[a] { 4 + a } else { a });
        let exit_word = std::array::from_fn(|a| if neg[a] { a } else { 4 + a });
        let kz = major_axis(d);
        let mut kx = (kz + 1) % 3;
        let mut ky = (kx + 1) % 3;
        if d[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        let sz = 1.0 / d[kz];
        RayPre {
            origin: ray.origin,
            inv_dir,
            entry_word,
            exit_word,
            kz,
            kx,
            ky,
            shear: [d[kx] * sz, d[ky] * sz, sz],
        }
    }

    /// Entry distance of the ray into the box `[min, max]` clipped to `[tmin, tmax]`, or `None`
    /// when the clipped interval is empty.
    ///
    /// Robust to zero direction components: their inverse is infinite, the slab distances are
    /// `±inf` (origin outside the slab: the interval empties) or `0 * inf = NaN` (origin exactly
    /// on a slab plane). Every min/max is written as a comparison that keeps the running value
    /// when the candidate is NaN, so a NaN slab distance counts as "no constraint" and a ray in
    /// the plane of a box face is inside the slab (boxes are closed). Infinite box corners work
    /// the same way. `tmax` may be `+inf`.
    #[inline(always)]
    pub fn slab(&self, min: &[f32; 3], max: &[f32; 3], tmin: f32, tmax: f32) -> Option<f32> {
        let corners = [min[0], min[1], min[2], 0.0, max[0], max[1], max[2], 0.0];
        self.slab_words(&corners, tmin, tmax)
    }

    /// [`RayPre::slab`] over a box stored as 8 words, `min` in words 0..3 and `max` in words
    /// 4..7 (a [`sahbvh_kernels::GpuNode`] seen as `[f32; 8]`; words 3 and 7 are ignored).
    /// The entry and exit planes per axis are picked by precomputed word indices, so the test
    /// has no branches.
    #[inline(always)]
    pub fn slab_words(&self, b: &[f32; 8], tmin: f32, tmax: f32) -> Option<f32> {
        let mut near = tmin;
        let mut far = tmax;
        for a in 0..3 {
            let t_lo = (b[self.entry_word[a] & 7] - self.origin[a]) * self.inv_dir[a];
            let t_hi = (b[self.exit_word[a] & 7] - self.origin[a]) * self.inv_dir[a];
            // `x > near` is false for NaN: the running value stays.
            near = if t_lo > near { t_lo } else { near };
            far = if t_hi < far { t_hi } else { far };
        }
        (near <= far * SLAB_SLACK).then_some(near)
    }

    /// The watertight ray/triangle test: `Some((t, u, v))` when the ray meets the triangle
    /// (either side) at `t` in `[tmin, tmax]`; `u`, `v` are the barycentric weights of `v1`, `v2`.
    ///
    /// The ray is moved to the origin and sheared so that it points along +z; the 2D edge
    /// functions of the sheared triangle then decide the hit. An edge function that is exactly
    /// zero is recomputed in `f64` (the paper's fallback), so a ray through a shared edge or
    /// vertex hits at least one of the triangles on it: no cracks. Degenerate triangles (zero
    /// area in the ray's projection) are never hit.
    #[inline(always)]
    pub fn triangle(&self, v: &[[f32; 3]; 3], tmin: f32, tmax: f32) -> Option<(f32, f32, f32)> {
        let (kx, ky, kz) = (self.kx, self.ky, self.kz);
        let [sx, sy, sz] = self.shear;
        let o = self.origin;
        let a = [v[0][0] - o[0], v[0][1] - o[1], v[0][2] - o[2]];
        let b = [v[1][0] - o[0], v[1][1] - o[1], v[1][2] - o[2]];
        let c = [v[2][0] - o[0], v[2][1] - o[1], v[2][2] - o[2]];
        let ax = a[kx] - sx * a[kz];
        let ay = a[ky] - sy * a[kz];
        let bx = b[kx] - sx * b[kz];
        let by = b[ky] - sy * b[kz];
        let cx = c[kx] - sx * c[kz];
        let cy = c[ky] - sy * c[kz];
        let mut eu = cx * by - cy * bx;
        let mut ev = ax * cy - ay * cx;
        let mut ew = bx * ay - by * ax;
        if eu == 0.0 || ev == 0.0 || ew == 0.0 {
            let f =
                |p: f32, q: f32, r: f32, s: f32| (p as f64 * q as f64 - r as f64 * s as f64) as f32;
            eu = f(cx, by, cy, bx);
            ev = f(ax, cy, ay, cx);
            ew = f(bx, ay, by, ax);
        }
        if (eu < 0.0 || ev < 0.0 || ew < 0.0) && (eu > 0.0 || ev > 0.0 || ew > 0.0) {
            return None;
        }
        let det = eu + ev + ew;
        if det == 0.0 {
            return None;
        }
        let az = sz * a[kz];
        let bz = sz * b[kz];
        let cz = sz * c[kz];
        let t_scaled = eu * az + ev * bz + ew * cz;
        let inv_det = 1.0 / det;
        // A triangle behind the origin has `t < 0 <= tmin`: the interval test rejects it.
        let t = t_scaled * inv_det;
        if !(t >= tmin && t <= tmax) {
            return None;
        }
        Some((t, ev * inv_det, ew * inv_det))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pre(o: [f32; 3], d: [f32; 3]) -> RayPre {
        RayPre::new(&Ray::new(o, d))
    }

    #[test]
    fn slab_handles_zero_directions_and_infinities() {
        let (min, max) = ([0.0, 0.0, 0.0], [1.0, 1.0, 1.0]);
        // Parallel to x and y, inside those slabs.
        assert_eq!(
            pre([0.5, 0.5, -1.0], [0.0, 0.0, 1.0]).slab(&min, &max, 0.0, f32::INFINITY),
            Some(1.0)
        );
        // Negative zeros behave like positive ones.
        assert_eq!(
            pre([0.5, 0.5, 2.0], [-0.0, -0.0, -1.0]).slab(&min, &max, 0.0, f32::INFINITY),
            Some(1.0)
        );
        // Parallel and outside a slab: miss, whatever the other axes say.
        assert_eq!(
            pre([1.5, 0.5, -1.0], [0.0, 0.0, 1.0]).slab(&min, &max, 0.0, f32::INFINITY),
            None
        );
        assert_eq!(
            pre([-0.5, 0.5, -1.0], [-0.0, 0.0, 1.0]).slab(&min, &max, 0.0, f32::INFINITY),
            None
        );
        // Exactly on the min and the max face planes while parallel to them (0 * inf = NaN):
        // boxes are closed, so both are inside.
        for x in [0.0f32, 1.0] {
            for dx in [0.0f32, -0.0] {
                let t = pre([x, 0.5, -1.0], [dx, 0.0, 1.0]).slab(&min, &max, 0.0, f32::INFINITY);
                assert_eq!(t, Some(1.0), "x = {x}, dx = {dx}");
            }
        }
        // A flat box (a quad's bounds) met by a ray lying in its plane.
        let (fmin, fmax) = ([0.0, 2.0, 0.0], [1.0, 2.0, 1.0]);
        assert_eq!(
            pre([-1.0, 2.0, 0.5], [1.0, 0.0, 0.0]).slab(&fmin, &fmax, 0.0, 10.0),
            Some(1.0)
        );
        // Infinite box corners.
        let (imin, imax) = ([f32::NEG_INFINITY, 0.0, 0.0], [f32::INFINITY, 1.0, 1.0]);
        assert_eq!(
            pre([0.0, 0.5, 0.5], [1.0, 0.0, 0.0]).slab(&imin, &imax, 0.0, f32::INFINITY),
            Some(0.0)
        );
        assert_eq!(
            pre([0.0, 0.5, 3.0], [0.0, 0.0, -1.0]).slab(&imin, &imax, 0.0, f32::INFINITY),
            Some(2.0)
        );
        // Behind the origin, and beyond tmax.
        assert_eq!(
            pre([0.5, 0.5, 2.0], [0.0, 0.0, 1.0]).slab(&min, &max, 0.0, f32::INFINITY),
            None
        );
        assert_eq!(
            pre([0.5, 0.5, -1.0], [0.0, 0.0, 1.0]).slab(&min, &max, 0.0, 0.5),
            None
        );
        // Origin inside: entry distance is tmin.
        assert_eq!(
            pre([0.5, 0.5, 0.5], [0.3, -0.2, 1.0]).slab(&min, &max, 0.0, f32::INFINITY),
            Some(0.0)
        );
    }

    #[test]
    fn slab_is_conservative_at_grazing_corners() {
        // Rays aimed exactly at a box corner from many directions must enter the box.
        let (min, max) = ([0.1f32, 0.2, 0.3], [0.7f32, 0.9, 1.3]);
        let mut rng = sahbvh_kernels::rng::SeededRng::new(12345);
        let mut rnd = || rng.unit_f32();
        for _ in 0..10_000 {
            let corner = [
                if rnd() < 0.5 { min[0] } else { max[0] },
                if rnd() < 0.5 { min[1] } else { max[1] },
                if rnd() < 0.5 { min[2] } else { max[2] },
            ];
            let o = [rnd() * 8.0 - 4.0, rnd() * 8.0 - 4.0, rnd() * 8.0 - 4.0];
            let d = [corner[0] - o[0], corner[1] - o[1], corner[2] - o[2]];
            assert!(
                pre(o, d).slab(&min, &max, 0.0, f32::INFINITY).is_some(),
                "o {o:?} d {d:?}"
            );
        }
    }

    #[test]
    fn triangle_hits_and_misses() {
        let tri = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let (t, u, v) = pre([0.25, 0.5, 2.0], [0.0, 0.0, -1.0])
            .triangle(&tri, 0.0, f32::INFINITY)
            .unwrap();
        assert_eq!((t, u, v), (2.0, 0.25, 0.5));
        // Back side is hit too.
        assert!(pre([0.25, 0.5, -2.0], [0.0, 0.0, 1.0])
            .triangle(&tri, 0.0, f32::INFINITY)
            .is_some());
        // Outside, behind, beyond tmax, before tmin.
        assert!(pre([0.75, 0.5, 2.0], [0.0, 0.0, -1.0])
            .triangle(&tri, 0.0, f32::INFINITY)
            .is_none());
        assert!(pre([0.25, 0.5, 2.0], [0.0, 0.0, 1.0])
            .triangle(&tri, 0.0, f32::INFINITY)
            .is_none());
        assert!(pre([0.25, 0.5, 2.0], [0.0, 0.0, -1.0])
            .triangle(&tri, 0.0, 1.5)
            .is_none());
        assert!(pre([0.25, 0.5, 2.0], [0.0, 0.0, -1.0])
            .triangle(&tri, 2.5, 9.0)
            .is_none());
        // In the triangle's plane, and a degenerate triangle: never a hit.
        assert!(pre([-1.0, 0.25, 0.0], [1.0, 0.0, 0.0])
            .triangle(&tri, 0.0, f32::INFINITY)
            .is_none());
        let line = [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [2.0, 2.0, 0.0]];
        assert!(pre([0.5, 0.5, 1.0], [0.0, 0.0, -1.0])
            .triangle(&line, 0.0, f32::INFINITY)
            .is_none());
        // A zero direction hits nothing.
        assert!(pre([0.25, 0.25, 1.0], [0.0, 0.0, 0.0])
            .triangle(&tri, 0.0, f32::INFINITY)
            .is_none());
    }

    #[test]
    fn shared_edges_and_vertices_have_no_cracks() {
        // A fan of triangles around a centre vertex, with an awkward (non-representable) layout.
        let c = [0.1f32, 0.3, 0.7];
        let ring: Vec<[f32; 3]> = (0..7)
            .map(|i| {
                let a = i as f32 * std::f32::consts::TAU / 7.0;
                [
                    c[0] + 0.37 * a.cos(),
                    c[1] + 0.37 * a.sin(),
                    c[2] + 0.011 * i as f32,
                ]
            })
            .collect();
        let tris: Vec<[[f32; 3]; 3]> = (0..7).map(|i| [c, ring[i], ring[(i + 1) % 7]]).collect();
        let mut rng = sahbvh_kernels::rng::SeededRng::new(7);
        let mut rnd = || rng.unit_f32();
        let mut checked = 0;
        for _ in 0..20_000 {
            // Aim at a point on a shared edge (or at the centre vertex).
            let i = (rnd() * 7.0) as usize % 7;
            let s = if rnd() < 0.1 { 0.0 } else { rnd() };
            let target: [f32; 3] = std::array::from_fn(|k| c[k] + s * (ring[i][k] - c[k]));
            let o = [rnd() * 2.0 - 1.0, rnd() * 2.0 - 1.0, 3.0 + rnd()];
            let d = [target[0] - o[0], target[1] - o[1], target[2] - o[2]];
            let p = pre(o, d);
            let hits = tris
                .iter()
                .filter(|t| p.triangle(t, 0.0, f32::INFINITY).is_some())
                .count();
            assert!(
                hits >= 1,
                "ray through a shared edge went through a crack: o {o:?} d {d:?}"
            );
            checked += 1;
        }
        assert_eq!(checked, 20_000);
    }
}
