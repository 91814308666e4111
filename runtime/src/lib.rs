//! # sahbvh: SAH BVHs for fully dynamic triangle scenes, rebuilt every frame
//!
//! A GPU binned-SAH builder (wgpu/WGSL) and a CPU backend (rayon) that run the same breadth-first
//! schedule and produce the same canonical tree, bit for bit.
//!
//! | module | what it is |
//! |---|---|
//! | [`scene`] | scenes: OBJ / OBJ.gz loading (tobj), materials, the bundled default scene |
//! | [`procedural`] | seeded procedural scenes (sphere, soup, terrain, scaling series) |
//! | [`backend`] | [`Backend`] selection and the one-call [`build`] API |
//! | [`gpu`] | the wgpu executor of the schedule |
//! | [`motion`] | dynamic-scene motions (wave, explode, twist), deterministic per frame |
//! | [`render`] | Whitted ray tracing: camera framing, lights, shading, images |
//! | [`trace`] | ray tracing the tree: watertight closest-hit and any-hit traversal, CPU tracer |
//!
//! The contract both backends share (layouts, [`BuildConfig`], split rules, planner, [`Bvh`])
//! lives in [`sahbvh_kernels`], re-exported here.

pub mod backend;
pub mod gpu;
pub mod motion;
pub mod procedural;
pub mod render;
pub mod scene;
pub mod trace;

pub use backend::{build, Backend, BuildReport, Error};
pub use sahbvh_kernels::{self as kernels, BuildConfig, Bvh, GpuNode, TreeStats, TriangleMesh};
pub use scene::{Material, Scene, SceneError, SceneSource};

// The README's Rust blocks compile and run as doc-tests of this crate, so its library example
// cannot drift from the API.
#[cfg(doctest)]
#[doc = include_str!("../../README.md")]
struct ReadmeDoctests;
