//! Per-stage build times of a GPU build: GPU timestamps around every pass when they are asked
//! for ([`super::GpuBuilder::set_timestamps`]) and the adapter has them, the host's wall clock
//! otherwise.

use serde::Serialize;

/// What a GPU pass belongs to, for the per-stage breakdown.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TimedStage {
    /// PrimRefs and the root record.
    Prepare,
    /// Per-group binning merged per task (medium and large tiers), with the previous round's
    /// split search in a refinement round.
    Binning,
    /// The last round's split search, the partition and child bounds (medium and large).
    Partition,
    /// The small tier's on-chip kernel.
    SmallTier,
    /// Node and leaf emission.
    Emission,
    /// The GPU planner (GPU planning only).
    Planning,
}

impl TimedStage {
    /// Every timed GPU stage, in report order.
    pub const ALL: [TimedStage; 6] = [
        TimedStage::Prepare,
        TimedStage::Binning,
        TimedStage::Partition,
        TimedStage::SmallTier,
        TimedStage::Emission,
        TimedStage::Planning,
    ];

    /// Name in reports.
    pub fn name(self) -> &'static str {
        match self {
            TimedStage::Prepare => "prepare",
            TimedStage::Binning => "binning",
            TimedStage::Partition => "partition",
            TimedStage::SmallTier => "small tier",
            TimedStage::Emission => "emission",
            TimedStage::Planning => "gpu planning",
        }
    }
}

/// How the GPU stage times were measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TimingSource {
    /// GPU timestamps written at the start and end of every compute pass.
    GpuTimestamps,
    /// Untimed passes (timestamps are off, the default, or the adapter has no timestamp
    /// queries): only the host's wall time from each submission to its read-back is known, for
    /// all stages together.
    HostWall,
}

/// Where the time of one GPU build went, in milliseconds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StageTimings {
    /// How `gpu_ms` was measured.
    pub source: TimingSource,
    /// Per GPU stage, summed over all levels (empty with [`TimingSource::HostWall`]).
    pub gpu_ms: Vec<(TimedStage, f64)>,
    /// Host wall time waiting for the GPU, submission to read-back, summed over levels.
    pub gpu_wait_ms: f64,
    /// Host time planning levels and encoding their dispatches (wall clock).
    pub host_planning_ms: f64,
    /// Compute dispatches issued.
    pub dispatches: u32,
    /// Levels run (the prepare pass not counted).
    pub levels: u32,
    /// Times the host waited for the GPU (read-backs), timestamps included: one per level with
    /// host planning, one per batch of levels with GPU planning (see `GpuBuild::counters`).
    pub round_trips: u32,
    /// Levels beyond the timestamp capacity, whose GPU time is in no stage (0 unless the tree
    /// is deeper than 256 levels).
    pub untimed_levels: u32,
}

impl StageTimings {
    /// Empty timings of the given source.
    pub fn new(source: TimingSource) -> StageTimings {
        StageTimings {
            source,
            gpu_ms: if source == TimingSource::GpuTimestamps {
                TimedStage::ALL.iter().map(|s| (*s, 0.0)).collect()
            } else {
                Vec::new()
            },
            gpu_wait_ms: 0.0,
            host_planning_ms: 0.0,
            dispatches: 0,
            levels: 0,
            round_trips: 0,
            untimed_levels: 0,
        }
    }

    /// Adds `ms` to `stage`.
    pub fn add(&mut self, stage: TimedStage, ms: f64) {
        if let Some(e) = self.gpu_ms.iter_mut().find(|(s, _)| *s == stage) {
            e.1 += ms;
        }
    }

    /// The time of `stage`, when measured.
    pub fn stage_ms(&self, stage: TimedStage) -> Option<f64> {
        self.gpu_ms
            .iter()
            .find(|(s, _)| *s == stage)
            .map(|(_, ms)| *ms)
    }

    /// Sum of the GPU stage times (timestamps), or the host's wait time (wall).
    pub fn gpu_total_ms(&self) -> f64 {
        match self.source {
            TimingSource::GpuTimestamps => self.gpu_ms.iter().map(|(_, ms)| ms).sum(),
            TimingSource::HostWall => self.gpu_wait_ms,
        }
    }
}

impl std::fmt::Display for StageTimings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.source {
            TimingSource::GpuTimestamps => {
                let parts: Vec<String> = self
                    .gpu_ms
                    .iter()
                    .map(|(s, ms)| format!("{} {ms:.3}", s.name()))
                    .collect();
                write!(f, "GPU (timestamps) ms: {}", parts.join(", "))?;
            }
            TimingSource::HostWall => {
                write!(
                    f,
                    "GPU (host wall, all stages; passes untimed) {:.3} ms",
                    self.gpu_wait_ms
                )?;
            }
        }
        write!(
            f,
            "; host planning {:.3} ms; {} levels, {} dispatches, {} round trips",
            self.host_planning_ms, self.levels, self.dispatches, self.round_trips
        )
    }
}
