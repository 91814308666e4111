//! The scenes the benchmark runs on: the real meshes from a scenes folder (loaded with
//! `sahbvh::Scene::load`) and the seeded procedural soup series for the scaling plot.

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

/// Loads an `.obj` or `.obj.gz` file with the library's loader (`sahbvh::Scene::load`).
pub fn load_obj(path: &Path) -> Result<BenchScene, String> {
    let scene = sahbvh::Scene::load(&path.display().to_string()).map_err(|e| e.to_string())?;
    Ok(BenchScene {
        name: scene.name,
        positions: scene.positions,
        triangles: scene.triangles,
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

/// The procedural scaling series' soup of `n` triangles (`sahbvh::procedural::soup`, default
/// seed): random triangles whose size follows the mean spacing, so overlap stays the same
/// along the series.
pub fn soup(n: u32) -> BenchScene {
    let scene = sahbvh::procedural::soup(n, sahbvh::procedural::DEFAULT_SEED);
    BenchScene {
        name: format!("soup-{}", crate::report::pow2_label(n)),
        positions: scene.positions,
        triangles: scene.triangles,
    }
}
