//! The bundled default scene: the original Cornell box (CC BY 3.0, Morgan McGuire's archive;
//! files in `scenes/cornell-box/`, embedded at compile time) plus a mirror sphere and a glass
//! sphere, so that a Whitted renderer shows reflection and refraction out of the box.

use super::{load_obj_text, Material, Scene};
use crate::procedural::uv_sphere;

/// The bundled scene's name in reports.
pub const BUNDLED_NAME: &str = "cornell-box";

const OBJ: &str = include_str!("../../../scenes/cornell-box/CornellBox-Original.obj");
const MTL: &str = include_str!("../../../scenes/cornell-box/CornellBox-Original.mtl");
const MTL_NAME: &str = "CornellBox-Original.mtl";

/// Slices and bands of each sphere: 2 * 50 * 20 = 2,000 triangles, smooth enough for mirror
/// and glass silhouettes at 1080p, few enough to keep the scene tiny.
const SPHERE_SLICES: u32 = 50;
const SPHERE_BANDS: u32 = 21;

/// The Cornell box (36 triangles, 8 materials, the light emissive) followed by two spheres of
/// 2,000 triangles each: a mirror on the floor in front of the tall box (triangles 36..2035)
/// and a glass sphere of index of refraction 1.5 resting on the short box (2036..4035).
pub fn bundled_scene() -> Scene {
    let read_mtl = |name: &str| {
        if name == MTL_NAME {
            Ok((format!("{MTL_NAME} (bundled)"), MTL.as_bytes().to_vec()))
        } else {
            Err("not bundled".to_owned())
        }
    };
    let mut scene = load_obj_text("CornellBox-Original.obj (bundled)", OBJ, read_mtl)
        .expect("the bundled Cornell box loads (a unit test checks it)");
    let mirror = Material {
        reflectivity: 0.9,
        ..Material::diffuse("mirror", [0.95, 0.95, 0.95])
    };
    let glass = Material {
        reflectivity: 0.05,
        transparency: 0.95,
        ior: 1.5,
        ..Material::diffuse("glass", [1.0, 1.0, 1.0])
    };
    // The floor is y = 0 and the short box's top y = 0.6 around (0.33, 0.37) in x, z; the tall
    // box stands behind the mirror sphere (z < 0.1), the open side of the box faces +z.
    scene.append(uv_sphere(
        SPHERE_SLICES,
        SPHERE_BANDS,
        [-0.45, 0.3, 0.45],
        0.3,
        mirror,
    ));
    scene.append(uv_sphere(
        SPHERE_SLICES,
        SPHERE_BANDS,
        [0.33, 0.85, 0.37],
        0.25,
        glass,
    ));
    scene.name = BUNDLED_NAME.to_owned();
    scene
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundled_scene_is_the_box_and_two_spheres() {
        let s = bundled_scene();
        assert_eq!(s.triangle_count(), 36 + 2 * 2000);
        assert!(s.warnings.is_empty(), "{:?}", s.warnings);
        assert_eq!(s.degenerate_triangles(), 0);
        s.mesh().check().unwrap();
        let names: Vec<&str> = s.materials.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "leftWall",
                "rightWall",
                "floor",
                "ceiling",
                "backWall",
                "shortBox",
                "tallBox",
                "light",
                "mirror",
                "glass"
            ]
        );
        let of = |t: usize| &s.materials[s.material_of[t] as usize];
        assert_eq!(of(35).name, "light");
        assert_eq!(of(35).emission, [17.0, 12.0, 4.0]);
        assert_eq!(
            (of(36).name.as_str(), of(2035).name.as_str()),
            ("mirror", "mirror")
        );
        assert_eq!(
            (of(2036).name.as_str(), of(4035).name.as_str()),
            ("glass", "glass")
        );
        assert!(of(36).reflectivity > 0.5 && of(2036).transparency > 0.5 && of(2036).ior == 1.5);
        // The spheres stay within the box's bounds.
        let b = s.mesh().bounds();
        let mut box_only = s.clone();
        box_only.triangles.truncate(36);
        assert_eq!(box_only.mesh().bounds(), b);
    }
}
