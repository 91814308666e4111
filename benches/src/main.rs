//! # sahbvh-benches: build speed against tree quality, against the peers
//!
//! One run measures, per scene and builder configuration: build time (median, min, max over
//! repeats after a warm-up), threads, Mtris/s, peak heap, the tree's SAH cost, node and leaf
//! counts and depth (all through `Bvh::stats`, on every tree converted to our canonical form),
//! and, for builders whose traversal the bench drives, Mrays/s of primary, shadow and random
//! rays on all threads and on one, and the frame time (build + trace of a 1024x768 frame).
//! It writes `benches/RESULTS.md` and two SVG plots beside it.
//!
//! ```text
//! cargo run --release -p sahbvh-benches -- --scenes ../shared/scenes --quick --out benches/RESULTS.md
//! ```

mod alloc;
mod builders;
mod gpu;
mod ours;
mod peers;
mod plots;
mod rays;
mod report;
mod run;
mod scenes;
mod timing;

use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

#[global_allocator]
static ALLOC: alloc::CountingAlloc = alloc::CountingAlloc;

/// Benchmarks sahbvh's builders (every configuration) against obvhs, bvh, parry3d and Embree.
#[derive(Parser, Debug)]
#[command(name = "sahbvh-benches", version, about)]
pub struct Args {
    /// Folder with the real scenes (bunny/, sponza-dabrovic/, sibenik/, conference/, dragon/);
    /// missing scenes are skipped with a message.
    #[arg(long, default_value = "../shared/scenes")]
    pub scenes: PathBuf,
    /// Short run (under 3 minutes on 2 cores): fewer scenes, configurations and repeats, a
    /// 256x192 trace sample.
    #[arg(long, conflicts_with = "full")]
    pub quick: bool,
    /// Everything: all scenes, all configurations, 1024x768 traces, the series up to 4M.
    #[arg(long)]
    pub full: bool,
    /// Where to write the markdown report (plots go beside it); stdout only when absent.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Only these real scenes (by name: sponza, bunny, sibenik, conference, dragon).
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Skip the procedural scaling series.
    #[arg(long)]
    pub no_scaling: bool,
    /// Skip the peer libraries.
    #[arg(long)]
    pub no_peers: bool,
    /// Also write every scene row as JSON to PATH: an array of objects with `scene`, `library`,
    /// `builder`, `is_default`, `threads`, `build_ms`, `sah`, `trace_bvh`, `setup_ms`,
    /// `primary_mrays`, `shadow_mrays`, `incoherent_mrays` (all threads) and `frame_ms`.
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
    /// Only these rows of the scene tables: each item is a library (`sahbvh`, `embree`, `obvhs`,
    /// `bvh`, `parry3d`), `default` (our default configuration's row), `frame` (the `frame`
    /// preset's row) or a part of a row's label
    /// (`refine=2`, `binary trace`, `fast_build`, `embree scene`); a row runs when any item matches.
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    pub builders: Vec<String>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run::run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
