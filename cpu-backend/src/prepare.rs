//! Kernel `prepare`: the references of all triangles and the root's record, checking the mesh
//! on the way.

use crate::partition::SideBounds;
use rayon::prelude::*;
use sahbvh_kernels::{MeshError, NodeRecord, PrimRef, TriangleMesh};
use wide::{f32x4, CmpEq};

/// The reference of triangle `t` with vertex indices `tri`: [`PrimRef::new`] of
/// [`Aabb::of_triangle`], bit for bit, or a reference whose lower corner is NaN (which no
/// valid reference has) when an index is out of range or a coordinate it uses is not finite.
#[inline(always)]
pub(crate) fn reference_of(positions: &[[f32; 3]], tri: [u32; 3], t: u32) -> PrimRef {
    let vertex = |i: u32| {
        let p = positions.get(i as usize).copied().unwrap_or([f32::NAN; 3]);
        f32x4::from([p[0], p[1], p[2], 0.0])
    };
    let (a, b, c) = (vertex(tri[0]), vertex(tri[1]), vertex(tri[2]));
    let zero = f32x4::ZERO;
    // `x * 0` is exactly 0 for a finite `x`, NaN for an infinity or NaN.
    let finite = (a * zero + b * zero + c * zero).cmp_eq(zero).move_mask() == 0b1111;
    // `x + 0` is `x`, except that `-0.0` becomes `+0.0`: a map that keeps the order, so it
    // commutes with min and max, and the float min/max of the results (no `-0.0`, no NaN)
    // equals `Aabb::of_triangle`'s key-order min/max followed by its `positive_zero`.
    let (a, b, c) = (a + zero, b + zero, c + zero);
    let lo = a.fast_min(b).fast_min(c).to_array();
    let hi = a.fast_max(b).fast_max(c).to_array();
    let nan = f32::NAN;
    PrimRef {
        min: if finite {
            [lo[0], lo[1], lo[2]]
        } else {
            [nan; 3]
        },
        triangle: t,
        max: [hi[0], hi[1], hi[2]],
        _pad: 0,
    }
}

/// The references of all triangles of `mesh` and the root's record, made and checked in
/// parallel (see [`CpuExecutor::new`]).
pub(crate) fn reference_pass(mesh: &TriangleMesh) -> Result<(Vec<PrimRef>, NodeRecord), MeshError> {
    pub(crate) const CHUNK: usize = 4096;
    let positions = mesh.positions;
    let mut refs = Vec::with_capacity(mesh.triangles.len());
    refs.par_extend(
        mesh.triangles
            .par_iter()
            .enumerate()
            .with_min_len(CHUNK)
            .map(|(t, &tri)| reference_of(positions, tri, t as u32)),
    );
    // The bounds in a second pass: an indexed collect cannot also reduce.
    let (bounds, valid) = refs
        .par_chunks(CHUNK)
        .map(|chunk| {
            let valid = chunk.iter().fold(true, |ok, r| ok & !r.min[0].is_nan());
            (SideBounds::of(chunk), valid)
        })
        .reduce(
            || (SideBounds::EMPTY, true),
            |(mut a, ok_a), (b, ok_b)| {
                a.merge(&b);
                (a, ok_a & ok_b)
            },
        );
    if !valid {
        // The serial check finds and names the first offending triangle.
        mesh.check()?;
        unreachable!("the reference pass rejects only what TriangleMesh::check rejects");
    }
    Ok((refs, bounds.record(0, 0, mesh.triangle_count())))
}
