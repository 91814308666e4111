//! The WGSL tera templates, embedded at compile time so that a missing template fails the build,
//! not the user's run. Rendering and validation live in the `sahbvh-codegen` crate.
//!
//! One template per build stage (`prepare`, `bin`,
//! `partition`, `emit`, the GPU planner's `plan`, and the
//! small subtrees' `small`, `small_offsets`, `small_place`); tier, bin count and work-group size are template context,
//! never copies. The `partials/` pieces (keys and u64 helpers, the binning rules, the bin
//! ownership scheme, the split search, child bounds, the prefix sum) are included by the stages
//! that need them. `trace_module` (the public traversal module) and `trace` (the GPU tracer's
//! kernels, which include it) and `trace_collapse` (the GPU collapse of the binary tree into the
//! wide tree the tracer traverses) are rendered by `sahbvh_codegen::trace`.

/// `(name, source)` of every template file in `kernel-src/templates/`; names are the paths
/// relative to that folder, as `{% include %}` refers to them.
pub const TEMPLATES: &[(&str, &str)] = &[
    (
        "partials/common.wgsl.tera",
        include_str!("../templates/partials/common.wgsl.tera"),
    ),
    (
        "partials/axis_binning.wgsl.tera",
        include_str!("../templates/partials/axis_binning.wgsl.tera"),
    ),
    (
        "partials/bin_owners.wgsl.tera",
        include_str!("../templates/partials/bin_owners.wgsl.tera"),
    ),
    (
        "partials/split_search.wgsl.tera",
        include_str!("../templates/partials/split_search.wgsl.tera"),
    ),
    (
        "partials/sides.wgsl.tera",
        include_str!("../templates/partials/sides.wgsl.tera"),
    ),
    (
        "partials/scan.wgsl.tera",
        include_str!("../templates/partials/scan.wgsl.tera"),
    ),
    (
        "prepare.wgsl.tera",
        include_str!("../templates/prepare.wgsl.tera"),
    ),
    ("bin.wgsl.tera", include_str!("../templates/bin.wgsl.tera")),
    (
        "partition.wgsl.tera",
        include_str!("../templates/partition.wgsl.tera"),
    ),
    (
        "small.wgsl.tera",
        include_str!("../templates/small.wgsl.tera"),
    ),
    (
        "small_offsets.wgsl.tera",
        include_str!("../templates/small_offsets.wgsl.tera"),
    ),
    (
        "small_place.wgsl.tera",
        include_str!("../templates/small_place.wgsl.tera"),
    ),
    (
        "emit.wgsl.tera",
        include_str!("../templates/emit.wgsl.tera"),
    ),
    (
        "partials/task_sets.wgsl.tera",
        include_str!("../templates/partials/task_sets.wgsl.tera"),
    ),
    (
        "partials/emit_child.wgsl.tera",
        include_str!("../templates/partials/emit_child.wgsl.tera"),
    ),
    (
        "partials/plan_children.wgsl.tera",
        include_str!("../templates/partials/plan_children.wgsl.tera"),
    ),
    (
        "plan.wgsl.tera",
        include_str!("../templates/plan.wgsl.tera"),
    ),
    (
        "trace_module.wgsl.tera",
        include_str!("../templates/trace_module.wgsl.tera"),
    ),
    (
        "trace.wgsl.tera",
        include_str!("../templates/trace.wgsl.tera"),
    ),
    (
        "trace_collapse.wgsl.tera",
        include_str!("../templates/trace_collapse.wgsl.tera"),
    ),
];

/// The template source of `name`, if it exists.
pub fn template(name: &str) -> Option<&'static str> {
    TEMPLATES.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_template_file_is_embedded() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("templates");
        let mut on_disk = Vec::new();
        for sub in ["", "partials"] {
            for e in std::fs::read_dir(dir.join(sub)).unwrap() {
                let p = e.unwrap().path();
                if p.extension().is_some_and(|x| x == "tera") {
                    let name = p
                        .strip_prefix(&dir)
                        .unwrap()
                        .to_string_lossy()
                        .replace('\\', "/");
                    on_disk.push(name);
                }
            }
        }
        on_disk.sort();
        let mut embedded: Vec<String> = TEMPLATES.iter().map(|(n, _)| n.to_string()).collect();
        embedded.sort();
        assert_eq!(on_disk, embedded);
    }
}
