//! Build parameters shared by both backends.

use crate::rules::{refinable_bins, MAX_BINS, MAX_REFINE, MIN_BINS};
use serde::{Deserialize, Serialize};

/// Parameters of a binned SAH build. Every field changes the tree or the schedule; the same
/// config on both backends gives the same tree.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BuildConfig {
    /// Bins per axis (the paper: 16), in `2..=64`. All three axes are binned at once.
    pub bins: u32,
    /// Nodes with at most this many triangles become leaves, always (the paper: 4); `1..=32`.
    pub leaf_size: u32,
    /// Largest leaf: a node of more than `leaf_size` and at most `max_leaf` triangles becomes
    /// a leaf when that costs no more by the SAH (with `k_t` and `k_i`) than its best split
    /// ([`crate::rules::sah_leaf`]); larger nodes always split. `leaf_size..=32` and below
    /// `small_below` (the decision is taken in the small subtrees). `max_leaf == leaf_size` is
    /// the paper's fixed rule.
    pub max_leaf: u32,
    /// A node with fewer triangles than this is in the small tier (the paper: 256): one work
    /// group finishes its level step on-chip. At most `triangles_per_group` and at most 512
    /// (the small kernel keeps the node's references in workgroup memory).
    pub small_below: u32,
    /// A node with more triangles than this is in the large tier (the paper: 32768) and gets a
    /// two-stage bin reduction. Between `small_below` and this: the medium tier, one pass.
    pub large_above: u32,
    /// Triangles binned by one work group (the paper: 512): a node of `n` triangles in the
    /// medium or large tier gets `ceil(n / triangles_per_group)` groups. `64..=4096`.
    pub triangles_per_group: u32,
    /// Work groups whose bins one partial reduction of the large tier merges (the CPU
    /// executor's; the GPU merges every group's bins into its task's set with atomics, so the
    /// value never changes the tree).
    pub reduction_fan_in: u32,
    /// Refinement rounds of the split search of nodes of at least `refine_from` triangles
    /// (the paper: 0; at most [`MAX_REFINE`]). Each round bins the node's references again, on every axis, over just
    /// the two bins around that axis' best plane so far, `bins` finer bins at a time, and keeps
    /// the cheapest plane of all rounds (see [`crate::rules::BinWindow`]). Two rounds resolve
    /// planes to `1 / (B * (B/2)^2)` of the centroid extent (1/1024 with 16 bins) where it
    /// matters, at the price of binning those nodes three times. Needs a power-of-two `bins`.
    pub refine: u32,
    /// Nodes with at least this many triangles get the refinement rounds (default 160; 1024 in
    /// the `paper` preset, which has no rounds), in whichever tier they run: a level's or a
    /// small subtree's (the small kernel runs a node's rounds on its staged references).
    /// Unlike the tier thresholds it changes the tree; the tier a node runs in never does.
    /// Measured on the shared scenes with two rounds: from 160 instead of 1024 lowers the SAH
    /// by 0.1-1.1% (sponza the most: 66.60 to 65.84) for about 5% more CPU build work
    /// (conference: 2.08G to 2.19G instructions on one thread).
    pub refine_from: u32,
    /// Refinement only on competitive axes: after a round, an axis whose best plane costs
    /// more than `2^-refine_within` above the best plane so far leaves the later rounds
    /// ([`crate::rules::SplitSearch::within`]); 0 refines every axis. `0..=16`; default 5
    /// (3.1%), which on the shared scenes keeps the SAH of refining every axis and bins about
    /// a third of the axes in the refinement rounds.
    pub refine_within: u32,
    /// SAH cost of a traversal step (the paper's K_T; default 1): in reported costs and in
    /// the leaf decision (`max_leaf`).
    pub k_t: f32,
    /// SAH cost of a triangle intersection (the paper's K_I; default 1): in reported costs and
    /// in the leaf decision (`max_leaf`).
    pub k_i: f32,
}

impl Default for BuildConfig {
    /// [`BuildConfig::standard`].
    fn default() -> Self {
        BuildConfig::standard()
    }
}

impl BuildConfig {
    /// The paper's parameters: 16 bins, leaves of at most 4, tiers at 256 and 32K, 512
    /// triangles per group, K_T = K_I = 1.
    pub const fn paper() -> BuildConfig {
        BuildConfig {
            bins: 16,
            leaf_size: 4,
            max_leaf: 4,
            small_below: 256,
            large_above: 32768,
            triangles_per_group: 512,
            reduction_fan_in: 64,
            refine: 0,
            refine_from: 1024,
            refine_within: 0,
            k_t: 1.0,
            k_i: 1.0,
        }
    }

    /// The default: the paper's parameters plus SAH leaves of 2 to 8 triangles
    /// ([`BuildConfig::max_leaf`]) and two refinement rounds for nodes of at least 160
    /// triangles ([`BuildConfig::refine`], [`BuildConfig::refine_from`]) on the axes within 3.1%
    /// of the best plane ([`BuildConfig::refine_within`]). Measured on the shared scenes (SAH,
    /// `Bvh::stats` with K_T = K_I = 1): within 2.1% of the full sweep with the same leaf rule
    /// and below the SAH of Embree's medium-quality builder on every one (see
    /// `benches/RESULTS.md`).
    pub const fn standard() -> BuildConfig {
        BuildConfig {
            leaf_size: 2,
            max_leaf: 8,
            refine: 2,
            refine_from: 160,
            refine_within: 5,
            ..BuildConfig::paper()
        }
    }

    /// Faster build, somewhat worse tree: 8 bins, no refinement, the paper's leaves.
    pub const fn fast() -> BuildConfig {
        BuildConfig {
            bins: 8,
            ..BuildConfig::paper()
        }
    }

    /// Slower build, better tree: the default's SAH leaves, three refinement rounds for every
    /// node of at least 128 triangles (in the small subtrees too, so the paper's tiers stay).
    pub const fn quality() -> BuildConfig {
        BuildConfig {
            leaf_size: 2,
            max_leaf: 8,
            refine: 3,
            refine_from: 128,
            refine_within: 5,
            ..BuildConfig::paper()
        }
    }

    /// A fast frame (build, collapse to the wide tracing layout, trace) of a scene rebuilt every
    /// frame, at the default tree's tracing speed: the paper's 16 bins, fixed leaves of up to 16
    /// triangles and the default's two refinement rounds for nodes of at least 1024 triangles.
    /// The wide layouts close every
    /// subtree of at most eight triangles into one lane of at most two triangle packs, so
    /// splitting below that is work the tracer undoes; leaves of 16 (four packs) drop the
    /// bottom levels of the build, and the rounds on the large nodes keep the tracing speed of
    /// the default tree. Its SAH (which counts every triangle of a leaf as one intersection)
    /// is far above the default's (conference: 46.2 against 35.0), yet the wide tracer traces
    /// it as fast; measured in `benches/RESULTS.md`.
    pub const fn frame() -> BuildConfig {
        BuildConfig {
            leaf_size: 16,
            max_leaf: 16,
            refine: 2,
            refine_from: 1024,
            refine_within: 5,
            ..BuildConfig::paper()
        }
    }

    /// The preset of that name (one of [`BuildConfig::PRESETS`]).
    pub fn preset(name: &str) -> Option<BuildConfig> {
        match name {
            "default" => Some(BuildConfig::standard()),
            "paper" => Some(BuildConfig::paper()),
            "fast" => Some(BuildConfig::fast()),
            "quality" => Some(BuildConfig::quality()),
            "frame" => Some(BuildConfig::frame()),
            _ => None,
        }
    }

    /// The names [`BuildConfig::preset`] knows.
    pub const PRESETS: [&'static str; 5] = ["default", "paper", "fast", "quality", "frame"];

    /// Checks every field; the error names the field, its value and the allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field: &'static str, value: String, allowed: String| {
            Err(ConfigError::OutOfRange {
                field,
                value,
                allowed,
            })
        };
        if !(MIN_BINS..=MAX_BINS).contains(&self.bins) {
            return bad(
                "bins",
                self.bins.to_string(),
                format!("{MIN_BINS}..={MAX_BINS}"),
            );
        }
        if !(1..=32).contains(&self.leaf_size) {
            return bad("leaf_size", self.leaf_size.to_string(), "1..=32".into());
        }
        if !(64..=4096).contains(&self.triangles_per_group) {
            return bad(
                "triangles_per_group",
                self.triangles_per_group.to_string(),
                "64..=4096".into(),
            );
        }
        if self.max_leaf < self.leaf_size || self.max_leaf > 32 {
            return bad(
                "max_leaf",
                self.max_leaf.to_string(),
                format!("{}..=32 (at least leaf_size)", self.leaf_size),
            );
        }
        let small_max = self.triangles_per_group.min(512);
        if self.small_below <= self.max_leaf || self.small_below > small_max {
            return bad(
                "small_below",
                self.small_below.to_string(),
                format!(
                    "{}..={small_max} (above max_leaf, at most triangles_per_group and 512)",
                    self.max_leaf + 1
                ),
            );
        }
        if self.large_above < self.small_below {
            return bad(
                "large_above",
                self.large_above.to_string(),
                format!(">= small_below ({})", self.small_below),
            );
        }
        if !(2..=1024).contains(&self.reduction_fan_in) {
            return bad(
                "reduction_fan_in",
                self.reduction_fan_in.to_string(),
                "2..=1024".into(),
            );
        }
        if self.refine > MAX_REFINE {
            return bad(
                "refine",
                self.refine.to_string(),
                format!("0..={MAX_REFINE}"),
            );
        }
        if self.refine_within > 16 {
            return bad(
                "refine_within",
                self.refine_within.to_string(),
                "0..=16".into(),
            );
        }
        if self.refine > 0 && !refinable_bins(self.bins) {
            return bad(
                "bins",
                self.bins.to_string(),
                "a power of two >= 4 when refine > 0 (refined bins subdivide by halves)".into(),
            );
        }
        if !(self.k_t.is_finite() && self.k_t >= 0.0) {
            return bad("k_t", self.k_t.to_string(), "finite, >= 0".into());
        }
        if !(self.k_i.is_finite() && self.k_i > 0.0) {
            return bad("k_i", self.k_i.to_string(), "finite, > 0".into());
        }
        Ok(())
    }

    /// Parses a config string: a preset name and/or `key=value` pairs separated by commas or
    /// spaces, e.g. `bins=8,leaf=4,small=256,large=32768` or `fast,leaf=2`. This is the
    /// format `sahbvh tune` prints and `--config` accepts; [`BuildConfig::to_config_string`]
    /// writes it.
    ///
    /// `leaf=N` follows [`BuildConfig::with_leaf_size`]; an explicit `max_leaf` then applies
    /// on top. A preset replaces everything before it.
    pub fn parse(s: &str) -> Result<BuildConfig, ConfigError> {
        let mut c = BuildConfig::standard();
        let (mut leaf, mut max_leaf) = (None, None);
        for item in s.split([',', ' ']).filter(|t| !t.is_empty()) {
            let Some((k, v)) = item.split_once('=') else {
                c = BuildConfig::preset(item).ok_or_else(|| {
                    ConfigError::Syntax(format!(
                        "unknown preset `{item}` (known: {})",
                        BuildConfig::PRESETS.join(", ")
                    ))
                })?;
                (leaf, max_leaf) = (None, None);
                continue;
            };
            let int = || {
                parse_count(v)
                    .ok_or_else(|| ConfigError::Syntax(format!("`{k}`: `{v}` is not a count")))
            };
            let float = || {
                v.parse::<f32>()
                    .map_err(|_| ConfigError::Syntax(format!("`{k}`: `{v}` is not a number")))
            };
            match k {
                "bins" => c.bins = int()?,
                "leaf" | "leaf_size" => leaf = Some(int()?),
                "max_leaf" => max_leaf = Some(int()?),
                "small" | "small_below" | "medium" => c.small_below = int()?,
                "large" | "large_above" => c.large_above = int()?,
                "group" | "triangles_per_group" => c.triangles_per_group = int()?,
                "fan_in" | "reduction_fan_in" => c.reduction_fan_in = int()?,
                "refine" => c.refine = int()?,
                "refine_from" => c.refine_from = int()?,
                "refine_within" => c.refine_within = int()?,
                "kt" | "k_t" => c.k_t = float()?,
                "ki" | "k_i" => c.k_i = float()?,
                _ => return Err(ConfigError::Syntax(format!("unknown key `{k}`"))),
            }
        }
        if let Some(l) = leaf {
            c = c.with_leaf_size(l);
        }
        if let Some(m) = max_leaf {
            c.max_leaf = m;
        }
        c.validate()?;
        Ok(c)
    }

    /// The config with `leaf_size = leaf` and the same kind of leaf rule: the fixed rule
    /// (`max_leaf == leaf_size`) stays fixed at `leaf`; with SAH leaves `leaf` is the new
    /// minimum and `max_leaf` rises to it if below. What `leaf=N` and `--leaf N` do.
    pub fn with_leaf_size(self, leaf: u32) -> BuildConfig {
        let max_leaf = if self.max_leaf == self.leaf_size {
            leaf
        } else {
            self.max_leaf.max(leaf)
        };
        BuildConfig {
            leaf_size: leaf,
            max_leaf,
            ..self
        }
    }

    /// The config as a string [`BuildConfig::parse`] reads back to the same value.
    pub fn to_config_string(&self) -> String {
        format!(
            "bins={},leaf={},max_leaf={},small={},large={},group={},fan_in={},refine={},refine_from={},refine_within={},kt={},ki={}",
            self.bins,
            self.leaf_size,
            self.max_leaf,
            self.small_below,
            self.large_above,
            self.triangles_per_group,
            self.reduction_fan_in,
            self.refine,
            self.refine_from,
            self.refine_within,
            self.k_t,
            self.k_i
        )
    }
}

/// Parses a count with an optional `K`/`M` suffix (powers of 1024): `32K` = 32768.
pub fn parse_count(v: &str) -> Option<u32> {
    let v = v.trim();
    let (digits, mul) = match v.chars().last()? {
        'k' | 'K' => (&v[..v.len() - 1], 1024u64),
        'm' | 'M' => (&v[..v.len() - 1], 1024 * 1024),
        _ => (v, 1),
    };
    let n: u64 = digits.parse().ok()?;
    u32::try_from(n.checked_mul(mul)?).ok()
}

/// A build configuration that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// A field outside its allowed range.
    #[error("invalid build parameter `{field}` = {value}: allowed {allowed}")]
    OutOfRange {
        /// Field name.
        field: &'static str,
        /// Value given.
        value: String,
        /// Allowed range, in words.
        allowed: String,
    },
    /// A config string that does not parse.
    #[error("invalid config string: {0}")]
    Syntax(String),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_round_trip() {
        for name in BuildConfig::PRESETS {
            let c = BuildConfig::preset(name).unwrap();
            c.validate().unwrap();
            assert_eq!(BuildConfig::parse(&c.to_config_string()).unwrap(), c);
        }
    }

    #[test]
    fn rejects_out_of_range() {
        for s in [
            "bins=1",
            "bins=65",
            "leaf=0",
            "small=300,large=200",
            "small=4",
            "leaf=4,max_leaf=3",
            "max_leaf=33",
            "max_leaf=16,small=16",
            "bogus=1",
            "refine=4",
            "bins=12,refine=1",
            "nope",
        ] {
            assert!(BuildConfig::parse(s).is_err(), "{s}");
        }
        assert_eq!(
            BuildConfig::parse("large=128K").unwrap().large_above,
            131072
        );
    }

    #[test]
    fn leaf_without_max_leaf_keeps_the_presets_rule() {
        let fixed = BuildConfig::parse("paper,leaf=8").unwrap();
        assert_eq!((fixed.leaf_size, fixed.max_leaf), (8, 8));
        let sah = BuildConfig::parse("paper,max_leaf=8,leaf=2").unwrap();
        assert_eq!((sah.leaf_size, sah.max_leaf), (2, 8));
        assert!(BuildConfig::parse("paper,max_leaf=8,leaf=12").is_err());
        let sah = BuildConfig {
            max_leaf: 8,
            ..BuildConfig::paper()
        };
        assert_eq!(sah.with_leaf_size(12).max_leaf, 12);
        assert_eq!(sah.with_leaf_size(1).max_leaf, 8);
    }
}
