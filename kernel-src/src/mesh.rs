//! The geometry a build consumes: an indexed triangle mesh (a soup is a mesh whose triangles
//! share no vertices), checked before any backend sees it.

use crate::layout::{Aabb, PrimRef};

/// Borrowed indexed triangles: `triangles[i]` names three entries of `positions`.
/// Triangle `i` is "triangle number i" everywhere (tree dumps, hit files).
#[derive(Clone, Copy, Debug)]
pub struct TriangleMesh<'a> {
    /// Vertex positions.
    pub positions: &'a [[f32; 3]],
    /// Vertex indices per triangle.
    pub triangles: &'a [[u32; 3]],
}

/// Geometry no backend may build from.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshError {
    /// No triangles at all.
    #[error("the scene has no triangles")]
    Empty,
    /// A triangle names a vertex that does not exist.
    #[error("triangle {triangle}: vertex index {index} out of range (the scene has {vertex_count} vertices)")]
    IndexOutOfRange {
        /// Triangle number.
        triangle: u32,
        /// The offending index.
        index: u32,
        /// Vertices available.
        vertex_count: usize,
    },
    /// A vertex used by a triangle has a NaN or infinite coordinate.
    #[error("triangle {triangle}, vertex {corner} (position {vertex}): coordinate {coordinate} is not finite ({value})")]
    NonFinite {
        /// Triangle number.
        triangle: u32,
        /// Corner within the triangle (0, 1, 2).
        corner: u32,
        /// Index of the position.
        vertex: u32,
        /// Axis name.
        coordinate: char,
        /// The value.
        value: f32,
    },
    /// More triangles than the 32-bit node numbers of the tree format allow.
    #[error("{0} triangles: at most {max} are supported (a tree of n triangles has up to 2n - 1 nodes, numbered in 32 bits)", max = MAX_TRIANGLES)]
    TooMany(usize),
}

/// Most triangles a build accepts: a tree of `n` triangles with leaves of one triangle has
/// `2n - 1` nodes, and node numbers (like triangle numbers) are `u32`.
pub const MAX_TRIANGLES: usize = 1 << 31;

impl<'a> TriangleMesh<'a> {
    /// A mesh over the given arrays (not checked yet; see [`TriangleMesh::check`]).
    pub fn new(positions: &'a [[f32; 3]], triangles: &'a [[u32; 3]]) -> Self {
        TriangleMesh {
            positions,
            triangles,
        }
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> u32 {
        self.triangles.len() as u32
    }

    /// Vertices of triangle `t`.
    #[inline]
    pub fn triangle(&self, t: u32) -> [[f32; 3]; 3] {
        let [a, b, c] = self.triangles[t as usize];
        [
            self.positions[a as usize],
            self.positions[b as usize],
            self.positions[c as usize],
        ]
    }

    /// Box of triangle `t`.
    #[inline]
    pub fn triangle_aabb(&self, t: u32) -> Aabb {
        Aabb::of_triangle(&self.triangle(t))
    }

    /// The part of [`TriangleMesh::check`] that reads no geometry: at least one triangle, and
    /// no more than [`MAX_TRIANGLES`]. For a backend that checks indices and coordinates in
    /// its own pass over the triangles (and calls [`TriangleMesh::check`] to name the problem
    /// when that pass finds one).
    pub fn check_size(&self) -> Result<(), MeshError> {
        if self.triangles.is_empty() {
            return Err(MeshError::Empty);
        }
        check_triangle_count(self.triangles.len())
    }

    /// Checks that the mesh can be built: non-empty, indices in range, every used coordinate
    /// finite. The error names the first offending triangle. Degenerate triangles (zero area,
    /// repeated vertices) are fine and are kept.
    pub fn check(&self) -> Result<(), MeshError> {
        self.check_size()?;
        let nv = self.positions.len();
        // Fast path, run every build: every index in range and every vertex finite (two
        // vectorized passes). Only when it fails is the slow search below needed, to name the
        // first offending triangle (or to find that the bad vertices are unused: fine).
        let max_index = self.triangles.iter().flatten().fold(0u32, |m, &i| m.max(i));
        let finite = self
            .positions
            .iter()
            .flatten()
            .fold(true, |ok, v| ok & v.is_finite());
        if (max_index as usize) < nv && finite {
            return Ok(());
        }
        for (t, tri) in self.triangles.iter().enumerate() {
            for (corner, &i) in tri.iter().enumerate() {
                if i as usize >= nv {
                    return Err(MeshError::IndexOutOfRange {
                        triangle: t as u32,
                        index: i,
                        vertex_count: nv,
                    });
                }
                let p = self.positions[i as usize];
                for (axis, &v) in p.iter().enumerate() {
                    if !v.is_finite() {
                        return Err(MeshError::NonFinite {
                            triangle: t as u32,
                            corner: corner as u32,
                            vertex: i,
                            coordinate: ['x', 'y', 'z'][axis],
                            value: v,
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// The primitive references of all triangles, in triangle order.
    pub fn prim_refs(&self) -> Vec<PrimRef> {
        (0..self.triangle_count())
            .map(|t| PrimRef::new(t, &self.triangle_aabb(t)))
            .collect()
    }

    /// Box of the whole mesh (of the triangles, not of unused vertices).
    pub fn bounds(&self) -> Aabb {
        let mut b = Aabb::EMPTY;
        for t in 0..self.triangle_count() {
            b.merge(&self.triangle_aabb(t));
        }
        b
    }
}

/// The count part of [`TriangleMesh::check`] (apart so that its limit can be tested without
/// allocating 2^31 triangles).
fn check_triangle_count(n: usize) -> Result<(), MeshError> {
    if n > MAX_TRIANGLES {
        return Err(MeshError::TooMany(n));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangle_count_limit_keeps_node_numbers_in_u32() {
        assert!(2 * MAX_TRIANGLES as u64 - 1 <= u32::MAX as u64);
        check_triangle_count(MAX_TRIANGLES).unwrap();
        let e = check_triangle_count(MAX_TRIANGLES + 1).unwrap_err();
        assert_eq!(
            e.to_string(),
            "2147483649 triangles: at most 2147483648 are supported (a tree of n triangles has up to 2n - 1 nodes, numbered in 32 bits)"
        );
    }

    #[test]
    fn check_names_the_offender() {
        let p = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, f32::NAN, 0.0]];
        let e = TriangleMesh::new(&p, &[[0, 1, 1], [0, 1, 2]])
            .check()
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "triangle 1, vertex 2 (position 2): coordinate y is not finite (NaN)"
        );
        let e = TriangleMesh::new(&p, &[[0, 1, 3]]).check().unwrap_err();
        assert!(matches!(
            e,
            MeshError::IndexOutOfRange {
                triangle: 0,
                index: 3,
                ..
            }
        ));
        assert_eq!(TriangleMesh::new(&p, &[]).check(), Err(MeshError::Empty));
        // Unused NaN vertex is fine; degenerate triangle is fine.
        TriangleMesh::new(&p, &[[0, 0, 0]]).check().unwrap();
    }
}
