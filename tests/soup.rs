//! Seeded triangle soups for the robustness tests: ordinary ones at any scale, and the
//! degenerate shapes (coincident, flat, collinear, subnormal, full-range) builders must survive.
//!
//! Lives in the support library (not in `root.rs`) so that `extremes`, `proptests` and
//! `bad_input` share one set of generators.

use sahbvh::TriangleMesh;
use sahbvh_kernels::rng::SeededRng;

/// Owned triangles: positions plus index triples.
#[derive(Clone, Debug, Default)]
pub struct Soup {
    /// Vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Vertex indices per triangle.
    pub triangles: Vec<[u32; 3]>,
}

impl Soup {
    /// The soup as the builders take it.
    pub fn mesh(&self) -> TriangleMesh<'_> {
        TriangleMesh::new(&self.positions, &self.triangles)
    }

    /// Appends a triangle with its own three vertices.
    pub fn push(&mut self, v: [[f32; 3]; 3]) {
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&v);
        self.triangles.push([base, base + 1, base + 2]);
    }

    fn with_capacity(n: usize) -> Soup {
        Soup {
            positions: Vec::with_capacity(3 * n),
            triangles: Vec::with_capacity(n),
        }
    }
}

/// The tests' view of the workspace's seeded generator ([`SeededRng`]), so test scenes are
/// identical on every machine.
#[derive(Debug)]
pub struct Rng(SeededRng);

impl Rng {
    /// A generator from a seed (any value, 0 included).
    pub fn new(seed: u64) -> Rng {
        Rng(SeededRng::new(seed))
    }

    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        self.0.unit_f64()
    }

    /// Uniform in `[-1, 1)`.
    pub fn signed(&mut self) -> f64 {
        2.0 * self.unit() - 1.0
    }

    /// Uniform integer in `0..n`.
    pub fn below(&mut self, n: u64) -> u64 {
        (self.unit() * n as f64) as u64
    }
}

/// `n` triangles with centres uniform in `[-scale, scale]^3` and vertices within `size` of
/// their centre on each axis (computed in f64, then rounded once to f32).
pub fn random(n: usize, seed: u64, scale: f32, size: f32) -> Soup {
    let mut r = Rng::new(seed);
    let mut s = Soup::with_capacity(n);
    for _ in 0..n {
        let c: [f64; 3] = std::array::from_fn(|_| r.signed() * scale as f64);
        s.push(std::array::from_fn(|_| {
            std::array::from_fn(|a| (c[a] + r.signed() * size as f64) as f32)
        }));
    }
    s
}

/// `n` references to the same three vertices: every centroid and box identical.
pub fn copies(n: usize) -> Soup {
    Soup {
        positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        triangles: vec![[0, 1, 2]; n],
    }
}

/// `n` triangles of growing size whose boxes are all centred on the origin: one centroid,
/// `n` different boxes.
pub fn nested(n: usize) -> Soup {
    let mut s = Soup::with_capacity(n);
    for i in 0..n {
        let k = 1.0 + i as f32 / 64.0;
        s.push([[-k, -k, -k], [k, -k, 0.0], [0.0, k, k]]);
    }
    s
}

/// `n` triangles whose vertices (distinct indices) all sit on one point: every box is that
/// point, so the whole scene has zero surface area.
pub fn coincident(n: usize) -> Soup {
    Soup {
        positions: vec![[1.0, -2.0, 3.0]; 3 * n],
        triangles: (0..n as u32)
            .map(|i| [3 * i, 3 * i + 1, 3 * i + 2])
            .collect(),
    }
}

/// A `k` by `k` grid of quads (two triangles each) in the plane `z = 0`: zero extent on z.
pub fn plane(k: u32) -> Soup {
    let mut s = Soup::default();
    for y in 0..=k {
        for x in 0..=k {
            s.positions.push([x as f32, y as f32, 0.0]);
        }
    }
    let at = |x: u32, y: u32| y * (k + 1) + x;
    for y in 0..k {
        for x in 0..k {
            s.triangles.push([at(x, y), at(x + 1, y), at(x, y + 1)]);
            s.triangles
                .push([at(x + 1, y), at(x + 1, y + 1), at(x, y + 1)]);
        }
    }
    s
}

/// `n` triangles lying on the x axis: every box (and the scene) has zero area.
pub fn line(n: usize) -> Soup {
    let mut s = Soup::with_capacity(n);
    for i in 0..n {
        let x = i as f32;
        s.push([[x, 0.0, 0.0], [x + 0.5, 0.0, 0.0], [x + 1.0, 0.0, 0.0]]);
    }
    s
}

/// `n` triangles collapsed to a point each (all three vertices equal), at random places.
pub fn points(n: usize, seed: u64) -> Soup {
    let mut r = Rng::new(seed);
    let mut s = Soup::with_capacity(n);
    for _ in 0..n {
        let p: [f32; 3] = std::array::from_fn(|_| r.signed() as f32 * 100.0);
        s.push([p, p, p]);
    }
    s
}

/// `n` zero-area triangles with three distinct collinear vertices along random directions.
pub fn collinear(n: usize, seed: u64) -> Soup {
    let mut r = Rng::new(seed);
    let mut s = Soup::with_capacity(n);
    for _ in 0..n {
        let p: [f64; 3] = std::array::from_fn(|_| r.signed() * 10.0);
        let d: [f64; 3] = std::array::from_fn(|_| r.signed() * 0.1);
        s.push(std::array::from_fn(|k| {
            let t = [0.0, 1.0, 2.5][k];
            std::array::from_fn(|a| (p[a] + t * d[a]) as f32)
        }));
    }
    s
}

/// A random soup where every third triangle is collapsed to a point and every third is
/// collinear (zero area), the rest ordinary.
pub fn zero_area_mixed(n: usize, seed: u64) -> Soup {
    let mut s = random(n, seed, 1.0, 0.05);
    for (i, t) in s.triangles.iter().enumerate() {
        let [a, b, c] = t.map(|x| x as usize);
        match i % 3 {
            0 => {
                s.positions[b] = s.positions[a];
                s.positions[c] = s.positions[a];
            }
            1 => {
                let (pa, pb) = (s.positions[a], s.positions[b]);
                s.positions[c] = std::array::from_fn(|k| pb[k] + (pb[k] - pa[k]));
            }
            _ => {}
        }
    }
    s
}

/// Triangles with `-0.0` and `+0.0` coordinates in every combination (and around them), so
/// boxes and centroids meet both zeros.
pub fn signed_zeros() -> Soup {
    let mut s = Soup::default();
    let z = [0.0f32, -0.0];
    for bits in 0..64u32 {
        let pick = |i: u32| z[(bits >> i & 1) as usize];
        let e = 1.0 + bits as f32;
        s.push([
            [pick(0), pick(1), pick(2)],
            [pick(3), -e * 1e-3, pick(4)],
            [pick(5), pick(1), if bits % 2 == 0 { e } else { -e }],
        ]);
    }
    s
}

/// `n` triangles spanning the whole finite float range: centres uniform in
/// `[-f32::MAX, f32::MAX]`, sizes up to 1% of it, clamped to the finite range, plus triangles
/// with corners exactly at `±f32::MAX`. Surface areas overflow f32.
pub fn full_range(n: usize, seed: u64) -> Soup {
    let mut r = Rng::new(seed);
    let max = f32::MAX as f64;
    let mut s = Soup::with_capacity(n);
    s.push([
        [-f32::MAX; 3],
        [f32::MAX, -f32::MAX, f32::MAX],
        [f32::MAX; 3],
    ]);
    s.push([
        [f32::MAX; 3],
        [f32::MAX; 3],
        [f32::MAX, f32::MAX, -f32::MAX],
    ]);
    for _ in 2..n {
        let c: [f64; 3] = std::array::from_fn(|_| r.signed() * max);
        s.push(std::array::from_fn(|_| {
            std::array::from_fn(|a| (c[a] + r.signed() * max * 0.01).clamp(-max, max) as f32)
        }));
    }
    s
}

/// `n` triangles whose coordinates are all subnormal (integer multiples of the smallest
/// positive float, up to `2^20` of them, both signs), including triangles one ulp wide.
pub fn subnormal(n: usize, seed: u64) -> Soup {
    let mut r = Rng::new(seed);
    let tiny = f32::from_bits(1);
    let mut s = Soup::with_capacity(n);
    for i in 0..n {
        let c: [i64; 3] = std::array::from_fn(|_| r.below(1 << 21) as i64 - (1 << 20));
        let spread = if i % 2 == 0 { 1 } else { 1 << 10 };
        s.push(std::array::from_fn(|_| {
            std::array::from_fn(|a| {
                let k = c[a] + r.below(spread) as i64;
                k as f32 * tiny
            })
        }));
    }
    s
}

/// A kilometre-wide scene with millimetre detail: two ground triangles 1 km across, and
/// `n - 2` triangles of about 1 mm in clusters of about 1 m spread over the kilometre.
pub fn wide_range(n: usize, seed: u64) -> Soup {
    let mut r = Rng::new(seed);
    let mut s = Soup::with_capacity(n);
    s.push([[0.0, 0.0, 0.0], [1000.0, 0.0, 0.0], [0.0, 0.0, 1000.0]]);
    s.push([
        [1000.0, 0.0, 0.0],
        [1000.0, 0.0, 1000.0],
        [0.0, 0.0, 1000.0],
    ]);
    let mut cluster = [0.0f64; 3];
    for i in 2..n {
        if i % 500 == 2 {
            cluster = std::array::from_fn(|_| r.unit() * 1000.0);
        }
        let c: [f64; 3] = std::array::from_fn(|a| cluster[a] + r.signed());
        s.push(std::array::from_fn(|_| {
            std::array::from_fn(|a| (c[a] + r.signed() * 1e-3) as f32)
        }));
    }
    s
}

/// `n` triangles of about 1 mm within a metre of `(1e7, 1e7, 1e7)`, where the spacing of floats
/// is 1: most triangles round to points or slivers, and many centroids coincide.
pub fn far_from_origin(n: usize, seed: u64) -> Soup {
    let mut r = Rng::new(seed);
    let mut s = Soup::with_capacity(n);
    for _ in 0..n {
        let c: [f64; 3] = std::array::from_fn(|_| 1e7 + r.signed() * 8.0);
        s.push(std::array::from_fn(|_| {
            std::array::from_fn(|a| (c[a] + r.signed() * 1e-3) as f32)
        }));
    }
    s
}

/// Five point triangles near `(1e7, 1e7, 1e7)` (float spacing 1): a minimal case, cut down by
/// delta debugging from [`far_from_origin`], on which the GPU backend on lavapipe chose another
/// split than the rules and then split a node into 0 and 5 forever (found by the extremes table).
pub fn far_from_origin_minimal() -> Soup {
    let mut s = Soup::default();
    s.push([[10000004.0, 9999996.0, 9999996.0]; 3]);
    s.push([
        [10000008.0, 9999992.0, 9999997.0],
        [10000008.0, 9999992.0, 9999996.0],
        [10000008.0, 9999992.0, 9999997.0],
    ]);
    s.push([[10000003.0, 9999993.0, 9999999.0]; 3]);
    s.push([[10000004.0, 9999994.0, 9999994.0]; 3]);
    s.push([[10000004.0, 9999992.0, 9999993.0]; 3]);
    s
}

/// Five triangles with coordinates up to about `3.2e38`, where `min + max` overflows although
/// `min * 0.25 + max * 0.25` does not: a minimal case, cut down by delta debugging from
/// [`full_range`], on which the GPU backend on lavapipe built another tree (Mesa rewrote the
/// centroid as `(min + max) * 0.25`, which is infinite there).
pub fn full_range_minimal() -> Soup {
    let mut s = Soup::default();
    for t in [
        [
            [4270774849, 4278927215, 2134959797],
            [4271238270, 4278989080, 2135007393],
            [4270849936, 4278993767, 2135272857],
        ],
        [
            [2130948836, 2129268617, 4285033627],
            [2131238194, 2129633170, 4285142279],
            [2131197610, 2129351251, 4284971570],
        ],
        [
            [4266081908, 4274821498, 4285585626],
            [4265459285, 4274795650, 4285425790],
            [4265818239, 4274614943, 4285331241],
        ],
        [
            [4278629191, 4283095084, 4281895937],
            [4278724939, 4283229807, 4281762306],
            [4278771958, 4283293041, 4281878571],
        ],
        [
            [2096878714, 2137507571, 2137226165],
            [2089601399, 2137423696, 2137125534],
            [2093917917, 2137285420, 2137245891],
        ],
    ] {
        s.push(t.map(|v: [u32; 3]| v.map(f32::from_bits)));
    }
    s
}
