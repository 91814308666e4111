//! The rayon CPU tracer: ordered closest-hit and any-hit traversal of the canonical binary
//! tree, or of the 4- or 8-wide tree collapsed from it ([`super::wide`]).

use super::intersect::{RayPre, SLAB_SLACK};
use super::ray::{Hit, Ray};
use super::wide::{Wide4, Wide8};
use super::{RayTracer, TraceError};
use rayon::prelude::*;
use sahbvh_kernels::{Bvh, GpuNode, TriangleMesh};
use std::time::Instant;

/// Which tree the CPU tracer traverses. The build's output is always the canonical binary tree;
/// the wide layouts are collapsed from it after each build (a measured step, see
/// [`CpuTracer::collapse_ms`]). Every layout finds the very same closest hits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum TraceBvh {
    /// The canonical binary tree as built: two scalar box tests per inner node.
    Binary,
    /// Four children per node, tested with one SIMD box test.
    Wide4,
    /// Eight children per node, two SIMD box tests per node (the default: the fastest of the
    /// three on every ray kind measured, see `docs/tracing.md`).
    #[default]
    Wide8,
}

impl TraceBvh {
    /// Every layout, in the order of the CLI's choices.
    pub const ALL: [TraceBvh; 3] = [TraceBvh::Binary, TraceBvh::Wide4, TraceBvh::Wide8];

    /// The layout's name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            TraceBvh::Binary => "binary",
            TraceBvh::Wide4 => "wide4",
            TraceBvh::Wide8 => "wide8",
        }
    }
}

impl std::fmt::Display for TraceBvh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for TraceBvh {
    type Err = String;
    fn from_str(s: &str) -> Result<TraceBvh, String> {
        TraceBvh::ALL
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| format!("trace BVH `{s}` is not one of binary, wide4, wide8"))
    }
}

/// Stack entries kept on the thread's stack; deeper trees use a heap stack of their depth.
const INLINE_STACK: usize = 64;

/// Rays per rayon job: big enough to amortise scheduling, small enough to balance two cores
/// against rays of very different cost.
const RAYS_PER_JOB: usize = 256;

/// Two sibling nodes in one 64-byte cache line.
///
/// In the canonical order the children of every inner node are `2k + 1` and `2k + 2`; stored
/// as is, every such pair straddles two cache lines. The tracer keeps the root apart and the
/// siblings as aligned pairs, so testing both children of a node touches one line.
#[repr(C, align(64))]
#[derive(Clone, Copy, Debug, PartialEq)]
struct SiblingPair([GpuNode; 2]);
const _: () = assert!(std::mem::size_of::<SiblingPair>() == 64);

/// The CPU tracer: a copy of the tree and the triangles' vertices in leaf order.
///
/// Traversal follows the paper: one full stack per ray. Of two children whose boxes the ray
/// enters, the nearer is visited first and the farther is pushed with its entry distance, so
/// that it can be dropped on pop when a closer hit was found meanwhile. The vertices of the
/// triangles are stored in `prim_indices` order, so a leaf reads one contiguous run, and
/// sibling nodes share a cache line.
///
/// With a wide layout ([`TraceBvh`]) the binary arrays stay empty and the traversal runs over
/// the collapsed tree instead.
///
/// Reuse one tracer across frames: [`CpuTracer::update`] refills its arrays in place.
#[derive(Clone, Debug)]
pub struct CpuTracer {
    layout: TraceBvh,
    /// The wide trees, boxed to keep the tracer small (only the active layout's is filled).
    wide: Box<(Wide4, Wide8)>,
    /// Time of the last collapse (0 for the binary layout).
    collapse_ms: f64,
    root: GpuNode,
    /// `pairs[k]` holds nodes `2k + 1` and `2k + 2`.
    pairs: Vec<SiblingPair>,
    node_count: usize,
    /// Vertices of the triangle at each slot of `prim_indices`.
    leaf_triangles: Vec<[[f32; 3]; 3]>,
    /// Triangle number at each slot (a copy of `prim_indices`).
    triangle_ids: Vec<u32>,
    /// Longest root-to-leaf path, which bounds the stack (one push per level).
    depth: usize,
}

impl CpuTracer {
    /// A tracer over `bvh`, built from `mesh`, traversing the default layout
    /// ([`TraceBvh::default`]).
    pub fn new(bvh: &Bvh, mesh: &TriangleMesh) -> CpuTracer {
        CpuTracer::with_layout(bvh, mesh, TraceBvh::default())
    }

    /// A tracer over `bvh`, built from `mesh`, traversing `layout`.
    pub fn with_layout(bvh: &Bvh, mesh: &TriangleMesh, layout: TraceBvh) -> CpuTracer {
        let mut t = CpuTracer {
            layout,
            wide: Box::new((Wide4::new(), Wide8::new())),
            collapse_ms: 0.0,
            root: bytemuck::Zeroable::zeroed(),
            pairs: Vec::new(),
            node_count: 0,
            leaf_triangles: Vec::new(),
            triangle_ids: Vec::new(),
            depth: 0,
        };
        t.update(bvh, mesh);
        t
    }

    /// Replaces the tree and geometry, reusing the arrays' memory (the per-frame path of a
    /// dynamic scene: no reallocation once the arrays have reached the scene's size).
    pub fn update(&mut self, bvh: &Bvh, mesh: &TriangleMesh) {
        self.node_count = bvh.nodes.len();
        self.pairs.clear();
        self.triangle_ids.clear();
        self.leaf_triangles.clear();
        let start = Instant::now();
        match self.layout {
            TraceBvh::Binary => {}
            TraceBvh::Wide4 => {
                self.wide.0.collapse(bvh, mesh);
                self.collapse_ms = start.elapsed().as_secs_f64() * 1e3;
                return;
            }
            TraceBvh::Wide8 => {
                self.wide.1.collapse(bvh, mesh);
                self.collapse_ms = start.elapsed().as_secs_f64() * 1e3;
                return;
            }
        }
        self.collapse_ms = 0.0;
        self.root = bvh
            .nodes
            .first()
            .copied()
            .unwrap_or_else(bytemuck::Zeroable::zeroed);
        let rest = bvh.nodes.get(1..).unwrap_or(&[]);
        self.pairs
            .extend(rest.chunks_exact(2).map(|p| SiblingPair([p[0], p[1]])));
        self.triangle_ids.extend_from_slice(&bvh.prim_indices);
        self.leaf_triangles
            .par_extend(bvh.prim_indices.par_iter().map(|&t| mesh.triangle(t)));
        self.depth = tree_depth(&bvh.nodes);
    }

    /// Number of nodes of the current (binary) tree.
    pub fn node_count(&self) -> usize {
        self.node_count
    }

    /// The layout traversed.
    pub fn layout(&self) -> TraceBvh {
        self.layout
    }

    /// Switches to `layout`; takes effect at the next [`CpuTracer::update`].
    pub fn set_layout(&mut self, layout: TraceBvh) {
        self.layout = layout;
    }

    /// Milliseconds the last [`CpuTracer::update`] spent collapsing the binary tree into the
    /// wide one (0 for [`TraceBvh::Binary`]).
    pub fn collapse_ms(&self) -> f64 {
        self.collapse_ms
    }

    /// Node `i` (`i >= 1`).
    #[inline(always)]
    fn node(&self, i: usize) -> &GpuNode {
        &self.pairs[(i - 1) >> 1].0[(i - 1) & 1]
    }

    /// The closest hit of `ray` in `[tmin, tmax]` (ties: lower triangle number, see
    /// [`Hit::beats`]); [`Hit::MISS`] when there is none or the ray is a skip ray.
    pub fn closest_hit(&self, ray: &Ray) -> Hit {
        match self.layout {
            TraceBvh::Binary => {}
            TraceBvh::Wide4 => return self.wide.0.closest_hit(ray),
            TraceBvh::Wide8 => return self.wide.1.closest_hit(ray),
        }
        if self.depth < INLINE_STACK {
            let mut stack = [(0u32, 0f32); INLINE_STACK];
            self.traverse::<false>(ray, &mut stack)
        } else {
            let mut stack = vec![(0u32, 0f32); self.depth + 1];
            self.traverse::<false>(ray, &mut stack)
        }
    }

    /// The closest hit of each ray of `rays` into `hits`, on the calling thread: the hits of
    /// [`CpuTracer::closest_hit`], bit for bit. With a wide layout, runs of rays that share
    /// their origin (a camera's, in image order) are traced in packets
    /// ([`super::wide::WideBvh::closest_hits`]), 1.2-1.5x as fast as one by one on
    /// conference's primary rays. [`RayTracer::closest_hits`] spreads a batch over rayon's
    /// threads in runs of this.
    ///
    /// # Panics
    /// When `hits` is not as long as `rays`.
    pub fn closest_hits_in_order(&self, rays: &[Ray], hits: &mut [Hit]) {
        assert_eq!(rays.len(), hits.len(), "one hit per ray");
        match self.layout {
            TraceBvh::Binary => {
                for (r, h) in rays.iter().zip(hits) {
                    *h = self.closest_hit(r);
                }
            }
            TraceBvh::Wide4 => self.wide.0.closest_hits(rays, hits),
            TraceBvh::Wide8 => self.wide.1.closest_hits(rays, hits),
        }
    }

    /// Whether each ray of `rays` meets a triangle in its interval, into `occluded`, on the
    /// calling thread: [`CpuTracer::any_hit`]'s answers. With a wide layout on a CPU with AVX,
    /// runs of rays with the same direction signs (shadow rays towards one light, in image
    /// order) are traced in packets of eight ([`super::wide::WideBvh::any_hits`]).
    /// [`RayTracer::occluded`] spreads a batch over rayon's threads in runs of this.
    ///
    /// # Panics
    /// When `occluded` is not as long as `rays`.
    pub fn any_hits_in_order(&self, rays: &[Ray], occluded: &mut [bool]) {
        assert_eq!(rays.len(), occluded.len(), "one answer per ray");
        match self.layout {
            TraceBvh::Binary => {
                for (r, o) in rays.iter().zip(occluded) {
                    *o = self.any_hit(r);
                }
            }
            TraceBvh::Wide4 => self.wide.0.any_hits(rays, occluded),
            TraceBvh::Wide8 => self.wide.1.any_hits(rays, occluded),
        }
    }

    /// True when any triangle meets `ray` in `[tmin, tmax]` (shadow rays); false for skip rays.
    pub fn any_hit(&self, ray: &Ray) -> bool {
        match self.layout {
            TraceBvh::Binary => {}
            TraceBvh::Wide4 => return self.wide.0.any_hit(ray),
            TraceBvh::Wide8 => return self.wide.1.any_hit(ray),
        }
        let hit = if self.depth < INLINE_STACK {
            let mut stack = [(0u32, 0f32); INLINE_STACK];
            self.traverse::<true>(ray, &mut stack)
        } else {
            let mut stack = vec![(0u32, 0f32); self.depth + 1];
            self.traverse::<true>(ray, &mut stack)
        };
        hit.is_hit()
    }

    /// The traversal loop; `ANY` stops at the first hit in the interval.
    #[inline(always)]
    fn traverse<const ANY: bool>(&self, ray: &Ray, stack: &mut [(u32, f32)]) -> Hit {
        let mut best = Hit {
            t: ray.tmax,
            ..Hit::MISS
        };
        if ray.is_skip() || self.node_count == 0 {
            return Hit::MISS;
        }
        let pre = RayPre::new(ray);
        let tmin = ray.tmin;
        if pre
            .slab(&self.root.min, &self.root.max, tmin, best.t)
            .is_none()
        {
            return Hit::MISS;
        }
        let mut n = self.root;
        let mut sp = 0usize;
        loop {
            if n.count > 0 {
                let first = n.child_or_first as usize;
                for slot in first..first + n.count as usize {
                    if let Some((t, u, v)) = pre.triangle(&self.leaf_triangles[slot], tmin, best.t)
                    {
                        let triangle = self.triangle_ids[slot];
                        if ANY {
                            return Hit { t, triangle, u, v };
                        }
                        if Hit::beats(t, triangle, &best) {
                            best = Hit { t, triangle, u, v };
                        }
                    }
                }
            } else {
                let left = n.child_or_first as usize;
                let pair = &self.pairs[(left - 1) >> 1].0;
                // `best.t * SLAB_SLACK`: a box entered exactly at the current best distance may
                // hold an equally distant triangle with a lower number.
                let limit = best.t * SLAB_SLACK;
                let dl = pre.slab_words(bytemuck::cast_ref(&pair[0]), tmin, limit);
                let dr = pre.slab_words(bytemuck::cast_ref(&pair[1]), tmin, limit);
                match (dl, dr) {
                    (Some(a), Some(b)) => {
                        let (near, far, far_t) = if a <= b {
                            (0, left + 1, b)
                        } else {
                            (1, left, a)
                        };
                        stack[sp] = (far as u32, far_t);
                        sp += 1;
                        n = pair[near];
                        continue;
                    }
                    (Some(_), None) => {
                        n = pair[0];
                        continue;
                    }
                    (None, Some(_)) => {
                        n = pair[1];
                        continue;
                    }
                    (None, None) => {}
                }
            }
            // Pop the next box that may still hold a hit no farther than the best one.
            loop {
                if sp == 0 {
                    return if best.is_hit() { best } else { Hit::MISS };
                }
                sp -= 1;
                let (next, entry) = stack[sp];
                if entry <= best.t * SLAB_SLACK {
                    n = *self.node(next as usize);
                    break;
                }
            }
        }
    }
}

/// Longest root-to-leaf path (in edges) of a canonical tree (children after parents).
pub(crate) fn tree_depth(nodes: &[GpuNode]) -> usize {
    let mut depth = vec![0u32; nodes.len()];
    let mut max = 0;
    for (i, n) in nodes.iter().enumerate() {
        if n.count == 0 {
            let l = n.child_or_first as usize;
            if l + 1 < nodes.len() {
                depth[l] = depth[i] + 1;
                depth[l + 1] = depth[i] + 1;
            }
        } else {
            max = max.max(depth[i]);
        }
    }
    max as usize
}

impl RayTracer for CpuTracer {
    fn closest_hits(&mut self, rays: &[Ray], hits: &mut [Hit]) -> Result<(), TraceError> {
        check_lengths(rays.len(), hits.len())?;
        let me = &*self;
        rays.par_chunks(RAYS_PER_JOB)
            .zip(hits.par_chunks_mut(RAYS_PER_JOB))
            .for_each(|(rs, hs)| me.closest_hits_in_order(rs, hs));
        Ok(())
    }

    fn occluded(&mut self, rays: &[Ray], occluded: &mut [bool]) -> Result<(), TraceError> {
        check_lengths(rays.len(), occluded.len())?;
        let me = &*self;
        rays.par_chunks(RAYS_PER_JOB)
            .zip(occluded.par_chunks_mut(RAYS_PER_JOB))
            .for_each(|(rs, os)| me.any_hits_in_order(rs, os));
        Ok(())
    }

    fn describe(&self) -> String {
        format!(
            "cpu (rayon, {} threads, {} BVH)",
            rayon::current_num_threads(),
            self.layout
        )
    }
}

fn check_lengths(rays: usize, out: usize) -> Result<(), TraceError> {
    if rays != out {
        return Err(TraceError::Mismatch { rays, out });
    }
    Ok(())
}
