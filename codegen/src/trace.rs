//! The WGSL traversal: the public module users include in their own shaders
//! (`kernel-src/templates/trace_module.wgsl.tera`) and the trace kernels the runtime's GPU
//! tracer dispatches (`trace.wgsl.tera`), rendered through the same tera instance and validated
//! with naga like the build kernels.
//!
//! The module binds the tree as four read-only storage buffers at `@group(group)`, bindings
//! `first_binding ..= first_binding + 3`: nodes (`GpuNode`), prim indices (`u32`), positions
//! (three `f32` per vertex) and indices (three `u32` per triangle), exactly the buffers the GPU
//! builder keeps. The kernels add a uniform, the rays and the results at `+4 ..= +6`.
//!
//! Two tree layouts ([`TreeLayout`]): the canonical binary tree as built, and the wide tree
//! that [`collapse_kernel`] derives from it on the GPU (the same 32-byte nodes, one per child
//! box, bound where the binary nodes go; prim indices, positions and indices are the binary
//! tree's).

use naga::valid::{Capabilities, ValidationFlags, Validator};
use sahbvh_kernels::layout::{WgslStruct, STRUCTS};
use serde::Serialize;
use std::fmt;

/// Stack entries per ray unless asked otherwise: trees deeper than this are refused by the
/// tracer (the canonical trees of the shared scenes are at most about 40 deep).
pub const DEFAULT_STACK_SIZE: u32 = 64;
/// Invocations per work group of the trace kernels.
pub const TRACE_WORKGROUP_SIZE: u32 = 64;
/// Invocations per work group of the collapse kernels (and nodes per block of their scan).
pub const COLLAPSE_WORKGROUP_SIZE: u32 = 256;
/// The most children (lanes) of a wide node: an inner lane stores `lanes - 1` in its low
/// [`WIDE_LANE_BITS`] bits.
pub const MAX_WIDE_WIDTH: u32 = 8;
/// Bits of an inner lane's `child_or_first` that hold its wide node's lane count minus one;
/// the bits above hold the node's first lane, so a wide tree has fewer than `2^29` lanes.
pub const WIDE_LANE_BITS: u32 = 3;

/// `1 + 2 gamma(3)` (PBRT's bound on three rounded operations): how much a slab test widens a
/// box. The CPU tracer's `sahbvh::trace::intersect::SLAB_SLACK` is the same expression (a test
/// checks the bits agree).
pub const SLAB_SLACK: f32 =
    1.0 + 2.0 * (3.0 * (f32::EPSILON * 0.5) / (1.0 - 3.0 * (f32::EPSILON * 0.5)));

/// WGSL twins of `sahbvh::trace::{Ray, Hit}` (runtime structs; a test checks the sizes).
pub const TRACE_STRUCTS: &[WgslStruct] = &[
    WgslStruct {
        name: "SahbvhRay",
        fields: &[
            ("origin", "vec3<f32>"),
            ("tmin", "f32"),
            ("dir", "vec3<f32>"),
            ("tmax", "f32"),
        ],
        rust_size: 32,
    },
    WgslStruct {
        name: "SahbvhHit",
        fields: &[
            ("t", "f32"),
            ("triangle", "u32"),
            ("u", "f32"),
            ("v", "f32"),
        ],
        rust_size: 16,
    },
];

/// Which tree a traversal walks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TreeLayout {
    /// The canonical binary tree: node 0 the root, the children of an inner node at
    /// `child_or_first` and `child_or_first + 1`.
    Binary,
    /// The wide tree of [`collapse_kernel`]: lane 0 the root box; an inner lane's wide node is
    /// the run of lanes `child_or_first >> 3 .. + (child_or_first & 7) + 1`; leaves as in the
    /// binary tree. The default: fewer nodes visited per ray for the same hits.
    #[default]
    Wide,
}

impl TreeLayout {
    /// Lower-case name, as in the template context.
    pub fn name(self) -> &'static str {
        match self {
            TreeLayout::Binary => "binary",
            TreeLayout::Wide => "wide",
        }
    }
}

impl fmt::Display for TreeLayout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Where the module's bindings go, its stack size and the tree layout it walks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
pub struct ModuleOptions {
    /// Bind group of the tree buffers.
    pub group: u32,
    /// Binding of the nodes; prim indices, positions and indices follow.
    pub first_binding: u32,
    /// Stack entries per ray (the deepest tree the module can traverse: the binary tree's
    /// depth bounds the wide tree's stack too).
    pub stack_size: u32,
    /// The tree bound at `first_binding`.
    pub layout: TreeLayout,
}

impl Default for ModuleOptions {
    fn default() -> Self {
        ModuleOptions {
            group: 0,
            first_binding: 0,
            stack_size: DEFAULT_STACK_SIZE,
            layout: TreeLayout::default(),
        }
    }
}

/// What a trace kernel computes per ray.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TraceMode {
    /// The closest hit (`SahbvhHit` per ray).
    Closest,
    /// Whether anything blocks the ray (`u32` 0/1 per ray).
    Occluded,
}

impl TraceMode {
    /// Lower-case name, as in the template context.
    pub fn name(self) -> &'static str {
        match self {
            TraceMode::Closest => "closest",
            TraceMode::Occluded => "occluded",
        }
    }
}

impl fmt::Display for TraceMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a traversal module or kernel could not be produced.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TraceCodegenError {
    /// Options out of range.
    #[error("trace WGSL: {0}")]
    Options(String),
    /// Tera could not render the template.
    #[error("trace WGSL `{what}`: rendering failed: {message}")]
    Render {
        /// Module or kernel.
        what: String,
        /// Tera's message with its causes.
        message: String,
    },
    /// naga rejected the rendered WGSL.
    #[error("trace WGSL `{what}`: line {line}: {message}\n{diagnostic}")]
    Invalid {
        /// Module or kernel.
        what: String,
        /// 1-based line (0 when naga gives none).
        line: u32,
        /// naga's message.
        message: String,
        /// naga's diagnostic with the source line.
        diagnostic: String,
    },
}

#[derive(Serialize)]
struct TraceContext {
    group: u32,
    first_binding: u32,
    stack_size: u32,
    workgroup_size: u32,
    mode: &'static str,
    layout: &'static str,
    node_struct: String,
    trace_structs: String,
    slab_slack: String,
    sort_network: &'static [(u32, u32)],
}

/// A sorting network of 8 keys (19 compare-exchanges, optimal for 8), for the wide traversal's
/// nearest-first order; a test checks it sorts every 0/1 input.
const SORT_NETWORK_8: &[(u32, u32)] = &[
    (0, 2),
    (1, 3),
    (4, 6),
    (5, 7),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
    (0, 1),
    (2, 3),
    (4, 5),
    (6, 7),
    (2, 4),
    (3, 5),
    (1, 4),
    (3, 6),
    (1, 2),
    (3, 4),
    (5, 6),
];

/// The template context; `mode` is `None` for the module and the collapse.
fn context(
    options: &ModuleOptions,
    mode: Option<TraceMode>,
) -> Result<TraceContext, TraceCodegenError> {
    if !(1..=1024).contains(&options.stack_size) {
        return Err(TraceCodegenError::Options(format!(
            "stack size {} outside 1..=1024",
            options.stack_size
        )));
    }
    if options.first_binding > 1000 || options.group > 3 {
        return Err(TraceCodegenError::Options(format!(
            "group {} (at most 3) / first binding {} (at most 1000)",
            options.group, options.first_binding
        )));
    }
    // The node struct is the contract's GpuNode field list under a name that cannot clash
    // with a user's own structs.
    let node = STRUCTS
        .iter()
        .find(|s| s.name == "GpuNode")
        .expect("GpuNode is a contract struct");
    let declare = |name: &str, s: &WgslStruct| {
        let body: String = s
            .fields
            .iter()
            .map(|(n, t)| format!("    {n}: {t},\n"))
            .collect();
        format!("struct {name} {{\n{body}}}\n")
    };
    Ok(TraceContext {
        group: options.group,
        first_binding: options.first_binding,
        stack_size: options.stack_size,
        workgroup_size: match mode {
            Some(_) => TRACE_WORKGROUP_SIZE,
            None => COLLAPSE_WORKGROUP_SIZE,
        },
        mode: mode.map_or("", TraceMode::name),
        layout: options.layout.name(),
        node_struct: format!(
            "// sahbvh_kernels::layout::GpuNode, 32 bytes.\n{}",
            declare("SahbvhNode", node)
        ),
        trace_structs: TRACE_STRUCTS
            .iter()
            .map(|s| declare(s.name, s))
            .collect::<Vec<_>>()
            .join("\n"),
        slab_slack: crate::f32_literal(SLAB_SLACK),
        sort_network: SORT_NETWORK_8,
    })
}

fn render_template(
    template: &str,
    what: &str,
    ctx: &TraceContext,
) -> Result<String, TraceCodegenError> {
    let err = |e: tera::Error| TraceCodegenError::Render {
        what: what.to_string(),
        message: crate::error_chain(&e),
    };
    let t = crate::tera().map_err(err)?;
    let ctx = tera::Context::from_serialize(ctx).map_err(err)?;
    t.render(template, &ctx).map_err(err)
}

fn validate(wgsl: &str, what: &str) -> Result<(), TraceCodegenError> {
    let invalid = |line: u32, message: String, diagnostic: String| TraceCodegenError::Invalid {
        what: what.to_string(),
        line,
        message,
        diagnostic,
    };
    let module = naga::front::wgsl::parse_str(wgsl).map_err(|e| {
        invalid(
            e.location(wgsl).map_or(0, |l| l.line_number),
            e.message().to_string(),
            e.emit_to_string(wgsl),
        )
    })?;
    Validator::new(ValidationFlags::all(), Capabilities::empty())
        .validate(&module)
        .map_err(|e| {
            invalid(
                e.location(wgsl).map_or(0, |l| l.line_number),
                crate::error_chain(e.as_inner()),
                e.emit_to_string(wgsl),
            )
        })?;
    Ok(())
}

/// The traversal module, validated: structs, bindings and the functions
/// `sahbvh_closest_hit(SahbvhRay) -> SahbvhHit` and `sahbvh_any_hit(SahbvhRay) -> bool`, to be
/// pasted into a user's shader (it has no entry point of its own).
pub fn trace_module(options: &ModuleOptions) -> Result<String, TraceCodegenError> {
    let ctx = context(options, None)?;
    let what = format!("module {}", options.layout);
    let wgsl = render_template("trace_module.wgsl.tera", &what, &ctx)?;
    validate(&wgsl, &what)?;
    Ok(wgsl)
}

/// A trace kernel (entry point `main`) over `layout`, validated; its tree bindings are at
/// group 0, bindings 0..=3.
pub fn trace_kernel(
    layout: TreeLayout,
    mode: TraceMode,
    stack_size: u32,
) -> Result<String, TraceCodegenError> {
    let options = ModuleOptions {
        group: 0,
        first_binding: 0,
        stack_size,
        layout,
    };
    let ctx = context(&options, Some(mode))?;
    let what = format!("kernel {layout} {mode}");
    let wgsl = render_template("trace.wgsl.tera", &what, &ctx)?;
    validate(&wgsl, &what)?;
    Ok(wgsl)
}

/// The collapse kernels (entry points `collapse_clear`, `collapse_expand`,
/// `collapse_scan_blocks`, `collapse_scan_top`, `collapse_write`; bindings in the template's
/// header), validated: the binary tree in a GPU buffer into the wide tree
/// ([`TreeLayout::Wide`]) in another, with no host round trip. The width (4 or 8 lanes) is a
/// uniform, so one module serves both.
pub fn collapse_kernel() -> Result<String, TraceCodegenError> {
    let ctx = context(&ModuleOptions::default(), None)?;
    let wgsl = render_template("trace_collapse.wgsl.tera", "collapse", &ctx)?;
    validate(&wgsl, "collapse")?;
    Ok(wgsl)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn module_and_kernels_validate() {
        let m = trace_module(&ModuleOptions::default()).unwrap();
        assert!(m.contains("fn sahbvh_closest_hit(ray: SahbvhRay) -> SahbvhHit"));
        for layout in [TreeLayout::Binary, TreeLayout::Wide] {
            let moved = trace_module(&ModuleOptions {
                group: 2,
                first_binding: 5,
                stack_size: 32,
                layout,
            })
            .unwrap();
            assert!(moved.contains("@group(2) @binding(8) var<storage, read> sahbvh_indices"));
            for mode in [TraceMode::Closest, TraceMode::Occluded] {
                let k = trace_kernel(layout, mode, DEFAULT_STACK_SIZE).unwrap();
                assert!(k.contains("fn main("));
            }
            assert!(trace_kernel(layout, TraceMode::Closest, 0).is_err());
        }
        // The wide traversal reads the lane word; the binary one never does.
        let wide = trace_module(&ModuleOptions::default()).unwrap();
        assert!(wide.contains("(n.child_or_first & 7u) + 1u"));
        let binary = trace_module(&ModuleOptions {
            layout: TreeLayout::Binary,
            ..ModuleOptions::default()
        })
        .unwrap();
        assert!(!binary.contains("& 7u"));
        let c = collapse_kernel().unwrap();
        for entry in [
            "collapse_clear",
            "collapse_expand",
            "collapse_scan_blocks",
            "collapse_scan_top",
            "collapse_write",
        ] {
            assert!(c.contains(&format!("fn {entry}(")), "{entry}");
        }
    }

    /// The rendered WGSL, as reviewable snapshots (a template change shows up as a diff).
    #[test]
    fn rendered_wgsl_snapshots() {
        let binary = ModuleOptions {
            layout: TreeLayout::Binary,
            ..ModuleOptions::default()
        };
        insta::assert_snapshot!("trace_module.wgsl", trace_module(&binary).unwrap());
        insta::assert_snapshot!(
            "trace_module.wide.wgsl",
            trace_module(&ModuleOptions::default()).unwrap()
        );
        for layout in [TreeLayout::Binary, TreeLayout::Wide] {
            let suffix = match layout {
                TreeLayout::Binary => "",
                TreeLayout::Wide => ".wide",
            };
            for mode in [TraceMode::Closest, TraceMode::Occluded] {
                insta::assert_snapshot!(
                    format!("trace.{mode}{suffix}.wgsl"),
                    trace_kernel(layout, mode, DEFAULT_STACK_SIZE).unwrap()
                );
            }
        }
        insta::assert_snapshot!("trace_collapse.wgsl", collapse_kernel().unwrap());
    }

    /// The 0-1 principle: a network that sorts every input of zeros and ones sorts everything.
    #[test]
    fn the_sorting_network_sorts() {
        for bits in 0u32..256 {
            let mut v: Vec<u32> = (0..8).map(|i| bits >> i & 1).collect();
            for &(a, b) in SORT_NETWORK_8 {
                let (a, b) = (a as usize, b as usize);
                if v[a] > v[b] {
                    v.swap(a, b);
                }
            }
            assert!(v.windows(2).all(|w| w[0] <= w[1]), "{bits:08b}: {v:?}");
        }
    }

    #[test]
    fn trace_structs_have_their_rust_sizes() {
        for s in TRACE_STRUCTS {
            assert_eq!(
                sahbvh_kernels::layout::wgsl_size(s.fields),
                s.rust_size,
                "{}",
                s.name
            );
        }
    }
}
