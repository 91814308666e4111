//! `parry3d`'s `Bvh` (0.31): its binned SAH and PLOC strategies over triangle boxes; closest
//! hits with its best-first `cast_ray`, shadow rays with its `traverse` (early exit).

use crate::builders::{Builder, Built, Family, Tracer};
use crate::rays::{intersect_triangle, Ray};
use crate::scenes::BenchScene;
use parry3d::bounding_volume::Aabb as PAabb;
use parry3d::math::Vector;
use parry3d::partitioning::{Bvh as PBvh, BvhBuildStrategy, TraversalAction};
use sahbvh_kernels::bvh::TreeNode;
use sahbvh_kernels::{Aabb, Bvh};
use std::any::Any;

/// One parry3d build strategy.
pub struct Parry(pub BvhBuildStrategy);

/// The triangles (parry's BVH stores boxes only; the caller keeps the geometry).
struct Input {
    tris: Vec<[[f32; 3]; 3]>,
}

struct Tree {
    bvh: PBvh,
    tris: Vec<[[f32; 3]; 3]>,
}

impl Builder for Parry {
    fn name(&self) -> String {
        format!("parry3d {:?}", self.0)
    }
    fn family(&self) -> Family {
        Family::Parry
    }
    fn threads(&self) -> usize {
        // parry3d 0.31 builds on the calling thread.
        1
    }
    fn prepare(&self, scene: &BenchScene) -> Box<dyn Any + Send + Sync> {
        let m = scene.mesh();
        Box::new(Input {
            tris: (0..m.triangle_count()).map(|t| m.triangle(t)).collect(),
        })
    }
    fn build(&self, input: &(dyn Any + Send + Sync)) -> Box<dyn Built> {
        let input: &Input = input.downcast_ref().expect("prepared by Parry::prepare");
        // Deriving the leaf boxes is part of using this library, so it is timed.
        let leaves: Vec<PAabb> = input
            .tris
            .iter()
            .map(|v| {
                let b = Aabb::of_triangle(v);
                PAabb::new(Vector::from_array(b.min), Vector::from_array(b.max))
            })
            .collect();
        let bvh = PBvh::from_leaves(self.0, &leaves);
        Box::new(Tree {
            bvh,
            tris: input.tris.clone(),
        })
    }
}

fn aabb(b: &PAabb) -> Aabb {
    Aabb {
        min: b.mins.to_array(),
        max: b.maxs.to_array(),
    }
}

impl Built for Tree {
    /// parry3d keeps its node array private; its public `traverse_indexed` visits nodes in
    /// pairs (the two children of one wide node) in a fixed depth-first order, which this
    /// replays to link every visited node to its parent.
    fn canonical(&self) -> Option<Bvh> {
        let empty = TreeNode {
            aabb: Aabb::EMPTY,
            left: 0,
            right: 0,
            first: 0,
            count: 0,
        };
        let mut nodes = vec![empty];
        let mut prims = Vec::new();
        let mut parent = 0usize;
        let mut pending: Vec<usize> = Vec::new();
        let mut left_slot = 0usize;
        self.bvh.traverse_indexed(None, |n, id| {
            let slot = nodes.len();
            let mut t = TreeNode {
                aabb: aabb(&n.aabb()),
                ..empty
            };
            if let Some(leaf) = n.leaf_data() {
                t.first = prims.len() as u32;
                t.count = 1;
                prims.push(leaf);
            }
            nodes.push(t);
            let (_, is_right) = id.decompose();
            if !is_right {
                left_slot = slot;
                return TraversalAction::Continue;
            }
            nodes[parent].left = left_slot as u32;
            nodes[parent].right = slot as u32;
            let (l_inner, r_inner) = (nodes[left_slot].count == 0, nodes[slot].count == 0);
            // The same choice as parry's loop: descend left, keep right for later.
            match (l_inner, r_inner) {
                (true, true) => {
                    parent = left_slot;
                    pending.push(slot);
                }
                (true, false) => parent = left_slot,
                (false, true) => parent = slot,
                (false, false) => parent = pending.pop().unwrap_or(usize::MAX),
            }
            TraversalAction::Continue
        });
        if nodes.len() == 2 {
            // A single leaf: parry visits only the left slot of its root.
            return Some(Bvh::from_tree(&nodes[1..], 0, &prims));
        }
        nodes[0].aabb = nodes[1].aabb.union(&nodes[2].aabb);
        Some(Bvh::from_tree(&nodes, 0, &prims))
    }
    fn tracer<'a>(&'a self, _scene: &BenchScene) -> Option<Box<dyn Tracer + 'a>> {
        Some(Box::new(self))
    }
}

fn ray(r: &Ray) -> parry3d::query::Ray {
    parry3d::query::Ray::new(Vector::from_array(r.origin), Vector::from_array(r.dir))
}

impl Tracer for Tree {
    fn closest(&self, r: &Ray) -> Option<f32> {
        let q = ray(r);
        self.bvh
            .cast_ray(&q, r.tmax, |leaf, best| {
                intersect_triangle(r, &self.tris[leaf as usize], best)
            })
            .map(|(_, t)| t)
    }
    fn occluded(&self, r: &Ray) -> bool {
        let q = ray(r);
        let mut hit = false;
        self.bvh.traverse(|n| {
            let t = n.cast_ray(&q, r.tmax);
            if t == f32::MAX || t >= r.tmax {
                return TraversalAction::Prune;
            }
            if let Some(leaf) = n.leaf_data() {
                if intersect_triangle(r, &self.tris[leaf as usize], r.tmax).is_some() {
                    hit = true;
                    return TraversalAction::EarlyExit;
                }
            }
            TraversalAction::Continue
        });
        hit
    }
}
