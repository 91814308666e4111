//! Subcommands of the `sahbvh` tool, one file each.

pub mod animate;
pub mod args;
pub mod build;
pub mod codegen;
pub mod diff;
pub mod gpu_check;
pub mod render;
pub mod soak;
pub mod tune;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// sahbvh: SAH BVH builder for fully dynamic triangle scenes (GPU via wgpu, CPU via rayon).
#[derive(Parser, Debug)]
#[command(name = "sahbvh", version, about)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// Every subcommand.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Build the BVH of a scene and print its figures.
    Build(build::Args),
    /// Render the WGSL kernel variants (validated with naga) and their manifest.
    Codegen(codegen::Args),
    /// Build a scene on the CPU and the GPU and compare the trees bit for bit.
    Diff(diff::Args),
    /// The real-GPU check: trees, build and frame timings, tracing; writes gpu-check.md/json.
    GpuCheck(gpu_check::Args),
    /// Whitted-trace a scene into a PNG (prints build ms, trace ms, Mrays/s).
    Render(render::Args),
    /// Animate a scene (every vertex moves), rebuilding and rendering every frame.
    Animate(animate::Args),
    /// Build every combination of parameters on a scene, rank them, print the winning --config.
    Tune(tune::Args),
    /// Rebuild a moving scene on one kept builder for N seconds, resizing it now and then;
    /// check the trees and that memory stays flat.
    Soak(soak::Args),
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<ExitCode, Box<dyn std::error::Error>> {
    match cli.command {
        Command::Build(a) => build::run(a),
        Command::Codegen(a) => codegen::run(a),
        Command::Diff(a) => diff::run(a),
        Command::GpuCheck(a) => gpu_check::run(a),
        Command::Render(a) => render::run(a),
        Command::Animate(a) => animate::run(a),
        Command::Tune(a) => tune::run(a),
        Command::Soak(a) => soak::run(a),
    }
}
