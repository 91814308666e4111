//! Scenes: triangles plus what shading needs, from OBJ files, generators or the bundled default.
//!
//! | where a scene comes from | how to name it (a [`SceneSource`], as the CLI's SCENE takes it) |
//! |---|---|
//! | a Wavefront OBJ file, plain or gzip-compressed | its path: `bunny.obj`, `../shared/scenes/sponza-dabrovic/sponza.obj.gz` |
//! | a seeded generator ([`crate::procedural`]) | a spec: `sphere:20000`, `soup:1000000:seed=7`, `terrain:65536` |
//! | the bundled Cornell box with a mirror and a glass sphere | `default`, or no SCENE at all |
//!
//! A scene is a triangle soup in indexed form: `positions`, `triangles` (three position indices
//! each) and one material index per triangle. Triangle `i` is "triangle number i" everywhere
//! (tree dumps, hit files): for an OBJ file it is the `i`-th triangle in file order, each
//! polygon fan-triangulated (`v0 v1 v2`, `v0 v2 v3`, ...), as tobj returns them.
//!
//! Nothing the user gave is altered: degenerate (zero-area) triangles are kept and counted
//! ([`Scene::degenerate_triangles`]), vertices are not welded, faces are not reordered.

mod bundled;
mod obj;

pub use bundled::{bundled_scene, BUNDLED_NAME};
pub use obj::{load_obj_file, load_obj_text};

use crate::procedural::Spec;
use sahbvh_kernels::TriangleMesh;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// A material, as much of MTL as Whitted shading uses.
///
/// From an MTL entry: `color` = `Kd`; `reflectivity` = the largest component of `Ks` when the
/// illumination model (`illum`) has a specular term (2 to 7 and 9), else 0 (`illum` 0, 1, 8 and
/// 10: no specular, or reflection without ray tracing); `transparency` =
/// 1 - `d` (or `Tr` when there is no `d`), and for the glass models (`illum` 4, 6, 7, 9) with an
/// opaque `d` the mean of the transmission filter `Tf`; `ior` = `Ni`; `emission` = `Ke`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Material {
    /// Name from the MTL file (or the generator).
    pub name: String,
    /// Diffuse colour (MTL `Kd`).
    pub color: [f32; 3],
    /// Mirror reflectivity in 0..=1 (from MTL `Ks`/`illum`).
    pub reflectivity: f32,
    /// Transparency in 0..=1 (MTL `d` / `Tr`, `illum`).
    pub transparency: f32,
    /// Index of refraction (MTL `Ni`), 1 when absent.
    pub ior: f32,
    /// Emitted colour (MTL `Ke`), black when absent.
    pub emission: [f32; 3],
}

impl Material {
    /// The grey diffuse material of triangles that name none (`Kd 0.8 0.8 0.8`, the value most
    /// exporters write when a file gives no colour).
    pub fn default_material() -> Material {
        Material::diffuse("default", [0.8, 0.8, 0.8])
    }

    /// An opaque, non-reflective material of colour `color`.
    pub fn diffuse(name: &str, color: [f32; 3]) -> Material {
        Material {
            name: name.to_owned(),
            color,
            reflectivity: 0.0,
            transparency: 0.0,
            ior: 1.0,
            emission: [0.0; 3],
        }
    }

    /// The Whitted view of an MTL entry (see the type's documentation for the mapping).
    pub fn from_mtl(m: &tobj::Material) -> Material {
        let unit = |v: f32| {
            if v.is_finite() {
                v.clamp(0.0, 1.0)
            } else {
                0.0
            }
        };
        let illum = m.illumination_model.unwrap_or(2);
        let reflectivity = match (illum, m.specular) {
            // `illum 2` is Phong highlights in the MTL specification, but a Whitted tracer's
            // specular coefficient is exactly `Ks` (Whitted 1980 uses one `k_s` for both), and
            // exporters write `illum 2` for nearly everything (every conference material): a
            // ray tracer that ignored it would lose every reflection those scenes have.
            (2..=7 | 9, Some(ks)) => unit(ks[0].max(ks[1]).max(ks[2])),
            _ => 0.0,
        };
        let tr = m
            .unknown_param
            .get("Tr")
            .and_then(|v| v.trim().parse::<f32>().ok());
        let mut transparency = match (m.dissolve, tr) {
            (Some(d), _) => unit(1.0 - d),
            (None, Some(tr)) => unit(tr),
            (None, None) => 0.0,
        };
        if transparency == 0.0 && matches!(illum, 4 | 6 | 7 | 9) {
            // Glass models written with an opaque `d` carry their transmission in `Tf`
            // (Sibenik's stained glass does): without this they would render as black walls.
            if let Some(tf) = m.unknown_param.get("Tf").and_then(|v| parse_floats3(v)) {
                transparency = unit((tf[0] + tf[1] + tf[2]) / 3.0);
            }
        }
        let ior = match m.optical_density {
            Some(n) if n.is_finite() && n > 0.0 => n,
            _ => 1.0,
        };
        let finite3 = |c: [f32; 3]| c.map(|v| if v.is_finite() { v.max(0.0) } else { 0.0 });
        Material {
            name: m.name.clone(),
            color: finite3(m.diffuse.unwrap_or([0.8; 3])),
            reflectivity,
            transparency,
            ior,
            emission: finite3(m.emissive.unwrap_or([0.0; 3])),
        }
    }
}

fn parse_floats3(s: &str) -> Option<[f32; 3]> {
    let mut it = s.split_whitespace().map(|w| w.parse::<f32>());
    Some([it.next()?.ok()?, it.next()?.ok()?, it.next()?.ok()?])
}

/// A triangle scene.
#[derive(Clone, Debug, Default)]
pub struct Scene {
    /// Name for reports (file stem or generator name).
    pub name: String,
    /// Vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Vertex indices per triangle; triangle `i` is "triangle number i".
    pub triangles: Vec<[u32; 3]>,
    /// Material index per triangle (into `materials`).
    pub material_of: Vec<u32>,
    /// Materials. A file without materials gets [`Material::default_material`] at index 0; a
    /// file whose faces name no or an unknown material gets it appended after the MTL's.
    pub materials: Vec<Material>,
    /// What the loader noticed but did not fail on (a missing MTL file, ignored polylines, ...),
    /// one line each; they are also logged at `warn` level as they happen.
    pub warnings: Vec<String>,
}

impl Scene {
    /// The geometry as the builders take it.
    pub fn mesh(&self) -> TriangleMesh<'_> {
        TriangleMesh::new(&self.positions, &self.triangles)
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Loads the scene a CLI argument names (a path, a generator spec or `default`); see
    /// [`SceneSource`].
    pub fn load(source: &str) -> Result<Scene, SceneError> {
        source.parse::<SceneSource>()?.load()
    }

    /// Number of degenerate triangles: zero area, i.e. the cross product of two edges is exactly
    /// zero (repeated vertices or three collinear points). They are kept: builders must handle
    /// them, and dropping them would renumber the triangles after them.
    ///
    /// The cross product is taken in `f64` from `f32` coordinates: each product of two edge
    /// components is exact there, so a component is zero exactly when its two products are
    /// equal, and no tiny-but-valid triangle is miscounted through underflow.
    pub fn degenerate_triangles(&self) -> usize {
        self.triangles
            .iter()
            .filter(|t| self.is_degenerate(t))
            .count()
    }

    fn is_degenerate(&self, t: &[u32; 3]) -> bool {
        let p = |i: u32| self.positions[i as usize].map(f64::from);
        let (a, b, c) = (p(t[0]), p(t[1]), p(t[2]));
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        u[1] * v[2] == u[2] * v[1] && u[2] * v[0] == u[0] * v[2] && u[0] * v[1] == u[1] * v[0]
    }

    /// Appends `other`'s triangles after this scene's (so this scene's triangle numbers stay),
    /// with its materials after this scene's.
    pub fn append(&mut self, other: Scene) {
        let vertex_base = self.positions.len() as u32;
        let material_base = self.materials.len() as u32;
        self.positions.extend(other.positions);
        self.triangles
            .extend(other.triangles.iter().map(|t| t.map(|i| i + vertex_base)));
        self.material_of
            .extend(other.material_of.iter().map(|m| m + material_base));
        self.materials.extend(other.materials);
        self.warnings.extend(other.warnings);
    }
}

/// Where a scene comes from, as named on a command line.
///
/// Parsing (also what clap does with a SCENE argument): `default` is the bundled scene; a word
/// that starts with a generator name and a colon (`sphere:`, `soup:`, `terrain:`) is a
/// [`Spec`]; anything else is a file path. To load a file literally called `default` or
/// `soup:1`, write `./default` or `./soup:1`.
#[derive(Clone, Debug, PartialEq)]
pub enum SceneSource {
    /// The bundled Cornell box with two spheres ([`bundled_scene`]).
    Bundled,
    /// A seeded generator.
    Procedural(Spec),
    /// An `.obj` or `.obj.gz` file.
    File(PathBuf),
}

impl FromStr for SceneSource {
    type Err = SceneError;

    fn from_str(s: &str) -> Result<SceneSource, SceneError> {
        if s == "default" {
            return Ok(SceneSource::Bundled);
        }
        if let Some(spec) = Spec::parse_if_spec(s) {
            return spec.map(SceneSource::Procedural);
        }
        Ok(SceneSource::File(PathBuf::from(s)))
    }
}

impl fmt::Display for SceneSource {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        match self {
            SceneSource::Bundled => f.write_str("default"),
            SceneSource::Procedural(spec) => write!(f, "{spec}"),
            SceneSource::File(p) => write!(f, "{}", p.display()),
        }
    }
}

impl SceneSource {
    /// Loads (or generates) the scene.
    pub fn load(&self) -> Result<Scene, SceneError> {
        match self {
            SceneSource::Bundled => Ok(bundled_scene()),
            SceneSource::Procedural(spec) => Ok(spec.generate()),
            SceneSource::File(p) => load_obj_file(p),
        }
    }
}

/// Why a scene could not be loaded. Every message starts with the file (or spec) and, where one
/// applies, the line, as `file:line: ...`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    /// The file cannot be opened or read.
    #[error("{file}: cannot read: {message}")]
    Io {
        /// The file, as the user named it.
        file: String,
        /// The operating system's reason.
        message: String,
    },
    /// The file starts like gzip (or is named `.gz`) but does not decompress.
    #[error("{file}: corrupt or truncated gzip data: {message}")]
    Gzip {
        /// The file, as the user named it.
        file: String,
        /// The decoder's reason.
        message: String,
    },
    /// The (decompressed) text is not UTF-8.
    #[error("{file}:{line}: not UTF-8 text (byte {column} of the line)")]
    NotUtf8 {
        /// The file, as the user named it.
        file: String,
        /// 1-based line of the first invalid byte.
        line: usize,
        /// 1-based byte offset of that byte within its line.
        column: usize,
    },
    /// The OBJ text is malformed.
    #[error("{}: {message}", at(file, *line))]
    Obj {
        /// The file, as the user named it.
        file: String,
        /// 1-based line of the problem, when it could be found.
        line: Option<usize>,
        /// What is wrong.
        message: String,
    },
    /// The geometry cannot be built from (a non-finite coordinate, a bad index).
    #[error("{}: {message}", at(file, *line))]
    Geometry {
        /// The file (or generator), as the user named it.
        file: String,
        /// 1-based line of the face, when the scene came from a file.
        line: Option<usize>,
        /// Which triangle, which corner, which vertex, what value.
        message: String,
    },
    /// The scene has no triangles.
    #[error("{file}: the scene has no triangles (no face with 3 or more vertices)")]
    Empty {
        /// The file, as the user named it.
        file: String,
    },
    /// A generator spec that does not parse.
    #[error("scene spec `{spec}`: {message}")]
    Spec {
        /// The spec as given.
        spec: String,
        /// What is wrong, and the accepted syntax.
        message: String,
    },
}

fn at(file: &str, line: Option<usize>) -> String {
    match line {
        Some(l) => format!("{file}:{l}"),
        None => file.to_owned(),
    }
}

/// The name a report uses for a scene file: its file name without `.gz` and `.obj`.
fn scene_name(path: &Path) -> String {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let name = name.strip_suffix(".gz").unwrap_or(&name);
    let name = name
        .strip_suffix(".obj")
        .or_else(|| name.strip_suffix(".OBJ"))
        .unwrap_or(name);
    name.to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sources_parse() {
        assert_eq!(
            "default".parse::<SceneSource>().unwrap(),
            SceneSource::Bundled
        );
        assert_eq!(
            "./default".parse::<SceneSource>().unwrap(),
            SceneSource::File("./default".into())
        );
        assert_eq!(
            "a/b.obj.gz".parse::<SceneSource>().unwrap(),
            SceneSource::File("a/b.obj.gz".into())
        );
        assert!(matches!(
            "soup:100".parse::<SceneSource>().unwrap(),
            SceneSource::Procedural(_)
        ));
        assert!(matches!(
            "soup:x".parse::<SceneSource>(),
            Err(SceneError::Spec { .. })
        ));
        for s in [
            "default",
            "sphere:20000",
            "soup:1000:seed=7",
            "terrain:65536",
        ] {
            assert_eq!(s.parse::<SceneSource>().unwrap().to_string(), s);
        }
    }

    #[test]
    fn degenerate_triangles_are_counted_exactly() {
        let scene = Scene {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [2.0, 0.0, 0.0],
                [0.0, 1e-30, 0.0],
            ],
            // Collinear, repeated vertex, and a tiny but valid one (its f32 cross product
            // would underflow to zero).
            triangles: vec![[0, 1, 2], [0, 0, 1], [0, 1, 3], [1, 3, 2]],
            ..Default::default()
        };
        assert_eq!(scene.degenerate_triangles(), 2);
    }

    #[test]
    fn append_keeps_numbering() {
        let mut a = crate::procedural::sphere(8, [0.0; 3], 1.0, Material::default_material());
        let b = crate::procedural::soup(3, 1);
        let (na, nv) = (a.triangle_count(), a.positions.len());
        a.append(b.clone());
        assert_eq!(a.triangle_count(), na + 3);
        assert_eq!(a.triangles[na], b.triangles[0].map(|i| i + nv as u32));
        assert_eq!(a.material_of[na], 1);
        a.mesh().check().unwrap();
    }

    #[test]
    fn mtl_mapping() {
        let mut glass = tobj::Material {
            name: "glass".into(),
            specular: Some([0.1, 0.2, 0.1]),
            dissolve: Some(1.0),
            illumination_model: Some(4),
            optical_density: Some(1.5),
            ..Default::default()
        };
        glass
            .unknown_param
            .insert("Tf".into(), "0.5 0.5 0.2".into());
        let m = Material::from_mtl(&glass);
        assert_eq!((m.reflectivity, m.transparency, m.ior), (0.2, 0.4, 1.5));
        let plain = tobj::Material {
            diffuse: Some([0.5, 0.25, 1.0]),
            specular: Some([1.0; 3]),
            illumination_model: Some(2),
            emissive: Some([17.0, 12.0, 4.0]),
            dissolve: Some(0.25),
            ..Default::default()
        };
        let m = Material::from_mtl(&plain);
        assert_eq!(m.color, [0.5, 0.25, 1.0]);
        // illum 2: Ks is the Whitted specular (mirror) coefficient.
        assert_eq!((m.reflectivity, m.transparency, m.ior), (1.0, 0.75, 1.0));
        let flat = tobj::Material {
            specular: Some([1.0; 3]),
            illumination_model: Some(1),
            ..Default::default()
        };
        // illum 1 has no specular term at all.
        assert_eq!(Material::from_mtl(&flat).reflectivity, 0.0);
        assert_eq!(m.emission, [17.0, 12.0, 4.0]);
    }
}
