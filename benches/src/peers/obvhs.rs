//! `obvhs`: PLOC builder (Meister & Bittner 2018) with reinsertion, its presets
//! `fastest_build` .. `slow_build`, and its BVH2 traversal.

use super::{collect_tree, PeerNode};
use crate::builders::{Builder, Built, Family, Tracer};
use crate::rays::Ray;
use crate::scenes::BenchScene;
use glam034::Vec3A;
use obvhs::bvh2::builder::build_bvh2_from_tris;
use obvhs::bvh2::Bvh2;
use obvhs::triangle::Triangle;
use obvhs::BvhBuildParams;
use sahbvh_kernels::{Aabb, Bvh};
use std::any::Any;
use std::time::Duration;

/// One obvhs preset.
pub struct Obvhs {
    preset: &'static str,
    params: BvhBuildParams,
}

impl Obvhs {
    /// All presets from the fastest build to the slowest that the benchmark runs.
    pub fn presets() -> Vec<Obvhs> {
        vec![
            Obvhs {
                preset: "fastest_build",
                params: BvhBuildParams::fastest_build(),
            },
            Obvhs {
                preset: "very_fast_build",
                params: BvhBuildParams::very_fast_build(),
            },
            Obvhs {
                preset: "fast_build",
                params: BvhBuildParams::fast_build(),
            },
            Obvhs {
                preset: "medium_build",
                params: BvhBuildParams::medium_build(),
            },
            Obvhs {
                preset: "slow_build",
                params: BvhBuildParams::slow_build(),
            },
        ]
    }
}

/// The triangles as obvhs takes them, plus a copy to intersect.
struct Input {
    tris: Vec<Triangle>,
}

struct Tree {
    bvh: Bvh2,
    tris: Vec<Triangle>,
}

fn triangles(scene: &BenchScene) -> Vec<Triangle> {
    scene
        .triangles
        .iter()
        .map(|t| {
            let v = |i: u32| Vec3A::from(scene.positions[i as usize]);
            Triangle {
                v0: v(t[0]),
                v1: v(t[1]),
                v2: v(t[2]),
            }
        })
        .collect()
}

impl Builder for Obvhs {
    fn name(&self) -> String {
        format!("obvhs {}", self.preset)
    }
    fn family(&self) -> Family {
        Family::Obvhs
    }
    fn threads(&self) -> usize {
        rayon::current_num_threads()
    }
    fn is_slow(&self) -> bool {
        self.preset == "slow_build"
    }
    fn prepare(&self, scene: &BenchScene) -> Box<dyn Any + Send + Sync> {
        Box::new(Input {
            tris: triangles(scene),
        })
    }
    fn build(&self, input: &(dyn Any + Send + Sync)) -> Box<dyn Built> {
        let input: &Input = input.downcast_ref().expect("prepared by Obvhs::prepare");
        let bvh = build_bvh2_from_tris(&input.tris, self.params, &mut Duration::default());
        Box::new(Tree {
            bvh,
            tris: input.tris.clone(),
        })
    }
}

fn aabb(a: &obvhs::aabb::Aabb) -> Aabb {
    Aabb {
        min: a.min.to_array(),
        max: a.max.to_array(),
    }
}

impl Built for Tree {
    fn canonical(&self) -> Option<Bvh> {
        let nodes = &self.bvh.nodes;
        let (tree, prims) = collect_tree(0usize, |i| {
            let n = &nodes[i];
            if n.is_leaf() {
                let r = n.first_index as usize..(n.first_index + n.prim_count) as usize;
                PeerNode::Leaf {
                    aabb: aabb(n.aabb()),
                    triangles: self.bvh.primitive_indices[r].to_vec(),
                }
            } else {
                let l = n.first_index as usize;
                PeerNode::Inner {
                    aabb: aabb(n.aabb()),
                    left: l,
                    right: l + 1,
                }
            }
        });
        Some(Bvh::from_tree(&tree, 0, &prims))
    }
    fn tracer<'a>(&'a self, _scene: &BenchScene) -> Option<Box<dyn Tracer + 'a>> {
        Some(Box::new(self))
    }
}

fn ray(r: &Ray) -> obvhs::ray::Ray {
    obvhs::ray::Ray::new(Vec3A::from(r.origin), Vec3A::from(r.dir), 0.0, r.tmax)
}

impl Tracer for Tree {
    fn closest(&self, r: &Ray) -> Option<f32> {
        let mut hit = obvhs::ray::RayHit::none();
        let idx = &self.bvh.primitive_indices;
        let found = self.bvh.ray_traverse(ray(r), &mut hit, |ray, id| {
            self.tris[idx[id] as usize].intersect(ray)
        });
        found.then_some(hit.t)
    }
    fn occluded(&self, r: &Ray) -> bool {
        let idx = &self.bvh.primitive_indices;
        !self
            .bvh
            .ray_traverse_miss(ray(r), |ray, id| self.tris[idx[id] as usize].intersect(ray))
    }
}
