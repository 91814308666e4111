//! # sahbvh-codegen: the WGSL build kernels, rendered and validated
//!
//! Every build kernel is written once, as a tera template in `kernel-src/templates/` (embedded
//! by [`sahbvh_kernels::templates`]). A [`VariantKey`] (stage, tier, bins, work-group size)
//! picks one rendering; [`render`] produces its WGSL and validates it with naga, and
//! [`render_kernel`] also returns what a host needs to bind it ([`Kernel`]).
//!
//! Which stages exist per tier is data: [`stages_of`].
//!
//! | tier | stages of a level, in dispatch order ([`level_stages`]) |
//! |---|---|
//! | small | none: after the levels, `small`, `small_offsets`, `small_place` ([`SMALL_STAGES`]) |
//! | medium | `bin`, `split` (reducing the groups' bins), `partition` |
//! | large | `bin`, `reduce` (partials), `split` (reducing the partials), `partition` |
//!
//! After every tier's passes, one `emit` over all the level's tasks (host planning), or the
//! planner, whose `plan_scan` emits the level's children on the way (GPU planning).
//!
//! Every tier also lists the once-per-build `prepare` and the GPU planner's `plan_scan`,
//! `plan_offsets`, `plan_write` ([`stages_of`]): those do not depend on the tier, and a build
//! compiles them in the variant of its root's tier.

pub mod interface;
pub mod trace;

use interface::Role;
use naga::valid::{Capabilities, ValidationFlags, Validator};
use sahbvh_kernels::layout::{self, ordered_key};
use sahbvh_kernels::rules::{self, MAX_BINS, MIN_BINS, QUANT_LEVELS};
use sahbvh_kernels::Tier;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt;

/// Largest `BuildConfig::leaf_size` (its validation range is `1..=32`): the emit kernel sorts a
/// leaf in a private array of this many entries.
pub const MAX_LEAF_SIZE: u32 = 32;
/// References the `small` kernel keeps in workgroup memory by default: `BuildConfig::small_below`
/// is at most 512, so a small node has at most 511.
pub const SMALL_CAPACITY: u32 = 512;
/// The smallest `small` kernel capacity (a device with very little workgroup memory gets this,
/// and the GPU then plans with `small_below` lowered to it).
pub const MIN_SMALL_CAPACITY: u32 = 32;
/// Work-group sizes a variant may use.
pub const WORKGROUP_SIZES: [u32; 5] = [64, 128, 256, 512, 1024];
/// The work-group size the runtime uses.
pub const DEFAULT_WORKGROUP_SIZE: u32 = 256;
/// Entry point of every kernel.
pub const ENTRY_POINT: &str = "main";
/// Most owner teams a binning work group forms (bounds the team bins' workgroup memory).
const MAX_TEAMS: u32 = 8;

/// A build stage: one kernel template.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// PrimRefs from positions and indices; the root record's bounds.
    Prepare,
    /// Per-work-group bins (medium and large tiers).
    Bin,
    /// Large tier: partial bin reductions of `reduction_fan_in` groups each.
    Reduce,
    /// The node's bin reduction (over its groups' bins, or a large node's partials) and the
    /// SAH split search; initialises the child records and cursors.
    Split,
    /// Partition with one atomic per group per side; child bounds.
    Partition,
    /// A whole small subtree on-chip, one work group each: every node binned, split and
    /// partitioned, the block written to scratch.
    Small,
    /// Inner nodes, leaves and their sorted prim indices, all tasks of a level (host planning;
    /// `plan_scan` does it with GPU planning).
    Emit,
    /// GPU planning, pass 1: emits the level's children and, per block of them, the totals of
    /// the next level's tasks, tiers, groups and partials.
    PlanScan,
    /// GPU planning, pass 2 (one work group): prefix over the blocks, the next level's
    /// uniform, dispatch sizes and schedule statistics.
    PlanOffsets,
    /// GPU planning, pass 3: the next level's LevelTasks, task lists and group assignments,
    /// and the small subtree roots among the level's children.
    PlanWrite,
    /// One work group: the small subtrees' blocks' first nodes (a prefix sum of their sizes).
    SmallOffsets,
    /// The small subtrees' blocks copied into place, and their roots' nodes.
    SmallPlace,
}

impl Stage {
    /// Every stage.
    pub const ALL: [Stage; 12] = [
        Stage::Prepare,
        Stage::Bin,
        Stage::Reduce,
        Stage::Split,
        Stage::Partition,
        Stage::Small,
        Stage::Emit,
        Stage::PlanScan,
        Stage::PlanOffsets,
        Stage::PlanWrite,
        Stage::SmallOffsets,
        Stage::SmallPlace,
    ];

    /// Lower-case name, as used in template and file names.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Prepare => "prepare",
            Stage::Bin => "bin",
            Stage::Reduce => "reduce",
            Stage::Split => "split",
            Stage::Partition => "partition",
            Stage::Small => "small",
            Stage::Emit => "emit",
            Stage::PlanScan => "plan_scan",
            Stage::PlanOffsets => "plan_offsets",
            Stage::PlanWrite => "plan_write",
            Stage::SmallOffsets => "small_offsets",
            Stage::SmallPlace => "small_place",
        }
    }

    /// The stage called `name`.
    pub fn from_name(name: &str) -> Option<Stage> {
        Stage::ALL.into_iter().find(|s| s.name() == name)
    }

    fn template(self) -> String {
        format!("{}.wgsl.tera", self.name())
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The stages one level runs for the tasks of `tier`, in dispatch order (none for the small
/// tier: its nodes are subtree roots, built by the [`SMALL_STAGES`] after the levels).
pub fn level_stages(tier: Tier) -> &'static [Stage] {
    match tier {
        Tier::Small => &[],
        Tier::Medium => &[Stage::Bin, Stage::Split, Stage::Partition],
        Tier::Large => &[Stage::Bin, Stage::Reduce, Stage::Split, Stage::Partition],
    }
}

/// The passes of one level of `tier` with `refine` refinement rounds, in dispatch order:
/// [`level_stages`], with the binning, reduction and split search of the medium and large
/// tiers repeated once per round (`(stage, round)`).
pub fn level_passes(tier: Tier, refine: u32) -> Vec<(Stage, u32)> {
    let stages = level_stages(tier);
    let split_at = stages
        .iter()
        .position(|s| *s == Stage::Split)
        .map_or(0, |i| i + 1);
    let mut out: Vec<(Stage, u32)> = stages[..split_at].iter().map(|s| (*s, 0)).collect();
    if split_at > 0 {
        for round in 1..=refine {
            out.extend(stages[..split_at].iter().map(|s| {
                let r = if VariantKey::has_rounds(*s, tier) {
                    round
                } else {
                    0
                };
                (*s, r)
            }));
        }
    }
    out.extend(stages[split_at..].iter().map(|s| (*s, 0)));
    out
}

/// The GPU planner's stages, in dispatch order (after a level's tier stages).
pub const PLAN_STAGES: [Stage; 3] = [Stage::PlanScan, Stage::PlanOffsets, Stage::PlanWrite];

/// The small subtrees' stages, in dispatch order, once after the levels: build every subtree
/// (one work group each), place the blocks (one work group), copy them into place.
pub const SMALL_STAGES: [Stage; 3] = [Stage::Small, Stage::SmallOffsets, Stage::SmallPlace];

/// Every stage that has a variant in `tier`: `prepare`, the tier's [`level_stages`] (for the
/// small tier the [`SMALL_STAGES`]), `emit` (medium and large) and the [`PLAN_STAGES`].
/// `prepare`, `emit` and the planner do not depend on the tier; a build compiles them in the
/// variant of its root's tier.
pub fn stages_of(tier: Tier) -> Vec<Stage> {
    let mut v = vec![Stage::Prepare];
    v.extend_from_slice(level_stages(tier));
    if tier != Tier::Small {
        v.push(Stage::Emit);
    }
    if tier == Tier::Small {
        v.extend_from_slice(&SMALL_STAGES);
    }
    v.extend_from_slice(&PLAN_STAGES);
    v
}

/// The tier called `name` (`small`, `medium`, `large`).
pub fn tier_from_name(name: &str) -> Option<Tier> {
    Tier::ALL.into_iter().find(|t| t.name() == name)
}

fn serialize_tier<S: serde::Serializer>(tier: &Tier, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(tier.name())
}

/// One rendering of one template.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub struct VariantKey {
    /// The stage (template).
    pub stage: Stage,
    /// The tier whose tasks it works on.
    #[serde(serialize_with = "serialize_tier")]
    pub tier: Tier,
    /// Bins per axis, `2..=64`.
    pub bins: u32,
    /// Invocations per work group, one of [`WORKGROUP_SIZES`].
    pub workgroup_size: u32,
    /// References the `small` stage stages in workgroup memory: a power of two in
    /// [`MIN_SMALL_CAPACITY`]`..=`[`SMALL_CAPACITY`]; its tasks must have fewer. Other stages
    /// ignore it and keep the default.
    pub small_capacity: u32,
    /// Binning round of the `bin` and `split` stages of the medium and large tiers: 0, or a
    /// refinement round `1..=MAX_REFINE` (`BuildConfig::refine`), which bins over the windows
    /// the previous round's split search left in the task's `SplitDecision`. Other stages: 0.
    pub round: u32,
}

impl VariantKey {
    /// The variant with the default work-group size.
    pub fn new(stage: Stage, tier: Tier, bins: u32) -> VariantKey {
        VariantKey {
            stage,
            tier,
            bins,
            workgroup_size: DEFAULT_WORKGROUP_SIZE,
            small_capacity: SMALL_CAPACITY,
            round: 0,
        }
    }

    /// True when `stage` of `tier` has refinement-round variants.
    pub fn has_rounds(stage: Stage, tier: Tier) -> bool {
        matches!(stage, Stage::Bin | Stage::Split) && tier != Tier::Small
    }

    /// File name of the rendered kernel: `bin.medium.b16.wgsl`, with `.w<N>` before the
    /// extension when the work-group size is not the default, `.c<N>` when a small
    /// kernel's capacity is not, and `.r<N>` for refinement round `N`.
    pub fn file_name(&self) -> String {
        let wg = if self.workgroup_size == DEFAULT_WORKGROUP_SIZE {
            String::new()
        } else {
            format!(".w{}", self.workgroup_size)
        };
        format!(
            "{}.{}.b{}{wg}{}.wgsl",
            self.stage.name(),
            self.tier.name(),
            self.bins,
            self.capacity_suffix()
        )
    }

    /// `.c<N>` for a small kernel of non-default capacity, `.r<N>` for a refinement round,
    /// else empty.
    fn capacity_suffix(&self) -> String {
        let mut s = String::new();
        if self.small_capacity != SMALL_CAPACITY {
            s += &format!(".c{}", self.small_capacity);
        }
        if self.round != 0 {
            s += &format!(".r{}", self.round);
        }
        s
    }

    /// Checks bins, work-group size, and that the stage exists in the tier.
    pub fn check(&self) -> Result<(), CodegenError> {
        if !(MIN_BINS..=MAX_BINS).contains(&self.bins) {
            return Err(CodegenError::BinsOutOfRange { key: *self });
        }
        if !WORKGROUP_SIZES.contains(&self.workgroup_size) {
            return Err(CodegenError::WorkgroupSize { key: *self });
        }
        if !stages_of(self.tier).contains(&self.stage) {
            return Err(CodegenError::StageNotInTier { key: *self });
        }
        let capacity_ok = if self.stage == Stage::Small {
            self.small_capacity.is_power_of_two()
                && (MIN_SMALL_CAPACITY..=SMALL_CAPACITY).contains(&self.small_capacity)
        } else {
            self.small_capacity == SMALL_CAPACITY
        };
        if !capacity_ok {
            return Err(CodegenError::SmallCapacity { key: *self });
        }
        if self.round != 0
            && (!VariantKey::has_rounds(self.stage, self.tier)
                || self.round > rules::MAX_REFINE
                || !rules::refinable_bins(self.bins))
        {
            return Err(CodegenError::Round { key: *self });
        }
        Ok(())
    }
}

impl fmt::Display for VariantKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}.{}.b{}.w{}{}",
            self.stage.name(),
            self.tier.name(),
            self.bins,
            self.workgroup_size,
            self.capacity_suffix()
        )
    }
}

/// Every variant of the given bins, tiers and (when given) stages, in (bins, tier, stage) order.
/// Stages a tier does not have are left out.
pub fn variants(
    bins: &[u32],
    tiers: &[Tier],
    stages: Option<&[Stage]>,
    workgroup_size: u32,
) -> Vec<VariantKey> {
    let mut out = Vec::new();
    for &b in bins {
        for &tier in tiers {
            for stage in stages_of(tier) {
                if stages.is_none_or(|s| s.contains(&stage)) {
                    out.push(VariantKey {
                        workgroup_size,
                        ..VariantKey::new(stage, tier, b)
                    });
                }
            }
        }
    }
    out
}

/// Why a variant could not be produced. Every message names the variant.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodegenError {
    /// Bins outside `2..=64`.
    #[error("variant {key}: bins = {} is outside {MIN_BINS}..={MAX_BINS}", key.bins)]
    BinsOutOfRange {
        /// The variant.
        key: VariantKey,
    },
    /// A work-group size not in [`WORKGROUP_SIZES`].
    #[error("variant {key}: work-group size {} is not one of {WORKGROUP_SIZES:?}", key.workgroup_size)]
    WorkgroupSize {
        /// The variant.
        key: VariantKey,
    },
    /// A small-kernel capacity that is not a power of two in range (or one given to another
    /// stage).
    #[error(
        "variant {key}: small capacity {} must be a power of two in \
         {MIN_SMALL_CAPACITY}..={SMALL_CAPACITY}, and only the small stage takes one",
        key.small_capacity
    )]
    SmallCapacity {
        /// The variant.
        key: VariantKey,
    },
    /// A refinement round for a stage without rounds, above `MAX_REFINE`, or with a bin count
    /// that cannot be refined.
    #[error(
        "variant {key}: refinement round {} needs the bin or split stage of the medium or \
         large tier, a round <= {}, and a power-of-two bin count >= 4",
        key.round, rules::MAX_REFINE
    )]
    Round {
        /// The variant.
        key: VariantKey,
    },
    /// A stage the tier does not have.
    #[error("variant {key}: the {} tier has no `{}` stage (its stages: {})", key.tier.name(), key.stage, stage_list(key.tier))]
    StageNotInTier {
        /// The variant.
        key: VariantKey,
    },
    /// Tera could not render the template.
    #[error("variant {key}: rendering template `{template}` failed: {message}")]
    Render {
        /// The variant.
        key: VariantKey,
        /// Template name.
        template: String,
        /// Tera's message, with its causes.
        message: String,
    },
    /// The rendered WGSL does not parse.
    #[error("variant {key}: WGSL parse error at line {line}: {message}\n{diagnostic}")]
    Parse {
        /// The variant.
        key: VariantKey,
        /// 1-based line in the rendered source (0 when naga gives none).
        line: u32,
        /// naga's message.
        message: String,
        /// naga's diagnostic with the source line.
        diagnostic: String,
    },
    /// The rendered WGSL parses but does not validate.
    #[error("variant {key}: WGSL validation error at line {line}: {message}\n{diagnostic}")]
    Validate {
        /// The variant.
        key: VariantKey,
        /// 1-based line in the rendered source (0 when naga gives none).
        line: u32,
        /// naga's message.
        message: String,
        /// naga's diagnostic with the source line.
        diagnostic: String,
    },
    /// A resource binding the host does not know.
    #[error(
        "variant {key}: binding `{name}` at @binding({binding}) is not a known role at that number"
    )]
    UnknownBinding {
        /// The variant.
        key: VariantKey,
        /// WGSL variable name.
        name: String,
        /// Its binding number.
        binding: u32,
    },
}

fn stage_list(tier: Tier) -> String {
    stages_of(tier)
        .iter()
        .map(|s| s.name())
        .collect::<Vec<_>>()
        .join(", ")
}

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
    refinable: bool,
    half_bins: u32,
    round_scale: String,
    structs: String,
    interface_structs: String,
    binding: BTreeMap<&'static str, u32>,
}

/// An exact WGSL `f32` literal: Rust's `{:?}` is the shortest decimal that reads back to the
/// same bits, and naga parses `f`-suffixed literals with Rust's correctly rounded parser.
fn f32_literal(x: f32) -> String {
    format!("{x:?}f")
}

fn hex(x: u32) -> String {
    format!("0x{x:08x}")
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
            refinable: rules::refinable_bins(key.bins),
            half_bins: key.bins / 2,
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
fn tera() -> Result<&'static tera::Tera, tera::Error> {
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

fn error_chain(e: &dyn std::error::Error) -> String {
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

#[cfg(test)]
mod tests;

/// One file of a [`Manifest`].
#[derive(Clone, Debug, Serialize)]
pub struct ManifestEntry {
    /// File name inside the output folder.
    pub file: String,
    /// The variant.
    #[serde(flatten)]
    pub key: VariantKey,
    /// Bytes of workgroup memory the kernel declares.
    pub workgroup_memory_bytes: u32,
    /// The bindings it declares.
    pub bindings: Vec<BindingInfo>,
}

/// What [`write_variants`] wrote: `manifest.json` in the output folder.
#[derive(Clone, Debug, Serialize)]
pub struct Manifest {
    /// The generator and its version.
    pub generator: String,
    /// One entry per file.
    pub variants: Vec<ManifestEntry>,
}

/// Why [`write_variants`] failed.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// A variant did not render or validate.
    #[error(transparent)]
    Codegen(#[from] CodegenError),
    /// A file could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file or folder.
        path: std::path::PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// Renders and validates every variant, writes each as `dir/<file_name>` and the list as
/// `dir/manifest.json` (creating `dir`). Nothing is written unless every variant validates.
pub fn write_variants(dir: &std::path::Path, keys: &[VariantKey]) -> Result<Manifest, WriteError> {
    let kernels = keys
        .iter()
        .map(render_kernel)
        .collect::<Result<Vec<_>, _>>()?;
    let io = |path: &std::path::Path| {
        let path = path.to_path_buf();
        move |source| WriteError::Io { path, source }
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let mut variants = Vec::with_capacity(kernels.len());
    for k in kernels {
        let file = k.key.file_name();
        let path = dir.join(&file);
        std::fs::write(&path, &k.wgsl).map_err(io(&path))?;
        variants.push(ManifestEntry {
            file,
            key: k.key,
            workgroup_memory_bytes: k.workgroup_memory_bytes,
            bindings: k.bindings,
        });
    }
    let manifest = Manifest {
        generator: format!("sahbvh-codegen {}", env!("CARGO_PKG_VERSION")),
        variants,
    };
    let path = dir.join("manifest.json");
    let json = serde_json::to_string_pretty(&manifest).expect("the manifest serialises");
    std::fs::write(&path, json + "\n").map_err(io(&path))?;
    Ok(manifest)
}
