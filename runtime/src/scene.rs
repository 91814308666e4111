//! Scenes: triangles plus what shading needs.

use sahbvh_kernels::TriangleMesh;

/// A material, as much of MTL as Whitted shading uses.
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
    /// Materials; index 0 is the default material when the input has none.
    pub materials: Vec<Material>,
}

impl Scene {
    /// The geometry as the builders take it.
    pub fn mesh(&self) -> TriangleMesh<'_> {
        TriangleMesh::new(&self.positions, &self.triangles)
    }
}

/// Why a scene could not be loaded.
#[derive(Debug, Clone, thiserror::Error)]
pub enum SceneError {
    /// Placeholder until the loader lands.
    #[error("{0}")]
    Other(String),
}
