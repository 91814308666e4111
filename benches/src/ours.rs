//! Our builders as benchmark entries: the binned builder in every configuration, the
//! full-sweep reference, the LBVH and the hybrid.

use crate::builders::{Builder, Built, Family, FrameLoop, Tracer, COHERENT_RUN};
use crate::rays::Ray;
use crate::scenes::BenchScene;
use sahbvh::trace::{CpuTracer, Hit, Ray as TraceRay, TraceBvh};
use sahbvh_kernels::{BuildConfig, Bvh, TriangleMesh};
use std::any::Any;

/// Which of our builders.
#[derive(Clone, Copy, Debug)]
pub enum Ours {
    /// The paper's binned builder (`sahbvh_cpu::build`).
    Binned(BuildConfig),
    /// The full-sweep SAH reference (`sahbvh_cpu::sweep::build`).
    Sweep(BuildConfig),
    /// Morton-code LBVH (`sahbvh_cpu::lbvh::build`), with the config's leaf size.
    Lbvh(BuildConfig),
    /// LBVH above `cutoff` triangles, binned below (`sahbvh_cpu::hybrid::build`).
    Hybrid(BuildConfig, u32),
}

/// The mesh arrays, owned, so the input can be shared across threads.
struct Input {
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
}

/// Our finished tree (already canonical) and the layout its tracer traverses.
struct OurTree(Bvh, TraceBvh);

impl Built for OurTree {
    fn canonical(&self) -> Option<Bvh> {
        Some(self.0.clone())
    }
    /// The tracer's setup includes the collapse to the wide layout: it is part of the frame.
    fn tracer<'a>(&'a self, scene: &BenchScene) -> Option<Box<dyn Tracer + 'a>> {
        Some(Box::new(OurTracer(CpuTracer::with_layout(
            &self.0,
            &scene.mesh(),
            self.1,
        ))))
    }
}

/// sahbvh's CPU tracer (`sahbvh::trace::CpuTracer`: ordered traversal of the binary tree or of
/// the wide tree collapsed from it, watertight triangle test) over one of our trees.
pub struct OurTracer(pub CpuTracer);

impl Tracer for OurTracer {
    fn closest(&self, r: &Ray) -> Option<f32> {
        let h = self
            .0
            .closest_hit(&TraceRay::segment(r.origin, r.dir, r.tmax));
        h.is_hit().then_some(h.t)
    }
    fn occluded(&self, r: &Ray) -> bool {
        self.0.any_hit(&TraceRay::segment(r.origin, r.dir, r.tmax))
    }
    /// In packets where the layout is wide (`CpuTracer::closest_hits_in_order`).
    fn closest_coherent(&self, rays: &[Ray]) -> usize {
        let n = rays.len().min(COHERENT_RUN);
        let mut ours = [TraceRay::new([0.0; 3], [0.0; 3]); COHERENT_RUN];
        for (o, r) in ours.iter_mut().zip(&rays[..n]) {
            *o = TraceRay::segment(r.origin, r.dir, r.tmax);
        }
        let mut hits = [Hit::MISS; COHERENT_RUN];
        self.0.closest_hits_in_order(&ours[..n], &mut hits[..n]);
        let rest = rays[n..]
            .iter()
            .filter(|r| self.closest(r).is_some())
            .count();
        hits[..n].iter().filter(|h| h.is_hit()).count() + rest
    }
    /// In packets of eight where the layout is wide and the CPU has AVX
    /// (`CpuTracer::any_hits_in_order`).
    fn occluded_coherent(&self, rays: &[Ray]) -> usize {
        let n = rays.len().min(COHERENT_RUN);
        let mut ours = [TraceRay::new([0.0; 3], [0.0; 3]); COHERENT_RUN];
        for (o, r) in ours.iter_mut().zip(&rays[..n]) {
            *o = TraceRay::segment(r.origin, r.dir, r.tmax);
        }
        let mut occluded = [false; COHERENT_RUN];
        self.0.any_hits_in_order(&ours[..n], &mut occluded[..n]);
        let rest = rays[n..].iter().filter(|r| self.occluded(r)).count();
        occluded[..n].iter().filter(|&&o| o).count() + rest
    }
}

/// One of our builders whose tree is traced through another layout than the default: the
/// wide-BVH trade (`binary`, `wide4`, `wide8`) on the same tree.
pub struct Layout {
    /// The builder.
    pub inner: Ours,
    /// The layout traced.
    pub layout: TraceBvh,
}

impl Builder for Layout {
    fn name(&self) -> String {
        format!("{}, {} trace", self.inner.name(), self.layout)
    }
    fn family(&self) -> Family {
        Family::OursOther
    }
    fn threads(&self) -> usize {
        self.inner.threads()
    }
    fn largest_leaf_to_validate(&self) -> Option<u32> {
        self.inner.largest_leaf_to_validate()
    }
    fn trace_bvh(&self) -> Option<TraceBvh> {
        Some(self.layout)
    }
    fn prepare(&self, scene: &BenchScene) -> Box<dyn Any + Send + Sync> {
        self.inner.prepare(scene)
    }
    fn build(&self, input: &(dyn Any + Send + Sync)) -> Box<dyn Built> {
        let input: &Input = input.downcast_ref().expect("prepared by Ours::prepare");
        let mesh = TriangleMesh::new(&input.positions, &input.triangles);
        Box::new(OurTree(self.inner.build_mesh(&mesh), self.layout))
    }
}

impl Ours {
    /// The config it was built with.
    pub fn config(&self) -> BuildConfig {
        match *self {
            Ours::Binned(c) | Ours::Sweep(c) | Ours::Lbvh(c) | Ours::Hybrid(c, _) => c,
        }
    }

    /// Builds and returns the canonical tree (also used outside timing, e.g. by `validate`).
    pub fn build_mesh(&self, mesh: &TriangleMesh) -> Bvh {
        let r = match *self {
            Ours::Binned(c) => sahbvh_cpu::build(mesh, &c).map(|(b, _)| b),
            Ours::Sweep(c) => sahbvh_cpu::sweep::build(mesh, &c),
            Ours::Lbvh(c) => sahbvh_cpu::lbvh::build(mesh, &c),
            Ours::Hybrid(c, cut) => sahbvh_cpu::hybrid::build(mesh, &c, cut),
        };
        // The benchmark's scenes are checked when loaded and its configs are fixed and valid.
        r.unwrap_or_else(|e| panic!("{}: {e}", self.name()))
    }
}

impl Builder for Ours {
    fn name(&self) -> String {
        let c = self.config();
        let d = BuildConfig::paper();
        match *self {
            Ours::Binned(_) => {
                let mut parts = vec![format!("bins={}", c.bins), format!("leaf={}", c.leaf_size)];
                if c.max_leaf != c.leaf_size {
                    parts.push(format!("max_leaf={}", c.max_leaf));
                }
                if c.refine != d.refine {
                    parts.push(format!("refine={}", c.refine));
                }
                if c.refine > 0 {
                    parts.push(format!("refine_from={}", c.refine_from));
                }
                if c.small_below != d.small_below || c.large_above != d.large_above {
                    parts.push(format!("small={}", c.small_below));
                    parts.push(format!(
                        "large={}",
                        crate::report::pow2_label(c.large_above)
                    ));
                }
                parts.join(",")
            }
            Ours::Sweep(_) if c.max_leaf != c.leaf_size => format!(
                "full sweep SAH, leaf={},max_leaf={}",
                c.leaf_size, c.max_leaf
            ),
            Ours::Sweep(_) => format!("full sweep SAH, leaf={}", c.leaf_size),
            Ours::Lbvh(_) => format!("LBVH, leaf={}", c.leaf_size),
            Ours::Hybrid(_, cut) => format!("hybrid LBVH>{cut}, bins={}", c.bins),
        }
    }

    fn family(&self) -> Family {
        match self {
            Ours::Binned(_) => Family::Ours,
            _ => Family::OursOther,
        }
    }

    fn threads(&self) -> usize {
        rayon::current_num_threads()
    }

    fn is_slow(&self) -> bool {
        matches!(self, Ours::Sweep(_))
    }

    /// Only trees that differ are traced: tier thresholds never change the tree, so those
    /// variants (and the one-thread row) share the paper config's trace figures.
    fn worth_tracing(&self) -> bool {
        let c = self.config();
        let p = BuildConfig::paper();
        c.small_below == p.small_below && c.large_above == p.large_above
    }

    fn largest_leaf_to_validate(&self) -> Option<u32> {
        Some(self.config().max_leaf)
    }

    fn is_default(&self) -> bool {
        matches!(self, Ours::Binned(c) if *c == BuildConfig::default())
    }

    fn trace_bvh(&self) -> Option<TraceBvh> {
        Some(TraceBvh::default())
    }

    fn prepare(&self, scene: &BenchScene) -> Box<dyn Any + Send + Sync> {
        Box::new(Input {
            positions: scene.positions.clone(),
            triangles: scene.triangles.clone(),
        })
    }

    fn build(&self, input: &(dyn Any + Send + Sync)) -> Box<dyn Built> {
        let input: &Input = input.downcast_ref().expect("prepared by Ours::prepare");
        let mesh = TriangleMesh::new(&input.positions, &input.triangles);
        Box::new(OurTree(self.build_mesh(&mesh), TraceBvh::default()))
    }

    fn frame_loop<'a>(
        &self,
        input: &'a (dyn Any + Send + Sync),
    ) -> Option<Box<dyn FrameLoop + 'a>> {
        let input: &Input = input.downcast_ref().expect("prepared by Ours::prepare");
        let mesh = TriangleMesh::new(&input.positions, &input.triangles);
        let tree = self.build_mesh(&mesh);
        let tracer = OurTracer(CpuTracer::new(&tree, &mesh));
        Some(Box::new(OurFrames {
            builder: *self,
            mesh,
            tree,
            tracer,
        }))
    }
}

/// Our frame loop, as `sahbvh::render::SceneTracer` runs it on the CPU: a new tree each frame,
/// the tracer kept and updated ([`CpuTracer::update`]: its arrays reused).
struct OurFrames<'a> {
    builder: Ours,
    mesh: TriangleMesh<'a>,
    /// The last frame's tree, kept until the next replaces it, as the scene tracer keeps it.
    tree: Bvh,
    tracer: OurTracer,
}

impl FrameLoop for OurFrames<'_> {
    fn rebuild(&mut self) {
        self.tree = self.builder.build_mesh(&self.mesh);
        self.tracer.0.update(&self.tree, &self.mesh);
    }
    fn tracer(&self) -> &dyn Tracer {
        &self.tracer
    }
    fn setup_ms(&self) -> Option<f64> {
        Some(self.tracer.0.collapse_ms())
    }
}
