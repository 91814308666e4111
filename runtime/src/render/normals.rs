//! Smooth shading normals from positions alone (scenes carry no normals): per triangle corner,
//! the area-weighted mean of the face normals around the corner's vertex, over the faces within
//! a crease angle of the corner's own face. Curved tessellations shade smoothly, and hard edges
//! (box corners, walls meeting a floor) stay hard.

use rayon::prelude::*;

/// Faces meeting at a vertex at more than this angle keep a hard edge between them.
pub const CREASE_DEGREES: f32 = 40.0;

/// Per-corner shading normals of a scene, recomputed in place each frame.
#[derive(Clone, Debug, Default)]
pub struct ShadingNormals {
    /// `corner[t][c]`: unit normal at corner `c` of triangle `t`, on the side of the triangle's
    /// geometric normal (`(v1 - v0) x (v2 - v0)`); that normal itself for a degenerate face.
    pub corner: Vec<[[f32; 3]; 3]>,
    face: Vec<[f32; 3]>,
    /// Vertex -> triangles, as offsets into `incident` (compressed rows).
    offsets: Vec<u32>,
    incident: Vec<u32>,
}

impl ShadingNormals {
    /// Recomputes the normals of `triangles` over `positions`, reusing the arrays' memory.
    pub fn compute(&mut self, positions: &[[f32; 3]], triangles: &[[u32; 3]]) {
        self.face.clear();
        self.face.par_extend(triangles.par_iter().map(|t| {
            let [a, b, c] = t.map(|i| positions[i as usize]);
            cross(sub(b, a), sub(c, a))
        }));
        // Vertex -> incident triangles by counting sort: no hashing, linear time.
        let nv = positions.len();
        self.offsets.clear();
        self.offsets.resize(nv + 1, 0);
        for t in triangles {
            for &v in t {
                self.offsets[v as usize + 1] += 1;
            }
        }
        for i in 0..nv {
            self.offsets[i + 1] += self.offsets[i];
        }
        self.incident.clear();
        self.incident.resize(3 * triangles.len(), 0);
        let mut fill: Vec<u32> = self.offsets[..nv].to_vec();
        for (ti, t) in triangles.iter().enumerate() {
            for &v in t {
                let at = &mut fill[v as usize];
                self.incident[*at as usize] = ti as u32;
                *at += 1;
            }
        }
        let cos_crease = CREASE_DEGREES.to_radians().cos();
        let (face, offsets, incident) = (&self.face, &self.offsets, &self.incident);
        self.corner.clear();
        self.corner
            .par_extend(triangles.par_iter().enumerate().map(|(ti, t)| {
                let own = normalize(face[ti]);
                t.map(|v| {
                    if own == [0.0; 3] {
                        return own;
                    }
                    let mut sum = [0.0f32; 3];
                    for &f in
                        &incident[offsets[v as usize] as usize..offsets[v as usize + 1] as usize]
                    {
                        let n = face[f as usize];
                        if dot(normalize(n), own) >= cos_crease {
                            sum = add(sum, n);
                        }
                    }
                    let s = normalize(sum);
                    if s == [0.0; 3] {
                        own
                    } else {
                        s
                    }
                })
            }));
    }
}

#[inline]
fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
fn add(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
/// Unit vector, or zero for a zero (or non-finite-length) input.
#[inline]
fn normalize(a: [f32; 3]) -> [f32; 3] {
    let l = dot(a, a).sqrt();
    if l > 0.0 && l.is_finite() {
        [a[0] / l, a[1] / l, a[2] / l]
    } else {
        [0.0; 3]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooth_across_shallow_edges_hard_across_creases() {
        // Two triangles folded by 20 degrees share an edge (vertices 1, 2); a third meets
        // vertex 1 at 90 degrees.
        let a = 20f32.to_radians();
        let p = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [
                0.5 + 0.5 * a.cos(),
                0.5 + 0.5 * a.cos(),
                std::f32::consts::FRAC_1_SQRT_2 * a.sin(),
            ],
            [1.0, 0.0, -1.0],
        ];
        let tris = [[0, 1, 2], [1, 3, 2], [1, 4, 0]];
        let mut n = ShadingNormals::default();
        n.compute(&p, &tris);
        // Corner at vertex 0 of triangle 0 is not shared with triangle 1: its own face normal
        // (triangle 2 is 90 degrees away).
        assert!(
            (n.corner[0][0][2] - 1.0).abs() < 1e-6,
            "{:?}",
            n.corner[0][0]
        );
        // Shared vertex 2: the mean of the two faces, tilted away from +z.
        let s = n.corner[0][2];
        assert!(s[2] < 0.999 && s[2] > 0.9, "{s:?}");
        assert_eq!(n.corner[0][2], n.corner[1][2]);
        // Degenerate triangle: zero normal, no NaN.
        let mut d = ShadingNormals::default();
        d.compute(&[[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], &[[0, 1, 2]]);
        assert_eq!(d.corner[0], [[0.0; 3]; 3]);
    }
}
