//! # sahbvh-codegen: the WGSL build kernels, rendered and validated
//!
//! Every build kernel is written once, as a tera template in `kernel-src/templates/` (embedded
//! by [`sahbvh_kernels::templates`]). A [`VariantKey`] (stage, tier, bins, work-group size)
//! picks one rendering; [`render`] produces its WGSL and validates it with naga, and
//! [`render_kernel`] also returns what a host needs to bind it ([`Kernel`]).
//!
//! | module | what it holds |
//! |---|---|
//! | `stage` | [`Stage`] (one template each) and which stages run per tier and level |
//! | `variant` | [`VariantKey`] and the limits a key must respect |
//! | `render` | the template context, tera, naga validation, [`Kernel`] and its bindings |
//! | `error` | [`CodegenError`] |
//! | `manifest` | [`write_variants`]: rendered variants in a folder with their manifest |
//! | [`interface`] | binding roles, the per-level uniform and the planner's structs |
//! | [`trace`] | the traversal module and the GPU tracer's kernels |
//!
//! Which stages exist per tier is data: [`stages_of`].
//!
//! | tier | stages of a level, in dispatch order ([`level_stages`]) |
//! |---|---|
//! | small | none: after the levels, `small`, `small_offsets`, `small_place` ([`SMALL_STAGES`]) |
//! | medium | `bin` once per binning round (merging the groups' bins per task with atomics; a refinement round first runs the previous round's split search), `partition` (the last round's split search, then the partition) |
//! | large | none of its own: its tasks run in the medium tier's kernels, in the same dispatches |
//!
//! After the level passes, one `emit` over all the level's tasks (host planning), or the
//! planner's `plan`, which emits the level's children on the way (GPU planning).
//!
//! Every tier also lists the once-per-build `prepare` and the GPU planner's `plan`
//! ([`stages_of`]): those do not depend on the tier, and a build
//! compiles them in the variant of its root's tier.

pub mod interface;
pub mod trace;

mod error;
mod manifest;
mod render;
mod stage;
mod variant;

pub use error::CodegenError;
pub use manifest::{write_variants, Manifest, ManifestEntry, WriteError};
pub(crate) use render::{error_chain, f32_literal, tera};
pub use render::{render, render_kernel, render_unvalidated, Access, BindingInfo, Kernel};
pub use stage::{
    level_passes, level_stages, stages_of, tier_from_name, Stage, PLAN_STAGES, SMALL_STAGES,
};
pub use variant::{
    variants, VariantKey, DEFAULT_WORKGROUP_SIZE, ENTRY_POINT, MAX_LEAF_SIZE, MIN_SMALL_CAPACITY,
    SMALL_CAPACITY, WORKGROUP_SIZES,
};

#[cfg(test)]
mod tests;
