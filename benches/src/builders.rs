//! What every benchmarked builder provides, ours and the peers': a native build (the timed
//! part), its tree in our canonical form (for the one SAH function, `Bvh::stats`), and its own
//! traversal.

use crate::rays::Ray;
use crate::scenes::BenchScene;
use sahbvh_kernels::Bvh;

/// Who wrote a builder: our own builders, or a peer library.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Family {
    /// sahbvh: the binned builder in its configurations.
    Ours,
    /// sahbvh's other builders: full-sweep reference, LBVH, hybrid.
    OursOther,
    /// `obvhs` (PLOC).
    Obvhs,
    /// `bvh` (svenstaro, binned SAH).
    BvhRs,
    /// `parry3d`'s `Bvh`.
    Parry,
    /// Embree 3 (C++), through its C API.
    Embree,
}

impl Family {
    /// Label in tables and plot legends.
    pub fn label(self) -> &'static str {
        match self {
            Family::Ours => "sahbvh binned",
            Family::OursOther => "sahbvh other",
            Family::Obvhs => "obvhs",
            Family::BvhRs => "bvh",
            Family::Parry => "parry3d",
            Family::Embree => "embree",
        }
    }

    /// The library, as the JSON rows name it.
    pub fn library(self) -> &'static str {
        match self {
            Family::Ours | Family::OursOther => "sahbvh",
            Family::Obvhs => "obvhs",
            Family::BvhRs => "bvh",
            Family::Parry => "parry3d",
            Family::Embree => "embree",
        }
    }

    /// True for the peers (other libraries).
    pub fn is_peer(self) -> bool {
        !matches!(self, Family::Ours | Family::OursOther)
    }
}

/// One builder in one configuration.
pub trait Builder: Sync {
    /// Name in tables, e.g. `bins=8` or `obvhs medium_build`.
    fn name(&self) -> String;
    /// Who wrote it.
    fn family(&self) -> Family;
    /// Threads its build uses.
    fn threads(&self) -> usize;
    /// For our builders: the largest leaf their canonical tree is validated against
    /// (`Bvh::validate`). Peers' trees are not canonical by construction, so `None`.
    fn largest_leaf_to_validate(&self) -> Option<u32> {
        None
    }
    /// True for the row of our default configuration (all threads, default trace layout).
    fn is_default(&self) -> bool {
        false
    }
    /// The layout our tracer traverses (`None` for the peers, which trace their own trees).
    fn trace_bvh(&self) -> Option<sahbvh::trace::TraceBvh> {
        None
    }
    /// Whether to trace its tree (false where the tree equals another row's).
    fn worth_tracing(&self) -> bool {
        true
    }
    /// True for builders slow enough to run fewer repeats (the plan's `sweep_repeats`).
    fn is_slow(&self) -> bool {
        false
    }
    /// Whether the counting allocator sees its memory (false for C++ libraries).
    fn heap_counted(&self) -> bool {
        true
    }
    /// The timed build, from the scene in the builder's own input form (see
    /// [`Builder::prepare`]).
    fn build(&self, input: &(dyn std::any::Any + Send + Sync)) -> Box<dyn Built>;
    /// Converts the scene into the builder's input, untimed: the form a user of that library
    /// would keep their triangles in. Anything the library derives from it is timed.
    fn prepare(&self, scene: &BenchScene) -> Box<dyn std::any::Any + Send + Sync>;
    /// The library's frame loop of a dynamic scene over `input` (from [`Builder::prepare`]),
    /// its first frame built, untimed; `None` where the bench times no frames of it.
    fn frame_loop<'a>(
        &self,
        _input: &'a (dyn std::any::Any + Send + Sync),
    ) -> Option<Box<dyn FrameLoop + 'a>> {
        None
    }
}

/// A dynamic scene's frames as a library's own frame loop runs them: what it keeps from one
/// frame to the next (our tracer's arrays, Embree's scene and geometry) is kept, and every frame
/// rebuilds the tree from the geometry, as after a change to every vertex.
pub trait FrameLoop {
    /// One frame's build and tracer setup.
    fn rebuild(&mut self);
    /// The tracer over the last rebuild.
    fn tracer(&self) -> &dyn Tracer;
    /// Of the last rebuild, the milliseconds the tracer's setup took apart from the build (our
    /// collapse into the wide layout), where the library has such a step.
    fn setup_ms(&self) -> Option<f64> {
        None
    }
}

/// A finished build.
pub trait Built: Send + Sync {
    /// The tree as a canonical [`Bvh`], when the library exposes its structure. Trees with
    /// spatial splits reference some triangles more than once; `Bvh::stats` still applies.
    fn canonical(&self) -> Option<Bvh>;
    /// Its traversal over `scene`, when the bench drives one (any setup it needs, such as
    /// our tracer's copy of the triangles in leaf order, is made here, untimed).
    fn tracer<'a>(&'a self, _scene: &BenchScene) -> Option<Box<dyn Tracer + 'a>> {
        None
    }
}

/// Rays handed to [`Tracer::closest_coherent`] at a time.
pub const COHERENT_RUN: usize = 256;

/// Ray queries through a library's own traversal.
pub trait Tracer: Sync {
    /// Distance to the closest hit within `ray.tmax`, if any.
    fn closest(&self, ray: &Ray) -> Option<f32>;
    /// Whether anything is hit within `ray.tmax` (shadow rays; may stop at the first hit).
    fn occluded(&self, ray: &Ray) -> bool;
    /// How many of `rays` (at most [`COHERENT_RUN`] of a camera's rays, in image order) hit
    /// something, traced the way the library traces coherent rays best: by default one by one;
    /// overridden where a library has a packet interface (ours, Embree's).
    fn closest_coherent(&self, rays: &[Ray]) -> usize {
        rays.iter().filter(|r| self.closest(r).is_some()).count()
    }
    /// How many of `rays` (at most [`COHERENT_RUN`] shadow rays of a camera's hits towards one
    /// light, in image order) are occluded, traced the way the library traces such rays best:
    /// by default one by one.
    fn occluded_coherent(&self, rays: &[Ray]) -> usize {
        rays.iter().filter(|r| self.occluded(r)).count()
    }
}

impl<T: Tracer + ?Sized> Tracer for &T {
    fn closest(&self, ray: &Ray) -> Option<f32> {
        (**self).closest(ray)
    }
    fn occluded(&self, ray: &Ray) -> bool {
        (**self).occluded(ray)
    }
    fn closest_coherent(&self, rays: &[Ray]) -> usize {
        (**self).closest_coherent(rays)
    }
    fn occluded_coherent(&self, rays: &[Ray]) -> usize {
        (**self).occluded_coherent(rays)
    }
}
