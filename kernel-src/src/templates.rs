//! The WGSL tera templates, embedded at compile time so that a missing template fails the build,
//! not the user's run. Rendering and validation live in the `sahbvh-codegen` crate.

/// `(name, source)` of every template file in `kernel-src/templates/`.
pub const TEMPLATES: &[(&str, &str)] = &[];
