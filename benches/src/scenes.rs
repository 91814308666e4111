//! The scenes the benchmark runs on: the real meshes from a scenes folder and a seeded
//! procedural series for the scaling plot.

use std::path::{Path, PathBuf};

/// Triangles of one scene, owned.
pub struct BenchScene {
    /// Short name for tables (file stem, or `soup-<n>`).
    pub name: String,
    /// Vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Vertex indices per triangle.
    pub triangles: Vec<[u32; 3]>,
}

impl BenchScene {
    /// The geometry as the builders take it.
    pub fn mesh(&self) -> sahbvh_kernels::TriangleMesh<'_> {
        sahbvh_kernels::TriangleMesh::new(&self.positions, &self.triangles)
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }
}

/// The real scenes of the benchmark, smallest first, as (name, path below the scenes folder).
/// The Cornell box (36 triangles) is left out: it measures timer resolution, not a builder.
pub const REAL_SCENES: &[(&str, &str)] = &[
    ("sponza", "sponza-dabrovic/sponza.obj.gz"),
    ("bunny", "bunny/bunny.obj.gz"),
    ("sibenik", "sibenik/sibenik.obj.gz"),
    ("conference", "conference/conference.obj.gz"),
    ("dragon", "dragon/dragon.obj.gz"),
];

/// Loads an `.obj` or `.obj.gz` file (all its models merged into one triangle list).
pub fn load_obj(path: &Path) -> Result<BenchScene, String> {
    let file = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let opts = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ..Default::default()
    };
    // Materials do not matter to a build; an unreadable .mtl must not stop the benchmark.
    let no_mtl = |_: &Path| Ok((Vec::new(), Default::default()));
    let gz = path.extension().is_some_and(|e| e == "gz");
    let (models, _) = if gz {
        let mut rd = std::io::BufReader::new(flate2::read::GzDecoder::new(file));
        tobj::load_obj_buf(&mut rd, &opts, no_mtl)
    } else {
        let mut rd = std::io::BufReader::new(file);
        tobj::load_obj_buf(&mut rd, &opts, no_mtl)
    }
    .map_err(|e| format!("{}: {e}", path.display()))?;
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    for m in &models {
        let base = positions.len() as u32;
        positions.extend(m.mesh.positions.chunks_exact(3).map(|p| [p[0], p[1], p[2]]));
        triangles.extend(
            m.mesh
                .indices
                .chunks_exact(3)
                .map(|t| [base + t[0], base + t[1], base + t[2]]),
        );
    }
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .map(|n| {
            n.trim_end_matches(".gz")
                .trim_end_matches(".obj")
                .to_string()
        })
        .unwrap_or_else(|| path.display().to_string());
    Ok(BenchScene {
        name,
        positions,
        triangles,
    })
}

/// The real scenes found in `dir`; missing ones are reported on stderr and skipped.
pub fn load_real(dir: &Path, only: &[String]) -> Vec<BenchScene> {
    let mut out = Vec::new();
    for (name, rel) in REAL_SCENES {
        if !only.is_empty() && !only.iter().any(|o| o == name) {
            continue;
        }
        let path: PathBuf = dir.join(rel);
        if !path.exists() {
            eprintln!("skipping scene {name}: {} not found", path.display());
            continue;
        }
        match load_obj(&path) {
            Ok(mut s) => {
                s.name = name.to_string();
                out.push(s);
            }
            Err(e) => eprintln!("skipping scene {name}: {e}"),
        }
    }
    out
}

/// A seeded soup of `n` small random triangles in the unit cube (xorshift64), the stand-in
/// for `sahbvh::procedural` in the scaling series. Triangle edges are about `0.5 / cbrt(n)`
/// so that density, and hence overlap, stays the same along the series.
pub fn soup(n: usize, seed: u64) -> BenchScene {
    let mut s = seed | 1;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    let size = 1.5 / (n as f32).cbrt();
    let mut positions = Vec::with_capacity(3 * n);
    for _ in 0..n {
        let c = [next(), next(), next()];
        for _ in 0..3 {
            positions.push([
                c[0] + size * (next() - 0.5),
                c[1] + size * (next() - 0.5),
                c[2] + size * (next() - 0.5),
            ]);
        }
    }
    let triangles = (0..n as u32)
        .map(|i| [3 * i, 3 * i + 1, 3 * i + 2])
        .collect();
    BenchScene {
        name: format!("soup-{}", crate::report::count_label(n)),
        positions,
        triangles,
    }
}
