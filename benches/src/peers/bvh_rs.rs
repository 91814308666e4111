//! `bvh` (svenstaro): recursive binned SAH (6 buckets, one triangle per leaf), built in
//! parallel with its rayon executor; traversal with its `traverse_iterator`.

use super::{collect_tree, PeerNode};
use crate::builders::{Builder, Built, Family, Tracer};
use crate::rays::{intersect_triangle, Ray};
use crate::scenes::BenchScene;
use bvh::aabb::{Aabb as BAabb, Bounded};
use bvh::bounding_hierarchy::{BHShape, BoundingHierarchy};
use bvh::bvh::{Bvh as BBvh, BvhNode};
use nalgebra::{Point3, Vector3};
use sahbvh_kernels::{Aabb, Bvh};
use std::any::Any;

/// The `bvh` crate's builder.
pub struct BvhRs;

/// A triangle as a `bvh` shape.
#[derive(Clone)]
struct Shape {
    v: [[f32; 3]; 3],
    node: usize,
}

impl Bounded<f32, 3> for Shape {
    fn aabb(&self) -> BAabb<f32, 3> {
        let b = Aabb::of_triangle(&self.v);
        BAabb::with_bounds(Point3::from(b.min), Point3::from(b.max))
    }
}

impl BHShape<f32, 3> for Shape {
    fn set_bh_node_index(&mut self, i: usize) {
        self.node = i;
    }
    fn bh_node_index(&self) -> usize {
        self.node
    }
}

struct Tree {
    bvh: BBvh<f32, 3>,
    shapes: Vec<Shape>,
}

impl Builder for BvhRs {
    fn name(&self) -> String {
        "bvh build_par".into()
    }
    fn family(&self) -> Family {
        Family::BvhRs
    }
    fn threads(&self) -> usize {
        rayon::current_num_threads()
    }
    fn prepare(&self, scene: &BenchScene) -> Box<dyn Any + Send + Sync> {
        let m = scene.mesh();
        Box::new(
            (0..m.triangle_count())
                .map(|t| Shape {
                    v: m.triangle(t),
                    node: 0,
                })
                .collect::<Vec<_>>(),
        )
    }
    fn build(&self, input: &(dyn Any + Send + Sync)) -> Box<dyn Built> {
        let shapes: &Vec<Shape> = input.downcast_ref().expect("prepared by BvhRs::prepare");
        // The build writes node indices into the shapes, so it needs its own copy.
        let mut shapes = shapes.clone();
        let bvh = BBvh::build_par(&mut shapes);
        Box::new(Tree { bvh, shapes })
    }
}

fn aabb(b: &BAabb<f32, 3>) -> Aabb {
    Aabb {
        min: [b.min.x, b.min.y, b.min.z],
        max: [b.max.x, b.max.y, b.max.z],
    }
}

impl Built for Tree {
    fn canonical(&self) -> Option<Bvh> {
        let nodes = &self.bvh.nodes;
        // Boxes live in the parent; the root's is the union of its children's.
        let root_box = match nodes[0] {
            BvhNode::Node {
                child_l_aabb,
                child_r_aabb,
                ..
            } => aabb(&child_l_aabb).union(&aabb(&child_r_aabb)),
            BvhNode::Leaf { shape_index, .. } => aabb(&self.shapes[shape_index].aabb()),
        };
        let (tree, prims) = collect_tree((0usize, root_box), |(i, b)| match nodes[i] {
            BvhNode::Leaf { shape_index, .. } => PeerNode::Leaf {
                aabb: b,
                triangles: vec![shape_index as u32],
            },
            BvhNode::Node {
                child_l_index,
                child_l_aabb,
                child_r_index,
                child_r_aabb,
                ..
            } => PeerNode::Inner {
                aabb: b,
                left: (child_l_index, aabb(&child_l_aabb)),
                right: (child_r_index, aabb(&child_r_aabb)),
            },
        });
        Some(Bvh::from_tree(&tree, 0, &prims))
    }
    fn tracer<'a>(&'a self, _scene: &BenchScene) -> Option<Box<dyn Tracer + 'a>> {
        Some(Box::new(self))
    }
}

fn ray(r: &Ray) -> bvh::ray::Ray<f32, 3> {
    bvh::ray::Ray::new(Point3::from(r.origin), Vector3::from(r.dir))
}

impl Tracer for Tree {
    fn closest(&self, r: &Ray) -> Option<f32> {
        let q = ray(r);
        let mut best: Option<f32> = None;
        for s in self.bvh.traverse_iterator(&q, &self.shapes) {
            if let Some(t) = intersect_triangle(r, &s.v, best.unwrap_or(r.tmax)) {
                best = Some(t);
            }
        }
        best
    }
    fn occluded(&self, r: &Ray) -> bool {
        let q = ray(r);
        self.bvh
            .traverse_iterator(&q, &self.shapes)
            .any(|s| intersect_triangle(r, &s.v, r.tmax).is_some())
    }
}
