//! Rendering: the template context of a variant, tera, naga validation, and the bindings a host
//! needs.

use crate::error::CodegenError;
use crate::interface::{self, Role};
use crate::stage::Stage;
use crate::variant::{VariantKey, ENTRY_POINT, MAX_LEAF_SIZE, MAX_TEAMS};
use naga::valid::{Capabilities, ValidationFlags, Validator};
use sahbvh_kernels::layout::{self, ordered_key};
use sahbvh_kernels::rules::{self, QUANT_LEVELS};
use sahbvh_kernels::Tier;
use serde::Serialize;
use std::collections::BTreeMap;

/// How a kernel accesses a binding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Access {
    /// `var<uniform>`.
    Uniform,
    /// `var<storage, read>`.
    ReadOnly,
    /// `var<storage, read_write>`.
    ReadWrite,
}

/// One resource a kernel binds.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct BindingInfo {
    /// What it is.
    pub role: Role,
    /// Binding number in group 0 (`role.binding()`).
    pub binding: u32,
    /// How the kernel uses it.
    pub access: Access,
    /// Byte stride of the elements of a runtime-sized array, or the byte size of a fixed-size
    /// binding (the uniform).
    pub element_size: u32,
}

/// A rendered, validated kernel and what a host needs to bind and dispatch it.
#[derive(Clone, Debug)]
pub struct Kernel {
    /// Which variant.
    pub key: VariantKey,
    /// The WGSL source.
    pub wgsl: String,
    /// Entry point name ([`ENTRY_POINT`]).
    pub entry_point: &'static str,
    /// The bindings the kernel declares, by binding number.
    pub bindings: Vec<BindingInfo>,
    /// Bytes of workgroup memory the kernel declares (to check against the adapter's
    /// `max_compute_workgroup_storage_size`).
    pub workgroup_memory_bytes: u32,
}

/// The typed template context: every value a template reads, named.
#[derive(Serialize)]
struct TemplateContext {
    stage: &'static str,
    tier: &'static str,
    tier_index: u32,
    bins: u32,
    workgroup_size: u32,
    slots: u32,
    teams: u32,
    team_slots: u32,
    owned: u32,
    candidates: u32,
    small_capacity: u32,
    max_leaf_size: u32,
    traversal_weight_one: u32,
    index_bit_axis: u32,
    empty_min_key: String,
    empty_max_key: String,
    key_neg_zero: String,
    key_pos_zero: String,
    quant_levels: u32,
    quant_flush_below: String,
    bins_pow2: u32,
    half_span: u32,
    bin_fractions: Vec<String>,
    round: u32,
    search_round: u32,
    search_round_scale: String,
    refinable: bool,
    half_bins: u32,
    bins_log2: u32,
    round_scale: String,
    structs: String,
    interface_structs: String,
    binding: BTreeMap<&'static str, u32>,
}

/// An exact WGSL `f32` literal: Rust's `{:?}` is the shortest decimal that reads back to the
/// same bits, and naga parses `f`-suffixed literals with Rust's correctly rounded parser.
pub(crate) fn f32_literal(x: f32) -> String {
    format!("{x:?}f")
}

pub(crate) fn hex(x: u32) -> String {
    format!("0x{x:08x}")
}

/// The round of the split search a variant runs: a refined `bin` kernel's is the previous
/// round (it reads that round's merged bins before binning its own), `partition`'s the last
/// round, the small kernel's round 0.
fn search_round(key: &VariantKey) -> u32 {
    match key.stage {
        Stage::Bin => key.round.saturating_sub(1),
        _ => key.round,
    }
}

impl TemplateContext {
    fn new(key: &VariantKey) -> TemplateContext {
        let slots = 3 * key.bins;
        // The small kernel bins nodes of fewer than 512 references: one team of owners scans
        // them fast enough, and its workgroup memory goes to the staged references instead.
        let teams = if key.stage == Stage::Small {
            1
        } else {
            (key.workgroup_size / slots).clamp(1, MAX_TEAMS)
        };
        let team_slots = teams * slots;
        TemplateContext {
            stage: key.stage.name(),
            tier: key.tier.name(),
            tier_index: Tier::ALL
                .iter()
                .position(|t| *t == key.tier)
                .expect("listed") as u32,
            bins: key.bins,
            workgroup_size: key.workgroup_size,
            slots,
            teams,
            team_slots,
            owned: team_slots.div_ceil(key.workgroup_size),
            candidates: 3 * (key.bins - 1),
            small_capacity: key.small_capacity,
            max_leaf_size: MAX_LEAF_SIZE,
            traversal_weight_one: rules::TRAVERSAL_WEIGHT_ONE,
            index_bit_axis: layout::SplitDecision::INDEX_BIT,
            empty_min_key: hex(ordered_key(f32::INFINITY)),
            empty_max_key: hex(ordered_key(f32::NEG_INFINITY)),
            key_neg_zero: hex(ordered_key(-0.0)),
            key_pos_zero: hex(ordered_key(0.0)),
            quant_levels: QUANT_LEVELS,
            quant_flush_below: f32_literal(rules::QUANT_FLUSH_BELOW),
            bins_pow2: key.bins.next_power_of_two(),
            half_span: key.bins.next_power_of_two() / 2,
            bin_fractions: rules::bin_fractions(key.bins)
                .into_iter()
                .map(f32_literal)
                .collect(),
            round: key.round,
            search_round: search_round(key),
            // The same for the split search's round.
            search_round_scale: f32_literal(rules::pow2(
                -(rules::BinWindow::shift_of_round(key.bins, search_round(key)) as i32),
            )),
            refinable: rules::refinable_bins(key.bins),
            half_bins: key.bins / 2,
            bins_log2: key.bins.trailing_zeros(),
            // 2^-shift of the round's window fractions (exact; only read by refinable variants).
            round_scale: f32_literal(rules::pow2(
                -(rules::BinWindow::shift_of_round(key.bins, key.round) as i32),
            )),
            structs: layout::wgsl_struct_declarations(),
            interface_structs: interface::wgsl_interface_declarations(),
            binding: Role::ALL.iter().map(|r| (r.name(), r.binding())).collect(),
        }
    }
}

/// The templates, parsed once per process.
pub(crate) fn tera() -> Result<&'static tera::Tera, tera::Error> {
    static TERA: std::sync::OnceLock<Result<tera::Tera, tera::Error>> = std::sync::OnceLock::new();
    TERA.get_or_init(|| {
        let mut t = tera::Tera::default();
        // WGSL is not HTML: nothing may be escaped.
        t.autoescape_on(vec![]);
        t.add_raw_templates(sahbvh_kernels::templates::TEMPLATES.iter().copied())?;
        Ok(t)
    })
    .as_ref()
    .map_err(|e| tera::Error::msg(error_chain(e)))
}

pub(crate) fn error_chain(e: &dyn std::error::Error) -> String {
    let mut msg = e.to_string();
    let mut src = e.source();
    while let Some(s) = src {
        msg.push_str(": ");
        msg.push_str(&s.to_string());
        src = s.source();
    }
    msg
}

/// Renders the WGSL of a variant (without validating it).
pub fn render_unvalidated(key: &VariantKey) -> Result<String, CodegenError> {
    key.check()?;
    let template = key.stage.template();
    let render_err = |e: tera::Error| CodegenError::Render {
        key: *key,
        template: template.clone(),
        message: error_chain(&e),
    };
    let t = tera().map_err(render_err)?;
    let ctx = tera::Context::from_serialize(TemplateContext::new(key)).map_err(render_err)?;
    t.render(&template, &ctx).map_err(render_err)
}

/// Renders the WGSL of a variant and validates it with naga.
pub fn render(key: &VariantKey) -> Result<String, CodegenError> {
    Ok(render_kernel(key)?.wgsl)
}

/// Renders and validates a variant, and reads its bindings and workgroup memory from the
/// validated module.
pub fn render_kernel(key: &VariantKey) -> Result<Kernel, CodegenError> {
    let wgsl = render_unvalidated(key)?;
    let module = naga::front::wgsl::parse_str(&wgsl).map_err(|e| CodegenError::Parse {
        key: *key,
        line: e.location(&wgsl).map_or(0, |l| l.line_number),
        message: e.message().to_string(),
        diagnostic: e.emit_to_string(&wgsl),
    })?;
    Validator::new(ValidationFlags::all(), Capabilities::empty())
        .validate(&module)
        .map_err(|e| CodegenError::Validate {
            key: *key,
            line: e.location(&wgsl).map_or(0, |l| l.line_number),
            message: error_chain(e.as_inner()),
            diagnostic: e.emit_to_string(&wgsl),
        })?;
    let mut layouter = naga::proc::Layouter::default();
    layouter
        .update(module.to_ctx())
        .expect("a validated module has layouts");
    let mut bindings = Vec::new();
    let mut workgroup_memory_bytes = 0;
    for (_, var) in module.global_variables.iter() {
        let name = var.name.clone().unwrap_or_default();
        if var.space == naga::AddressSpace::WorkGroup {
            workgroup_memory_bytes += layouter[var.ty].size;
        }
        let Some(rb) = &var.binding else { continue };
        let role = Role::from_name(&name)
            .filter(|r| r.binding() == rb.binding && rb.group == 0)
            .ok_or_else(|| CodegenError::UnknownBinding {
                key: *key,
                name: name.clone(),
                binding: rb.binding,
            })?;
        let access = match var.space {
            naga::AddressSpace::Uniform => Access::Uniform,
            naga::AddressSpace::Storage { access }
                if access.contains(naga::StorageAccess::STORE) =>
            {
                Access::ReadWrite
            }
            _ => Access::ReadOnly,
        };
        let element_size = match module.types[var.ty].inner {
            naga::TypeInner::Array {
                size: naga::ArraySize::Dynamic,
                stride,
                ..
            } => stride,
            _ => layouter[var.ty].size,
        };
        bindings.push(BindingInfo {
            role,
            binding: rb.binding,
            access,
            element_size,
        });
    }
    bindings.sort_by_key(|b| b.binding);
    Ok(Kernel {
        key: *key,
        wgsl,
        entry_point: ENTRY_POINT,
        bindings,
        workgroup_memory_bytes,
    })
}
