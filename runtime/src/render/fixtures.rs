//! Small scenes built in code, for tests and examples that must not depend on files: a
//! Cornell-like box (quads, a ceiling light, a mirror and a glass sphere) and an open field of
//! spheres on a ground plane. Triangles are wound outwards (towards the room for walls).

use crate::scene::{Material, Scene};

fn material(
    name: &str,
    color: [f32; 3],
    reflectivity: f32,
    transparency: f32,
    ior: f32,
    emission: [f32; 3],
) -> Material {
    Material {
        name: name.into(),
        color,
        reflectivity,
        transparency,
        ior,
        emission,
    }
}

/// Builds scenes out of quads and spheres.
#[derive(Default)]
struct Builder {
    scene: Scene,
}

impl Builder {
    fn material(&mut self, m: Material) -> u32 {
        self.scene.materials.push(m);
        self.scene.materials.len() as u32 - 1
    }

    fn vertex(&mut self, p: [f32; 3]) -> u32 {
        self.scene.positions.push(p);
        self.scene.positions.len() as u32 - 1
    }

    fn triangle(&mut self, t: [u32; 3], m: u32) {
        self.scene.triangles.push(t);
        self.scene.material_of.push(m);
    }

    /// Quad `a b c d` (counter-clockwise seen from the front), as two triangles sharing `a c`.
    fn quad(&mut self, q: [[f32; 3]; 4], m: u32) {
        let i = q.map(|p| self.vertex(p));
        self.triangle([i[0], i[1], i[2]], m);
        self.triangle([i[0], i[2], i[3]], m);
    }

    /// A UV sphere with shared vertices (so it shades smoothly), wound outwards.
    fn sphere(&mut self, c: [f32; 3], r: f32, rings: u32, segments: u32, m: u32) {
        let base = self.scene.positions.len() as u32;
        for i in 0..=rings {
            let theta = std::f32::consts::PI * i as f32 / rings as f32;
            for j in 0..segments {
                let phi = std::f32::consts::TAU * j as f32 / segments as f32;
                let p = [
                    c[0] + r * theta.sin() * phi.cos(),
                    c[1] + r * theta.cos(),
                    c[2] + r * theta.sin() * phi.sin(),
                ];
                self.vertex(p);
            }
        }
        let at = |i: u32, j: u32| base + i * segments + j % segments;
        for i in 0..rings {
            for j in 0..segments {
                let (a, b, c2, d) = (at(i, j), at(i, j + 1), at(i + 1, j + 1), at(i + 1, j));
                if i != 0 {
                    self.triangle([a, b, d], m);
                }
                if i != rings - 1 {
                    self.triangle([b, c2, d], m);
                }
            }
        }
    }
}

/// A Cornell-like box: `x` in -1..1, `y` in 0..2, `z` in -1..1, open towards `+z`; red left and
/// green right wall, an emissive light quad under the ceiling, a mirror sphere and a glass
/// sphere (IOR 1.5) on the floor. About 1,000 triangles.
pub fn cornell_box() -> Scene {
    let mut b = Builder::default();
    let white = b.material(material(
        "white",
        [0.725, 0.71, 0.68],
        0.0,
        0.0,
        1.0,
        [0.0; 3],
    ));
    let red = b.material(material(
        "red",
        [0.63, 0.065, 0.05],
        0.0,
        0.0,
        1.0,
        [0.0; 3],
    ));
    let green = b.material(material(
        "green",
        [0.14, 0.45, 0.091],
        0.0,
        0.0,
        1.0,
        [0.0; 3],
    ));
    let light = b.material(material(
        "light",
        [0.78, 0.78, 0.78],
        0.0,
        0.0,
        1.0,
        [17.0, 12.0, 4.0],
    ));
    let mirror = b.material(material("mirror", [0.9, 0.9, 0.9], 0.9, 0.0, 1.0, [0.0; 3]));
    let glass = b.material(material("glass", [1.0, 1.0, 1.0], 0.0, 0.95, 1.5, [0.0; 3]));
    // Floor, ceiling, back wall, left (red), right (green): all facing into the room.
    b.quad(
        [
            [-1.0, 0.0, 1.0],
            [1.0, 0.0, 1.0],
            [1.0, 0.0, -1.0],
            [-1.0, 0.0, -1.0],
        ],
        white,
    );
    b.quad(
        [
            [-1.0, 2.0, -1.0],
            [1.0, 2.0, -1.0],
            [1.0, 2.0, 1.0],
            [-1.0, 2.0, 1.0],
        ],
        white,
    );
    b.quad(
        [
            [-1.0, 0.0, -1.0],
            [1.0, 0.0, -1.0],
            [1.0, 2.0, -1.0],
            [-1.0, 2.0, -1.0],
        ],
        white,
    );
    b.quad(
        [
            [-1.0, 0.0, 1.0],
            [-1.0, 0.0, -1.0],
            [-1.0, 2.0, -1.0],
            [-1.0, 2.0, 1.0],
        ],
        red,
    );
    b.quad(
        [
            [1.0, 0.0, -1.0],
            [1.0, 0.0, 1.0],
            [1.0, 2.0, 1.0],
            [1.0, 2.0, -1.0],
        ],
        green,
    );
    // The light: a small quad just under the ceiling, facing down.
    b.quad(
        [
            [-0.25, 1.98, -0.2],
            [0.25, 1.98, -0.2],
            [0.25, 1.98, 0.25],
            [-0.25, 1.98, 0.25],
        ],
        light,
    );
    b.sphere([-0.45, 0.4, -0.35], 0.4, 16, 32, mirror);
    b.sphere([0.45, 0.35, 0.3], 0.35, 16, 32, glass);
    b.scene.name = "cornell-fixture".into();
    b.scene
}

/// An open scene: a ground quad and a `n` x `n` grid of spheres whose materials cycle through
/// diffuse colours, mirror and glass. `n = 3` gives about 4,000 triangles.
pub fn sphere_field(n: u32) -> Scene {
    let mut b = Builder::default();
    let ground = b.material(material(
        "ground",
        [0.55, 0.55, 0.5],
        0.0,
        0.0,
        1.0,
        [0.0; 3],
    ));
    let mats = [
        b.material(material(
            "orange",
            [0.8, 0.35, 0.1],
            0.0,
            0.0,
            1.0,
            [0.0; 3],
        )),
        b.material(material(
            "mirror",
            [0.9, 0.9, 0.9],
            0.85,
            0.0,
            1.0,
            [0.0; 3],
        )),
        b.material(material("blue", [0.15, 0.3, 0.75], 0.2, 0.0, 1.0, [0.0; 3])),
        b.material(material("glass", [1.0, 1.0, 1.0], 0.0, 0.9, 1.5, [0.0; 3])),
    ];
    let half = n as f32;
    b.quad(
        [
            [-half, 0.0, half],
            [half, 0.0, half],
            [half, 0.0, -half],
            [-half, 0.0, -half],
        ],
        ground,
    );
    for i in 0..n {
        for j in 0..n {
            let c = [
                2.0 * i as f32 - (n - 1) as f32,
                0.6,
                2.0 * j as f32 - (n - 1) as f32,
            ];
            b.sphere(c, 0.6, 14, 28, mats[((i + 2 * j) % 4) as usize]);
        }
    }
    b.scene.name = format!("sphere-field-{n}");
    b.scene
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixtures_are_valid_meshes() {
        for s in [cornell_box(), sphere_field(3)] {
            s.mesh().check().unwrap();
            assert_eq!(s.material_of.len(), s.triangles.len());
            assert!(s
                .material_of
                .iter()
                .all(|&m| (m as usize) < s.materials.len()));
        }
    }

    #[test]
    fn spheres_are_wound_outwards() {
        let mut b = Builder::default();
        b.sphere([1.0, 2.0, 3.0], 0.5, 8, 12, 0);
        for t in &b.scene.triangles {
            let [p0, p1, p2] = t.map(|i| glam::Vec3::from(b.scene.positions[i as usize]));
            let n = (p1 - p0).cross(p2 - p0);
            let mid = (p0 + p1 + p2) / 3.0 - glam::Vec3::new(1.0, 2.0, 3.0);
            assert!(n.dot(mid) > 0.0, "triangle {t:?} faces inwards");
        }
    }
}
